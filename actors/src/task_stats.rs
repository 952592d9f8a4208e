//! Reduces a stream of tasks to per-sender statistics: task and sample counts, the mean
//! of the targets, a checksum of every byte of every array, and how many tasks each
//! factor value had. Order-independent across senders, so a run gives the same summary
//! in one process and across machines.

use dmcm_common::actor::{run_blocking, Actor, ActorError, Ctx, Inbound, Input, InputPort, OutputSpec, Outputs};
use dmcm_common::schema::Task;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TaskStatsConfig {
    /// Extra work per task (a sleep on a blocking thread), to make this receiver slower
    /// than its senders in back-pressure tests.
    #[serde(default)]
    pub work_us_per_task: u64,
    /// Publish a metrics sample every this many tasks (0: never).
    #[serde(default = "default_metrics_every")]
    pub metrics_every: u64,
}

fn default_metrics_every() -> u64 {
    100
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SenderStats {
    pub tasks: u64,
    pub samples: u64,
    pub target_sum: f64,
    pub target_count: u64,
    /// Wrapping sum of every array's little-endian u64 words, rotated per task.
    pub checksum: u64,
    pub first_task: String,
    pub last_task: String,
}

/// What the reducer has seen so far (its snapshot).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    senders: BTreeMap<String, SenderStats>,
    /// factor name -> value id -> tasks
    factor_values: BTreeMap<String, BTreeMap<String, u64>>,
    handled: u64,
}

pub struct TaskStats {
    cfg: TaskStatsConfig,
    state: Stats,
}

fn checksum(bytes: &[u8]) -> u64 {
    let mut sum = 0u64;
    let mut words = bytes.chunks_exact(8);
    for w in &mut words {
        sum = sum.wrapping_add(u64::from_le_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]]));
    }
    for (i, b) in words.remainder().iter().enumerate() {
        sum = sum.wrapping_add((*b as u64) << (8 * i));
    }
    sum
}

impl Actor for TaskStats {
    type Config = TaskStatsConfig;
    type State = Stats;
    const KIND: &'static str = "task_stats";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        vec![Input::<Task>::port()]
    }

    fn new(cfg: &Self::Config, _ctx: &Ctx) -> Result<Self, ActorError> {
        Ok(Self { cfg: cfg.clone(), state: Stats::default() })
    }

    async fn handle(&mut self, msg: Inbound<'_>, out: &Outputs) -> Result<(), ActorError> {
        // Decoding checks every array against its shape.
        let task: Task = msg.decode()?;
        let s = self.state.senders.entry(msg.envelope.sender.clone()).or_default();
        s.tasks += 1;
        s.samples += task.inputs.shape().first().copied().unwrap_or(0) as u64;
        s.target_sum += task.targets.to_vec().iter().map(|&v| v as f64).sum::<f64>();
        s.target_count += task.targets.len() as u64;
        let sum = checksum(task.inputs.as_bytes()).wrapping_add(checksum(task.targets.as_bytes()).rotate_left(1));
        s.checksum = s.checksum.rotate_left(7) ^ sum;
        if s.first_task.is_empty() {
            s.first_task = task.task_id.clone();
        }
        s.last_task = task.task_id;
        for f in task.factors.factors {
            *self.state.factor_values.entry(f.name).or_default().entry(f.value_id).or_default() += 1;
        }
        self.state.handled += 1;
        if self.cfg.work_us_per_task > 0 {
            let us = self.cfg.work_us_per_task;
            run_blocking(move || std::thread::sleep(std::time::Duration::from_micros(us))).await?;
        }
        if self.cfg.metrics_every > 0 && self.state.handled.is_multiple_of(self.cfg.metrics_every) {
            out.metrics(self.state.handled, &[("tasks", self.state.handled as f64)]).await?;
        }
        Ok(())
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        let tasks: u64 = self.state.senders.values().map(|s| s.tasks).sum();
        let (sum, count) =
            self.state.senders.values().fold((0.0, 0u64), |(a, n), s| (a + s.target_sum, n + s.target_count));
        let senders: BTreeMap<&String, serde_json::Value> = self
            .state
            .senders
            .iter()
            .map(|(k, s)| {
                (
                    k,
                    serde_json::json!({
                        "tasks": s.tasks, "samples": s.samples, "checksum": format!("{:016x}", s.checksum),
                        "first_task": s.first_task, "last_task": s.last_task,
                    }),
                )
            })
            .collect();
        Ok(serde_json::json!({
            "tasks": tasks,
            "target_mean": if count > 0 { sum / count as f64 } else { 0.0 },
            "senders": senders,
            "factor_values": self.state.factor_values.iter().map(|(k, v)| (k.clone(), v.len())).collect::<BTreeMap<_, _>>(),
        }))
    }

    fn snapshot(&mut self) -> Option<Stats> {
        Some(self.state.clone())
    }

    fn restore(&mut self, state: Stats) -> Result<(), ActorError> {
        self.state = state;
        Ok(())
    }
}
