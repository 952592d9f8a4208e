//! A foreign zenoh client puts garbage, a truncated task, an oversized payload and an
//! envelope of a future schema version on a live run's task key: a `dmcm actor` process
//! rejects and counts each, does not panic, and finishes with the clean run's result.
//! And the fuzzer behind `dmcm bench fuzz` finds no panic in a fixed budget.

mod support;
use dmcm_common::bus::{Bus, Qos};
use dmcm_common::codec::{self, Header};
use dmcm_common::schema::{Message, Task};
use rand::{Rng, SeedableRng};
use std::time::Duration;
use support::*;

const TOPOLOGY: &str = r#"
run = "foreign"
start_timeout_s = 60
[[actor]]
name = "src"
[actor.load_source]
tasks = 10
samples = 50
[[actor]]
name = "stats"
inputs = ["src.task"]
[actor.task_stats]
"#;

fn bad_payloads() -> Vec<(&'static str, Vec<u8>)> {
    let cfg = dmcm_actors::load_source::LoadSourceConfig {
        tasks: 10,
        samples: 50,
        input_dim: 45,
        target_dim: 33,
        seed: 0,
        rate_per_s: None,
    };
    let task = dmcm_actors::load_source::synthetic_task(&cfg, 0).unwrap();
    // Each from a sender of its own at seq 0, so none looks like a gap or a duplicate.
    let good = codec::encode(&task, "intruder-a", 0, 0).unwrap();
    let header = Header {
        wire: codec::WIRE_VERSION,
        schema: Task::SCHEMA.into(),
        version: Task::VERSION + 1,
        sender: "intruder-b".into(),
        seq: 0,
        stamp_ns: 0,
    };
    let future = codec::encode_raw(&header, &rmp_serde::to_vec_named(&task).unwrap()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let oversized: Vec<u8> = (0..16 << 20).map(|_| rng.random()).collect();
    vec![
        ("garbage", b"\xc1 not an envelope at all".to_vec()),
        ("truncated", good[..good.len() / 2].to_vec()),
        ("oversized", oversized),
        ("future schema version", future),
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foreign_clients_bad_payloads_are_rejected_and_counted_across_processes() {
    let dir = tempfile::tempdir().unwrap();
    let topology = write(dir.path(), "foreign.toml", TOPOLOGY);
    let clean =
        json(&Proc::spawn(dmcm().args(["run", topology.to_str().unwrap(), "--json"])).finish(Duration::from_secs(60)));
    let clean = actor_outcome(&clean, "stats");
    assert_eq!(clean["summary"]["tasks"], 10);

    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    wait_for_port(port, Duration::from_secs(20));
    let client = ["--mode", "client", "--connect", &endpoint];
    let stats =
        Proc::spawn(dmcm().args(["actor", "stats", "--topology", topology.to_str().unwrap(), "--json"]).args(client));

    let foreign = zenoh_client(&endpoint).await;
    wait_alive(&foreign, "dmcm/foreign/alive/task_stats/stats").await;
    let publisher = foreign.publisher("dmcm/foreign/data/load_source/src/task/v1", Qos::TASKS).await.unwrap();
    let bad = bad_payloads();
    for (_, payload) in &bad {
        publisher.put(payload.clone()).await.unwrap();
    }
    let src =
        Proc::spawn(dmcm().args(["actor", "src", "--topology", topology.to_str().unwrap(), "--json"]).args(client));
    let report = json(&stats.finish(Duration::from_secs(90)));
    src.finish(Duration::from_secs(30));
    foreign.close().await.unwrap();

    let outcome = actor_outcome(&report, "stats");
    assert_eq!(outcome["rejected"], bad.len() as u64, "each bad payload rejected and counted: {outcome}");
    assert_eq!(outcome["summary"], clean["summary"], "the run's result is the clean one's");
    assert_eq!(
        (outcome["gaps"].clone(), outcome["duplicates"].clone()),
        (clean["gaps"].clone(), clean["duplicates"].clone())
    );
}

#[test]
fn the_fuzzer_finds_no_panic_in_a_fixed_budget_and_reaches_both_outcomes() {
    let keep = tempfile::tempdir().unwrap();
    let topologies = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/topologies");
    let tallies = dmcm::fuzz::fuzz(f64::INFINITY, 20_000, 5, &topologies, keep.path()).unwrap();
    for t in &tallies {
        assert_eq!(t.inputs, 20_000, "{t:?}");
        assert_eq!(t.panics, 0, "{}: panicking inputs kept in {:?}", t.target, t.kept);
        // A fuzzer whose inputs were all refused (or all accepted) would test nothing.
        assert!(t.accepted > 100 && t.refused > 100, "{t:?}");
        assert_eq!(t.accepted + t.refused, t.inputs);
    }
}

#[test]
fn the_fuzzer_counts_and_keeps_a_panicking_input() {
    let keep = tempfile::tempdir().unwrap();
    fn fragile(bytes: &[u8]) -> bool {
        assert!(bytes.len() < 40, "too long");
        true
    }
    let seeds = vec![vec![7u8; 30]];
    let t = dmcm::fuzz::fuzz_target("fragile", &seeds, fragile, f64::INFINITY, 2_000, 1, keep.path()).unwrap();
    assert!(t.panics > 0 && t.panics < t.inputs, "{t:?}");
    assert_eq!(t.kept.len(), 5);
    assert!(std::fs::read(&t.kept[0]).unwrap().len() >= 40, "the kept input is one that panicked");
}
