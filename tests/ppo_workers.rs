//! Distributed PPO: rollout workers act with the learner's published weights and send
//! rollouts back. A synchronous worker repeats the learner's own training exactly; two
//! workers in other processes over zenoh give the curve of the same topology in one
//! process; a rollout beyond the staleness bound is dropped and counted.

mod support;
use dmcm_common::schema::ModelCheckpoint;
use std::path::Path;
use std::time::Duration;
use support::*;

const ENV: &str = r#"
terrain_set = "rl"
terrains = [0, 8]
property_sets = 2
envs = 4
episode_s = 0.4
"#;

const PPO: &str = r#"
hidden = [16]
horizon = 8
seed = 3
"#;

/// A learner with worlds of its own.
fn own_worlds(dir: &Path) -> String {
    format!(
        r#"
run = "own"
[[actor]]
name = "learner"
[actor.ppo_learner]
iterations = 6
contexts = "none"
metrics_every = 2
policy_path = "{dir}/final.ckpt"
curve_path = "{dir}/curve.csv"
[actor.ppo_learner.env]
{ENV}
[actor.ppo_learner.ppo]
{PPO}
"#,
        dir = dir.display()
    )
}

/// A learner fed by `workers` rollout workers (seed 3: worker 0 draws the learner's).
fn with_workers(dir: &Path, run: &str, workers: u32, per_update: usize, sync: bool, iterations: u64) -> String {
    let inputs: Vec<String> = (0..workers).map(|w| format!("\"w{w}.rollout\"")).collect();
    let mut t = format!(
        r#"
run = "{run}"
start_timeout_s = 60
[[actor]]
name = "learner"
inputs = [{inputs}]
[actor.ppo_learner]
iterations = {iterations}
contexts = "none"
metrics_every = 2
policy_path = "{dir}/final.ckpt"
curve_path = "{dir}/curve.csv"
[actor.ppo_learner.workers]
per_update = {per_update}
max_staleness = 0
[actor.ppo_learner.env]
{ENV}
[actor.ppo_learner.ppo]
{PPO}
"#,
        inputs = inputs.join(", "),
        dir = dir.display()
    );
    for w in 0..workers {
        t += &format!(
            r#"
[[actor]]
name = "w{w}"
inputs = ["learner.weights"]
[actor.ppo_rollout_worker]
worker = {w}
seed = 3
sync = {sync}
[actor.ppo_rollout_worker.env]
{ENV}
"#
        );
    }
    t
}

async fn run(text: &str) -> dmcm::RunReport {
    // A learner and workers that wait on each other's end would hang: bounded.
    run_bounded(text, Duration::from_secs(300), "the learner and its workers did not finish").await
}

/// The curve without its wall times.
fn curve(dir: &Path) -> Vec<dmcm_actors::ppo_curve::CurveRow> {
    let rows = dmcm_actors::ppo_curve::read(&dir.join("curve.csv")).unwrap();
    rows.into_iter().map(|r| dmcm_actors::ppo_curve::CurveRow { wall_s: 0.0, ..r }).collect()
}

fn weights(dir: &Path) -> Vec<u8> {
    let ck = ModelCheckpoint::read(&dir.join("final.ckpt")).unwrap();
    assert_eq!(ck.step, 6);
    ck.safetensors
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_synchronous_worker_repeats_the_learners_own_training() {
    let (own, remote) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    run(&own_worlds(own.path())).await;
    let report = run(&with_workers(remote.path(), "one-worker", 1, 1, true, 6)).await;
    assert_eq!(curve(remote.path()), curve(own.path()), "a worker's rollouts trained another policy");
    assert!(weights(remote.path()) == weights(own.path()), "the final weights differ");
    let learner = &report.actors["learner"].summary;
    assert_eq!((learner["rollouts_used"].as_u64(), learner["rollouts_stale_dropped"].as_u64()), (Some(6), Some(0)));
    assert_eq!(report.actors["w0"].summary["rollouts"], 6);
    assert!(curve(own.path()).iter().map(|r| r.episodes).sum::<u64>() > 4, "episodes ended within the test");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rollout_beyond_the_staleness_bound_is_dropped_and_counted() {
    // Two workers, one rollout per update, only rollouts of the current policy: after
    // each update the other worker's rollout of the version before is stale.
    let dir = tempfile::tempdir().unwrap();
    let report = run(&with_workers(dir.path(), "stale", 2, 1, true, 6)).await;
    let l = &report.actors["learner"].summary;
    let count = |k: &str| l[k].as_u64().unwrap_or_else(|| panic!("no {k} in {l}"));
    assert_eq!(count("rollouts_used"), 6);
    assert!(count("rollouts_stale_dropped") >= 3, "{l}");
    let sent: u64 = ["w0", "w1"].iter().map(|w| report.actors[*w].summary["rollouts"].as_u64().unwrap()).sum();
    let accounted = ["rollouts_used", "rollouts_stale_dropped", "rollouts_late", "rollouts_pending"].map(count);
    assert_eq!(accounted.iter().sum::<u64>(), sent, "every rollout sent is used, dropped, late or pending: {l}");
}

#[test]
fn two_worker_processes_over_zenoh_give_the_curve_of_one_process() {
    let (local, routed) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let t = write(local.path(), "local.toml", &with_workers(local.path(), "w-local", 2, 2, true, 6));
    let report =
        json(&Proc::spawn(dmcm().args(["run", t.to_str().unwrap(), "--json"])).finish(Duration::from_secs(120)));
    assert_eq!(report["actors"]["learner"]["summary"]["rollouts_used"], 12);

    let port = free_port();
    let router_ep = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &router_ep]));
    wait_for_port(port, Duration::from_secs(20));
    let t = write(routed.path(), "routed.toml", &with_workers(routed.path(), "w-routed", 2, 2, true, 6));
    let start = |name: &str| {
        Proc::spawn(dmcm().args(["actor", name, "--topology", t.to_str().unwrap(), "--json"]).args([
            "--mode",
            "client",
            "--connect",
            &router_ep,
        ]))
    };
    let (learner, w0, w1) = (start("learner"), start("w0"), start("w1"));
    let learner = json(&learner.finish(Duration::from_secs(180)));
    for (name, w) in [("w0", w0), ("w1", w1)] {
        assert_eq!(json(&w.finish(Duration::from_secs(30)))["actors"][name]["summary"]["rollouts"], 6, "{name}");
    }
    assert_eq!(learner["actors"]["learner"]["summary"]["rollouts_used"], 12);
    assert_eq!(curve(routed.path()), curve(local.path()), "the processes over zenoh trained another policy");
    assert!(weights(routed.path()) == weights(local.path()), "the final weights differ");
}

/// A collector's four tasks, their contexts adapted by a shipped Go1 DMCM model, and a
/// multi-DMCM learner reading them: with worlds of its own (`workers = None`), or with
/// one synchronous worker that reads the same context stream when `worker_contexts`.
fn with_contexts(dir: &Path, run: &str, workers: Option<bool>) -> String {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/results/go1/walker/dmcm-1500.ckpt");
    // The learner's worlds are the collector's grid (terrains, robot sets, seed), so each
    // world's labels find their contexts.
    let env = "terrains = [0, 8]\nproperty_sets = 2\nseed = 1\nenvs = 4\nepisode_s = 0.4";
    let learner_inputs =
        if workers.is_some() { r#"["contexts.contexts", "w0.rollout"]"# } else { r#"["contexts.contexts"]"# };
    let mut t = format!(
        r#"
run = "{run}"
start_timeout_s = 60
[[actor]]
name = "go1"
[actor.collector]
terrains = [0, 8]
property_sets = 2
control_steps = 120
threads = 1
seed = 1
[[actor]]
name = "contexts"
inputs = ["go1.task"]
[actor.context_extractor]
checkpoint = "{model}"
points = 20
sets = 2
[[actor]]
name = "learner"
inputs = {learner_inputs}
[actor.ppo_learner]
iterations = 6
contexts = "inputs"
metrics_every = 2
policy_path = "{dir}/final.ckpt"
curve_path = "{dir}/curve.csv"
[actor.ppo_learner.env]
{env}
[actor.ppo_learner.ppo]
{PPO}
"#,
        model = model.display(),
        dir = dir.display()
    );
    if let Some(worker_contexts) = workers {
        let (inputs, contexts) = match worker_contexts {
            true => (r#"["learner.weights", "contexts.contexts"]"#, "inputs"),
            false => (r#"["learner.weights"]"#, "none"),
        };
        t += &format!(
            r#"
[actor.ppo_learner.workers]
per_update = 1
max_staleness = 0
[[actor]]
name = "w0"
inputs = {inputs}
[actor.ppo_rollout_worker]
worker = 0
seed = 3
contexts = "{contexts}"
[actor.ppo_rollout_worker.env]
{env}
"#
        );
    }
    t
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_reading_the_context_stream_repeats_the_learners_own_multi_dmcm_training() {
    let (own, remote) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    run(&with_contexts(own.path(), "ctx-own", None)).await;
    let report = run(&with_contexts(remote.path(), "ctx-worker", Some(true))).await;
    assert_eq!(curve(remote.path()), curve(own.path()), "the worker's rollouts trained another policy");
    assert!(weights(remote.path()) == weights(own.path()), "the final weights differ");
    // The policy reads the model's two contexts (20 + 20) after the 49 base values.
    let ck = ModelCheckpoint::read(&remote.path().join("final.ckpt")).unwrap();
    let settings: dmcm_actors::ppo::PolicySettings = ck.settings().unwrap();
    assert_eq!(settings.contexts, vec![("terrain".to_string(), 20), ("robot".to_string(), 20)]);
    assert_eq!(settings.obs_dim, 49 + 40);
    assert_eq!(report.actors["w0"].summary["rollouts"], 6);
    assert_eq!(report.actors["learner"].summary["rollouts_used"], 6);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_without_the_context_stream_refuses_a_policy_that_reads_contexts() {
    let dir = tempfile::tempdir().unwrap();
    let t =
        dmcm::Topology::parse(Path::new("workers.toml"), &with_contexts(dir.path(), "ctx-none", Some(false))).unwrap();
    let bus = std::sync::Arc::new(dmcm_common::bus::InProcessBus::new());
    let e = tokio::time::timeout(Duration::from_secs(300), dmcm::run_in_process(&t, bus))
        .await
        .expect("the learner and its worker did not finish")
        .expect_err("a vanilla worker acted for a context policy");
    let e = format!("{e:#}");
    assert!(e.contains("w0") && e.contains("the policy reads contexts"), "{e}");
}
