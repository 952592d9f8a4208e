//! `dmcm watch` over a router: who is up, messages per stream, and each actor's last
//! metrics, from what a client publishes.

mod support;
use dmcm_common::bus::{Bus, Qos};
use dmcm_common::codec;
use dmcm_common::schema::Metrics;
use std::time::Duration;
use support::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_shows_who_is_up_the_streams_and_the_last_metrics() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    wait_for_port(port, Duration::from_secs(20));
    let watch = Proc::spawn(dmcm().args([
        "watch",
        "--run",
        "w",
        "--seconds",
        "6",
        "--json",
        "--mode",
        "client",
        "--connect",
        &endpoint,
    ]));
    let bus = zenoh_client(&endpoint).await;
    wait_alive(&bus, "dmcm/w/alive/watch/watch").await;
    let _token = bus.declare_alive("dmcm/w/alive/task_stats/stats").await.unwrap();
    let tasks = bus.publisher("dmcm/w/data/load_source/src/task/v1", Qos::TASKS).await.unwrap();
    let cfg = dmcm_actors::load_source::LoadSourceConfig {
        tasks: 50,
        samples: 10,
        input_dim: 45,
        target_dim: 33,
        seed: 0,
        rate_per_s: None,
    };
    for seq in 0..50 {
        let task = dmcm_actors::load_source::synthetic_task(&cfg, seq).unwrap();
        tasks.put(codec::encode(&task, "src", seq, 0).unwrap()).await.unwrap();
    }
    let metrics = bus.publisher("dmcm/w/metrics/task_stats/stats/metrics/v1", Qos::CONTROL).await.unwrap();
    for step in 1..=3u64 {
        let m = Metrics { step, values: [("loss".to_string(), 1.0 / (1 << step) as f64)].into_iter().collect() };
        metrics.put(codec::encode(&m, "stats", step - 1, 0).unwrap()).await.unwrap();
    }
    metrics.put(b"not an envelope".to_vec()).await.unwrap();
    let view = json(&watch.finish(Duration::from_secs(30)));
    bus.close().await.unwrap();

    assert_eq!(view["up"], serde_json::json!(["task_stats/stats"]), "{view}");
    assert_eq!(view["streams"]["data/load_source/src/task"]["messages"], 50, "{view}");
    assert_eq!(view["streams"]["metrics/task_stats/stats/metrics"]["messages"], 4);
    assert_eq!(view["metrics"]["stats"]["step"], 3);
    assert_eq!(view["metrics"]["stats"]["values"]["loss"], 0.125);
    assert_eq!(view["undecodable"], 1);
}
