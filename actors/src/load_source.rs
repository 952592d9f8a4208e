//! Publishes synthetic tasks of a chosen shape (by default a Go1 rollout's 2000 samples of
//! 45 inputs and 33 targets) as fast as the bus takes them: the load for transport tests
//! and `dmcm bench bus`. The values are a cheap deterministic function of (seed, task, i)
//! so a receiver's checksum proves the bytes arrived intact.

use dmcm_common::actor::{Actor, ActorError, Ctx, Flow, Output, OutputSpec, Outputs};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{factors::Factor, F32Array, FactorLabels, Task};
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LoadSourceConfig {
    pub tasks: u64,
    #[serde(default = "default_samples")]
    pub samples: u32,
    #[serde(default = "default_input_dim")]
    pub input_dim: u32,
    #[serde(default = "default_target_dim")]
    pub target_dim: u32,
    #[serde(default)]
    pub seed: u64,
}

fn default_samples() -> u32 {
    2000
}
fn default_input_dim() -> u32 {
    45
}
fn default_target_dim() -> u32 {
    33
}

pub const TASKS: Output<Task> = Output::new("task", Plane::Data, Qos::TASKS);

/// xorshift64*: fast and good enough to make every task's bytes distinct.
fn fill(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            ((s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f32) / (1u64 << 24) as f32 - 0.5
        })
        .collect()
}

/// Task `i` of a load source: a pure function of the config and `i`.
pub fn synthetic_task(cfg: &LoadSourceConfig, i: u64) -> Result<Task, ActorError> {
    let (n, di, dt) = (cfg.samples, cfg.input_dim, cfg.target_dim);
    let err = |e: dmcm_common::schema::array::ShapeError| ActorError::Failed(e.to_string());
    let base = cfg.seed.wrapping_mul(1_000_003).wrapping_add(i);
    Ok(Task {
        task_id: format!("load-{}-{i}", cfg.seed),
        factors: FactorLabels {
            factors: vec![
                Factor { name: "terrain".into(), value_id: format!("t{}", i % 44), values: vec![(i % 44) as f64] },
                Factor { name: "robot".into(), value_id: format!("p{}", i / 44), values: vec![(i / 44) as f64] },
            ],
        },
        inputs: F32Array::new(vec![n, di], &fill(2 * base, (n * di) as usize)).map_err(err)?,
        targets: F32Array::new(vec![n, dt], &fill(2 * base + 1, (n * dt) as usize)).map_err(err)?,
        rollout: None,
        commands: vec![],
    })
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Progress {
    next: u64,
}

pub struct LoadSource {
    cfg: LoadSourceConfig,
    progress: Progress,
}

impl Actor for LoadSource {
    type State = Progress;
    type Config = LoadSourceConfig;
    const KIND: &'static str = "load_source";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![TASKS.spec()]
    }

    fn new(cfg: &Self::Config, _ctx: &Ctx) -> Result<Self, ActorError> {
        Ok(Self { cfg: cfg.clone(), progress: Progress { next: 0 } })
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if self.progress.next >= self.cfg.tasks {
            return Ok(Flow::Done);
        }
        out.send(&TASKS, &synthetic_task(&self.cfg, self.progress.next)?).await?;
        self.progress.next += 1;
        Ok(Flow::More)
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        Ok(serde_json::json!({ "published": self.progress.next }))
    }

    fn snapshot(&mut self) -> Option<Progress> {
        Some(self.progress.clone())
    }

    fn restore(&mut self, state: Progress) -> Result<(), ActorError> {
        self.progress = state;
        Ok(())
    }
}
