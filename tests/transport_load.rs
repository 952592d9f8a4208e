//! 10,000 Go1-sized task messages (2000 x 78 f32 each) from two senders arrive with no
//! loss, no duplicate and in order per sender while the receiver is slower than the
//! senders: once on the in-process bus, once between OS processes over zenoh.

mod support;
use std::time::Duration;
use support::*;

const TOPOLOGY: &str = r#"
run = "RUN"
start_timeout_s = 30
[[actor]]
name = "load_a"
[actor.load_source]
tasks = 5000
seed = 1
[[actor]]
name = "load_b"
[actor.load_source]
tasks = 5000
seed = 2
[[actor]]
name = "stats"
inputs = ["load_a.task", "load_b.task"]
[actor.task_stats]
work_us_per_task = 300
metrics_every = 1000
"#;

fn check(report: &serde_json::Value) {
    let stats = &report["actors"]["stats"];
    assert_eq!(stats["received"], 10_000, "{stats}");
    assert_eq!(
        (stats["gaps"].as_u64(), stats["duplicates"].as_u64(), stats["rejected"].as_u64()),
        (Some(0), Some(0), Some(0))
    );
    for (sender, seed) in [("load_a", 1), ("load_b", 2)] {
        let s = &stats["summary"]["senders"][sender];
        assert_eq!(s["tasks"], 5000, "{s}");
        assert_eq!(s["samples"], 5000 * 2000);
        assert_eq!(s["first_task"], format!("load-{seed}-0"));
        assert_eq!(s["last_task"], format!("load-{seed}-4999"));
    }
}

#[test]
fn ten_thousand_tasks_no_loss_no_duplicate_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let local = write(dir.path(), "local.toml", &TOPOLOGY.replace("RUN", "load-local"));
    let in_process =
        json(&Proc::spawn(dmcm().args(["run", local.to_str().unwrap(), "--json"])).finish(Duration::from_secs(300)));
    check(&in_process);

    let t = write(dir.path(), "zenoh.toml", &TOPOLOGY.replace("RUN", "load-zenoh"));
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let actor = |name: &str, zenoh: &[&str]| {
        Proc::spawn(
            dmcm().args(["actor", name, "--topology", t.to_str().unwrap(), "--json", "--mode", "peer"]).args(zenoh),
        )
    };
    let stats = actor("stats", &["--listen", &ep]);
    let a = actor("load_a", &["--listen", "tcp/127.0.0.1:0", "--connect", &ep]);
    let b = actor("load_b", &["--listen", "tcp/127.0.0.1:0", "--connect", &ep]);
    let over_zenoh = json(&stats.finish(Duration::from_secs(600)));
    a.finish(Duration::from_secs(60));
    b.finish(Duration::from_secs(60));
    check(&over_zenoh);
    // The checksums are order-sensitive: same bytes in the same order per sender.
    assert_eq!(over_zenoh["actors"]["stats"]["summary"], in_process["actors"]["stats"]["summary"]);
}
