//! A collector process SIGKILLed mid-grid and started again: the live recording (`dmcm
//! record` over a router) holds every task of the grid exactly once, identical to a clean
//! collection. The restarted collector starts its grid over with the same sequence numbers;
//! the recorder drops what it has already (counted), as every actor's input does.

mod support;
use dmcm_common::bus::{Bus, Qos};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use support::*;

const TOPOLOGY: &str = r#"
run = "killed"
[[actor]]
name = "c0"
[actor.collector]
terrain_set = "dynamics"
terrains = [0, 8]
property_set = "training"
property_sets = 4
seed = 3
control_steps = 1500
threads = 1
"#;

/// Task id -> checksum of its inputs, for a recording.
fn tasks_of(path: &std::path::Path) -> (Vec<String>, BTreeMap<String, u64>) {
    let mut ids = Vec::new();
    let mut sums = BTreeMap::new();
    dmcm_common::bus::each_task(path, |_, t| {
        let sum = t.inputs.as_bytes().iter().fold(0u64, |h, &b| h.wrapping_mul(1_000_003).wrapping_add(u64::from(b)));
        ids.push(t.task_id.clone());
        sums.insert(t.task_id, sum);
        true
    })
    .unwrap();
    (ids, sums)
}

fn sigint(p: &Proc) {
    let pid = p.0.as_ref().unwrap().id() as i32;
    // SAFETY: a plain signal to our own child.
    unsafe { libc::kill(pid, libc::SIGINT) };
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_collector_killed_mid_grid_and_restarted_is_recorded_once_per_task() {
    let dir = tempfile::tempdir().unwrap();
    let topology = write(dir.path(), "killed.toml", TOPOLOGY);
    let clean = dir.path().join("clean.mcap");
    Proc::spawn(dmcm().args(["collect", topology.to_str().unwrap(), "--out", clean.to_str().unwrap()]))
        .finish(Duration::from_secs(120));
    let (clean_ids, clean_sums) = tasks_of(&clean);
    assert_eq!(clean_ids.len(), 8);

    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    wait_for_port(port, Duration::from_secs(20));
    let client = ["--mode", "client", "--connect", &endpoint];
    let live = dir.path().join("live.mcap");
    let recorder = Proc::spawn(
        dmcm().args(["record", "--out", live.to_str().unwrap(), "--key", "dmcm/killed/**", "--json"]).args(client),
    );
    let watch = zenoh_client(&endpoint).await;
    wait_alive(&watch, "dmcm/killed/alive/recorder/record").await;
    let mut tasks =
        watch.subscribe("dmcm/killed/data/collector/c0/task/v1", Qos::Reliable { depth: 64 }).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;

    let collector = || Proc::spawn(dmcm().args(["actor", "c0", "--topology", topology.to_str().unwrap()]).args(client));
    let mut first = collector();
    for _ in 0..3 {
        tokio::time::timeout(Duration::from_secs(60), tasks.recv()).await.expect("a task within 60 s").unwrap();
    }
    first.0.as_mut().unwrap().kill().unwrap(); // SIGKILL, mid-grid
    first.0.as_mut().unwrap().wait().unwrap();
    drop(first);
    let restarted = Instant::now();
    collector().finish(Duration::from_secs(120));
    let recovered_s = restarted.elapsed().as_secs_f64();
    // Everything the second collector sent has reached the watcher, so the recorder too.
    tokio::time::sleep(Duration::from_millis(500)).await;
    sigint(&recorder);
    let summary = json(&recorder.finish(Duration::from_secs(30)));
    watch.close().await.unwrap();

    let (live_ids, live_sums) = tasks_of(&live);
    let mut sorted = live_ids.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), live_ids.len(), "no task twice: {live_ids:?}");
    assert_eq!(live_sums, clean_sums, "every task once, identical to the clean collection");
    let dropped = summary["duplicates_dropped"].as_u64().unwrap();
    assert!(dropped >= 3, "the restart sent the first tasks again and they were dropped: {summary}");
    eprintln!(
        "killed after 3+ tasks; recording: {} tasks, {dropped} duplicates dropped; the restarted collector finished the grid in {recovered_s:.1} s",
        live_ids.len()
    );
}
