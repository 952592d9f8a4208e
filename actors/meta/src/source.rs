//! Where the meta-learner's tasks come from: generative sine tasks, or collected tasks
//! arriving on the actor's inputs (collectors live, or a `dataset_source` playing a
//! recording: one road for both).

use crate::{MetaError, Region, SineConfig, SineFamily, SineSampler, TaskSampler};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

/// Where tasks come from.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum SourceConfig {
    /// Generative sine tasks, in process.
    Sine(SineSourceConfig),
    /// Collected tasks arriving on the actor's inputs: training starts once they form a
    /// full grid (or once the inputs have ended), and the pool grows as more arrive.
    Inputs(InputsSourceConfig),
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InputsSourceConfig {
    /// Samples per task drawn for the inner loop, and as many others for the meta-loss.
    pub points: usize,
    /// Wait for at least this many tasks before training (besides a full grid).
    #[serde(default)]
    pub min_tasks: usize,
    /// When training starts.
    #[serde(default)]
    pub start: Start,
    /// Tasks from this upstream actor (e.g. a `dataset_source` of the evaluation grid)
    /// are the final evaluation's, normalised like the training pool; without it the
    /// pool as it is at the end is evaluated on fresh points.
    #[serde(default)]
    pub eval_from: Option<String>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Start {
    /// As soon as the arrived tasks form a full grid (collectors publishing live).
    #[default]
    FullGrid,
    /// Once every input has ended: all of a recorded dataset, as one pool.
    InputsEnded,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SineSourceConfig {
    pub family: SineFamily,
    /// Points per task, for the inner loop and again for the meta-loss.
    pub shots: usize,
    /// Probability of a wrong task label.
    #[serde(default)]
    pub mislabel: f64,
    /// How a wrong label reaches training: `steer` (default) or `data` (`MislabelReading`).
    #[serde(default)]
    pub mislabel_reading: crate::sampler::MislabelReading,
    /// Train on part of the factor space only (OOD experiments).
    #[serde(default)]
    pub region: Option<RegionConfig>,
}

/// The paper's two OOD splits, drawn from `seed`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum RegionConfig {
    /// A `grid` x `grid` split of (A, P) with `excluded` random cells left out.
    ExcludeCells { grid: usize, excluded: usize, seed: u64 },
    /// Each factor in `intervals` parts of which `used` random ones are kept.
    PerFactor { intervals: usize, used: usize, seed: u64 },
}

impl SineSourceConfig {
    pub fn sine(&self) -> SineConfig {
        SineConfig {
            family: self.family,
            shots: self.shots,
            mislabel: self.mislabel,
            mislabel_reading: self.mislabel_reading,
        }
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

pub fn sine_sampler(src: &SineSourceConfig) -> Result<Box<dyn TaskSampler>, MetaError> {
    let factors = src.family.names().len();
    if let Some(RegionConfig::ExcludeCells { .. }) = &src.region {
        if factors != 2 {
            return Err(MetaError::Config(format!("exclude_cells splits two factors; {:?} has {factors}", src.family)));
        }
    }
    let region = src.region.as_ref().map(|r| r.region(factors));
    Ok(Box::new(SineSampler::new(src.sine(), region)))
}
