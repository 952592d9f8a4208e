//! The router SIGKILLed and started again mid-run: the clients reconnect by themselves
//! (zenoh's client mode), but what was published while it was down is gone (zenoh's
//! reliability is per link, with no resending across a reconnect). The receiving actor
//! sees the hole in its sender's sequence numbers and fails at once, saying what was lost,
//! instead of finishing quietly with less data.

mod support;
use dmcm_common::bus::{Bus, Qos};
use std::time::Duration;
use support::*;

const TOPOLOGY: &str = r#"
run = "rr"
start_timeout_s = 60
[[actor]]
name = "load"
[actor.load_source]
tasks = 30000
samples = 500
[[actor]]
name = "stats"
inputs = ["load.task"]
[actor.task_stats]
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_router_loses_messages_and_the_receiver_fails_saying_so() {
    let dir = tempfile::tempdir().unwrap();
    let topology = write(dir.path(), "rr.toml", TOPOLOGY);
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = || Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    let mut first = router();
    wait_for_port(port, Duration::from_secs(20));
    let client = ["--mode", "client", "--connect", &endpoint];
    let actor = |name: &str| {
        Proc::spawn(dmcm().args(["actor", name, "--topology", topology.to_str().unwrap(), "--json"]).args(client))
    };
    let watch = zenoh_client(&endpoint).await;
    let mut seen =
        watch.subscribe("dmcm/rr/data/load_source/load/task/v1", Qos::Reliable { depth: 1024 }).await.unwrap();
    let mut stats = actor("stats");
    let load = actor("load");
    for _ in 0..300 {
        tokio::time::timeout(Duration::from_secs(60), seen.recv()).await.expect("tasks flow").unwrap();
    }
    first.0.as_mut().unwrap().kill().unwrap(); // SIGKILL mid-run
    first.0.as_mut().unwrap().wait().unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let _second = router();

    let out = wait_bounded(stats.0.take().unwrap(), Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the receiver must not finish as if nothing was lost: {stderr}");
    assert!(
        stderr.contains("were lost before seq") || stderr.contains("but only up to"),
        "the error says what was lost: {stderr}"
    );
    assert!(stderr.contains("zenoh does not resend across a reconnect"), "{stderr}");
    eprintln!("{}", stderr.lines().rfind(|l| l.contains("lost")).unwrap_or(""));
    drop(load);
    watch.close().await.ok();
}

fn wait_bounded(mut child: std::process::Child, limit: Duration) -> std::process::Output {
    let deadline = std::time::Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        assert!(std::time::Instant::now() < deadline, "the receiver hung after the router restart");
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}
