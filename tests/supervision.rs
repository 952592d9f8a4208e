//! An actor that panics is restarted by its supervisor from its config (plus its last
//! snapshot and the journal since), and the run still completes with the same result.

use dmcm::{run_in_process, Topology};
use dmcm_common::actor::FaultPlan;
use dmcm_common::bus::{InProcessBus, SharedBus};
use std::sync::Arc;

const TOPOLOGY: &str = r#"
run = "sup"
[[actor]]
name = "source"
[actor.sine_source]
tasks = 500
seed = 9
[[actor]]
name = "stats"
inputs = ["source.task"]
[actor.task_stats]
SETTINGS
[actor.restart]
max_restarts = 2
backoff_ms = 10
snapshot_every = 64
"#;

async fn run(fail_at_message: Option<u64>) -> dmcm::RunReport {
    let t = Topology::parse(std::path::Path::new("sup.toml"), &TOPOLOGY.replace("SETTINGS", "")).unwrap();
    let t = t.with_faults("stats", FaultPlan { fail_at_message, ..FaultPlan::default() }).unwrap();
    let bus: SharedBus = Arc::new(InProcessBus::new());
    run_in_process(&t, bus).await.unwrap()
}

#[tokio::test]
async fn panicking_actor_is_restarted_and_the_run_completes() {
    let clean = run(None).await;
    let faulty = run(Some(300)).await;
    let (c, f) = (&clean.actors["stats"], &faulty.actors["stats"]);
    assert_eq!((c.restarts, f.restarts), (0, 1));
    assert_eq!(f.summary["tasks"], 500);
    assert_eq!(f.summary, c.summary, "the restarted actor lost or repeated nothing");
    assert_eq!((f.received, f.gaps, f.duplicates), (500, 0, 0));
}

#[tokio::test]
async fn a_misconfigured_actor_fails_the_run_at_once_naming_the_problem() {
    let t = Topology::parse(
        std::path::Path::new("sup.toml"),
        &TOPOLOGY.replace("SETTINGS", "").replace("tasks = 500", "tasks = 500\npoints = 0"),
    )
    .unwrap();
    let bus: SharedBus = Arc::new(InProcessBus::new());
    let err = run_in_process(&t, bus).await.unwrap_err().to_string();
    // A config error would recur on every restart from the same config: no restart.
    assert!(err.contains("sine_source `source`") && err.contains("empty points"), "{err}");
    assert!(err.contains("not restarted"), "{err}");
}

#[tokio::test]
async fn a_stop_message_ends_the_run_cleanly() {
    let t = Topology::parse(
        std::path::Path::new("stop.toml"),
        &TOPOLOGY
            .replace("run = \"sup\"", "run = \"stop\"")
            .replace("tasks = 500", "tasks = 100000")
            .replace("SETTINGS", "work_us_per_task = 1000"),
    )
    .unwrap();
    let bus: SharedBus = Arc::new(InProcessBus::new());
    let b = bus.clone();
    let run = tokio::spawn(async move { run_in_process(&t, b).await });
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    dmcm::runner::publish_stop(bus.as_ref(), "stop", "test", "enough").await.unwrap();
    let report = tokio::time::timeout(std::time::Duration::from_secs(20), run).await.unwrap().unwrap().unwrap();
    let published = report.actors["source"].summary["published"].as_u64().unwrap();
    let handled = report.actors["stats"].summary["tasks"].as_u64().unwrap();
    assert!(published < 100_000 && handled > 0 && handled <= published, "{published} {handled}");
}
