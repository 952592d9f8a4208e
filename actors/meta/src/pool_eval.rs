//! Evaluation on a pool of collected tasks (the paper's Go1 dynamics-model loss): a fixed
//! draw of target tasks (fixed seed), each with its own adaptation and test points, read
//! four ways:
//! - no adaptation: contexts at their initial values (the floor adapting has to beat);
//! - self-adapted: every context adapted on the target's own points;
//! - recombined (DMCM): context j adapted on another task that shares only context j's
//!   factors with the target, no adaptation on the target (zero-shot);
//! - random contexts (DMCM): context j from a task that differs from the target in
//!   context j's factors; recombined minus random is the paper's "loss gap between
//!   proper context sharing and randomly assigned context" (negative: the contexts carry
//!   their factor).

use super::config::Method;
use super::eval::{summarize, Summary};
use super::learner::{Learner, MetaError, PackedTasks};
use super::pool::TaskPool;
use super::sampler::{Cell, TaskData, TaskSampler, ValueId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::Tensor;

pub const POOL_EVAL_SEED: u64 = 20_250_700;
/// Targets adapted in one batch (bounds memory: a batch holds every target's points
/// through every layer).
const CHUNK: usize = 25;

#[derive(Clone, Debug, Serialize)]
pub struct PoolEval {
    /// No adaptation at all (contexts at their initial values, MAML's meta weights):
    /// what adapting buys is measured from here.
    pub no_adaptation: Summary,
    pub self_adapted: Summary,
    pub recombined: Option<Summary>,
    pub random_context: Option<Summary>,
    /// Recombined minus random on the same targets and test points: a paired interval,
    /// which leaves out how much the targets differ from each other.
    pub gap: Option<Summary>,
    /// Per context (only when asked, see [`evaluate_pool_per_context`]): what one wrong
    /// context costs, paired: the recombined contexts with context j alone taken from a
    /// task of another value of its factors, minus recombined. Near zero: the model does
    /// not read that context.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub one_wrong_cost: Vec<Summary>,
    /// Paired against no adaptation, target by target (negative: better than none):
    /// self-adapted, recombined and other-value contexts minus no adaptation.
    pub self_minus_none: Summary,
    pub recombined_minus_none: Option<Summary>,
    pub random_minus_none: Option<Summary>,
}

struct Target {
    train: TaskData,
    test: TaskData,
    /// Per context: points of a task sharing exactly that context's factors.
    shared: Vec<TaskData>,
    /// Per context: points of a task differing in that context's factors.
    random: Vec<TaskData>,
}

/// A cell equal to `cell` in the factors `keep` and different in every other factor.
fn other_cell(cell: &[ValueId], keep: &[usize], sizes: &[usize], rng: &mut ChaCha8Rng) -> Cell {
    (0..cell.len()).map(|f| if keep.contains(&f) { cell[f] } else { cell[f].other(sizes[f], rng) }).collect()
}

/// A cell equal to `cell` outside the factors `change` and different in each of them:
/// where a random (wrong) context comes from.
fn wrong_cell(cell: &[ValueId], change: &[usize], sizes: &[usize], rng: &mut ChaCha8Rng) -> Cell {
    (0..cell.len()).map(|f| if change.contains(&f) { cell[f].other(sizes[f], rng) } else { cell[f] }).collect()
}

fn draw_targets(learner: &Learner, pool: &mut TaskPool, n: usize, seed: u64) -> Vec<Target> {
    // The targets and their points are `draw_splits`'s, the other tasks' points come from
    // a stream of their own: models with other numbers of contexts (DMCM, CAVIA) meet the
    // same targets.
    let mut side = ChaCha8Rng::seed_from_u64(seed);
    side.set_stream(1);
    let sizes = pool.sizes();
    let groups = learner.cfg.group_factors(&pool.factor_names());
    draw_splits(pool, n, seed)
        .into_iter()
        .map(|(cell, train, test)| {
            let mut shared = Vec::new();
            let mut random = Vec::new();
            for g in &groups {
                shared
                    .push(pool.test_points(&other_cell(&cell, g, &sizes, &mut side), &mut side).unwrap_or_else(empty));
                // Keep the other factors, change this context's: a context from the wrong value.
                random
                    .push(pool.test_points(&wrong_cell(&cell, g, &sizes, &mut side), &mut side).unwrap_or_else(empty));
            }
            Target { train, test, shared, random }
        })
        .collect()
}

fn pack_all(learner: &Learner, data: &[&TaskData]) -> Result<PackedTasks, MetaError> {
    learner.pack(&[data.to_vec()])
}

/// The three readings over `tasks` targets drawn with `seed`.
pub fn evaluate_pool(learner: &Learner, pool: &mut TaskPool, tasks: usize, seed: u64) -> Result<PoolEval, MetaError> {
    pool_readings(learner, pool, tasks, seed, false)
}

/// The three readings and, for DMCM, what each context costs when it alone is wrong
/// (`one_wrong_cost`): how much the model reads each context.
pub fn evaluate_pool_per_context(
    learner: &Learner,
    pool: &mut TaskPool,
    tasks: usize,
    seed: u64,
) -> Result<PoolEval, MetaError> {
    pool_readings(learner, pool, tasks, seed, true)
}

fn pool_readings(
    learner: &Learner,
    pool: &mut TaskPool,
    tasks: usize,
    seed: u64,
    per_context: bool,
) -> Result<PoolEval, MetaError> {
    let targets = draw_targets(learner, pool, tasks, seed);
    let dmcm = learner.cfg.method == Method::Dmcm;
    let k = learner.spec.contexts.len();
    let (mut none, mut own, mut recombined, mut random) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut one_wrong: Vec<Vec<f64>> = vec![Vec::new(); if dmcm && per_context { k } else { 0 }];
    for chunk in targets.chunks(CHUNK) {
        let train = pack_all(learner, &chunk.iter().map(|t| &t.train).collect::<Vec<_>>())?;
        let test = pack_all(learner, &chunk.iter().map(|t| &t.test).collect::<Vec<_>>())?;
        own.extend(learner.evaluate(&train, &test)?.remove(0));
        none.extend(learner.unadapted(&test)?.remove(0));
        if dmcm {
            let sources = |pick: fn(&Target) -> &Vec<TaskData>| -> Result<Vec<PackedTasks>, MetaError> {
                (0..k).map(|j| pack_all(learner, &chunk.iter().map(|t| &pick(t)[j]).collect::<Vec<_>>())).collect()
            };
            let shared = learner.zero_shot_contexts(&sources(|t| &t.shared)?)?;
            let wrong = learner.zero_shot_contexts(&sources(|t| &t.random)?)?;
            let joined = |pick: &dyn Fn(usize) -> bool| -> Vec<Tensor> {
                (0..k).map(|j| if pick(j) { wrong[j].shallow_clone() } else { shared[j].shallow_clone() }).collect()
            };
            let rec = learner.loss_with_contexts(joined(&|_| false), &test)?.remove(0);
            random.extend(learner.loss_with_contexts(joined(&|_| true), &test)?.remove(0));
            for (j, costs) in one_wrong.iter_mut().enumerate() {
                let with_j_wrong = learner.loss_with_contexts(joined(&|i| i == j), &test)?.remove(0);
                costs.extend(paired_difference(&with_j_wrong, &rec));
            }
            recombined.extend(rec);
        }
    }
    let against_none = |v: &[f64]| summarize(&paired_difference(v, &none));
    Ok(PoolEval {
        no_adaptation: summarize(&none),
        self_adapted: summarize(&own),
        recombined: dmcm.then(|| summarize(&recombined)),
        random_context: dmcm.then(|| summarize(&random)),
        gap: dmcm.then(|| summarize(&paired_difference(&recombined, &random))),
        one_wrong_cost: one_wrong.iter().map(|c| summarize(c)).collect(),
        self_minus_none: against_none(&own),
        recombined_minus_none: dmcm.then(|| against_none(&recombined)),
        random_minus_none: dmcm.then(|| against_none(&random)),
    })
}

/// Two models read on the same targets and test points: each self-adapted, and the
/// paired difference `a - b` target by target (what an unpaired comparison of the two
/// means leaves inside the spread of the targets).
#[derive(Clone, Debug, Serialize)]
pub struct PairedComparison {
    pub a: Summary,
    pub b: Summary,
    /// Per target `a - b`: negative where model `a` predicts better.
    pub a_minus_b: Summary,
    /// Each model with no adaptation (contexts at zero), and its self-adapted reading
    /// minus that, paired: what adapting buys each.
    pub a_no_adaptation: Summary,
    pub b_no_adaptation: Summary,
    pub a_minus_none: Summary,
    pub b_minus_none: Summary,
}

/// No points (a cell the pool lacks).
fn empty() -> TaskData {
    TaskData { x: vec![], y: vec![], n: 0 }
}

/// Cells and (adaptation, test) points of `n` targets: drawn from the pool and `seed`
/// alone, so every model (whatever its method or number of contexts) meets the same ones.
fn draw_splits(pool: &TaskPool, n: usize, seed: u64) -> Vec<(Cell, TaskData, TaskData)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sizes = pool.sizes();
    (0..n)
        .map(|_| {
            let cell: Cell = sizes.iter().map(|&s| ValueId(rng.random_range(0..s) as u32)).collect();
            let (train, test) = pool.split(&cell, &mut rng).unwrap_or_else(|| (empty(), empty()));
            (cell, train, test)
        })
        .collect()
}

/// Per target: the self-adapted loss of `learner` on `splits`, and its loss with no
/// adaptation.
fn self_adapted_losses(
    learner: &Learner,
    splits: &[(Cell, TaskData, TaskData)],
) -> Result<(Vec<f64>, Vec<f64>), MetaError> {
    let (mut own, mut none) = (Vec::with_capacity(splits.len()), Vec::with_capacity(splits.len()));
    for chunk in splits.chunks(CHUNK) {
        let train = pack_all(learner, &chunk.iter().map(|(_, a, _)| a).collect::<Vec<_>>())?;
        let test = pack_all(learner, &chunk.iter().map(|(_, _, b)| b).collect::<Vec<_>>())?;
        own.extend(learner.evaluate(&train, &test)?.remove(0));
        none.extend(learner.unadapted(&test)?.remove(0));
    }
    Ok((own, none))
}

/// Models `a` and `b`, each on its own pool of the same recording (its own
/// normalisation), self-adapted on the same `tasks` targets drawn with `seed`.
pub fn compare_self_adapted(
    a: (&Learner, &TaskPool),
    b: (&Learner, &TaskPool),
    tasks: usize,
    seed: u64,
) -> Result<PairedComparison, MetaError> {
    if a.1.task_ids() != b.1.task_ids() || a.1.points() != b.1.points() {
        return Err(MetaError::Tasks("the two models must be read on the same tasks and points".into()));
    }
    let (la, na) = self_adapted_losses(a.0, &draw_splits(a.1, tasks, seed))?;
    let (lb, nb) = self_adapted_losses(b.0, &draw_splits(b.1, tasks, seed))?;
    Ok(PairedComparison {
        a: summarize(&la),
        b: summarize(&lb),
        a_minus_b: summarize(&paired_difference(&la, &lb)),
        a_no_adaptation: summarize(&na),
        b_no_adaptation: summarize(&nb),
        a_minus_none: summarize(&paired_difference(&la, &na)),
        b_minus_none: summarize(&paired_difference(&lb, &nb)),
    })
}

/// Per target: `a[i] - b[i]`.
fn paired_difference(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x - y).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paired_gap_is_narrower_than_the_intervals_when_targets_vary_together() {
        // Targets that differ a lot from each other, with random always 0.1 above.
        let recombined: Vec<f64> = (0..50).map(|i| 0.02 + 0.002 * i as f64).collect();
        let random: Vec<f64> = recombined.iter().map(|x| x + 0.1).collect();
        let gap = summarize(&paired_difference(&recombined, &random));
        assert!((gap.mean + 0.1).abs() < 1e-12, "{gap:?}");
        assert!(gap.ci95 < 1e-9 && summarize(&recombined).ci95 > 0.005, "{gap:?}");
    }

    #[test]
    fn shared_and_random_contexts_come_from_the_right_cells() {
        let sizes = [5, 3, 4];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..500 {
            let cell: Cell = sizes.iter().map(|&s| ValueId(rng.random_range(0..s) as u32)).collect();
            let g = [0usize, 2];
            let shared = other_cell(&cell, &g, &sizes, &mut rng);
            let wrong = wrong_cell(&cell, &g, &sizes, &mut rng);
            for f in 0..3 {
                // Shared: the context's factors kept, every other one changed.
                assert_eq!(shared[f] == cell[f], g.contains(&f), "{cell:?} -> shared {shared:?}");
                // Random: another value of each of the context's factors, the rest kept.
                assert_eq!(wrong[f] == cell[f], !g.contains(&f), "{cell:?} -> wrong {wrong:?}");
                assert!((wrong[f].0 as usize) < sizes[f] && (shared[f].0 as usize) < sizes[f]);
            }
        }
    }
}
