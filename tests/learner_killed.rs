//! The meta-learner process SIGKILLed mid-training and started again: with a state folder
//! (`[actor.restart] state_dir`) it resumes from its last snapshot with every task it had
//! received, although its collector has finished and gone meanwhile, and ends with the
//! same steps, losses, evaluation and task set as an uninterrupted run.

mod support;
use std::time::{Duration, Instant};
use support::*;

const TOPOLOGY: &str = r#"
run = "lk"
start_timeout_s = 60
[[actor]]
name = "go1"
[actor.collector]
terrains = [0, 8]
property_sets = 2
control_steps = 120
threads = 1
[[actor]]
name = "learner"
inputs = ["go1.task"]
[actor.restart]
max_restarts = 0
STATE
[actor.meta_learner]
steps = 2000
metrics_every = 100
checkpoint_every = 100
checkpoint_path = "CKPT"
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

#[test]
fn a_learner_killed_mid_training_resumes_from_its_state_folder_with_the_same_losses() {
    let dir = tempfile::tempdir().unwrap();
    let path = |f: &str| dir.path().join(f).display().to_string();
    let reference = TOPOLOGY.replace("STATE", "").replace("CKPT", &path("ref.ckpt"));
    let reference = write(dir.path(), "ref.toml", &reference);
    let clean = json(
        &Proc::spawn(dmcm().args(["run", reference.to_str().unwrap(), "--json"])).finish(Duration::from_secs(300)),
    );
    let clean = &clean["actors"]["learner"];

    let state = dir.path().join("learner-state");
    let killed = TOPOLOGY
        .replace("STATE", &format!("state_dir = \"{}\"", state.display()))
        .replace("CKPT", &path("killed.ckpt"));
    let topology = write(dir.path(), "killed.toml", &killed);
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    wait_for_port(port, Duration::from_secs(20));
    let actor = |name: &str| {
        Proc::spawn(dmcm().args(["actor", name, "--topology", topology.to_str().unwrap(), "--json"]).args([
            "--mode",
            "client",
            "--connect",
            &endpoint,
        ]))
    };
    let mut learner = actor("learner");
    let collector = actor("go1");
    // Killed once its first snapshot (with the step-100 checkpoint) is on disk.
    let deadline = Instant::now() + Duration::from_secs(120);
    while !state.join("snapshot.msgpack").exists() {
        assert!(Instant::now() < deadline, "no snapshot in the state folder");
        std::thread::sleep(Duration::from_millis(10));
    }
    let child = learner.0.as_mut().unwrap();
    assert!(child.try_wait().unwrap().is_none(), "the learner was still training when killed");
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    drop(learner);
    collector.finish(Duration::from_secs(60)); // it finishes and leaves: nothing is sent again

    let restarted = Instant::now();
    let resumed = json(&actor("learner").finish(Duration::from_secs(300)));
    let recovered_s = restarted.elapsed().as_secs_f64();
    let resumed = &resumed["actors"]["learner"];
    let (c, r) = (&clean["summary"], &resumed["summary"]);
    // This process trained only the steps after the checkpoint it resumed from.
    let trained = r["timing"]["steps"].as_u64().unwrap();
    assert!(trained <= 1900 && trained % 100 == 0, "resumed from a checkpoint at step 100 or later: {r}");
    assert_eq!(resumed["received"], 4, "every task it had, from its state folder");
    assert_eq!(r["pool_ids_digest"], c["pool_ids_digest"], "the same tasks");
    for key in ["steps", "last_loss", "eval_mse", "eval_recombined_mse"] {
        assert_eq!(r[key], c[key], "{key}: resumed {r} vs uninterrupted {c}");
    }
    eprintln!(
        "resumed at step {} of 2000; last loss {} in both; the restarted process finished in {recovered_s:.1} s",
        2000 - trained,
        r["last_loss"]
    );
}
