//! Collection: Go1 rollouts become labelled tasks of the paper's shapes, the grid splits
//! between collectors without overlap, and a collector restarted mid-grid repeats nothing.

use dmcm::{run_in_process, Topology};
use dmcm_actors::collector::{collect, my_tasks, CollectorConfig};
use dmcm_common::actor::FaultPlan;
use dmcm_common::bus::{read_tasks, InProcessBus, Recorded, Recorder, SharedBus};
use dmcm_common::codec;
use dmcm_common::schema::Task;
use std::collections::BTreeSet;
use std::sync::Arc;

fn cfg(text: &str) -> CollectorConfig {
    toml::from_str(text).unwrap()
}

#[test]
fn a_collected_task_has_the_papers_shapes_and_round_trips_through_the_codec() {
    let c = cfg("terrains = [5]\nproperty_sets = 1\ncontrol_steps = 100");
    let g = &my_tasks(&c).unwrap()[0];
    let task = collect(&c, g).unwrap();
    let n = task.targets.shape()[0];
    assert_eq!(task.inputs.shape(), vec![n, 45]);
    assert_eq!(task.targets.shape(), vec![n, 33]);
    let st = task.rollout.unwrap();
    assert_eq!(st.samples as u32 + st.falls as u32, 100, "{st:?}");
    // Each sample's target is the next sample's state: the rollout is contiguous.
    let (x, y) = (task.inputs.to_vec(), task.targets.to_vec());
    if st.falls == 0 {
        assert_eq!(&y[..33], &x[45..45 + 33]);
    }
    let terrain = task.factors.get("terrain").unwrap();
    assert!(terrain.value_id.starts_with("dynamics/05/wavy"), "{}", terrain.value_id);
    // The paper's seven properties, then the joint model's four.
    assert_eq!(task.factors.get("robot").unwrap().values.len(), 11);
    let bytes = codec::encode(&task, "go1/collector", 0, 0).unwrap();
    let (_, back) = codec::decode::<Task>(&bytes).unwrap();
    assert_eq!(back, task);
}

#[test]
fn a_grid_of_fixed_robots_collects_exactly_their_values() {
    let c = cfg(r#"
terrains = [0, 5]
control_steps = 60
robots = [{ name = "mass+1.5kg", payload_kg = 1.5 }, { name = "massX" }, { name = "comx+4cm", com_x_m = 0.04, kp_offset = -4.0 }]
"#);
    let grid = my_tasks(&c).unwrap();
    assert_eq!(grid.len(), 6);
    assert_eq!(grid[0].task_id, "go1/dynamics/t00/mass+1.5kg");
    let task = collect(&c, &grid[5]).unwrap();
    let robot = task.factors.get("robot").unwrap();
    assert_eq!(robot.value_id, "comx+4cm");
    // payload, COM x, COM y, delay, Kp, Kd, torque limit; the nominal joint model's
    // damping, friction loss, armature and motor strength.
    let joints = [0.1, 0.1, 0.01, 1.0];
    assert_eq!(robot.values, [&[0.0, 0.04, 0.0, 0.0, 16.0, 0.5, 30.0][..], &joints].concat());
    let massx = collect(&c, &grid[4]).unwrap();
    assert_eq!(
        massx.factors.get("robot").unwrap().values,
        [&[0.0, 0.0, 0.0, 0.0, 20.0, 0.5, 30.0][..], &joints].concat()
    );

    let e = my_tasks(&cfg("terrains = [0]
property_sets = 2
robots = [{ name = \"a\" }]"))
    .unwrap_err();
    assert!(e.to_string().contains("give property_sets or robots, not both"), "{e}");
    let e = my_tasks(&cfg("terrains = [0]")).unwrap_err();
    assert!(e.to_string().contains("give property_sets (> 0) or robots"), "{e}");
    let e = my_tasks(&cfg("terrains = [0]
robots = [{ name = \"a\" }, { name = \"a\", payload_kg = 1.0 }]"))
    .unwrap_err();
    assert!(e.to_string().contains("robot name \"a\" is used twice"), "{e}");
    let e = my_tasks(&cfg("terrains = [0]
robots = [{ name = \"weak\", kp_offset = -30.0 }]"))
    .unwrap_err();
    assert!(e.to_string().contains("robot \"weak\": kp_offset leaves Kp at or below 0"), "{e}");
}

#[test]
fn where_episodes_start_is_a_setting_and_each_task_starts_the_same_in_every_run() {
    // Where the robot stands is checked in tests/go1_world.rs; here: the collector passes
    // the setting through, and a task's starts are drawn from its seed.
    let grid = "terrains = [17]\nrobots = [{ name = \"default\" }]\ncontrol_steps = 100\n";
    let on = cfg(grid);
    let task = collect(&on, &my_tasks(&on).unwrap()[0]).unwrap();
    let again = collect(&on, &my_tasks(&on).unwrap()[0]).unwrap();
    assert!(again.inputs == task.inputs && again.targets == task.targets, "the same task, the same samples");
    let start = cfg(&format!("{grid}spawn = \"course_start\""));
    let from_start = collect(&start, &my_tasks(&start).unwrap()[0]).unwrap();
    assert_ne!(from_start.inputs, task.inputs);
    let other_seed = cfg(&format!("{grid}seed = 1"));
    assert_ne!(collect(&other_seed, &my_tasks(&other_seed).unwrap()[0]).unwrap().inputs, task.inputs);
    let bad: Result<CollectorConfig, _> = toml::from_str("terrains = [0]\nspawn = \"anywhere\"");
    let e = bad.unwrap_err().to_string();
    assert!(e.contains("unknown variant `anywhere`") && e.contains("on_terrain"), "{e}");
}

#[test]
fn the_grid_splits_between_collectors_without_overlap() {
    let ids = |w: u32, n: u32| -> Vec<String> {
        my_tasks(&cfg(&format!("terrains = [0, 7, 30]\nproperty_sets = 5\nworker = {w}\nworkers = {n}")))
            .unwrap()
            .into_iter()
            .map(|g| g.task_id)
            .collect()
    };
    let whole: BTreeSet<String> = ids(0, 1).into_iter().collect();
    assert_eq!(whole.len(), 15);
    let parts: Vec<Vec<String>> = (0..3).map(|w| ids(w, 3)).collect();
    let union: BTreeSet<String> = parts.iter().flatten().cloned().collect();
    assert_eq!(union, whole);
    assert_eq!(parts.iter().map(Vec::len).sum::<usize>(), 15, "no task in two parts");
    assert_eq!(ids(1, 3), parts[1], "the split is deterministic");
}

const TOPOLOGY: &str = r#"
run = "collect"
[[actor]]
name = "go1"
[actor.collector]
terrains = [0, 5]
property_sets = 3
control_steps = 60
threads = 2
[actor.restart]
max_restarts = 2
backoff_ms = 10
[[actor]]
name = "stats"
inputs = ["go1.task"]
[actor.task_stats]
"#;

async fn run_recorded(fault: Option<u64>, dir: &std::path::Path) -> (dmcm::RunReport, Vec<Task>) {
    let faults = FaultPlan { fail_at_produce: fault, ..FaultPlan::default() };
    let t =
        Topology::parse(std::path::Path::new("collect.toml"), TOPOLOGY).unwrap().with_faults("go1", faults).unwrap();
    let path = dir.join(format!("{}.mcap", if fault.is_none() { "clean" } else { "faulty" }));
    let recorder = Recorder::create(&path).unwrap();
    let bus: SharedBus = Arc::new(Recorded::new(Arc::new(InProcessBus::new()), recorder.tap()));
    let report = run_in_process(&t, bus.clone()).await.unwrap();
    drop(bus);
    recorder.finish().unwrap();
    (report, read_tasks(&path).unwrap().into_iter().map(|(_, t)| t).collect())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_collector_restarted_mid_grid_repeats_no_task() {
    let dir = tempfile::tempdir().unwrap();
    let (clean, clean_tasks) = run_recorded(None, dir.path()).await;
    // The collector publishes one task per step: it fails after publishing three.
    let (faulty, tasks) = run_recorded(Some(3), dir.path()).await;
    assert_eq!((clean.actors["go1"].restarts, faulty.actors["go1"].restarts), (0, 1));
    let ids: Vec<&str> = tasks.iter().map(|t| t.task_id.as_str()).collect();
    let unique: BTreeSet<&str> = ids.iter().copied().collect();
    assert_eq!(ids.len(), 6, "{ids:?}");
    assert_eq!(unique.len(), 6, "duplicates in {ids:?}");
    let clean_ids: BTreeSet<&str> = clean_tasks.iter().map(|t| t.task_id.as_str()).collect();
    assert_eq!(unique, clean_ids);
    // Same seed, same rollouts: the restart changed no data.
    for t in &tasks {
        let c = clean_tasks.iter().find(|c| c.task_id == t.task_id).unwrap();
        assert_eq!(c.targets, t.targets);
    }
    assert_eq!(faulty.actors["stats"].received, 6);
    // Labelled tasks of the paper's shapes: 60 control steps, 45 inputs, 33 targets.
    for t in &tasks {
        let n = t.targets.shape()[0];
        assert!(
            n > 0 && n <= 60 && t.inputs.shape() == vec![n, 45] && t.targets.shape() == vec![n, 33],
            "{}: {:?}",
            t.task_id,
            t.inputs.shape()
        );
        let terrain = &t.factors.get("terrain").unwrap().value_id;
        assert!(terrain.starts_with("dynamics/00/") || terrain.starts_with("dynamics/05/"), "{terrain}");
        assert!(t.factors.get("robot").unwrap().value_id.starts_with("training-"));
    }
}

const PLAY: &str = r#"
run = "play"
[[actor]]
name = "data"
[actor.dataset_source]
dataset = "DATASET"
[actor.restart]
max_restarts = 2
backoff_ms = 10
[[actor]]
name = "stats"
inputs = ["data.task"]
[actor.task_stats]
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_played_onto_the_bus_arrives_whole_and_once_across_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let (_, recorded) = run_recorded(None, dir.path()).await;
    let text = PLAY.replace("DATASET", dir.path().join("clean.mcap").to_str().unwrap());
    let play = |faults: FaultPlan| {
        let t = Topology::parse(std::path::Path::new("play.toml"), &text).unwrap().with_faults("data", faults).unwrap();
        async move { run_in_process(&t, Arc::new(InProcessBus::new())).await.unwrap() }
    };
    let clean = play(FaultPlan::default()).await;
    // The source fails after publishing two tasks and goes on from the third.
    let faulty = play(FaultPlan { fail_at_produce: Some(2), ..FaultPlan::default() }).await;
    assert_eq!((clean.actors["data"].restarts, faulty.actors["data"].restarts), (0, 1));
    let (c, f) = (&clean.actors["stats"], &faulty.actors["stats"]);
    assert_eq!((f.received, f.duplicates, f.gaps), (6, 0, 0));
    assert_eq!(f.summary, c.summary, "the same tasks, in the same order, byte for byte");
    let sender = &c.summary["senders"]["data"];
    assert_eq!(sender["tasks"], 6);
    assert_eq!(sender["first_task"].as_str(), Some(recorded[0].task_id.as_str()));
    assert_eq!(sender["last_task"].as_str(), Some(recorded[5].task_id.as_str()));
}

/// A policy checkpoint whose actor ignores its observation: zero weights, output bias
/// `bias` (so every action is `bias` and every joint target home + 0.25 bias).
fn constant_policy(bias: f32) -> dmcm_common::schema::ModelCheckpoint {
    use dmcm_actors::ppo::{Go1Env, Go1EnvConfig, PolicySettings, Ppo, PpoConfig};
    let env_cfg: Go1EnvConfig = toml::from_str("terrains = [0]\nproperty_sets = 1\nenvs = 1").unwrap();
    let mut env = Go1Env::new(env_cfg.clone(), Default::default()).unwrap();
    let ppo = Ppo::new(PpoConfig { hidden: vec![4], ..PpoConfig::default() }, &mut env).unwrap();
    let vars: Vec<(String, tch::Tensor)> = ppo
        .variables()
        .into_iter()
        .map(|(n, t)| {
            let v = if n == "actor.out.bias" { t.ones_like() * bias as f64 } else { t.zeros_like() };
            (n, v)
        })
        .collect();
    let named: Vec<(String, &tch::Tensor)> = vars.iter().map(|(n, v)| (n.clone(), v)).collect();
    let settings = PolicySettings {
        ppo: ppo.cfg.clone(),
        env: env_cfg,
        obs_dim: dmcm_actors::ppo::go1_env::BASE_OBS,
        contexts: Vec::new(),
    };
    let weights = dmcm_actors::meta::params::to_safetensors(&named).unwrap();
    dmcm_common::schema::ModelCheckpoint::with_settings("ppo/go1".into(), 1, &settings, weights).unwrap()
}

#[test]
fn a_trained_policy_drives_the_collector_instead_of_the_trot() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("constant.ckpt");
    constant_policy(0.4).write(&path).unwrap();
    let text =
        format!("terrains = [0]\nproperty_sets = 1\ncontrol_steps = 50\ntrained_policy = {:?}", path.to_str().unwrap());
    let c = cfg(&text);
    let task = collect(&c, &my_tasks(&c).unwrap()[0]).unwrap();
    let home = dmcm_actors::go1::world::home_pose();
    let x = task.inputs.to_vec();
    assert!(x.len() >= 45 * 10, "{} samples", x.len() / 45);
    for sample in x.chunks(45) {
        for j in 0..12 {
            let want = (home[j] + 0.25 * 0.4) as f32;
            assert!((sample[33 + j] - want).abs() < 1e-6, "joint {j}: {} vs {want}", sample[33 + j]);
        }
    }
    let trot = cfg("terrains = [0]\nproperty_sets = 1\ncontrol_steps = 50");
    assert_ne!(collect(&trot, &my_tasks(&trot).unwrap()[0]).unwrap().inputs, task.inputs);
    let bad = cfg(&format!(
        "terrains = [0]\nproperty_sets = 1\ntrained_policy = {:?}",
        dir.path().join("none.ckpt").to_str().unwrap()
    ));
    let e = collect(&bad, &my_tasks(&bad).unwrap()[0]).unwrap_err().to_string();
    assert!(e.contains("trained_policy") && e.contains("none.ckpt"), "{e}");
}
