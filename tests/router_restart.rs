//! The router SIGKILLed and started again mid-run. The clients reconnect by themselves
//! (zenoh's client mode); what was published while it was down is fetched back from the
//! publisher's recovery cache (zenoh-ext's advanced publisher and subscriber), so the
//! receiver ends with exactly the clean run's tasks. A fault longer than the cache fails
//! the receiver at once, saying what was lost and what cache would have covered it.

mod support;
use dmcm_common::bus::{Bus, Qos};
use std::time::{Duration, Instant};
use support::*;

/// 3000 tasks at 300 a second (a collector's pace, not the bus's): a 10 s run.
fn topology(run: &str) -> String {
    paced_load_topology(run, 3000, 500, 300.0)
}

/// Runs `run` with a router that is SIGKILLed once 300 tasks went by and started again
/// `down` later; the load actor gets `load_flags`; a `dmcm record` of the tasks runs
/// beside the receiver where `record` names its file. Returns the stats process's output,
/// the seconds from the restart to the first task seen after it, and the recorder's.
async fn with_router_restart(
    dir: &std::path::Path,
    run: &str,
    down: Duration,
    load_flags: &[&str],
    record: Option<&std::path::Path>,
) -> (std::process::Output, f64, Option<std::process::Output>) {
    let topology = write(dir, &format!("{run}.toml"), &topology(run));
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = || Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    let mut first = router();
    wait_for_port(port, Duration::from_secs(20));
    let client = ["--mode", "client", "--connect", &endpoint];
    let actor = |name: &str, extra: &[&str]| {
        Proc::spawn(
            dmcm().args(["actor", name, "--topology", topology.to_str().unwrap(), "--json"]).args(client).args(extra),
        )
    };
    let watch = zenoh_client(&endpoint).await;
    let mut seen = watch
        .subscribe(&format!("dmcm/{run}/data/load_source/load/task/v1"), Qos::Reliable { depth: 1024 })
        .await
        .unwrap();
    let key = format!("dmcm/{run}/data/load_source/load/task/v1");
    let mut recorder = record.map(|out| {
        Proc::spawn(
            dmcm()
                .args(["record", "--out", out.to_str().unwrap(), "--key", &key, "--seconds", "25", "--json"])
                .args(client),
        )
    });
    if recorder.is_some() {
        // Subscribed before the first task: it records the run from its start.
        wait_alive(&watch, &format!("dmcm/{run}/alive/recorder/record")).await;
    }
    let mut stats = actor("stats", &[]);
    let load = actor("load", load_flags);
    for _ in 0..300 {
        tokio::time::timeout(Duration::from_secs(60), seen.recv()).await.expect("tasks flow").unwrap();
    }
    first.0.as_mut().unwrap().kill().unwrap(); // SIGKILL mid-run
    first.0.as_mut().unwrap().wait().unwrap();
    tokio::time::sleep(down).await;
    let _second = router();
    let restarted = Instant::now();
    let back = loop {
        let m = tokio::time::timeout(Duration::from_secs(60), seen.recv()).await.expect("tasks flow again");
        m.expect("the watch's subscription ended");
        break restarted.elapsed().as_secs_f64();
    };
    let out = wait_bounded(stats.0.take().unwrap(), Duration::from_secs(120));
    let recorded = recorder.as_mut().map(|r| wait_bounded(r.0.take().unwrap(), Duration::from_secs(120)));
    drop(load);
    watch.close().await.ok();
    (out, back, recorded)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_router_loses_nothing_the_publishers_cache_recovers_it() {
    let dir = tempfile::tempdir().unwrap();
    let clean = json(
        &Proc::spawn(dmcm().args([
            "run",
            write(dir.path(), "clean.toml", &topology("rr-clean")).to_str().unwrap(),
            "--json",
        ]))
        .finish(Duration::from_secs(120)),
    );
    let expected = actor_outcome(&clean, "stats");
    assert_eq!(expected["summary"]["tasks"], 3000);

    let (out, back, _) = with_router_restart(dir.path(), "rr", Duration::from_millis(500), &[], None).await;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the receiver must recover what the dead router dropped: {stderr}");
    let got = actor_outcome(&json(&out), "stats");
    // The same tasks, each once, in the same order (the checksum is order-sensitive).
    assert_eq!(got["summary"], expected["summary"], "{stderr}");
    assert_eq!(got["gaps"], 0);
    eprintln!("first task {back:.2} s after the restart; duplicates dropped: {}", got["duplicates"]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fault_longer_than_the_cache_fails_the_receiver_naming_the_cache_that_would_have_covered_it() {
    let dir = tempfile::tempdir().unwrap();
    // A 20-message cache, 2 s down at 300 tasks a second: about 600 lost, far past it.
    let file = dir.path().join("tasks.mcap");
    let small = ["--recovery-cache-messages", "20"];
    let (out, _, recorded) =
        with_router_restart(dir.path(), "rr-small", Duration::from_secs(2), &small, Some(&file)).await;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the receiver must not finish as if nothing was lost: {stderr}");
    assert!(stderr.contains("were lost before seq") || stderr.contains("but only up to"), "{stderr}");
    assert!(stderr.contains("a recovery cache of at least"), "the error names the bound: {stderr}");
    assert!(stderr.contains("outlasted"), "{stderr}");
    eprintln!("{}", stderr.lines().rfind(|l| l.contains("lost")).unwrap_or(""));
    // Nothing already stored is lost: the recording beside it holds every task up to the
    // fault, each once and in order, goes on after it, and counts what is missing.
    let recorded = recorded.unwrap();
    assert!(recorded.status.success(), "{}", String::from_utf8_lossy(&recorded.stderr));
    let summary = json(&recorded);
    let mut seqs = Vec::new();
    dmcm_common::bus::read_messages(&file, |_, _, payload| {
        seqs.push(dmcm_common::codec::open_checked(payload).unwrap().seq);
        true
    })
    .unwrap();
    let before_gap = seqs.iter().zip(0u64..).take_while(|(s, i)| **s == *i).count();
    assert!(
        before_gap >= 100,
        "the tasks before the fault, from the first, in order: {:?}",
        &seqs[..before_gap.min(5)]
    );
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "each task once, in order");
    assert!(seqs.len() > before_gap, "the recording goes on after the fault");
    // What it says is missing is exactly what its file lacks.
    let missing = seqs.last().unwrap() + 1 - seqs.len() as u64;
    assert_eq!(summary["gaps"].as_u64(), Some(missing), "{summary}");
    eprintln!("recorded: tasks 0-{} in order, {} in all, {missing} missing and counted", before_gap - 1, seqs.len());
}

fn wait_bounded(mut child: std::process::Child, limit: Duration) -> std::process::Output {
    let deadline = std::time::Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > deadline {
            child.kill().ok();
            let out = child.wait_with_output().unwrap();
            panic!("the receiver hung after the router restart; stderr:\n{}", String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}
