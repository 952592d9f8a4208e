//! Context extraction: a trained model's contexts adapted on every task of a pool (each
//! task `sets` times, from fresh points), with the loss of the joined contexts on other
//! points of the task, and how disentangled they are. Two ways (`Extraction`): on the
//! task's own samples only (the paper: S_adapt sequential rounds, each context in turn,
//! on 700 points of the task; works for any set of tasks), or at the end of a chain of
//! other tasks as in training (needs a full grid). Disentanglement: for context j and factor f, the share of the
//! contexts' variance that lies between the groups of tasks sharing f's value (eta
//! squared). A disentangled terrain context has a share near 1 for terrain and near 0
//! for the robot.

use super::config::Method;
use super::learner::{Adapted, Learner, MetaError};
use super::mlp::task_mse;
use super::pool::TaskPool;
use super::sampler::{Cell, TaskData, TaskSampler, ValueId};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

/// Adaptations in one batch (bounds memory).
const CHUNK: usize = 25;

/// How a task's contexts are adapted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Extraction {
    /// On the task's own points: `Rounds::rounds` sequential rounds over the contexts (in
    /// `eval_order`, `inner_steps` each; the paper's S_adapt), each context reset at its
    /// turn while the others are carried (`Rounds::reset`).
    #[default]
    OwnSamples,
    /// DMCM: context j at the end of a chain of other tasks that ends at the task by a
    /// change of context j's factors, each step adapting only the changed context.
    Chain,
}

/// The paper's S_adapt for the Go1 model.
pub const OWN_SAMPLE_ROUNDS: usize = 10;

/// The settings of an extraction: own-sample rounds, and the chain's length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rounds {
    pub rounds: usize,
    /// Each context restarts from zero at its turn. Without it the first context adapted
    /// takes up what both factors do (measured on a synthetic pool: terrain context 48 %
    /// between terrains, 52 % between robots; with it 98 % and 1 %).
    pub reset: bool,
    /// DMCM chains: tasks before the target.
    pub chain: usize,
}

impl Extraction {
    pub fn name(&self) -> &'static str {
        match self {
            Extraction::OwnSamples => "own_samples",
            Extraction::Chain => "chain",
        }
    }
}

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
            prev[f] = prev[f].other(sizes[f], rng);
        }
        cells.push(prev);
    }
    cells.reverse();
    cells
}

/// Adapts every task of `pool` `sets` times with `learner` (CAVIA or DMCM), as `how`
/// says, with the settings `at`. CAVIA adapts its one context on the task either way.
pub fn extract_contexts(
    learner: &Learner,
    pool: &TaskPool,
    sets: usize,
    how: Extraction,
    at: Rounds,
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
    let (own_only, len) = match how {
        Extraction::OwnSamples => (true, 0),
        Extraction::Chain => (!dmcm, if dmcm { at.chain } else { 0 }),
    };
    if !own_only && !pool.is_full_grid() {
        return Err(MetaError::Tasks(
            "chain extraction needs a full grid of tasks; extract on the tasks' own samples instead".into(),
        ));
    }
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
            for j in 0..if own_only { 1 } else { k.max(1) } {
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
    let packed = |data: Vec<&TaskData>| learner.pack(&[data]);
    for chunk in jobs.chunks(CHUNK) {
        // Context j of every job in the chunk, each from its own chain, or all of them from
        // one adaptation on the task's own points.
        let mut joined: Vec<Tensor> = Vec::with_capacity(k);
        if own_only {
            let own = packed(chunk.iter().map(|job| &job.chains[0][0]).collect())?;
            // One context (CAVIA) has nothing to carry: it is never reset between rounds.
            let adapted = match how {
                Extraction::OwnSamples => learner.adapt_rounds(&own, at.rounds, at.reset && k > 1, false)?,
                Extraction::Chain => learner.adapt(&own)?,
            };
            let Adapted::Contexts(ctx) = adapted else {
                return Err(MetaError::Config("the model adapted weights, not contexts".into()));
            };
            joined = ctx;
        }
        for j in (0..k).filter(|_| !own_only) {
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
