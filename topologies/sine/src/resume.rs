//! A training's state on disk (`--resume`), so that a sweep longer than a session goes on
//! where it stopped when the same command runs again, on this machine or on a fresh clone
//! that carries the file. Every draw is seeded by the meta-step (`Learner::step_rng`) and
//! the checkpoint holds weights, Adam state and step, so a resumed training is the one
//! that was not stopped. A finished training keeps its state: running the command again
//! skips it.

use anyhow::{bail, Context, Result};
use dmcm_meta::eval::{EvalSet, Summary};
use dmcm_meta::{Learner, MetaConfig};
use dmcm_schema::ModelCheckpoint;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What a training has done so far, and what it was asked to do.
#[derive(Serialize, Deserialize)]
pub struct TrainingState {
    pub what: String,
    pub labels: Vec<String>,
    pub steps: u64,
    pub eval_every: u64,
    /// The evaluation set's factors: a resumed curve must be measured on the same tasks.
    pub eval_factors: Vec<Vec<f64>>,
    pub curve_steps: Vec<u64>,
    /// `[run][evaluation]`
    pub evals: Vec<Vec<Summary>>,
    pub seconds: f64,
    pub diverged: Option<u64>,
    pub checkpoint: ModelCheckpoint,
}

/// What a training asks for, to check a saved state against.
pub struct Asked<'a> {
    pub cfg: &'a MetaConfig,
    pub what: &'a str,
    pub labels: &'a [String],
    pub factor_names: &'a [String],
    pub steps: u64,
    pub eval_every: u64,
    pub eval: &'a EvalSet,
}

/// `what` as a file name: lower-case letters and digits joined by `_`.
pub fn slug(what: &str) -> String {
    what.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' })
        .collect::<String>()
        .split('_')
        .filter(|s| !s.is_empty())
        .collect::<Vec<_>>()
        .join("_")
}

/// The state file of the training named `what` under `dir`.
pub fn state_path(dir: &Path, what: &str) -> PathBuf {
    dir.join(format!("{}.state", slug(what)))
}

/// The saved learner and state at `path`, if there is one; a state written by another
/// training is refused (naming what differs) rather than overwritten.
pub fn load(path: &Path, asked: &Asked) -> Result<Option<(Learner, TrainingState)>> {
    if !path.exists() {
        return Ok(None);
    }
    let bytes = std::fs::read(path).with_context(|| format!("reading training state {}", path.display()))?;
    let state: TrainingState = rmp_serde::from_slice(&bytes)
        .with_context(|| format!("training state {} does not decode (remove it to start over)", path.display()))?;
    let differs = |what: &str| {
        anyhow::anyhow!(
            "training state {} was written by another training ({what} differs); remove it to start over",
            path.display()
        )
    };
    if state.what != asked.what {
        return Err(differs("its name"));
    }
    if state.labels != asked.labels {
        return Err(differs("the runs"));
    }
    if (state.steps, state.eval_every) != (asked.steps, asked.eval_every) {
        return Err(differs("the number of meta-steps or the evaluation interval"));
    }
    if state.eval_factors != asked.eval.factors {
        return Err(differs("the evaluation set"));
    }
    if state.evals.len() != state.labels.len() || state.evals.iter().any(|e| e.len() != state.curve_steps.len()) {
        bail!("training state {} is inconsistent (curve lengths); remove it to start over", path.display());
    }
    let (learner, names) = Learner::from_checkpoint(&state.checkpoint)
        .with_context(|| format!("training state {}: the model", path.display()))?;
    if learner.cfg != *asked.cfg {
        return Err(differs("the model's settings"));
    }
    if names != asked.factor_names || learner.runs != asked.labels.len() {
        return Err(differs("the task factors or the number of runs"));
    }
    Ok(Some((learner, state)))
}

/// Writes next to the target and renames: a kill never leaves half a state.
pub fn save(path: &Path, state: &TrainingState) -> Result<()> {
    let bytes = rmp_serde::to_vec_named(state).context("encoding the training state")?;
    dmcm_schema::replace_file(path, &bytes).with_context(|| format!("writing training state {}", path.display()))
}
