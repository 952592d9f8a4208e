//! Where the meta-learner's tasks come from: generative sine tasks, a recorded dataset
//! of collected tasks, or tasks arriving on the actor's inputs.

use crate::meta::{Normalizer, Region, SineConfig, SineFamily, SineSampler, TaskPool, TaskSampler};
use dmcm_common::actor::ActorError;
use dmcm_common::bus::read_tasks;
use rand::SeedableRng;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Where tasks come from.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum SourceConfig {
    /// Generative sine tasks, in process.
    Sine(SineSourceConfig),
    /// A pool of collected tasks (a `dmcm collect` dataset, e.g. Go1 rollouts).
    Pool(PoolSourceConfig),
    /// Tasks arriving on the actor's inputs (collectors publishing live): training
    /// starts once they form a full grid, and the pool grows as more arrive.
    Inputs(InputsSourceConfig),
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputsSourceConfig {
    /// Samples per task drawn for the inner loop, and as many others for the meta-loss.
    pub points: usize,
    /// Wait for at least this many tasks before training (besides a full grid).
    #[serde(default)]
    pub min_tasks: usize,
    /// Evaluate on this collection instead of the pool as it is at the end.
    #[serde(default)]
    pub eval_dataset: Option<PathBuf>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoolSourceConfig {
    /// The MCAP file `dmcm collect` wrote; it must hold a full grid of factor values.
    pub dataset: PathBuf,
    /// Samples per task drawn for the inner loop, and as many others for the meta-loss
    /// (the paper: 700).
    pub points: usize,
    /// Evaluate on this other collection (normalised like the training pool) instead of
    /// fresh points of the training tasks.
    #[serde(default)]
    pub eval_dataset: Option<PathBuf>,
}

/// The pool of the dataset at `path`, normalised with `norm` (`None`: its own statistics).
pub fn load_pool(path: &Path, points: usize, norm: Option<Normalizer>) -> Result<TaskPool, ActorError> {
    let tasks = read_tasks(path).map_err(|e| ActorError::Config(e.to_string()))?;
    TaskPool::new(tasks.into_iter().map(|(_, t)| t).collect(), points, norm)
        .map_err(|e| ActorError::Config(format!("{}: {e}", path.display())))
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SineSourceConfig {
    pub family: SineFamily,
    /// Points per task, for the inner loop and again for the meta-loss.
    pub shots: usize,
    /// Probability of a wrong task label.
    #[serde(default)]
    pub mislabel: f64,
    /// Train on part of the factor space only (OOD experiments).
    #[serde(default)]
    pub region: Option<RegionConfig>,
}

/// The paper's two OOD splits, drawn from `seed`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum RegionConfig {
    /// A `grid` x `grid` split of (A, P) with `excluded` random cells left out.
    ExcludeCells { grid: usize, excluded: usize, seed: u64 },
    /// Each factor in `intervals` parts of which `used` random ones are kept.
    PerFactor { intervals: usize, used: usize, seed: u64 },
}

impl SineSourceConfig {
    pub fn sine(&self) -> SineConfig {
        SineConfig { family: self.family, shots: self.shots, mislabel: self.mislabel }
    }
}

impl RegionConfig {
    pub fn region(&self, factors: usize) -> Region {
        match *self {
            RegionConfig::ExcludeCells { grid, excluded, seed } => {
                Region::exclude_cells(grid, excluded, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed))
            }
            RegionConfig::PerFactor { intervals, used, seed } => {
                Region::per_factor(factors, intervals, used, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed))
            }
        }
    }
}

pub(super) fn sine_sampler(src: &SineSourceConfig) -> Result<Box<dyn TaskSampler>, ActorError> {
    let factors = src.family.names().len();
    if let Some(RegionConfig::ExcludeCells { .. }) = &src.region {
        if factors != 2 {
            return Err(ActorError::Config(format!(
                "exclude_cells splits two factors; {:?} has {factors}",
                src.family
            )));
        }
    }
    let region = src.region.as_ref().map(|r| r.region(factors));
    Ok(Box::new(SineSampler::new(src.sine(), region)))
}
