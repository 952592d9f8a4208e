//! A recording replayed through the bus reproduces the same message bytes, on the same
//! keys, in the same order.

use dmcm::{run_in_process, Topology};
use dmcm_common::bus::{replay, Bus, InProcessBus, Pace, Qos, Received, Recorded, Recorder, SharedBus};
use std::collections::BTreeMap;
use std::sync::Arc;

const TOPOLOGY: &str = r#"
run = "rec"
[[actor]]
name = "source"
[actor.sine_source]
tasks = 200
seed = 3
[[actor]]
name = "load"
[actor.load_source]
tasks = 10
samples = 100
[[actor]]
name = "stats"
inputs = ["source.task", "load.task"]
[actor.task_stats]
metrics_every = 20
"#;

/// Collects everything under `dmcm/rec/**` until it has been quiet for half a second.
async fn capture(bus: &dyn Bus) -> tokio::task::JoinHandle<Vec<Received>> {
    let mut sub = bus.subscribe("dmcm/rec/**", Qos::Reliable { depth: 1024 }).await.unwrap();
    tokio::spawn(async move {
        let mut seen = Vec::new();
        while let Ok(Some(m)) = tokio::time::timeout(std::time::Duration::from_millis(500), sub.recv()).await {
            seen.push(m);
        }
        seen
    })
}

fn by_key(msgs: &[Received]) -> BTreeMap<&str, Vec<&[u8]>> {
    let mut m: BTreeMap<&str, Vec<&[u8]>> = BTreeMap::new();
    for r in msgs {
        m.entry(r.key.as_str()).or_default().push(&r.payload);
    }
    m
}

#[tokio::test]
async fn replay_reproduces_the_recorded_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rec.mcap");
    let topology = Topology::parse(std::path::Path::new("rec.toml"), TOPOLOGY).unwrap();

    let base = InProcessBus::new();
    let live = capture(&base).await;
    let recorder = Recorder::create(&path).unwrap();
    let bus: SharedBus = Arc::new(Recorded::new(Arc::new(base), recorder.tap()));
    run_in_process(&topology, bus).await.unwrap();
    let stats = recorder.finish().unwrap();
    let live = live.await.unwrap();
    assert_eq!(stats.messages as usize, live.len());
    assert!(live.len() > 210, "{}", live.len());

    let fresh = InProcessBus::new();
    let replayed = capture(&fresh).await;
    let r = replay(&path, &fresh, Pace::AsFastAsPossible).await.unwrap();
    let replayed = replayed.await.unwrap();
    assert_eq!(r.messages as usize, live.len());
    // Per key the order is the publisher's (across keys, concurrent publishers interleave
    // differently on every run, so that order is not part of the contract).
    assert_eq!(by_key(&replayed), by_key(&live));

    let inspection = dmcm_common::bus::inspect(&path).unwrap();
    assert_eq!(inspection.truncated, None);
    let task = inspection.channels.iter().find(|c| c.topic == "dmcm/rec/data/sine_source/source/task/v1").unwrap();
    assert_eq!((task.schema.as_str(), task.messages), ("dmcm.Task@1", 200));
}

/// A recording's metrics, control and result messages also read as JSON, against the
/// JSON Schema their channel names, and say the same as the msgpack originals.
#[tokio::test]
async fn a_recordings_metrics_and_control_read_as_json_with_their_schema() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rec.mcap");
    let topology = Topology::parse(std::path::Path::new("rec.toml"), TOPOLOGY).unwrap();
    let recorder = Recorder::create(&path).unwrap();
    let bus: SharedBus = Arc::new(Recorded::new(Arc::new(InProcessBus::new()), recorder.tap()));
    run_in_process(&topology, bus).await.unwrap();
    let stats = recorder.finish().unwrap();

    let bytes = std::fs::read(&path).unwrap();
    let (mut originals, mut copies) = (BTreeMap::new(), BTreeMap::new());
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let topic = msg.channel.topic.clone();
        match msg.channel.message_encoding.as_str() {
            "msgpack" => {
                let env = dmcm_common::codec::open(&msg.data).unwrap();
                if env.schema == "dmcm.Metrics" {
                    let m: dmcm_common::schema::Metrics = env.decode().unwrap();
                    originals.entry(topic).or_insert_with(Vec::new).push((m.step, m.values));
                }
            }
            "json" => {
                let schema = msg.channel.schema.as_ref().unwrap();
                assert_eq!(schema.encoding, "jsonschema");
                let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                let value: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
                // Every property the schema names is there.
                for key in schema["properties"].as_object().unwrap().keys() {
                    assert!(value.get(key).is_some(), "{topic}: no `{key}` in {value}");
                }
                if schema["title"] == "dmcm.Metrics" {
                    let values: BTreeMap<String, f64> = serde_json::from_value(value["values"].clone()).unwrap();
                    let original = topic.strip_suffix("/json").unwrap().to_string();
                    copies.entry(original).or_insert_with(Vec::new).push((value["step"].as_u64().unwrap(), values));
                }
            }
            other => panic!("{topic}: unexpected encoding {other}"),
        }
    }
    assert!(!originals.is_empty(), "the run published metrics");
    assert_eq!(copies, originals, "the JSON copies say what the msgpack originals say");
    assert!(stats.json_copies as usize > originals.values().map(Vec::len).sum::<usize>(), "control and results too");
}
