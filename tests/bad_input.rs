//! A corrupt payload and a wrong schema version are rejected with a clear error, counted,
//! and the receiver keeps running; a topology file with an unknown field fails naming it.

mod support;
use dmcm::Topology;
use dmcm_common::actor::ActorError;
use dmcm_common::bus::{AliveToken, Bus, InProcessBus, Qos};
use dmcm_common::codec::{self, Header};
use dmcm_common::schema::{ActorResult, Control, F32Array, Message, Task};
use dmcm_common::topics;
use std::time::Duration;
use support::*;

const TOPOLOGY: &str = r#"
run = "bad"
[[actor]]
name = "src"
[actor.load_source]
tasks = 10
samples = 4
[[actor]]
name = "stats"
inputs = ["src.task"]
[actor.task_stats]
"#;

/// A task whose arrays are written as they travel, without the checks `F32Array` makes.
#[derive(serde::Serialize)]
struct Forged {
    shape: Vec<u32>,
    #[serde(with = "serde_bytes")]
    bytes: Vec<u8>,
}

#[derive(serde::Serialize)]
struct ForgedTask {
    task_id: String,
    factors: dmcm_common::schema::FactorLabels,
    inputs: Forged,
    targets: Forged,
}

/// Starts the topology's `stats` on `bus` with the test playing `src` (its token up), and
/// returns once stats is subscribed (it declares its token only then: nothing is missed).
async fn start_stats_for_src(
    bus: &InProcessBus,
) -> (tokio::task::JoinHandle<Result<ActorResult, ActorError>>, AliveToken) {
    let topology = Topology::parse(std::path::Path::new("bad.toml"), TOPOLOGY).unwrap();
    let stats = topology.actor("stats").unwrap().clone();
    let b = bus.clone();
    let run = tokio::spawn(async move { stats.kind.run(stats.wiring.clone(), &b).await });
    let alive = bus.declare_alive(&topics::alive_key("bad", "load_source", "src")).await.unwrap();
    while bus.alive(&topics::alive_key("bad", "task_stats", "stats")).await.unwrap().is_empty() {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    (run, alive)
}

#[tokio::test]
async fn corrupt_wrong_version_and_lying_arrays_are_rejected_and_counted() {
    // The test plays `src`: up, then nine good tasks around one corrupt payload and one
    // envelope of a future Task version, then its end of stream.
    let bus = InProcessBus::new();
    let (run, _alive) = start_stats_for_src(&bus).await;
    let key = "dmcm/bad/data/load_source/src/task/v1";
    let publisher = bus.publisher(key, Qos::TASKS).await.unwrap();
    let cfg = dmcm_actors::load_source::LoadSourceConfig {
        tasks: 10,
        samples: 4,
        input_dim: 45,
        target_dim: 33,
        seed: 0,
        rate_per_s: None,
    };
    for seq in 0..10u64 {
        let task = dmcm_actors::load_source::synthetic_task(&cfg, seq).unwrap();
        if seq == 3 {
            publisher.put(b"\xc1 this is not msgpack".to_vec()).await.unwrap();
        }
        if seq == 5 {
            let body = rmp_serde::to_vec_named(&task).unwrap();
            let header = Header {
                wire: codec::WIRE_VERSION,
                schema: Task::SCHEMA.into(),
                version: Task::VERSION + 1,
                sender: "src".into(),
                seq,
                stamp_ns: 0,
            };
            publisher.put(codec::encode_raw(&header, &body).unwrap()).await.unwrap();
            continue;
        }
        if seq == 7 || seq == 8 {
            // A valid envelope around arrays that lie about their size: 10 bytes short of
            // the inputs' shape, then targets of 7 bytes (no whole f32).
            let cut =
                |a: &F32Array, keep: usize| Forged { shape: a.shape().to_vec(), bytes: a.as_bytes()[..keep].to_vec() };
            let inputs = cut(&task.inputs, task.inputs.as_bytes().len() - if seq == 7 { 10 } else { 0 });
            let targets = cut(&task.targets, if seq == 7 { task.targets.as_bytes().len() } else { 7 });
            let forged = ForgedTask { task_id: task.task_id.clone(), factors: task.factors.clone(), inputs, targets };
            let header = Header {
                wire: codec::WIRE_VERSION,
                schema: Task::SCHEMA.into(),
                version: Task::VERSION,
                sender: "src".into(),
                seq,
                stamp_ns: 0,
            };
            let body = rmp_serde::to_vec_named(&forged).unwrap();
            publisher.put(codec::encode_raw(&header, &body).unwrap()).await.unwrap();
            continue;
        }
        publisher.put(codec::encode(&task, "src", seq, 0).unwrap()).await.unwrap();
    }
    let eos = bus.publisher("dmcm/bad/control/load_source/src/eos/v1", Qos::CONTROL).await.unwrap();
    let last_seq = [("task".to_string(), 9u64)].into_iter().collect();
    eos.put(codec::encode(&Control::EndOfStream { last_seq }, "src", 0, 0).unwrap()).await.unwrap();

    let result = tokio::time::timeout(Duration::from_secs(30), run).await.unwrap().unwrap().unwrap();
    assert_eq!(result.rejected, 4, "{result:?}");
    assert_eq!((result.gaps, result.duplicates), (0, 0));
    let summary = &result.summary;
    assert_eq!(summary["tasks"], 7, "the receiver kept going after all four: {summary}");
    assert_eq!(summary["senders"]["src"]["last_task"], "load-0-9");
}

#[test]
fn errors_name_the_problem() {
    let err = codec::open(b"\xc1 junk").unwrap_err().to_string();
    assert!(err.contains("corrupt envelope"), "{err}");
    let task = dmcm_actors::load_source::synthetic_task(
        &dmcm_actors::load_source::LoadSourceConfig {
            tasks: 1,
            samples: 2,
            input_dim: 1,
            target_dim: 1,
            seed: 0,
            rate_per_s: None,
        },
        0,
    )
    .unwrap();
    let body = rmp_serde::to_vec_named(&task).unwrap();
    let header = Header {
        wire: codec::WIRE_VERSION,
        schema: Task::SCHEMA.into(),
        version: 2,
        sender: "c7".into(),
        seq: 4,
        stamp_ns: 0,
    };
    let forged = codec::encode_raw(&header, &body).unwrap();
    let err = codec::open(&forged).unwrap().decode::<Task>().unwrap_err().to_string();
    assert_eq!(err, "schema dmcm.Task version 2 from c7 is not the supported version 1");
}

#[test]
fn topology_with_unknown_field_fails_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "typo.toml", &TOPOLOGY.replace("samples = 4", "samples = 4\nsampels = 5"));
    let out = dmcm().args(["run", path.to_str().unwrap()]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("typo.toml") && err.contains("line 8") && err.contains("unknown field `sampels`"), "{err}");
}

/// A sender announces its end at seq 9 but only seq 0..4 ever arrive (the rest lost on a
/// broken link): the receiver fails saying so, after its tail wait, instead of hanging.
#[tokio::test]
async fn a_tail_that_never_arrives_after_its_end_of_stream_fails_the_receiver() {
    let bus = InProcessBus::new();
    let (run, _alive) = start_stats_for_src(&bus).await;
    let publisher = bus.publisher("dmcm/bad/data/load_source/src/task/v1", Qos::TASKS).await.unwrap();
    let cfg = dmcm_actors::load_source::LoadSourceConfig {
        tasks: 10,
        samples: 4,
        input_dim: 45,
        target_dim: 33,
        seed: 0,
        rate_per_s: None,
    };
    for seq in 0..5u64 {
        let task = dmcm_actors::load_source::synthetic_task(&cfg, seq).unwrap();
        publisher.put(codec::encode(&task, "src", seq, 0).unwrap()).await.unwrap();
    }
    let eos = bus.publisher("dmcm/bad/control/load_source/src/eos/v1", Qos::CONTROL).await.unwrap();
    let last_seq = [("task".to_string(), 9u64)].into_iter().collect();
    eos.put(codec::encode(&Control::EndOfStream { last_seq }, "src", 0, 0).unwrap()).await.unwrap();

    let err = tokio::time::timeout(Duration::from_secs(60), run).await.unwrap().unwrap().unwrap_err().to_string();
    assert!(err.contains("`src` announced its last message on `task` as seq 9, but only up to 4 arrived"), "{err}");
}

#[test]
fn a_state_folder_on_an_actor_with_an_input_that_is_not_retained_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let text = TOPOLOGY.replace(
        "[actor.task_stats]",
        &format!("[actor.restart]\nstate_dir = \"{}\"\n[actor.task_stats]", dir.path().join("s").display()),
    );
    let path = write(dir.path(), "durable.toml", &text);
    let out = dmcm().args(["run", path.to_str().unwrap()]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("state_dir needs every data input retained; `src.task` is not"), "{err}");
    assert!(err.contains("stats"), "the actor is named: {err}");
}

#[test]
fn an_online_scenario_whose_change_lies_outside_the_episode_is_refused_by_name() {
    let out = dmcm().args(["go1", "online", "--change-at", "40", "--seconds", "30"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--change-at must lie inside the episode: 0 < 40 < 30"), "{err}");
}
