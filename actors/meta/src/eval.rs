//! The paper's evaluation: a fixed set of sine tasks (fixed seed), K-shot adaptation
//! points, 100 test points on a grid over [-5, 5], mean MSE with a 95 % interval; and the
//! source tasks of zero-shot recombination.

use super::learner::{pack, MetaError, PackedTasks};
use super::sampler::{SineFamily, TaskData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Kind;

pub const EVAL_TASKS: usize = 500;
pub const EVAL_SEED: u64 = 20_250_500;
pub const TEST_POINTS: usize = 100;

/// Mean with a normal-approximation 95 % confidence half-width.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub mean: f64,
    pub ci95: f64,
    pub n: usize,
}

pub fn summarize(v: &[f64]) -> Summary {
    let n = v.len();
    if n == 0 {
        return Summary { mean: f64::NAN, ci95: f64::NAN, n };
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    let var = if n > 1 { v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
    Summary { mean, ci95: 1.96 * (var / n as f64).sqrt(), n }
}

/// Evaluation tasks: their factors, adaptation points and grid test points.
pub struct EvalSet {
    pub family: SineFamily,
    pub factors: Vec<Vec<f64>>,
    pub train: PackedTasks,
    pub test: PackedTasks,
}

/// Factor values drawn uniformly over the full training ranges; with `min_amplitude`,
/// redrawn until the amplitude is at least that.
pub fn draw_factors(family: SineFamily, min_amplitude: Option<f64>, rng: &mut ChaCha8Rng) -> Vec<f64> {
    loop {
        let f: Vec<f64> = family.ranges().iter().map(|&(lo, hi)| rng.random_range(lo..hi)).collect();
        if min_amplitude.is_none_or(|a| family.amplitude(&f) >= a) {
            return f;
        }
    }
}

fn pack_one(data: &[TaskData], kind: Kind) -> Result<PackedTasks, MetaError> {
    pack(&[data.iter().collect()], (1, 1), kind)
}

/// Tasks with the given factors: `shots` random adaptation points each, grid test points.
pub fn eval_set_from(
    family: SineFamily,
    factors: Vec<Vec<f64>>,
    shots: usize,
    seed: u64,
    kind: Kind,
) -> Result<EvalSet, MetaError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED);
    let train: Vec<TaskData> = factors.iter().map(|f| family.random_points(f, shots, &mut rng)).collect();
    let test: Vec<TaskData> = factors.iter().map(|f| family.grid_points(f, TEST_POINTS)).collect();
    Ok(EvalSet { family, train: pack_one(&train, kind)?, test: pack_one(&test, kind)?, factors })
}

/// The fixed evaluation set: `tasks` tasks from `seed`.
pub fn eval_set(
    family: SineFamily,
    shots: usize,
    tasks: usize,
    seed: u64,
    min_amplitude: Option<f64>,
) -> Result<EvalSet, MetaError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let factors = (0..tasks).map(|_| draw_factors(family, min_amplitude, &mut rng)).collect();
    eval_set_from(family, factors, shots, seed, Kind::Float)
}

/// For each context group, tasks that keep that group's factors from each target and
/// redraw all the others: what zero-shot recombination adapts on instead of the target.
pub fn zero_shot_sources(
    target: &EvalSet,
    groups: &[Vec<usize>],
    shots: usize,
    seed: u64,
    min_amplitude: Option<f64>,
) -> Result<Vec<EvalSet>, MetaError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x2E50);
    groups
        .iter()
        .enumerate()
        .map(|(j, g)| {
            let factors = target
                .factors
                .iter()
                .map(|t| loop {
                    let mut f = draw_factors(target.family, None, &mut rng);
                    for &i in g {
                        f[i] = t[i];
                    }
                    if min_amplitude.is_none_or(|a| target.family.amplitude(&f) >= a) {
                        break f;
                    }
                })
                .collect();
            eval_set_from(target.family, factors, shots, seed.wrapping_add(j as u64 + 1), Kind::Float)
        })
        .collect()
}
