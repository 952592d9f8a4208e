//! A PPO learner's training state on disk (`state_path`), written after every metrics
//! window and read back with `resume = true`: the PPO state (weights, Adam moments,
//! learning rate, iteration, generator, episodes in progress), every world's state
//! (MuJoCo, PD delay line, cell and curriculum level, command, contexts, generator), the
//! best policy so far and the wall time spent. A resumed training repeats the
//! iterations the stopped one would have run.

use crate::ppo::state::NamedTensor;
use crate::ppo::{EnvState, IterationStats, PpoState};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error("{path}: not a PPO training state ({why})")]
    Format { path: String, why: String },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestState {
    pub iteration: u64,
    pub episode_return: f64,
    pub variables: Vec<NamedTensor>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnerState {
    pub ppo: PpoState,
    /// The learner's own worlds (none when rollout workers step them).
    pub env: Option<EnvState>,
    pub best: Option<BestState>,
    pub first: Option<IterationStats>,
    pub last: Option<IterationStats>,
    /// Wall time of the training so far (s), for the curve.
    pub wall_s: f64,
}

/// Writes `state` to `path` through a temporary file and a rename, so that a stop while
/// writing leaves the previous state whole.
pub fn save(path: &Path, state: &LearnerState) -> Result<(), ResumeError> {
    let io = |e: std::io::Error| ResumeError::Io { path: path.display().to_string(), why: e.to_string() };
    let bytes = rmp_serde::to_vec_named(state)
        .map_err(|e| ResumeError::Format { path: path.display().to_string(), why: e.to_string() })?;
    dmcm_schema::replace_file(path, &bytes).map_err(io)
}

pub fn load(path: &Path) -> Result<LearnerState, ResumeError> {
    let bytes =
        std::fs::read(path).map_err(|e| ResumeError::Io { path: path.display().to_string(), why: e.to_string() })?;
    rmp_serde::from_slice(&bytes)
        .map_err(|e| ResumeError::Format { path: path.display().to_string(), why: e.to_string() })
}
