//! Link faults between separate network hosts (`support::netns`): the router, the
//! collector and the learner each in their own network namespace, joined by veth links
//! to a switch. A link cut for 5 s, on the collector's host or on the learner's, and a
//! link throttled to 10 Mbit/s, while a run goes on: the learner ends with exactly the
//! clean run's tasks (the order-sensitive checksum), nothing lost and nothing twice.
//! Skipped, saying so, where namespaces cannot be made (not root). After a cut,
//! zenoh-ext's own recovery query can race the reconnection and give messages up; the
//! subscriber then asks the caches again (`common/src/bus/refill.rs`).

mod support;
use std::time::Duration;
use support::netns::Hosts;
use support::*;

/// 3000 tasks at 300 a second: a 10 s run. Tasks of 50 samples (15.6 KB), so that the
/// default cache's bound of 4096 messages covers 13.6 s of the stream: the 5 s cut and
/// the reconnection after it. (At 500 samples the 256 MB bound binds: 1,720 tasks, 5.7 s
/// at this rate, and a cut plus reconnection outlasts it, as it should.)
fn topology(run: &str) -> String {
    paced_load_topology(run, 3000, 50, 300.0)
}

fn clean(dir: &std::path::Path) -> serde_json::Value {
    let t = write(dir, "clean.toml", &topology("lf-clean"));
    actor_outcome(
        &json(&Proc::spawn(dmcm().args(["run", t.to_str().unwrap(), "--json"])).finish(Duration::from_secs(120))),
        "stats",
    )
}

/// Runs the topology across the three hosts and applies `fault` 3 s in (about 900 tasks).
fn across_hosts(dir: &std::path::Path, run: &str, fault: impl FnOnce(&Hosts)) -> Option<serde_json::Value> {
    let hosts = Hosts::new(&["router", "collector", "learner"])?;
    let t = write(dir, &format!("{run}.toml"), &topology(run));
    let endpoint = format!("tcp/{}:7447", hosts.addr("router"));
    let bin = std::path::Path::new(env!("CARGO_BIN_EXE_dmcm"));
    let start = |host: &str, args: &[&str]| {
        let mut c = hosts.command(host, bin);
        c.env("RUST_LOG", "warn").args(args);
        Proc::spawn(&mut c)
    };
    let _router = start("router", &["router", "--listen", &endpoint]);
    let actor = |host: &str, name: &str| {
        start(
            host,
            &["actor", name, "--topology", t.to_str().unwrap(), "--json", "--mode", "client", "--connect", &endpoint],
        )
    };
    let stats = actor("learner", "stats");
    let load = actor("collector", "load");
    std::thread::sleep(Duration::from_secs(3));
    fault(&hosts);
    let report = json(&stats.finish(Duration::from_secs(180)));
    assert_eq!(json(&load.finish(Duration::from_secs(60)))["actors"]["load"]["summary"]["published"], 3000);
    Some(actor_outcome(&report, "stats"))
}

fn cut_for_5_s(host: &'static str) -> impl FnOnce(&Hosts) {
    move |h| {
        h.cut(host);
        std::thread::sleep(Duration::from_secs(5));
        h.restore(host);
    }
}

fn assert_same(got: &serde_json::Value, expected: &serde_json::Value, case: &str) {
    assert_eq!(got["summary"], expected["summary"], "{case}: the clean run's tasks, each once, in order");
    assert_eq!(got["gaps"], 0, "{case}");
    eprintln!("{case}: duplicates dropped {}", got["duplicates"]);
}

#[test]
fn the_collectors_link_cut_for_5_s_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let Some(got) = across_hosts(dir.path(), "lf-collector", cut_for_5_s("collector")) else { return };
    assert_same(&got, &clean(dir.path()), "collector's link cut");
}

#[test]
fn the_learners_link_cut_for_5_s_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let Some(got) = across_hosts(dir.path(), "lf-learner", cut_for_5_s("learner")) else { return };
    assert_same(&got, &clean(dir.path()), "learner's link cut");
}

#[test]
fn a_link_throttled_to_10_mbit_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let throttle = |h: &Hosts| {
        h.throttle("collector", Some(10));
        std::thread::sleep(Duration::from_secs(4));
        h.throttle("collector", None);
    };
    let Some(got) = across_hosts(dir.path(), "lf-throttle", throttle) else { return };
    assert_same(&got, &clean(dir.path()), "collector's link throttled");
}
