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
    /// Tasks per second, paced as a collector's simulation paces them (unset: as fast
    /// as the bus takes them).
    #[serde(default)]
    pub rate_per_s: Option<f64>,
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

/// A pace must be a positive, finite number of tasks per second.
fn check_rate(cfg: &LoadSourceConfig) -> Result<(), ActorError> {
    match cfg.rate_per_s {
        Some(r) if !(r.is_finite() && r > 0.0) => {
            Err(ActorError::Config(format!("load_source rate_per_s must be a positive number, not {r}")))
        }
        _ => Ok(()),
    }
}

pub struct LoadSource {
    cfg: LoadSourceConfig,
    progress: Progress,
    /// When pacing began, and the task it began at (a restart paces from where it is).
    paced_from: Option<(tokio::time::Instant, u64)>,
}

impl Actor for LoadSource {
    type State = Progress;
    type Config = LoadSourceConfig;
    const KIND: &'static str = "load_source";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![TASKS.spec()]
    }

    fn new(cfg: &Self::Config, _ctx: &Ctx) -> Result<Self, ActorError> {
        check_rate(cfg)?;
        Ok(Self { cfg: cfg.clone(), progress: Progress { next: 0 }, paced_from: None })
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if self.progress.next >= self.cfg.tasks {
            return Ok(Flow::Done);
        }
        if let Some(rate) = self.cfg.rate_per_s {
            let (t0, i0) = *self.paced_from.get_or_insert((tokio::time::Instant::now(), self.progress.next));
            let due = t0 + std::time::Duration::from_secs_f64((self.progress.next - i0) as f64 / rate);
            tokio::time::sleep_until(due).await;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pace_that_is_not_a_positive_number_is_refused_by_name() {
        let cfg =
            |rate_per_s| LoadSourceConfig { tasks: 1, samples: 1, input_dim: 1, target_dim: 1, seed: 0, rate_per_s };
        assert!(check_rate(&cfg(None)).is_ok());
        assert!(check_rate(&cfg(Some(300.0))).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = check_rate(&cfg(Some(bad))).unwrap_err().to_string();
            assert!(e.contains("rate_per_s"), "{e}");
        }
    }
}
