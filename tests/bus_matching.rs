//! The in-process bus routes with zenoh's key-expression semantics: the same
//! publications reach the same wildcard subscriptions on both buses.

use dmcm_common::bus::{Bus, InProcessBus, Mode, Qos, ZenohArgs, ZenohBus};
use std::time::Duration;

const PATTERNS: &[&str] = &[
    "dmcm/m1/**",
    "dmcm/m1/data/*/*/task/v1",
    "dmcm/m1/data/collector/**",
    "dmcm/m1/*/collector/c1/*/v1",
    "dmcm/m1/metrics/**/metrics/*",
    "dmcm/m1/data/collector/c$*/task/v1",
];

const KEYS: &[&str] = &[
    "dmcm/m1/data/collector/c1/task/v1",
    "dmcm/m1/data/collector/c2/task/v2",
    "dmcm/m1/data/sine_source/s/task/v1",
    "dmcm/m1/metrics/collector/c1/metrics/v1",
    "dmcm/m1/control/collector/c1/eos/v1",
    "dmcm/m2/data/collector/c1/task/v1",
];

async fn deliveries(bus: &dyn Bus) -> Vec<Vec<String>> {
    let mut subs = Vec::new();
    for p in PATTERNS {
        subs.push(bus.subscribe(p, Qos::Reliable { depth: 64 }).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    for k in KEYS {
        bus.publisher(k, Qos::TASKS).await.unwrap().put(k.as_bytes().to_vec()).await.unwrap();
    }
    let mut out = Vec::new();
    for mut s in subs {
        let mut got = Vec::new();
        while let Ok(Some(m)) = tokio::time::timeout(Duration::from_millis(300), s.recv()).await {
            assert_eq!(m.payload, m.key.as_bytes());
            got.push(m.key);
        }
        got.sort();
        out.push(got);
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wildcards_match_the_same_on_both_buses() {
    let local = deliveries(&InProcessBus::new()).await;
    let args = ZenohArgs { mode: Some(Mode::Peer), listen: vec!["tcp/127.0.0.1:0".into()], ..ZenohArgs::default() };
    let zenoh = ZenohBus::open(&args).await.unwrap();
    let remote = deliveries(&zenoh).await;
    zenoh.close().await.unwrap();
    assert_eq!(local, remote);
    assert_eq!(local[0].len(), 5, "dmcm/m1/** sees every m1 key: {:?}", local[0]);
    assert_eq!(local[1], vec!["dmcm/m1/data/collector/c1/task/v1", "dmcm/m1/data/sine_source/s/task/v1"]);
}
