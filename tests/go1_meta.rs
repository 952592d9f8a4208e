//! The meta-learner on a pool of collected tasks: the pool's chains, its refusals, its
//! normalisation, DMCM learning disentangled contexts from a pool, and the Go1 path end
//! to end (collect a small grid, record it, meta-train on the recording, resume).

use dmcm::{run_in_process, Topology};
use dmcm_actors::meta::cross::cross_context_matrix;
use dmcm_actors::meta::extract::{between_group_share, extract_contexts, Extraction, Rounds, TaskExtraction};
use dmcm_actors::meta::sampler::cell_of;
use dmcm_actors::meta::{
    compare_self_adapted, evaluate_pool, evaluate_pool_per_context, Learner, MetaConfig, PoolError, TaskPool,
    TaskSampler, TaskStore, ValueId,
};
use dmcm_common::actor::FaultPlan;
use dmcm_common::bus::{read_tasks, InProcessBus, Recorded, Recorder, SharedBus};
use dmcm_common::bus::{Bus, Qos};
use dmcm_common::codec;
use dmcm_common::schema::factors::Factor;
use dmcm_common::schema::{F32Array, FactorLabels, ModelCheckpoint, Task, TaskContexts};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

const SAMPLES: usize = 200;

/// A task of a synthetic two-factor family: y = a_t * sin(x0) + b_r, with 2 inputs (x1
/// is noise the model must ignore) and 1 target; terrain t sets a, robot r sets b.
fn task(t: usize, r: usize, rng: &mut ChaCha8Rng) -> Task {
    let (a, b) = ([0.5, 1.5, 3.0][t % 3] + t as f32 * 0.01, [-1.0, 0.0, 1.2][r % 3] + r as f32 * 0.01);
    let mut x = Vec::new();
    let mut y = Vec::new();
    for _ in 0..SAMPLES {
        let (x0, x1) = (rng.random_range(-3.0..3.0f32), rng.random_range(-1.0..1.0f32));
        x.extend([x0, x1]);
        y.push(a * x0.sin() + b);
    }
    let factor = |name: &str, id: String, v: f32| Factor { name: name.into(), value_id: id, values: vec![v as f64] };
    Task {
        task_id: format!("synthetic/t{t}/r{r}"),
        factors: FactorLabels {
            factors: vec![factor("terrain", format!("t{t}"), a), factor("robot", format!("r{r}"), b)],
        },
        inputs: F32Array::new(vec![SAMPLES as u32, 2], &x).unwrap(),
        targets: F32Array::new(vec![SAMPLES as u32, 1], &y).unwrap(),
        rollout: None,
        commands: vec![],
    }
}

fn grid(terrains: usize, robots: usize, seed: u64) -> Vec<Task> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..terrains).flat_map(|t| (0..robots).map(move |r| (t, r))).map(|(t, r)| task(t, r, &mut rng)).collect()
}

#[test]
fn a_pool_chain_changes_exactly_the_scheduled_factor() {
    let mut pool = TaskPool::new(grid(4, 3, 1), 10, None).unwrap();
    assert_eq!(pool.factor_names(), vec!["terrain", "robot"]);
    assert_eq!(pool.dims(), (2, 1));
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut prev = pool.first(&mut rng);
    for i in 0..200 {
        let s = i % 2;
        let next = pool.next(&prev, &[s], &mut rng);
        for f in 0..2 {
            assert_eq!(
                next.factors[f] != prev.factors[f],
                f == s,
                "step {i}: {:?} -> {:?}",
                prev.factors,
                next.factors
            );
        }
        assert_eq!((next.train.n, next.test.n), (10, 10));
        // The points are the labelled task's: its id names the same factor values.
        let cell = cell_of(&next.factors).expect("a pool's tasks sit in its cells");
        let id = pool.task_id(&cell).unwrap();
        let values = pool.values();
        assert_eq!(id, format!("synthetic/{}/{}", values[0][cell[0].0 as usize], values[1][cell[1].0 as usize]));
        prev = next;
    }
}

#[test]
fn a_pool_refuses_an_incomplete_grid_a_single_value_and_short_or_odd_tasks() {
    let mut tasks = grid(3, 3, 1);
    tasks.retain(|t| t.task_id != "synthetic/t1/r2");
    let e = TaskPool::new(tasks, 10, None).err().unwrap();
    assert!(matches!(e, PoolError::Incomplete { missing: 1, cells: 9, .. }), "{e}");
    assert!(e.to_string().contains("terrain=t1, robot=r2"), "{e}");

    let e = TaskPool::new(grid(1, 3, 1), 10, None).err().unwrap();
    assert!(e.to_string().contains("factor terrain has only the value \"t0\""), "{e}");

    let e = TaskPool::new(grid(2, 2, 1), SAMPLES, None).err().unwrap();
    assert!(e.to_string().contains("fewer than the 400 a draw takes"), "{e}");

    let mut tasks = grid(2, 2, 1);
    tasks[3].targets = F32Array::new(vec![SAMPLES as u32 / 2, 2], &vec![0.0; SAMPLES]).unwrap();
    let e = TaskPool::new(tasks, 10, None).err().unwrap();
    assert!(e.to_string().contains("synthetic/t1/r1") && e.to_string().contains("targets [100, 2]"), "{e}");

    assert!(matches!(TaskPool::new(vec![], 10, None), Err(PoolError::Empty)));
}

#[test]
fn pool_points_are_normalised_by_the_pools_statistics() {
    let tasks = grid(3, 3, 2);
    let pool = TaskPool::new(tasks.clone(), 100, None).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut sum, mut sq, mut n) = (0.0f64, 0.0f64, 0.0f64);
    for cell in pool.cells() {
        let d = pool.test_points(&cell, &mut rng).unwrap();
        for v in d.y {
            sum += v as f64;
            sq += (v as f64).powi(2);
            n += 1.0;
        }
    }
    let mean = sum / n;
    let std = (sq / n - mean * mean).sqrt();
    assert!(mean.abs() < 0.1 && (std - 1.0).abs() < 0.1, "targets mean {mean}, std {std}");
    // A given normaliser is used as it is (a resumed model's), and must fit the points.
    let norm = pool.norm.clone();
    let again = TaskPool::new(tasks.clone(), 100, Some(norm.clone())).unwrap();
    assert_eq!(again.norm, norm);
    let mut wrong = norm;
    wrong.target_mean.push(0.0);
    let e = TaskPool::new(tasks, 100, Some(wrong)).err().unwrap();
    assert!(e.to_string().contains("2 means for targets"), "{e}");
}

fn dmcm_config() -> MetaConfig {
    toml::from_str(
        r#"
        method = "dmcm"
        hidden = [40, 40]
        inner_steps = 5
        inner_lr = 0.1
        meta_lr = 0.003
        tasks_per_step = 16
        warmup = 4
        eval_rounds = 3
        recombination = true
        seed = 5
        contexts = [
          { name = "terrain", dim = 2, layer = 0, factors = ["terrain"] },
          { name = "robot", dim = 2, layer = 0, factors = ["robot"] },
        ]
        "#,
    )
    .unwrap()
}

#[test]
fn two_models_are_compared_on_the_same_targets_whatever_their_method() {
    let pool = TaskPool::new(grid(3, 3, 4), 20, None).unwrap();
    let names = pool.factor_names();
    let mut trained = Learner::new(dmcm_config(), &names, pool.dims(), 1).unwrap();
    let untrained = Learner::new(dmcm_config(), &names, pool.dims(), 1).unwrap();
    let mut cavia_cfg = dmcm_config();
    cavia_cfg.method = dmcm_actors::meta::Method::Cavia;
    cavia_cfg.recombination = false;
    cavia_cfg.warmup = 0;
    cavia_cfg.contexts.truncate(1);
    cavia_cfg.contexts[0].factors = vec!["terrain".into(), "robot".into()];
    let cavia = Learner::new(cavia_cfg, &names, pool.dims(), 1).unwrap();
    let mut samplers: Vec<Box<dyn TaskSampler>> = vec![Box::new(pool.clone())];
    for _ in 0..40 {
        trained.meta_step(&mut samplers).unwrap();
    }
    // A model against itself: the same losses, a difference of exactly zero.
    let same = compare_self_adapted((&trained, &pool), (&trained, &pool), 40, 3).unwrap();
    assert_eq!(same.a.mean, same.b.mean);
    assert_eq!((same.a_minus_b.mean, same.a_minus_b.ci95), (0.0, 0.0));
    // Training shows through the paired interval, whose mean is the difference of means.
    let c = compare_self_adapted((&trained, &pool), (&untrained, &pool), 30, 3).unwrap();
    assert!((c.a_minus_b.mean - (c.a.mean - c.b.mean)).abs() < 1e-9, "{c:?}");
    assert!(c.a_minus_b.mean + c.a_minus_b.ci95 < 0.0, "trained below untrained: {c:?}");
    // The targets do not depend on the other model: CAVIA reads the same beside DMCM as beside itself.
    let beside_dmcm = compare_self_adapted((&trained, &pool), (&cavia, &pool), 40, 3).unwrap();
    let beside_itself = compare_self_adapted((&cavia, &pool), (&cavia, &pool), 40, 3).unwrap();
    assert_eq!(beside_dmcm.b.mean, beside_itself.a.mean);
    assert_eq!(beside_dmcm.a.mean, same.a.mean);
    // The pool readings (and so the learning curves) meet the same targets too.
    let mut p = pool.clone();
    assert_eq!(evaluate_pool(&cavia, &mut p, 40, 3).unwrap().self_adapted.mean, beside_itself.a.mean);
    assert_eq!(evaluate_pool(&trained, &mut p, 40, 3).unwrap().self_adapted.mean, same.a.mean);
    // Pools of different recordings are refused.
    let other = TaskPool::new(grid(2, 3, 4), 20, None).unwrap();
    let e = compare_self_adapted((&trained, &pool), (&cavia, &other), 40, 3).unwrap_err().to_string();
    assert!(e.contains("same tasks"), "{e}");
}

#[test]
fn dmcm_on_a_pool_learns_contexts_that_recombine_across_tasks() {
    let pool = TaskPool::new(grid(3, 3, 4), 20, None).unwrap();
    let names = pool.factor_names();
    let mut learner = Learner::new(dmcm_config(), &names, pool.dims(), 1).unwrap();
    let mut eval_pool = pool.clone();
    let before = evaluate_pool(&learner, &mut eval_pool, 50, 11).unwrap();
    let mut samplers: Vec<Box<dyn TaskSampler>> = vec![Box::new(pool)];
    for _ in 0..300 {
        learner.meta_step(&mut samplers).unwrap();
    }
    let after = evaluate_pool(&learner, &mut eval_pool, 50, 11).unwrap();
    let (recombined, random) = (after.recombined.unwrap().mean, after.random_context.unwrap().mean);
    assert!(
        after.self_adapted.mean < 0.3 * before.self_adapted.mean,
        "self-adapted {} -> {}",
        before.self_adapted.mean,
        after.self_adapted.mean
    );
    // Contexts taken from tasks that share the factor fit; contexts of the wrong value do not.
    assert!(recombined < 0.5 * random, "recombined {recombined}, random contexts {random}");
    // The paired gap: per target, on the same test points; its mean is the difference of means.
    let gap = after.gap.unwrap();
    assert!((gap.mean - (recombined - random)).abs() < 1e-9, "{gap:?}");
    assert!(gap.mean + gap.ci95 < 0.0, "the gap's interval excludes 0: {gap:?}");
    // No adaptation (contexts at zero): adapting beats it, paired, and it is what
    // adapting with no inner steps gives.
    let gain = &after.self_minus_none;
    assert!(gain.mean + gain.ci95 < 0.0, "self-adapted against none: {gain:?}");
    assert!((gain.mean - (after.self_adapted.mean - after.no_adaptation.mean)).abs() < 1e-9, "{gain:?}");
    assert!(after.recombined_minus_none.unwrap().mean < 0.0 && after.random_minus_none.is_some());
    let steps = learner.cfg.inner_steps;
    learner.cfg.inner_steps = 0;
    let unadapted = evaluate_pool(&learner, &mut eval_pool, 50, 11).unwrap();
    assert_eq!(unadapted.self_adapted.mean, after.no_adaptation.mean, "no steps: the contexts stay at zero");
    learner.cfg.inner_steps = steps;
    // Per context: the same readings, and each factor moves this family, so each context
    // wrong alone costs, with an interval above zero, and less than both wrong at once.
    assert!(after.one_wrong_cost.is_empty());
    let per = evaluate_pool_per_context(&learner, &mut eval_pool, 50, 11).unwrap();
    assert_eq!((per.recombined.unwrap().mean, per.random_context.unwrap().mean), (recombined, random));
    assert_eq!(per.one_wrong_cost.len(), 2);
    for (c, cost) in per.one_wrong_cost.iter().enumerate() {
        assert!(cost.mean - cost.ci95 > 0.0, "context {c}: {cost:?}");
        assert!(cost.mean < random - recombined, "context {c}: {cost:?}, both wrong {}", random - recombined);
    }
    // Extracted contexts are disentangled: the terrain context varies with the terrain
    // and hardly with the robot, the robot context the other way round.
    // Own samples with contexts that continue from round to round do not separate: the
    // first context adapted takes up both factors.
    let at = |reset| Rounds { rounds: 3, reset, chain: 4 };
    let tasks = extract_contexts(&learner, &eval_pool, 3, Extraction::OwnSamples, at(false), 2).unwrap();
    let share = between_group_share(&tasks, 2, 2);
    assert!(share[0][0] < 0.8 && share[0][1] > 0.2, "continued rounds: terrain context shares {:?}", share[0]);
    // Both ways: along chains of other tasks, and on each task's own points alone.
    for how in [Extraction::Chain, Extraction::OwnSamples] {
        let tasks = extract_contexts(&learner, &eval_pool, 3, how, at(true), 2).unwrap();
        assert_eq!(tasks.len(), 9);
        assert!(tasks.iter().all(|t| t.contexts.len() == 2 && t.contexts[0].len() == 3 && t.loss.len() == 3));
        let share = between_group_share(&tasks, 2, 2);
        assert!(share[0][0] > 0.8 && share[0][1] < 0.2, "{how:?}: terrain context shares {:?}", share[0]);
        assert!(share[1][1] > 0.8 && share[1][0] < 0.2, "{how:?}: robot context shares {:?}", share[1]);
    }
    // The cross-context matrix: every dataset's terrain context joined with every
    // dataset's robot context predicts best where both come from its own values.
    let m = cross_context_matrix(&learner, &eval_pool, 100, 4, at(true), 3).unwrap();
    assert_eq!((m.datasets.len(), m.pairs.len()), (9, 9));
    assert_eq!(
        m.aligned_lowest(),
        9,
        "{:?}",
        m.loss.iter().map(|r| r.iter().map(|s| s.mean).collect::<Vec<_>>()).collect::<Vec<_>>()
    );
    let mean = |f: &dyn Fn(usize, usize) -> bool| {
        let v: Vec<f64> = (0..9)
            .flat_map(|e| (0..9).filter(move |&p| f(e, p)).map(move |p| (e, p)))
            .map(|(e, p)| m.loss[e][p].mean)
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    assert!(mean(&|e, p| e == p) < 0.5 * mean(&|e, p| e != p), "aligned pairs fit far better than the others");
    // Own samples need no other task: a pool of only some cells still extracts (a chain
    // cannot, and says so).
    let mut some = grid(3, 3, 4);
    some.retain(|t| !t.task_id.ends_with("/r2") || t.task_id.contains("/t0/"));
    let store = Arc::new(std::sync::RwLock::new(TaskStore::new(20)));
    for t in &some {
        store.write().unwrap().add_task(t).unwrap();
    }
    let partial = TaskPool::over_tasks(store, 20, Some(eval_pool.norm.clone())).unwrap();
    assert!(!partial.is_full_grid());
    let tasks = extract_contexts(&learner, &partial, 3, Extraction::OwnSamples, at(true), 2).unwrap();
    assert_eq!(tasks.len(), 7);
    let e = extract_contexts(&learner, &partial, 3, Extraction::Chain, at(true), 2).unwrap_err().to_string();
    assert!(e.contains("chain extraction needs a full grid"), "{e}");
}

#[test]
fn a_context_whose_factor_does_not_move_the_data_takes_the_other_factor_when_adapted_first() {
    // The robot sets the offset; the "terrain" label changes nothing in the data.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut tasks = Vec::new();
    for t in 0..3 {
        for r in 0..3 {
            let mut task = task(0, r, &mut rng);
            task.task_id = format!("synthetic/t{t}/r{r}");
            task.factors.factors[0].value_id = format!("t{t}");
            task.factors.factors[0].values = vec![t as f64];
            tasks.push(task);
        }
    }
    let pool = TaskPool::new(tasks, 20, None).unwrap();
    let mut learner = Learner::new(dmcm_config(), &pool.factor_names(), pool.dims(), 1).unwrap();
    let mut eval_pool = pool.clone();
    let mut samplers: Vec<Box<dyn TaskSampler>> = vec![Box::new(pool)];
    for _ in 0..300 {
        learner.meta_step(&mut samplers).unwrap();
    }
    let mut read = |order: [&str; 2]| {
        learner.cfg.eval_order = order.iter().map(|s| s.to_string()).collect();
        evaluate_pool_per_context(&learner, &mut eval_pool, 50, 11).unwrap()
    };
    // Adapted first on a task's own points, the terrain context takes up the robot's
    // offset: the robot context gets nothing, and a terrain context from a task of the
    // target's robot (another terrain) fits better than one of the target's terrain.
    let first = read(["terrain", "robot"]);
    let (terrain, robot) = (&first.one_wrong_cost[0], &first.one_wrong_cost[1]);
    assert!(terrain.mean + terrain.ci95 < 0.0, "terrain first: terrain {terrain:?}");
    assert!(first.recombined.unwrap().mean > 10.0 * first.self_adapted.mean, "terrain first: {first:?}");
    // The robot context adapted first holds its factor: a wrong one costs, a wrong
    // terrain context costs nothing, and recombination fits as well as self-adaptation.
    let first = read(["robot", "terrain"]);
    let (terrain, robot2) = (&first.one_wrong_cost[0], &first.one_wrong_cost[1]);
    assert!(robot2.mean - robot2.ci95 > 0.0, "robot first: robot {robot2:?}");
    assert!(terrain.mean.abs() < 0.01 * robot2.mean, "robot first: terrain {terrain:?} against robot {robot2:?}");
    assert!(first.recombined.unwrap().mean < 2.0 * first.self_adapted.mean, "robot first: {first:?}");
    assert!(robot.mean.abs() < 0.01 * robot2.mean, "terrain first, the robot context is empty: {robot:?}");
    // An order that does not name the model's contexts is refused by name; the order stays.
    let e = learner.set_eval_order(&["ground".to_string(), "robot".to_string()]).unwrap_err().to_string();
    assert!(e.contains("\"ground\"") && e.contains("terrain"), "{e}");
    assert_eq!(learner.eval_order_names().unwrap(), ["robot", "terrain"]);
}

#[test]
fn between_group_share_is_one_for_the_factor_a_context_copies_and_zero_for_the_other() {
    // Context 0 equals factor 0's value, context 1 is the same for every task.
    let tasks: Vec<TaskExtraction> = (0..3)
        .flat_map(|a| (0..2).map(move |b| (a, b)))
        .map(|(a, b)| TaskExtraction {
            cell: vec![ValueId(a), ValueId(b)],
            task_id: format!("{a}{b}"),
            contexts: vec![vec![vec![a as f32, 2.0 * a as f32]], vec![vec![1.0]]],
            loss: vec![0.0],
        })
        .collect();
    let share = between_group_share(&tasks, 2, 2);
    assert!((share[0][0] - 1.0).abs() < 1e-12 && share[0][1].abs() < 1e-12, "{:?}", share[0]);
    assert!(share[1][0].is_nan(), "a constant context has no variance to share: {:?}", share[1]);
}

#[test]
fn extracting_contexts_from_a_maml_model_is_refused_by_name() {
    let pool = TaskPool::new(grid(2, 2, 1), 10, None).unwrap();
    let cfg: MetaConfig = toml::from_str("method = \"maml\"\ninner_lr = 0.01\nhidden = [8]").unwrap();
    let learner = Learner::new(cfg, &pool.factor_names(), pool.dims(), 1).unwrap();
    let at = Rounds { rounds: 3, reset: true, chain: 4 };
    let e = extract_contexts(&learner, &pool, 2, Extraction::OwnSamples, at, 0).err().unwrap();
    assert!(e.to_string().contains("MAML adapts weights, not contexts"), "{e}");
}

const COLLECT: &str = r#"
run = "collect"
[[actor]]
name = "go1"
[actor.collector]
terrains = [0, 8]
property_sets = 2
control_steps = 120
threads = 2
SEED
"#;

const META: &str = r#"
run = "go1-meta"
[[actor]]
name = "train_data"
[actor.dataset_source]
dataset = "DATA"
[[actor]]
name = "learner"
inputs = ["train_data.task", "eval_data.task"]
[actor.meta_learner]
steps = STEPS
metrics_every = 2
checkpoint_every = 2
checkpoint_path = "CKPT"
RESUME
eval_tasks = 6
[actor.meta_learner.source.inputs]
points = 20
start = "inputs_ended"
eval_from = "eval_data"
[actor.meta_learner.meta]
method = "dmcm"
hidden = [32, 32]
inner_steps = 2
inner_lr = 0.1
tasks_per_step = 6
warmup = 2
eval_rounds = 2
recombination = true
seed = 1
contexts = [
  { name = "terrain", dim = 4, factors = ["terrain"] },
  { name = "robot", dim = 4, factors = ["robot"] },
]
[[actor]]
name = "eval_data"
[actor.dataset_source]
dataset = "EVAL"
[[actor]]
name = "contexts"
inputs = ["learner.checkpoint", "eval_data.task"]
[actor.context_extractor]
points = 20
sets = 2
csv = "CSV"
[[actor]]
name = "policy"
inputs = ["contexts.contexts"]
[actor.ppo_learner]
iterations = 2
contexts = "inputs"
metrics_every = 1
policy_path = "POLICY"
[actor.ppo_learner.env]
terrains = [0, 8]
property_sets = 2
seed = 1
envs = 4
episode_s = 1.0
[actor.ppo_learner.ppo]
hidden = [16]
horizon = 5
"#;

async fn collect_to(path: &std::path::Path, seed: u64) {
    let t = Topology::parse(std::path::Path::new("collect.toml"), &COLLECT.replace("SEED", &format!("seed = {seed}")))
        .unwrap();
    let recorder = Recorder::create(path).unwrap();
    let bus: SharedBus = Arc::new(Recorded::new(Arc::new(InProcessBus::new()), recorder.tap()));
    run_in_process(&t, bus.clone()).await.unwrap();
    drop(bus);
    recorder.finish().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn go1_rollouts_meta_train_dmcm_from_a_recording_and_resume_from_its_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let (data, eval, ckpt) = (dir.path().join("go1.mcap"), dir.path().join("eval.mcap"), dir.path().join("go1.ckpt"));
    let csv = dir.path().join("contexts.csv");
    let policy = dir.path().join("policy.ckpt");
    collect_to(&data, 0).await;
    collect_to(&eval, 1).await;
    assert_eq!(read_tasks(&data).unwrap().len(), 4);
    let meta = |steps: u64, resume: bool| {
        let text = META
            .replace("STEPS", &steps.to_string())
            .replace("CKPT", ckpt.to_str().unwrap())
            .replace("DATA", data.to_str().unwrap())
            .replace("EVAL", eval.to_str().unwrap())
            .replace("CSV", csv.to_str().unwrap())
            .replace("POLICY", policy.to_str().unwrap())
            .replace("RESUME", &if resume { format!("resume_from = \"{}\"", ckpt.display()) } else { String::new() });
        Topology::parse(std::path::Path::new("go1-meta.toml"), &text).unwrap()
    };
    let bus = Arc::new(InProcessBus::new());
    let mut sub = bus.subscribe("dmcm/go1-meta/data/**", Qos::Reliable { depth: 64 }).await.unwrap();
    let report = run_in_process(&meta(4, false), bus.clone()).await.unwrap();
    // The extractor adapted both contexts on each of the 4 evaluation tasks, twice, with
    // the newest checkpoint (step 4), and published them labelled with the task's factors.
    let mut published = Vec::new();
    while let Ok(Some(m)) = tokio::time::timeout(std::time::Duration::from_millis(200), sub.recv()).await {
        // The data plane also carries the evaluation tasks `eval_data` plays to the extractor.
        let env = codec::open(&m.payload).unwrap();
        if env.is::<TaskContexts>() {
            published.push(env.decode::<TaskContexts>().unwrap());
        }
    }
    assert_eq!(published.len(), 4);
    let eval_ids: Vec<String> = read_tasks(&eval).unwrap().into_iter().map(|(_, t)| t.task_id).collect();
    for c in &published {
        assert!(eval_ids.contains(&c.task_id), "{} is not an evaluation task", c.task_id);
        assert_eq!((c.model.as_str(), c.model_step, c.loss.len()), ("meta/DMCM", 4, 2));
        let names: Vec<&str> = c.contexts.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["terrain", "robot"]);
        assert!(c.contexts.iter().all(|v| v.sets.shape() == vec![2, 4]), "{:?}", c.contexts[0].sets.shape());
        assert!(c.factors.get("terrain").is_some() && c.factors.get("robot").is_some());
    }
    let share = &report.actors["contexts"].summary["between_group_share"];
    for (ctx, factor) in [("terrain", "terrain"), ("terrain", "robot"), ("robot", "terrain"), ("robot", "robot")] {
        let v = share[ctx][factor].as_f64().unwrap_or(f64::NAN);
        assert!((0.0..=1.0).contains(&v), "share of {ctx} between {factor} groups: {v} in {share}");
    }
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 1 + 4 * 2 * 2, "header + task x context x set");
    // The PPO learner drew those contexts into its observation (49 + 4 + 4) and
    // trained two iterations; its policy went to disk.
    let p = &report.actors["policy"].summary;
    assert_eq!(
        (p["iterations"].as_u64(), p["context_tasks"].as_u64(), p["obs_dim"].as_u64()),
        (Some(2), Some(4), Some(57)),
        "{p}"
    );
    assert_eq!(p["env_steps"], 2 * 5 * 4);
    let ck = ModelCheckpoint::read(&policy).unwrap();
    assert_eq!((ck.model.as_str(), ck.step), ("ppo/go1", 2));
    // It records which contexts it reads, in order, for the check at evaluation.
    let settings: dmcm_actors::ppo::PolicySettings = ck.settings().unwrap();
    assert_eq!(settings.contexts, [("terrain".to_string(), 4), ("robot".to_string(), 4)]);
    let summary = &report.actors["learner"].summary;
    assert_eq!(summary["steps"], 4, "{summary}");
    for key in ["eval_mse", "eval_recombined_mse", "eval_random_context_mse"] {
        let v = summary[key].as_f64().unwrap_or(f64::NAN);
        assert!(v.is_finite() && v > 0.0, "{key} = {v} in {summary}");
    }
    // The checkpoint keeps the normalisation, so a resumed run trains on the same numbers.
    let ck = ModelCheckpoint::read(&ckpt).unwrap();
    let (learner, factors) = Learner::from_checkpoint(&ck).unwrap();
    assert_eq!(factors, vec!["terrain", "robot"]);
    let norm = learner.normalizer.expect("a pool-trained checkpoint carries its normaliser");
    assert_eq!((norm.input_mean.len(), norm.target_std.len()), (45, 33));
    let resumed = run_in_process(&meta(6, true), Arc::new(InProcessBus::new())).await.unwrap();
    assert_eq!(resumed.actors["contexts"].summary["model_step"], 6);
    let summary = &resumed.actors["learner"].summary;
    assert_eq!((summary["resumed_at"].as_u64(), summary["steps"].as_u64()), (Some(4), Some(6)), "{summary}");

    // `go1 eval --no-shares` reads the same targets as with shares, and skips the shares.
    use dmcm::go1_eval::{eval as go1_eval, Shares};
    let with = go1_eval(&ckpt, &eval, 20, 6, 2, &[], Shares::OwnSamples, &mut |_| {}).unwrap();
    let without = go1_eval(&ckpt, &eval, 20, 6, 2, &[], Shares::None, &mut |_| {}).unwrap();
    assert_eq!(with.step, 6);
    assert_eq!(with.between_group_share.len(), 2, "a row per context");
    assert!(with.between_group_share_chain.is_empty() && without.between_group_share.is_empty());
    // Beside the reset extraction, the shares of the contexts the readings recombine.
    assert_eq!(with.between_group_share_readings.len(), if with.readings_reset { 0 } else { 2 });
    assert!(without.between_group_share_readings.is_empty());
    assert_eq!(
        serde_json::to_value(&with.readings).unwrap(),
        serde_json::to_value(&without.readings).unwrap(),
        "the readings do not depend on the shares"
    );
    assert!(with.readings.self_adapted.n > 0 && with.readings.self_adapted.mean > 0.0);

    // Saved contexts: a second run with the same model, settings and tasks publishes the
    // first run's contexts from the file; other settings extract anew and replace it.
    let saved = dir.path().join("contexts.saved");
    let extract_only = |sets: usize, seed: u64| {
        let text = format!(
            "run = \"ctx\"\n[[actor]]\nname = \"eval_data\"\n[actor.dataset_source]\ndataset = \"{}\"\n\
             [[actor]]\nname = \"contexts\"\ninputs = [\"eval_data.task\"]\n[actor.context_extractor]\n\
             points = 20\nsets = {sets}\nseed = {seed}\ncompare = false\ncheckpoint = \"{}\"\nsaved = \"{}\"\n",
            eval.display(),
            ckpt.display(),
            saved.display()
        );
        Topology::parse(std::path::Path::new("ctx.toml"), &text).unwrap()
    };
    let run_collecting = |t: Topology| async move {
        let bus = Arc::new(InProcessBus::new());
        let mut sub = bus.subscribe("dmcm/ctx/data/**", Qos::Reliable { depth: 64 }).await.unwrap();
        let report = run_in_process(&t, bus.clone()).await.unwrap();
        let mut got = Vec::new();
        while let Ok(Some(m)) = tokio::time::timeout(std::time::Duration::from_millis(200), sub.recv()).await {
            let env = codec::open(&m.payload).unwrap();
            if env.is::<TaskContexts>() {
                got.push(env.decode::<TaskContexts>().unwrap());
            }
        }
        (report.actors["contexts"].summary.clone(), got)
    };
    let (first, first_msgs) = run_collecting(extract_only(2, 0)).await;
    assert!(first.get("from_saved").is_none() && saved.exists(), "{first}");
    let (again, again_msgs) = run_collecting(extract_only(2, 0)).await;
    assert_eq!(again["from_saved"].as_str(), Some(saved.to_str().unwrap()), "{again}");
    assert_eq!((first_msgs.len(), &first_msgs), (4, &again_msgs), "the same contexts, read back");
    assert_eq!(first["between_group_share"], again["between_group_share"]);
    // Another seed draws other points: not the saved contexts.
    let (other, other_msgs) = run_collecting(extract_only(2, 1)).await;
    assert!(other.get("from_saved").is_none(), "{other}");
    assert_ne!(other_msgs, first_msgs);
    let (_, three) = run_collecting(extract_only(3, 1)).await;
    assert!(three.iter().all(|c| c.contexts[0].sets.shape() == vec![3, 4]));
    // A damaged file is extracted over, not trusted.
    std::fs::write(&saved, b"not a saved file").unwrap();
    let (after, after_msgs) = run_collecting(extract_only(2, 0)).await;
    assert!(after.get("from_saved").is_none(), "{after}");
    assert_eq!(after_msgs, first_msgs, "extraction is deterministic given model, settings and seed");
}

const LIVE: &str = r#"
run = "live"
[[actor]]
name = "go1"
[actor.collector]
terrains = TERRAINS
property_sets = 2
control_steps = 120
threads = 2
[[actor]]
name = "learner"
inputs = ["go1.task"]
[actor.restart]
max_restarts = 0
[actor.meta_learner]
steps = 4
metrics_every = 2
eval_tasks = 4
[actor.meta_learner.source.inputs]
points = 20
min_tasks = 4
[actor.meta_learner.meta]
method = "dmcm"
hidden = [16]
inner_steps = 2
inner_lr = 0.1
tasks_per_step = 4
warmup = 2
seed = 1
contexts = [
  { name = "terrain", dim = 2, factors = ["terrain"] },
  { name = "robot", dim = 2, factors = ["robot"] },
]
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_meta_learner_trains_on_tasks_as_collectors_publish_them() {
    let t = Topology::parse(std::path::Path::new("live.toml"), &LIVE.replace("TERRAINS", "[0, 8]")).unwrap();
    let report = run_in_process(&t, Arc::new(InProcessBus::new())).await.unwrap();
    let learner = &report.actors["learner"];
    let s = &learner.summary;
    assert_eq!(learner.received, 4, "every collected task reached the learner");
    assert_eq!(
        (s["pool_tasks"].as_u64(), s["pending_tasks"].as_u64(), s["steps"].as_u64()),
        (Some(4), Some(0), Some(4)),
        "{s}"
    );
    assert!(s["eval_mse"].as_f64().is_some_and(f64::is_finite), "{s}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_learner_killed_between_arrivals_ends_with_every_task_and_the_same_losses() {
    let live = LIVE.replace("TERRAINS", "[0, 8]").replace("max_restarts = 0", "max_restarts = 1\nbackoff_ms = 10");
    let t = Topology::parse(std::path::Path::new("live.toml"), &live).unwrap();
    let clean = run_in_process(&t, Arc::new(InProcessBus::new())).await.unwrap();
    // It panics when handed the third task: two are in, two still to come.
    let faulty = t.with_faults("learner", FaultPlan { fail_at_message: Some(2), ..FaultPlan::default() }).unwrap();
    let faulty = run_in_process(&faulty, Arc::new(InProcessBus::new())).await.unwrap();
    let (c, f) = (&clean.actors["learner"], &faulty.actors["learner"]);
    assert_eq!((c.restarts, f.restarts), (0, 1));
    assert_eq!(f.received, 4);
    let (cs, fs) = (&c.summary, &f.summary);
    assert_eq!(fs["pool_tasks"].as_u64(), Some(4), "{fs}");
    assert_eq!(fs["pool_ids_digest"], cs["pool_ids_digest"], "the same tasks: {fs} vs {cs}");
    for key in ["steps", "last_loss", "eval_mse", "eval_recombined_mse"] {
        assert_eq!(fs[key], cs[key], "{key}: {fs} vs {cs}");
    }
    assert!(fs["last_loss"].as_f64().is_some_and(f64::is_finite), "{fs}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inputs_that_end_without_a_full_grid_fail_the_learner_saying_why() {
    // One terrain only: a chain can never change the terrain.
    let t = Topology::parse(
        std::path::Path::new("live.toml"),
        &LIVE.replace("TERRAINS", "[0]").replace("min_tasks = 4", ""),
    )
    .unwrap();
    let e = run_in_process(&t, Arc::new(InProcessBus::new())).await.expect_err("the learner fails");
    let e = e.to_string();
    assert!(e.contains("the inputs ended with 2 tasks that never formed a pool"), "{e}");
    assert!(e.contains("factor terrain has only the value"), "{e}");
}

#[test]
fn a_pool_grows_only_by_tasks_that_complete_its_grid_and_keeps_its_normalisation() {
    let all = grid(3, 2, 9);
    let (first, rest): (Vec<Task>, Vec<Task>) = all.into_iter().partition(|t| !t.task_id.starts_with("synthetic/t2"));
    let pool = TaskPool::new(first, 10, None).unwrap();
    assert_eq!(pool.len(), 4);
    // Terrain t2 with one robot of two: not a full grid, and the pool stays as it was.
    let e = pool.extended(rest[..1].to_vec()).err().unwrap();
    assert!(e.to_string().contains("terrain=t2, robot=r1"), "{e}");
    assert_eq!((pool.len(), pool.values()[0].len()), (4, 2));
    let grown = pool.extended(rest).unwrap();
    assert_eq!((grown.len(), grown.values()[0].len()), (6, 3));
    assert_eq!(grown.norm, pool.norm, "arrivals are normalised like the pool they join");
    let mut odd = grid(2, 2, 1).remove(0);
    odd.task_id = "odd".into();
    odd.factors.factors.pop();
    let e = grown.extended(vec![odd]).err().unwrap();
    assert!(e.to_string().contains("task odd: factors [\"terrain\"]"), "{e}");
}

#[test]
fn online_contexts_follow_a_robot_change_in_the_stream_to_the_new_robots_offline_context() {
    use dmcm_actors::meta::online::{OnlineAdapter, OnlineSettings};
    let pool = TaskPool::new(grid(3, 3, 4), 20, None).unwrap();
    let mut learner = Learner::new(dmcm_config(), &pool.factor_names(), pool.dims(), 1).unwrap();
    let mut samplers: Vec<Box<dyn TaskSampler>> = vec![Box::new(pool.clone())];
    for _ in 0..300 {
        learner.meta_step(&mut samplers).unwrap();
    }
    // Each task's offline contexts (own samples, 3 sets, their mean), as an extractor gives.
    let at = Rounds { rounds: 3, reset: true, chain: 4 };
    let tasks = extract_contexts(&learner, &pool, 3, Extraction::OwnSamples, at, 2).unwrap();
    let offline = |id: &str, j: usize| -> Vec<f32> {
        let sets = &tasks.iter().find(|t| t.task_id == id).unwrap().contexts[j];
        (0..sets[0].len()).map(|i| sets.iter().map(|s| s[i]).sum::<f32>() / sets.len() as f32).collect()
    };
    let (robot_r0, robot_r2) = (offline("synthetic/t1/r0", 1), offline("synthetic/t1/r2", 1));
    let start = vec![offline("synthetic/t1/r0", 0), robot_r0.clone()];
    // Only the robot context adapts online, on the newest 40 transitions, every 10.
    let settings = OnlineSettings { window: 40, every: 10, rounds: 3, adapt: vec!["robot".into()] };
    let mut online = OnlineAdapter::new(learner, settings, start.clone(), Some(pool.norm.clone())).unwrap();
    // The stream: robot r0 on terrain t1 for 200 transitions, then robot r2 (a payload
    // picked up at sample 200).
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (before, after) = (task(1, 0, &mut rng), task(1, 2, &mut rng));
    let (x0, y0, x2, y2) =
        (before.inputs.to_vec(), before.targets.to_vec(), after.inputs.to_vec(), after.targets.to_vec());
    let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(p, q)| (p - q).powi(2)).sum::<f32>();
    let mut updates = Vec::new();
    for s in 0..400 {
        let (x, y, i) = if s < 200 { (&x0, &y0, s) } else { (&x2, &y2, s - 200) };
        if let Some(u) = online.push(&x[2 * i..2 * i + 2], &y[i..i + 1]).unwrap() {
            updates.push(u);
        }
    }
    // A full window first (sample 40), then every 10 samples: 37 adaptations.
    assert_eq!(updates.len(), 37);
    for u in &updates {
        let robot = &u.contexts[1];
        let (to_r0, to_r2) = (dist(robot, &robot_r0), dist(robot, &robot_r2));
        assert_eq!(u.contexts[0], start[0], "the terrain context stays at its start (not adapted online)");
        if u.sample <= 200 {
            assert!(to_r0 < to_r2, "sample {}: before the change, nearer r2's context ({to_r0} vs {to_r2})", u.sample);
        }
        if u.sample >= 240 {
            assert!(to_r2 < to_r0, "sample {}: a window of r2 only, still nearer r0's ({to_r0} vs {to_r2})", u.sample);
        }
    }
    // On a window of the new robot alone, the adapted contexts fit far better than the
    // contexts the episode started with (r0's).
    let settings = OnlineSettings { window: 40, every: 40, rounds: 3, adapt: vec!["robot".into()] };
    let mut fresh =
        OnlineAdapter::new(online.into_learner(), settings, start.clone(), Some(pool.norm.clone())).unwrap();
    let first = (0..40).find_map(|i| fresh.push(&x2[2 * i..2 * i + 2], &y2[i..i + 1]).unwrap()).unwrap();
    assert!(first.loss_after < 0.5 * first.loss_before, "{first:?}");
    // Bad settings are refused by name.
    let learner = fresh.into_learner();
    let bad = OnlineSettings { window: 40, every: 10, rounds: 3, adapt: vec!["payload".into()] };
    let e = OnlineAdapter::new(learner, bad, start, None).err().unwrap().to_string();
    assert!(e.contains("no context \"payload\"") && e.contains("robot"), "{e}");
}
