//! Publishes sine regression tasks y = A sin(x + phi) in a factor-ordered sequence:
//! task i redraws one factor (amplitude for even i, phase for odd i) and keeps the
//! other, as the meta-learner's chains need.

use crate::rng;
use dmcm_common::actor::{Actor, ActorError, Ctx, Flow, Output, OutputSpec, Outputs};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{factors::Factor, F32Array, FactorLabels, Task};
use dmcm_common::topics::Plane;
use rand::Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SineSourceConfig {
    /// How many tasks to publish.
    pub tasks: u64,
    /// Samples per task.
    #[serde(default = "default_points")]
    pub points: usize,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_amplitude")]
    pub amplitude: [f64; 2],
    #[serde(default = "default_phase")]
    pub phase: [f64; 2],
}

fn default_points() -> usize {
    10
}
fn default_amplitude() -> [f64; 2] {
    [0.1, 5.0]
}
fn default_phase() -> [f64; 2] {
    [0.0, std::f64::consts::PI]
}

/// Progress, carried over a restart so nothing is published twice.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Progress {
    next: u64,
    amplitude: f64,
    phase: f64,
}

pub struct SineSource {
    cfg: SineSourceConfig,
    progress: Progress,
}

pub const TASKS: Output<Task> = Output::new("task", Plane::Data, Qos::TASKS);

impl SineSource {
    fn draw(range: [f64; 2], rng: &mut impl Rng) -> f64 {
        rng.random_range(range[0]..=range[1])
    }

    /// Task `i`, given the factor values of task `i - 1` (in `self.progress`).
    fn task(&mut self, i: u64) -> Result<Task, ActorError> {
        let mut rng = rng::for_item(self.cfg.seed, i);
        if i == 0 {
            self.progress.amplitude = Self::draw(self.cfg.amplitude, &mut rng);
            self.progress.phase = Self::draw(self.cfg.phase, &mut rng);
        } else if i.is_multiple_of(2) {
            self.progress.amplitude = Self::draw(self.cfg.amplitude, &mut rng);
        } else {
            self.progress.phase = Self::draw(self.cfg.phase, &mut rng);
        }
        let (a, p) = (self.progress.amplitude, self.progress.phase);
        let xs: Vec<f32> = (0..self.cfg.points).map(|_| rng.random_range(-5.0f32..=5.0)).collect();
        let ys: Vec<f32> = xs.iter().map(|&x| (a * (x as f64 + p).sin()) as f32).collect();
        let n = self.cfg.points as u32;
        let err = |e: dmcm_common::schema::array::ShapeError| ActorError::Failed(e.to_string());
        Ok(Task {
            task_id: format!("sine-{}-{i}", self.cfg.seed),
            factors: FactorLabels {
                factors: vec![
                    Factor { name: "amplitude".into(), value_id: format!("{a:.6}"), values: vec![a] },
                    Factor { name: "phase".into(), value_id: format!("{p:.6}"), values: vec![p] },
                ],
            },
            inputs: F32Array::new(vec![n, 1], &xs).map_err(err)?,
            targets: F32Array::new(vec![n, 1], &ys).map_err(err)?,
            rollout: None,
            commands: vec![],
        })
    }
}

impl Actor for SineSource {
    type State = Progress;
    type Config = SineSourceConfig;
    const KIND: &'static str = "sine_source";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![TASKS.spec()]
    }

    fn new(cfg: &Self::Config, _ctx: &Ctx) -> Result<Self, ActorError> {
        if cfg.points == 0 || cfg.amplitude[0] > cfg.amplitude[1] || cfg.phase[0] > cfg.phase[1] {
            return Err(ActorError::Config(format!("sine_source: empty points or range in {cfg:?}")));
        }
        Ok(Self { cfg: cfg.clone(), progress: Progress { next: 0, amplitude: 0.0, phase: 0.0 } })
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if self.progress.next >= self.cfg.tasks {
            return Ok(Flow::Done);
        }
        let task = self.task(self.progress.next)?;
        out.send(&TASKS, &task).await?;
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

    fn source() -> SineSource {
        let cfg =
            SineSourceConfig { tasks: 4, points: 5, seed: 3, amplitude: default_amplitude(), phase: default_phase() };
        let ctx =
            Ctx { run: "r".into(), kind: "sine_source", id: "s".into(), incarnation: 0, faults: Default::default() };
        SineSource::new(&cfg, &ctx).unwrap()
    }

    #[test]
    fn consecutive_tasks_differ_in_one_factor() {
        let mut s = source();
        let tasks: Vec<Task> = (0..4).map(|i| s.task(i).unwrap()).collect();
        for (i, pair) in tasks.windows(2).enumerate() {
            // task i+1 redraws the amplitude when i+1 is even, the phase when odd
            let same: Vec<bool> = pair[0]
                .factors
                .factors
                .iter()
                .zip(&pair[1].factors.factors)
                .map(|(a, b)| a.values == b.values)
                .collect();
            let expected = if (i + 1) % 2 == 0 { vec![false, true] } else { vec![true, false] };
            assert_eq!(same, expected);
        }
    }

    #[test]
    fn targets_are_the_sine_of_the_inputs() {
        let t = source().task(0).unwrap();
        let a = t.factors.get("amplitude").unwrap().values[0];
        let p = t.factors.get("phase").unwrap().values[0];
        for (x, y) in t.inputs.to_vec().iter().zip(t.targets.to_vec()) {
            assert!(((a * (*x as f64 + p).sin()) as f32 - y).abs() < 1e-5);
        }
    }
}
