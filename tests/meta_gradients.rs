//! The hand-written inner gradient against libtorch's autograd, and the meta-gradients
//! (second and first order, CAVIA, MAML, ANIL, DMCM) against finite differences, in f64
//! on a tiny network.

use dmcm_actors::meta::mlp::{backward, context_grads, forward, layer_contexts, task_mse, ContextSlot, MlpSpec, Want};
use dmcm_actors::meta::params::init_weights;
use dmcm_actors::meta::{
    presets, Adapted, Carry, ContextGroup, Learner, MetaConfig, Method, SineConfig, SineFamily, SineSampler,
    TaskSampler,
};
use tch::{Kind, Tensor};

fn rand(shape: &[i64], seed: i64) -> Tensor {
    tch::manual_seed(seed);
    Tensor::randn(shape, (Kind::Double, tch::Device::Cpu))
}

fn close(a: &Tensor, b: &Tensor, tol: f64) {
    let diff = f64::try_from((a - b).abs().max()).unwrap();
    let scale = f64::try_from(b.abs().max()).unwrap().max(1.0);
    assert!(diff <= tol * scale, "max difference {diff} (scale {scale})\n{a}\n{b}");
}

#[test]
fn explicit_backward_equals_autograd() {
    let spec = MlpSpec {
        input: 2,
        hidden: vec![5, 4],
        output: 2,
        contexts: vec![
            ContextSlot { dim: 3, layer: 0 },
            ContextSlot { dim: 2, layer: 1 },
            ContextSlot { dim: 2, layer: 1 },
        ],
    };
    let w = init_weights(&spec, 2, 7, Kind::Double);
    let x = rand(&[2, 3, 6, 2], 1);
    let y = rand(&[2, 3, 6, 2], 2);
    let ctx: Vec<Tensor> = spec
        .contexts
        .iter()
        .enumerate()
        .map(|(i, c)| rand(&[2, 3, c.dim as i64], 10 + i as i64).set_requires_grad(true))
        .collect();
    let f = forward(&w, &x, &layer_contexts(&spec, &ctx));
    let loss = task_mse(&f.out, &y).sum(None);
    let mut inputs: Vec<&Tensor> = w.all();
    inputs.extend(ctx.iter());
    let auto = Tensor::run_backward(&[&loss], &inputs, true, false);
    let manual_ctx = context_grads(&spec, &backward(&w, &f, &y, Want::Contexts));
    let n = w.all().len();
    for (i, g) in manual_ctx.iter().enumerate() {
        close(g, &auto[n + i], 1e-10);
    }
    // Weights: the per-task gradients summed over tasks are the shared weights' gradient.
    let g = backward(&w, &f, &y, Want::AllWeights);
    let sum = |t: &Tensor| t.sum_dim_intlist([1i64].as_slice(), true, None);
    close(&sum(g.w[0].as_ref().unwrap()), &auto[0], 1e-10);
    close(&sum(g.b[0].as_ref().unwrap()), &auto[1], 1e-10);
    let head = backward(&w, &f, &y, Want::Head);
    let last = w.all().len() - 1;
    close(&sum(head.b[2].as_ref().unwrap()), &auto[last], 1e-10);
    assert!(head.w[0].is_none(), "the head pass stops at the last layer");
}

fn sampler(family: SineFamily) -> Vec<Box<dyn TaskSampler>> {
    vec![Box::new(SineSampler::new(SineConfig::new(family, 4), None))]
}

/// Gradient of the meta-loss by autograd, and by central differences on a few entries
/// of every weight tensor.
fn check_meta_gradient(cfg: MetaConfig, family: SineFamily) {
    let names: Vec<String> = family.names().iter().map(|s| s.to_string()).collect();
    let mut learner = Learner::with_kind(cfg, &names, (1, 1), 1, Kind::Double).unwrap();
    let mut samplers = sampler(family);
    let total = |l: &mut Learner, s: &mut Vec<Box<dyn TaskSampler>>| {
        let (b, r) = l.meta_loss(s).unwrap();
        match r {
            Some(r) => (b + r).sum(None),
            None => b.sum(None),
        }
    };
    total(&mut learner, &mut samplers).backward();
    let params: Vec<Tensor> = learner.weights.all().into_iter().map(Tensor::shallow_clone).collect();
    for (pi, p) in params.iter().enumerate() {
        let grad = p.grad().flatten(0, -1);
        let n = p.numel() as i64;
        for e in [0, n / 2, n - 1] {
            let eps = 1e-6;
            let flat = p.detach().flatten(0, -1);
            let orig = f64::try_from(flat.get(e)).unwrap();
            let at = |v: f64, l: &mut Learner, s: &mut Vec<Box<dyn TaskSampler>>| {
                let _ = tch::no_grad(|| flat.get(e).fill_(v));
                f64::try_from(tch::no_grad(|| total(l, s))).unwrap()
            };
            let up = at(orig + eps, &mut learner, &mut samplers);
            let down = at(orig - eps, &mut learner, &mut samplers);
            at(orig, &mut learner, &mut samplers);
            let fd = (up - down) / (2.0 * eps);
            let ad = f64::try_from(grad.get(e)).unwrap();
            assert!(
                (fd - ad).abs() <= 1e-5 * fd.abs().max(1.0),
                "param {pi} entry {e}: autograd {ad}, finite difference {fd}"
            );
        }
    }
}

fn tiny(mut c: MetaConfig) -> MetaConfig {
    c.hidden = vec![6, 5];
    c.inner_steps = 3;
    c.tasks_per_step = 4;
    c.inner_lr = 0.05;
    c.inner_lr_decay = 0.9;
    c
}

#[test]
fn second_order_meta_gradients_match_finite_differences() {
    check_meta_gradient(tiny(presets::sine(Method::Cavia)), SineFamily::TwoFactor);
    check_meta_gradient(tiny(presets::sine(Method::Maml)), SineFamily::TwoFactor);
    check_meta_gradient(tiny(presets::sine(Method::Anil)), SineFamily::TwoFactor);
    // DMCM with gradients through carried contexts and the recombination loop (K = 2).
    let mut d = tiny(presets::sine(Method::Dmcm));
    d.tasks_per_step = 7;
    d.warmup = 3;
    d.recombination = true;
    d.carry = Carry::Differentiable;
    check_meta_gradient(d, SineFamily::TwoFactor);
}

#[test]
fn first_order_gradient_treats_adapted_context_as_constant() {
    // First-order CAVIA: grad = d L_test(theta, phi*) / d theta with phi* held fixed.
    let family = SineFamily::TwoFactor;
    let names: Vec<String> = family.names().iter().map(|s| s.to_string()).collect();
    let mut cfg = tiny(presets::sine(Method::Cavia));
    cfg.first_order = true;
    cfg.tasks_per_step = 1;
    let mut fo = Learner::with_kind(cfg.clone(), &names, (1, 1), 1, Kind::Double).unwrap();
    let mut samplers = sampler(family);
    let (b, _) = fo.meta_loss(&mut samplers).unwrap();
    b.sum(None).backward();
    // Rebuild the same task and adapted context, then differentiate the test loss alone.
    let mut rng = Learner::step_rng(cfg.seed, 0, 0);
    let task = samplers[0].first(&mut rng);
    let pack =
        |d: &dmcm_actors::meta::TaskData| dmcm_actors::meta::learner::pack(&[vec![d]], (1, 1), Kind::Double).unwrap();
    let (train, test) = (pack(&task.train), pack(&task.test));
    let Adapted::Contexts(phi) = fo.adapt(&train).unwrap() else { panic!("CAVIA adapts contexts") };
    let phi: Vec<Tensor> = phi.iter().map(Tensor::detach).collect();
    let w0 = &fo.weights.w[0];
    let f = forward(&fo.weights, &test.x, &layer_contexts(&fo.spec, &phi));
    let direct = Tensor::run_backward(&[&task_mse(&f.out, &test.y).sum(None)], &[w0], false, false);
    close(&w0.grad(), &direct[0], 1e-10);
}

#[test]
fn detached_two_pass_dmcm_computes_the_sequential_chain() {
    // Detached carry re-adapts the tasks after warm-up side by side; its loss must equal
    // the sequential chain's (the same numbers, only the gradient differs).
    let family = SineFamily::ThreeFactor;
    let names: Vec<String> = family.names().iter().map(|s| s.to_string()).collect();
    let mut cfg = tiny(presets::n_context("3[A][Y][P]", false).unwrap());
    cfg.tasks_per_step = 14;
    cfg.warmup = 5;
    cfg.recombination = true;
    cfg.chains = 2;
    let mut losses = vec![];
    for carry in [Carry::Detached, Carry::Differentiable] {
        let mut c = cfg.clone();
        c.carry = carry;
        let mut l = Learner::with_kind(c, &names, (1, 1), 1, Kind::Double).unwrap();
        let (b, r) = l.meta_loss(&mut sampler(family)).unwrap();
        losses.push((f64::try_from(b.sum(None)).unwrap(), f64::try_from(r.unwrap().sum(None)).unwrap()));
    }
    assert!((losses[0].0 - losses[1].0).abs() < 1e-10, "{losses:?}");
    assert!((losses[0].1 - losses[1].1).abs() < 1e-10, "{losses:?}");
}

#[test]
fn a_context_group_without_factors_is_refused_by_name() {
    let names = vec!["A".to_string(), "P".to_string()];
    let mut cfg = presets::sine(Method::Dmcm);
    cfg.contexts.push(ContextGroup { name: "bogus".into(), dim: 2, layer: 0, factors: vec!["Q".into()] });
    let err = Learner::new(cfg, &names, (1, 1), 1).err().unwrap().to_string();
    assert!(err.contains("bogus") && err.contains("\"Q\""), "{err}");
}
