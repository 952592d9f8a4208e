//! Context extraction: a trained model's contexts adapted on every task of a pool (each
//! task `sets` times, from fresh points), with the loss of the joined contexts on other
//! points of the task, and how disentangled they are: for context j and factor f, the share of the
//! contexts' variance that lies between the groups of tasks sharing f's value (eta
//! squared). A disentangled terrain context has a share near 1 for terrain and near 0
//! for the robot.

use super::config::Method;
use super::learner::{pack, Adapted, Learner, MetaError};
use super::mlp::task_mse;
use super::pool::TaskPool;
use super::sampler::{Cell, TaskData, TaskSampler, ValueId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

/// Adaptations in one batch (bounds memory).
const CHUNK: usize = 25;

/// The contexts of one task.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskExtraction {
    /// The task's cell (value ids into `TaskPool::values`).
    pub cell: Cell,
    pub task_id: String,
    /// `[context][set]` -> the vector.
    pub contexts: Vec<Vec<Vec<f32>>>,
    /// Per set: MSE on held-out points of the task after adapting.
    pub loss: Vec<f64>,
}

/// One adaptation: for each context, the chain of cells that ends at the target.
struct Job {
    task: usize,
    /// `[context][position]` -> the points of that chain position's task; the last is
    /// the target.
    chains: Vec<Vec<TaskData>>,
    test: TaskData,
}

/// The chain of `len + 1` cells ending at `target` whose last step changes context `j`'s
/// factors, the step before it context j-1's, and so on (the training chains' order).
fn chain_to(
    target: &[ValueId],
    j: usize,
    len: usize,
    groups: &[Vec<usize>],
    sizes: &[usize],
    rng: &mut ChaCha8Rng,
) -> Vec<Cell> {
    let k = groups.len();
    let mut cells = vec![target.to_vec()];
    for back in 0..len {
        let s = (j + k * len - back) % k;
        let mut prev = cells.last().cloned().unwrap_or_default();
        for &f in &groups[s] {
            prev[f] = ValueId(((prev[f].0 as usize + rng.random_range(1..sizes[f])) % sizes[f]) as u32);
        }
        cells.push(prev);
    }
    cells.reverse();
    cells
}

/// Adapts every task of `pool` `sets` times with `learner` (CAVIA or DMCM). DMCM's
/// context j of a task comes from the regime it was trained in: a chain of `chain` tasks
/// (each changing one context's factors, in turn) ending at the task by a change of
/// context j's factors, each step adapting only the changed context and carrying the
/// others. CAVIA adapts its one context on the task.
pub fn extract_contexts(
    learner: &Learner,
    pool: &TaskPool,
    sets: usize,
    chain: usize,
    seed: u64,
) -> Result<Vec<TaskExtraction>, MetaError> {
    let dmcm = match learner.cfg.method {
        Method::Dmcm => true,
        Method::Cavia => false,
        m => {
            return Err(MetaError::Config(format!(
                "{} adapts weights, not contexts: extract contexts from a CAVIA or DMCM model",
                m.name()
            )))
        }
    };
    if sets == 0 {
        return Err(MetaError::Config("sets must be at least 1".into()));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cells = pool.cells();
    let sizes = pool.sizes();
    let groups = learner.cfg.group_factors(&pool.factor_names());
    let k = learner.spec.contexts.len();
    let len = if dmcm { chain } else { 0 };
    let draw = |cell: &[ValueId], rng: &mut ChaCha8Rng| {
        pool.split(cell, rng)
            .map(|(own, _)| own)
            .ok_or_else(|| MetaError::Tasks(format!("the pool has no task {cell:?}")))
    };
    let mut jobs: Vec<Job> = Vec::new();
    for (task, cell) in cells.iter().enumerate() {
        for _ in 0..sets {
            // The task's own points: every chain ends by adapting on `own`, the loss is
            // measured on `test`, disjoint from it.
            let (own, test) =
                pool.split(cell, &mut rng).ok_or_else(|| MetaError::Tasks(format!("the pool has no task {cell:?}")))?;
            let mut chains = Vec::with_capacity(k);
            for j in 0..k.max(1) {
                let path = chain_to(cell, j, len, &groups, &sizes, &mut rng);
                let mut data = path[..len].iter().map(|c| draw(c, &mut rng)).collect::<Result<Vec<_>, _>>()?;
                data.push(own.clone());
                chains.push(data);
            }
            jobs.push(Job { task, chains, test });
        }
    }
    let mut out: Vec<TaskExtraction> = cells
        .iter()
        .map(|cell| TaskExtraction {
            cell: cell.clone(),
            task_id: pool.task_id(cell).unwrap_or_default().to_string(),
            contexts: vec![Vec::new(); k],
            loss: Vec::new(),
        })
        .collect();
    let packed = |data: Vec<&TaskData>| pack(&[data], learner.dims(), learner.kind);
    for chunk in jobs.chunks(CHUNK) {
        // Context j of every job in the chunk, each from its own chain.
        let mut joined: Vec<Tensor> = Vec::with_capacity(k);
        for j in 0..k {
            let at = |p: usize| packed(chunk.iter().map(|job| &job.chains[j][p]).collect());
            let Adapted::Contexts(mut ctx) = learner.adapt(&at(0)?)? else {
                return Err(MetaError::Config("the model adapted weights, not contexts".into()));
            };
            for p in 1..=len {
                let s = (j + k * len - (len - p)) % k;
                ctx = learner.adapt_carried(&at(p)?, &ctx, s)?;
            }
            joined.push(ctx[j].shallow_clone());
        }
        let test = packed(chunk.iter().map(|job| &job.test).collect())?;
        let loss = task_mse(
            &learner.predict(&Adapted::Contexts(joined.iter().map(Tensor::shallow_clone).collect()), &test.x),
            &test.y,
        );
        let loss = Vec::<f64>::try_from(loss.to_kind(Kind::Double).flatten(0, -1))?;
        let values: Vec<Vec<f32>> = joined
            .iter()
            .map(|t| Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1)))
            .collect::<Result<_, _>>()?;
        for (i, job) in chunk.iter().enumerate() {
            for (j, v) in values.iter().enumerate() {
                let dim = learner.spec.contexts[j].dim;
                out[job.task].contexts[j].push(v[i * dim..(i + 1) * dim].to_vec());
            }
            out[job.task].loss.push(loss[i]);
        }
    }
    Ok(out)
}

/// Share of context `j`'s variance between the groups of tasks with equal values of
/// factor `f`, for every (context, factor): `[context][factor]`. NaN where the contexts
/// do not vary.
pub fn between_group_share(tasks: &[TaskExtraction], contexts: usize, factors: usize) -> Vec<Vec<f64>> {
    (0..contexts)
        .map(|j| {
            let vectors: Vec<(&[ValueId], &[f32])> = tasks
                .iter()
                .flat_map(|t| t.contexts[j].iter().map(move |v| (t.cell.as_slice(), v.as_slice())))
                .collect();
            let dim = vectors.first().map_or(0, |v| v.1.len());
            let n = vectors.len().max(1) as f64;
            let mean: Vec<f64> = (0..dim).map(|d| vectors.iter().map(|v| v.1[d] as f64).sum::<f64>() / n).collect();
            let total: f64 =
                vectors.iter().map(|v| (0..dim).map(|d| (v.1[d] as f64 - mean[d]).powi(2)).sum::<f64>()).sum();
            (0..factors)
                .map(|f| {
                    let mut groups: std::collections::BTreeMap<ValueId, (Vec<f64>, f64)> = Default::default();
                    for (cell, v) in &vectors {
                        let g = groups.entry(cell[f]).or_insert_with(|| (vec![0.0; dim], 0.0));
                        for d in 0..dim {
                            g.0[d] += v[d] as f64;
                        }
                        g.1 += 1.0;
                    }
                    let between: f64 = groups
                        .values()
                        .map(|(sum, count)| count * (0..dim).map(|d| (sum[d] / count - mean[d]).powi(2)).sum::<f64>())
                        .sum();
                    if total > 0.0 {
                        between / total
                    } else {
                        f64::NAN
                    }
                })
                .collect()
        })
        .collect()
}
