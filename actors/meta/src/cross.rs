//! The paper's cross-context check (its Fig. "separation_eval"): a DMCM model's terrain
//! and robot contexts, each adapted on one dataset (a task of the pool: e.g. flat or wavy
//! ground x a robot with +1.5 kg or without), are joined in every combination and
//! predict every dataset. Read as a matrix: a row per target dataset, a column per pair
//! (terrain value the terrain context came from, robot value the robot context came
//! from). Aligned contexts (the target's own terrain and robot values) should give the
//! lowest loss of each row.
//!
//! Each trial adapts every dataset's contexts on its own points (`extract::Rounds`, from
//! a window of the task, as the paper's "20 seconds within the 40") and tests on other
//! points of the same window.

use crate::eval::{summarize, Summary};
use crate::extract::Rounds;
use crate::learner::{Adapted, Learner, MetaError};
use crate::mlp::task_mse;
use crate::pool::TaskPool;
use crate::sampler::{Cell, TaskData, TaskSampler};
use crate::Method;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::{Kind, Tensor};

#[derive(Clone, Debug, Serialize)]
pub struct CrossMatrix {
    /// The pool's datasets (cells), e.g. `flat-1 / mass+1.5kg`.
    pub datasets: Vec<String>,
    /// The columns: `terrain value / robot value` the contexts came from.
    pub pairs: Vec<String>,
    /// `[dataset][pair]`: MSE (normalised units) over trials and the source datasets of
    /// that pair.
    pub loss: Vec<Vec<Summary>>,
    /// Per dataset, the column of its own terrain and robot values.
    pub aligned: Vec<usize>,
}

impl CrossMatrix {
    /// Rows whose aligned pair has the lowest mean loss.
    pub fn aligned_lowest(&self) -> usize {
        self.loss.iter().zip(&self.aligned).filter(|(row, &a)| row.iter().all(|s| s.mean >= row[a].mean)).count()
    }
}

/// Index of the terrain and of the robot context (the contexts whose factors are the
/// pool's first and second factor).
fn context_of(learner: &Learner, pool: &TaskPool, factor: usize) -> Result<usize, MetaError> {
    let groups = learner.cfg.group_factors(&pool.factor_names());
    groups.iter().position(|g| g == &vec![factor]).ok_or_else(|| {
        MetaError::Config(format!(
            "the cross-context matrix needs one context per factor; none is only {:?}",
            pool.factor_names()[factor]
        ))
    })
}

/// The matrix over `trials` trials, adapting on `points` points (the pool's) of a
/// `window`-sample window and testing on as many others from it.
pub fn cross_context_matrix(
    learner: &Learner,
    pool: &TaskPool,
    window: usize,
    trials: usize,
    at: Rounds,
    seed: u64,
) -> Result<CrossMatrix, MetaError> {
    if learner.cfg.method != Method::Dmcm || learner.spec.contexts.len() != 2 || pool.factor_names().len() != 2 {
        return Err(MetaError::Config(
            "the cross-context matrix reads a DMCM model with two contexts on a pool of two factors".into(),
        ));
    }
    let (tc, rc) = (context_of(learner, pool, 0)?, context_of(learner, pool, 1)?);
    let cells: Vec<Cell> = pool.cells();
    let values = pool.values();
    let name = |c: &Cell| format!("{} / {}", values[0][c[0].0 as usize], values[1][c[1].0 as usize]);
    // Columns: every (terrain value, robot value) present among the datasets.
    let pairs: Vec<Cell> = cells.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // losses[target][pair] -> one value per (trial, terrain source, robot source).
    let mut losses: Vec<Vec<Vec<f64>>> = vec![vec![Vec::new(); pairs.len()]; cells.len()];
    for _ in 0..trials.max(1) {
        let mut own: Vec<TaskData> = Vec::new();
        let mut test: Vec<TaskData> = Vec::new();
        for c in &cells {
            let (a, t) = pool.split_window(c, window, &mut rng).ok_or_else(|| {
                MetaError::Tasks(format!(
                    "dataset {}: a window of {window} samples must fit in the task and hold more than the {} \
                     adaptation points",
                    name(c),
                    pool.points()
                ))
            })?;
            own.push(a);
            test.push(t);
        }
        let Adapted::Contexts(ctx) =
            learner.adapt_rounds(&learner.pack(&[own.iter().collect()])?, at.rounds, at.reset, false)?
        else {
            return Err(MetaError::Config("DMCM adapts contexts".into()));
        };
        // Every (terrain source i, robot source j) joined, on every target's test points.
        let n = cells.len() as i64;
        let ti: Vec<i64> = (0..n).flat_map(|i| std::iter::repeat_n(i, n as usize)).collect();
        let rj: Vec<i64> = (0..n).flat_map(|_| 0..n).collect();
        let idx = |v: &[i64]| Tensor::from_slice(v).to_device(learner.device);
        let mut joined = [Tensor::new(), Tensor::new()];
        joined[tc] = ctx[tc].index_select(1, &idx(&ti));
        joined[rc] = ctx[rc].index_select(1, &idx(&rj));
        for (e, target) in test.iter().enumerate() {
            let rows: Vec<&TaskData> = (0..n * n).map(|_| target).collect();
            let packed = learner.pack(&[rows])?;
            let out =
                learner.predict(&Adapted::Contexts(joined.iter().map(Tensor::shallow_clone).collect()), &packed.x);
            let mse = Vec::<f64>::try_from(task_mse(&out, &packed.y).to_kind(Kind::Double).flatten(0, -1))?;
            for (k, v) in mse.into_iter().enumerate() {
                let (i, j) = (ti[k] as usize, rj[k] as usize);
                // The pair of (terrain of source i, robot of source j).
                let pair = [cells[i][0], cells[j][1]];
                if let Some(p) = pairs.iter().position(|c| c[..] == pair) {
                    losses[e][p].push(v);
                }
            }
        }
    }
    Ok(CrossMatrix {
        datasets: cells.iter().map(name).collect(),
        pairs: pairs.iter().map(name).collect(),
        loss: losses.iter().map(|row| row.iter().map(|v| summarize(v)).collect()).collect(),
        aligned: (0..cells.len()).collect(),
    })
}
