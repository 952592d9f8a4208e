//! A task: the samples of one combination of factor values.

use super::{F32Array, F32View, FactorLabels, Message};
use serde::{Deserialize, Serialize};

/// Inputs and targets of one task (a sine function, or one Go1 rollout), with its labels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Task {
    /// Stable id: the same task always gets the same id, so duplicates are detectable.
    pub task_id: String,
    pub factors: FactorLabels,
    /// `[samples, input_dim]`
    pub inputs: F32Array,
    /// `[samples, target_dim]`
    pub targets: F32Array,
    /// How the rollout behind a collected task went (none for generated tasks).
    #[serde(default)]
    pub rollout: Option<RolloutStats>,
    /// The velocity commands the rollout followed, each from its control step on (empty:
    /// not a rollout, or recorded before commands were).
    #[serde(default)]
    pub commands: Vec<CommandSpan>,
}

/// A velocity command and the control step from which it held.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CommandSpan {
    pub from_step: u64,
    /// Forward, sideways (m/s), yaw rate (rad/s).
    pub vx: f32,
    pub vy: f32,
    pub yaw_rate: f32,
}

/// A `Task` read in place from a received message: the arrays stay in the message's
/// bytes until a consumer copies them where they belong (a task store).
#[derive(Debug, Deserialize)]
pub struct TaskView<'a> {
    pub task_id: String,
    pub factors: FactorLabels,
    #[serde(borrow)]
    pub inputs: F32View<'a>,
    #[serde(borrow)]
    pub targets: F32View<'a>,
}

/// What happened in a simulated rollout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RolloutStats {
    pub control_steps: u64,
    /// Transitions kept (a fall's reset is not one).
    pub samples: u64,
    pub falls: u64,
    /// Forward progress summed over the episodes (m), each along its start heading.
    pub distance_m: f64,
    /// Longest forward progress of one episode (m).
    pub best_episode_m: f64,
    /// Wall time of the simulation (s).
    pub sim_wall_s: f64,
}

impl Message for Task {
    const SCHEMA: &'static str = "dmcm.Task";
    const VERSION: u16 = 1;

    fn size_hint(&self) -> usize {
        self.inputs.as_bytes().len() + self.targets.as_bytes().len() + 512 + 64 * self.factors.factors.len()
    }
}
