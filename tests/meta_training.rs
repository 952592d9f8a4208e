//! The meta-learner's bookkeeping: chains change exactly the scheduled factor,
//! recombination joins only contexts never adapted together, training lowers the
//! evaluation loss, and a checkpoint resumes bit-identically.

use dmcm_actors::meta::eval::{eval_set, summarize, EVAL_SEED};
use dmcm_actors::meta::sampler::reals;
use dmcm_actors::meta::{
    presets, FactorValue, Learner, MetaConfig, Method, MislabelReading, Region, SampledTask, SineConfig, SineFamily,
    SineSampler, TaskData, TaskSampler,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn names(f: SineFamily) -> Vec<String> {
    f.names().iter().map(|s| s.to_string()).collect()
}

fn samplers(family: SineFamily, shots: usize) -> Vec<Box<dyn TaskSampler>> {
    // Tiny tensors: libtorch's intra-op threads only contend here.
    tch::set_num_threads(1);
    vec![Box::new(SineSampler::new(SineConfig::new(family, shots), None))]
}

#[test]
fn chains_change_exactly_the_scheduled_factor() {
    for (family, region) in [
        (SineFamily::TwoFactor, None),
        (SineFamily::ThreeFactor, Some(Region::per_factor(3, 4, 2, &mut ChaCha8Rng::seed_from_u64(3)))),
        (SineFamily::FourFactor, None),
    ] {
        let k = family.names().len();
        let mut s = SineSampler::new(SineConfig::new(family, 5), region.clone());
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut prev = s.first(&mut rng);
        for i in 1..200 {
            let changed = i % k;
            let next = s.next(&prev, &[changed], &mut rng);
            for f in 0..k {
                assert_eq!(next.factors[f] != prev.factors[f], f == changed, "{family:?} task {i} factor {f}");
            }
            if let Some(r) = &region {
                let values = reals(&next.factors).expect("sine tasks have real factor values");
                let cell: Vec<usize> = (0..k)
                    .map(|f| {
                        let (lo, hi) = family.ranges()[f];
                        (((values[f] - lo) / (hi - lo) * 4.0).floor() as usize).min(3)
                    })
                    .collect();
                assert!(r.cells.contains(&cell), "{cell:?} is outside the training region");
            }
            prev = next;
        }
    }
}

fn mislabeled_sampler(reading: MislabelReading) -> SineSampler {
    let cfg = SineConfig { mislabel: 1.0, mislabel_reading: reading, ..SineConfig::new(SineFamily::TwoFactor, 5) };
    SineSampler::new(cfg, None)
}

/// Whether every point of `d` lies on the sine with factors `f`.
fn on_sine(d: &TaskData, f: &[f64]) -> bool {
    d.x.iter().zip(&d.y).all(|(&x, &y)| (SineFamily::TwoFactor.value(f, x as f64) - y as f64).abs() < 1e-4)
}

#[test]
fn a_steering_wrong_label_changes_another_factor_in_a_chain() {
    let mut s = mislabeled_sampler(MislabelReading::Steer);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let prev = s.first(&mut rng);
    assert_eq!(prev.mislabeled, Some(MislabelReading::Steer), "an independent task is flagged");
    assert!(on_sine(&prev.test, &reals(&prev.factors).unwrap()), "and keeps its own data");
    let next = s.next(&prev, &[0], &mut rng);
    assert_eq!(next.mislabeled, Some(MislabelReading::Steer));
    assert_eq!(next.factors[0], prev.factors[0], "the labelled factor stayed");
    assert_ne!(next.factors[1], prev.factors[1], "another one changed");
    let f = reals(&next.factors).unwrap();
    assert!(on_sine(&next.train, &f) && on_sine(&next.test, &f), "the data are the task's own");
}

#[test]
fn a_data_wrong_label_draws_the_meta_loss_points_from_a_neighbour() {
    let mut s = mislabeled_sampler(MislabelReading::Data);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let prev = s.first(&mut rng);
    let next = s.next(&prev, &[0], &mut rng);
    for t in [&prev, &next] {
        let f = reals(&t.factors).unwrap();
        assert_eq!(t.mislabeled, Some(MislabelReading::Data));
        assert!(on_sine(&t.train, &f), "adaptation points are the task's own");
        assert!(!on_sine(&t.test, &f), "meta-loss points are another task's");
    }
    assert_ne!(next.factors[0], prev.factors[0], "the chain changes the labelled factor");
    assert_eq!(next.factors[1], prev.factors[1]);
}

/// Passes a clean sampler's tasks through, flagged as mislabeled under `reading` with
/// their data untouched: only the learner's reaction to the flag differs.
struct Flagged(SineSampler, MislabelReading);

impl TaskSampler for Flagged {
    fn factor_names(&self) -> Vec<String> {
        self.0.factor_names()
    }
    fn dims(&self) -> (usize, usize) {
        self.0.dims()
    }
    fn first(&mut self, rng: &mut ChaCha8Rng) -> SampledTask {
        SampledTask { mislabeled: Some(self.1), ..self.0.first(rng) }
    }
    fn next(&mut self, prev: &SampledTask, changed: &[usize], rng: &mut ChaCha8Rng) -> SampledTask {
        SampledTask { mislabeled: Some(self.1), ..self.0.next(prev, changed, rng) }
    }
    fn test_data(&mut self, factors: &[FactorValue], rng: &mut ChaCha8Rng) -> Option<TaskData> {
        self.0.test_data(factors, rng)
    }
}

#[test]
fn cavia_starts_a_steered_task_from_the_previous_tasks_context() {
    tch::set_num_threads(1);
    let loss = |flag: Option<MislabelReading>| -> f64 {
        let cfg = presets::sine(Method::Cavia);
        let mut l = Learner::new(cfg, &names(SineFamily::TwoFactor), (1, 1), 1).unwrap();
        // Trained steps first: at the first weights adapted contexts are near zero.
        let mut clean = samplers(SineFamily::TwoFactor, 10);
        for _ in 0..300 {
            l.meta_step(&mut clean).unwrap();
        }
        let inner = SineSampler::new(SineConfig::new(SineFamily::TwoFactor, 10), None);
        let mut s: Vec<Box<dyn TaskSampler>> = match flag {
            None => vec![Box::new(inner)],
            Some(r) => vec![Box::new(Flagged(inner, r))],
        };
        l.meta_loss(&mut s).unwrap().0.double_value(&[0])
    };
    let clean = loss(None);
    assert_eq!(loss(Some(MislabelReading::Data)), clean, "a data flag alone changes nothing in the learner");
    let steered = loss(Some(MislabelReading::Steer));
    eprintln!("CAVIA meta-loss: clean {clean}, steered {steered}");
    assert!((steered - clean).abs() > 1e-2 * clean, "steered {steered} vs clean {clean}: the start did not move");
}

#[test]
fn recombination_joins_contexts_never_adapted_together() {
    for k in [2usize, 3, 4] {
        // Instance (context j, adapted at task t) is live from t until context j is next
        // adapted, at t + k (the schedule adapts context i % k at task i).
        let n = 60;
        for i in (k - 1) * (k + 1)..n {
            let sources = Learner::recombination_sources(i, k).expect("enough history");
            assert_eq!(sources.len(), k - 1);
            let mut joined = vec![(i % k, i)];
            for &(j, t) in &sources {
                assert_eq!(t % k, j, "task {t} adapted context {}, not {j}", t % k);
                joined.push((j, t));
            }
            let mut ctxs: Vec<usize> = joined.iter().map(|p| p.0).collect();
            ctxs.sort();
            assert_eq!(ctxs, (0..k).collect::<Vec<_>>(), "one instance of every context");
            for m in 0..n {
                let live = joined.iter().filter(|&&(_, t)| t <= m && m < t + k).count();
                assert!(live <= 1, "K={k}, i={i}: {joined:?} share task {m}");
            }
        }
        assert!(Learner::recombination_sources((k - 1) * (k + 1) - 1, k).is_none());
    }
}

fn short(mut c: MetaConfig) -> MetaConfig {
    c.seed = 5;
    c
}

#[test]
fn seeded_training_lowers_the_evaluation_loss() {
    let family = SineFamily::TwoFactor;
    let eval = eval_set(family, 10, 100, EVAL_SEED, None).unwrap();
    for m in [Method::Cavia, Method::Dmcm] {
        let mut cfg = short(presets::sine(m));
        cfg.eval_rounds = 2;
        cfg.meta_lr = 0.003;
        let mut l = Learner::new(cfg, &names(family), (1, 1), 1).unwrap();
        let before = summarize(&l.evaluate(&eval.train, &eval.test).unwrap()[0]).mean;
        let mut s = samplers(family, 10);
        for _ in 0..150 {
            l.meta_step(&mut s).unwrap();
        }
        let after = summarize(&l.evaluate(&eval.train, &eval.test).unwrap()[0]).mean;
        assert!(after < 0.5 * before, "{m:?}: evaluation MSE {before} -> {after}");
    }
}

#[test]
fn keeping_the_best_round_never_fits_the_adaptation_points_worse() {
    let family = SineFamily::TwoFactor;
    let eval = eval_set(family, 10, 100, EVAL_SEED, None).unwrap();
    let mut cfg = short(presets::zero_shot());
    (cfg.inner_steps, cfg.tasks_per_step, cfg.eval_rounds, cfg.eval_keep_best) = (10, 14, 4, false);
    // A large step, so that some rounds overshoot (what keeping the best round is for).
    (cfg.inner_lr, cfg.inner_lr_decay) = (0.5, 1.0);
    let mut l = Learner::new(cfg, &names(family), (1, 1), 1).unwrap();
    let mut s = samplers(family, 10);
    for _ in 0..20 {
        l.meta_step(&mut s).unwrap();
    }
    // Evaluated on the adaptation points themselves: what the best round is chosen by.
    let last = l.evaluate(&eval.train, &eval.train).unwrap().remove(0);
    l.cfg.eval_keep_best = true;
    let best = l.evaluate(&eval.train, &eval.train).unwrap().remove(0);
    for (i, (b, a)) in best.iter().zip(&last).enumerate() {
        assert!(*b <= a + 1e-6, "task {i}: best round {b} fits worse than the last round {a}");
    }
    assert!(best.iter().zip(&last).any(|(b, a)| b < &(a * 0.99)), "no task had a better earlier round");
}

fn contexts(l: &Learner, train: &dmcm_actors::meta::PackedTasks) -> Vec<tch::Tensor> {
    match l.adapt(train).unwrap() {
        dmcm_actors::meta::Adapted::Contexts(c) => c,
        dmcm_actors::meta::Adapted::Weights(_) => panic!("DMCM adapts contexts"),
    }
}

#[test]
fn joint_test_time_adaptation_moves_every_context_from_the_same_start() {
    let family = SineFamily::TwoFactor;
    let eval = eval_set(family, 10, 20, EVAL_SEED, None).unwrap();
    let mut cfg = short(presets::zero_shot());
    (cfg.eval_rounds, cfg.eval_reset, cfg.eval_keep_best) = (1, false, false);
    let mut l = Learner::new(cfg, &names(family), (1, 1), 1).unwrap();
    let mut s = samplers(family, 10);
    for _ in 0..5 {
        l.meta_step(&mut s).unwrap();
    }
    // One round: the sequential reading adapts its first context from zero with the other
    // at zero, as the joint one does at its start; its second context starts from the
    // adapted first, so it ends elsewhere. Reversing the order swaps which one agrees.
    let order = |l: &mut Learner, o: [&str; 2]| {
        l.cfg.eval_order = o.iter().map(|n| n.to_string()).collect();
    };
    order(&mut l, ["amplitude", "phase"]);
    l.cfg.inner_steps = 1;
    let amplitude_first = contexts(&l, &eval.train);
    order(&mut l, ["phase", "amplitude"]);
    let phase_first = contexts(&l, &eval.train);
    l.cfg.eval_joint = true;
    let joint = contexts(&l, &eval.train);
    let same = |a: &tch::Tensor, b: &tch::Tensor| a.allclose(b, 1e-6, 1e-7, false);
    assert!(same(&joint[0], &amplitude_first[0]) && same(&joint[1], &phase_first[1]));
    assert!(!same(&joint[1], &amplitude_first[1]) && !same(&joint[0], &phase_first[0]));
}

#[test]
fn test_time_order_follows_eval_order_and_rejects_unknown_names() {
    let family = SineFamily::TwoFactor;
    let eval = eval_set(family, 10, 20, EVAL_SEED, None).unwrap();
    let mut cfg = short(presets::zero_shot());
    cfg.eval_order = vec![];
    let mut l = Learner::new(cfg.clone(), &names(family), (1, 1), 1).unwrap();
    let default_order = l.evaluate(&eval.train, &eval.test).unwrap();
    l.cfg.eval_order = vec!["phase".into(), "amplitude".into()];
    assert_ne!(l.evaluate(&eval.train, &eval.test).unwrap(), default_order, "the order changed nothing");
    l.cfg.eval_order = vec!["phase".into(), "shift".into()];
    let err = l.evaluate(&eval.train, &eval.test).expect_err("an order set after building is checked too");
    assert!(err.to_string().contains("\"shift\""), "{err}");
    cfg.eval_order = vec!["phase".into(), "amp".into()];
    let err = Learner::new(cfg.clone(), &names(family), (1, 1), 1).err().expect("an unknown context name is refused");
    assert!(err.to_string().contains("\"amp\""), "{err}");
    cfg.eval_order = vec!["phase".into(), "phase".into()];
    assert!(Learner::new(cfg, &names(family), (1, 1), 1).is_err(), "a repeated context is refused");
}

#[test]
fn checkpoint_resumes_with_identical_losses() {
    for (m, recombination) in [(Method::Cavia, false), (Method::Dmcm, true), (Method::Maml, false)] {
        let family = SineFamily::TwoFactor;
        let mut cfg = short(presets::sine(m));
        cfg.recombination = recombination;
        cfg.tasks_per_step = 14;
        let mut a = Learner::new(cfg, &names(family), (1, 1), 1).unwrap();
        let mut s = samplers(family, 5);
        for _ in 0..3 {
            a.meta_step(&mut s).unwrap();
        }
        let ck = a.checkpoint(&names(family)).unwrap();
        let rest: Vec<_> = (0..3).map(|_| a.meta_step(&mut s).unwrap()).collect();
        let (mut b, trained_on) = Learner::from_checkpoint(&ck).unwrap();
        assert_eq!(trained_on, names(family));
        assert_eq!(b.step, 3);
        let mut s2 = samplers(family, 5);
        let again: Vec<_> = (0..3).map(|_| b.meta_step(&mut s2).unwrap()).collect();
        assert_eq!(rest, again, "{m:?}: losses after resume differ");
        assert!(rest[0].basic[0] > 0.0);
    }
}

#[test]
fn a_corrupt_checkpoint_is_refused_with_the_reason() {
    let family = SineFamily::TwoFactor;
    let l = Learner::new(presets::sine(Method::Cavia), &names(family), (1, 1), 1).unwrap();
    let mut ck = l.checkpoint(&names(family)).unwrap();
    ck.safetensors.truncate(ck.safetensors.len() / 2);
    let err = Learner::from_checkpoint(&ck).err().expect("refused").to_string();
    assert!(err.contains("safetensors"), "{err}");
}

#[test]
fn runs_side_by_side_match_runs_alone() {
    // Two runs in one graph give the same losses as each alone (gradients stay apart).
    let family = SineFamily::TwoFactor;
    let cfg = short(presets::sine(Method::Cavia));
    let mut both = Learner::new(cfg.clone(), &names(family), (1, 1), 2).unwrap();
    let mut s2: Vec<Box<dyn TaskSampler>> = [samplers(family, 5), samplers(family, 5)].into_iter().flatten().collect();
    let mut alone = Learner::new(cfg, &names(family), (1, 1), 1).unwrap();
    let mut s1 = samplers(family, 5);
    for _ in 0..3 {
        let a = both.meta_step(&mut s2).unwrap();
        let b = alone.meta_step(&mut s1).unwrap();
        assert!((a.basic[0] - b.basic[0]).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}
