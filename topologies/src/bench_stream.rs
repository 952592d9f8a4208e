//! `dmcm bench stream`: sine tasks through the stateful `task_stats` reducer in one
//! process, at several stream lengths. The reducer's state grows with every new factor
//! value; with snapshots amortised by size the time per task stays flat as the stream
//! grows (the ratio of the longest run's time per task to the shortest's is printed).

use crate::{run_in_process, Topology};
use dmcm_common::actor::ActorError;
use dmcm_common::bus::{InProcessBus, SharedBus};
use serde::Serialize;
use std::path::Path;
use std::sync::Arc;

#[derive(Clone, Debug, Serialize)]
pub struct StreamRun {
    pub tasks: u64,
    pub seconds: f64,
    pub us_per_task: f64,
    pub snapshots: u64,
    pub largest_snapshot_bytes: u64,
    pub snapshot_ms: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct StreamBench {
    pub runs: Vec<StreamRun>,
    /// Time per task of the longest stream over that of the shortest (1 = linear).
    pub per_task_ratio: f64,
}

const TOPOLOGY: &str = r#"
run = "stream"
[[actor]]
name = "source"
[actor.sine_source]
tasks = TASKS
points = 10
seed = 1
[[actor]]
name = "stats"
inputs = ["source.task"]
[actor.task_stats]
metrics_every = 0
"#;

pub async fn bench_stream(lengths: &[u64]) -> Result<StreamBench, ActorError> {
    let mut runs = Vec::new();
    for &tasks in lengths {
        let text = TOPOLOGY.replace("TASKS", &tasks.to_string());
        let t =
            Topology::parse(Path::new("bench-stream.toml"), &text).map_err(|e| ActorError::Config(e.to_string()))?;
        let bus: SharedBus = Arc::new(InProcessBus::new());
        let report = run_in_process(&t, bus).await?;
        let stats = &report.actors["stats"];
        if stats.summary["tasks"].as_u64() != Some(tasks) {
            return Err(ActorError::Failed(format!("the reducer saw {} of {tasks} tasks", stats.summary["tasks"])));
        }
        runs.push(StreamRun {
            tasks,
            seconds: report.seconds,
            us_per_task: report.seconds * 1e6 / tasks as f64,
            snapshots: stats.snapshots.taken,
            largest_snapshot_bytes: stats.snapshots.largest_bytes,
            snapshot_ms: stats.snapshots.total_ms,
        });
    }
    let per_task_ratio = match (runs.first(), runs.last()) {
        (Some(a), Some(b)) if a.us_per_task > 0.0 => b.us_per_task / a.us_per_task,
        _ => f64::NAN,
    };
    Ok(StreamBench { runs, per_task_ratio })
}
