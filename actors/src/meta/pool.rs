//! A pool of collected tasks (Go1 rollouts) as a `TaskSampler`. Each task carries its
//! factor labels (terrain id, robot-property-set id); a chain's next task keeps every
//! factor of the previous one but the changed ones, so the pool must hold every
//! combination of the factor values it has (a full grid), which `TaskPool::new` checks.
//! Inputs and targets are normalised by the pool's mean and standard deviation (the
//! paper's "normalised by the training set's mean and std"), and each draw samples
//! fresh points: `points` for the inner loop and `points` others for the meta-loss.

use super::sampler::{SampledTask, TaskData, TaskSampler};
use dmcm_common::schema::{FactorLabels, Task};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    #[error("the pool has no tasks")]
    Empty,
    #[error("task {task}: {reason}")]
    BadTask { task: String, reason: String },
    #[error("factor {factor} has only the value {value:?}; a chain needs at least two values per factor")]
    OneValue { factor: String, value: String },
    #[error("the pool is not a full grid of its factor values: {missing} of {cells} combinations have no task, e.g. {example}")]
    Incomplete { missing: usize, cells: usize, example: String },
    #[error("normaliser has {found} means for {what}, the pool's points have {expected}")]
    NormDims { what: &'static str, expected: usize, found: usize },
}

/// Per-column mean and standard deviation of inputs and targets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub input_mean: Vec<f32>,
    pub input_std: Vec<f32>,
    pub target_mean: Vec<f32>,
    pub target_std: Vec<f32>,
}

/// Columns whose spread is below this are centred but not scaled (a constant column).
const MIN_STD: f64 = 1e-6;

fn column_stats(rows: &[&[f32]], dim: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut sum, mut sq, mut n) = (vec![0f64; dim], vec![0f64; dim], 0usize);
    for r in rows {
        for row in r.chunks_exact(dim) {
            for (j, &v) in row.iter().enumerate() {
                sum[j] += v as f64;
                sq[j] += (v as f64) * (v as f64);
            }
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std = sq.iter().zip(&mean).map(|(q, m)| ((q / n - m * m).max(0.0).sqrt()).max(MIN_STD) as f32).collect();
    (mean.iter().map(|&m| m as f32).collect(), std)
}

fn normalize(values: &mut [f32], mean: &[f32], std: &[f32]) {
    for row in values.chunks_exact_mut(mean.len()) {
        for ((v, m), s) in row.iter_mut().zip(mean).zip(std) {
            *v = (*v - m) / s;
        }
    }
}

impl Normalizer {
    /// Maps a normalised prediction back to physical units.
    pub fn denormalize_targets(&self, values: &mut [f32]) {
        for row in values.chunks_exact_mut(self.target_mean.len()) {
            for ((v, m), s) in row.iter_mut().zip(&self.target_mean).zip(&self.target_std) {
                *v = *v * s + m;
            }
        }
    }
}

/// One task's samples, normalised.
struct PoolTask {
    id: String,
    labels: FactorLabels,
    x: Vec<f32>,
    y: Vec<f32>,
    n: usize,
}

/// Cheap to clone: the samples are shared.
#[derive(Clone)]
pub struct TaskPool {
    names: Vec<String>,
    /// Per factor, its value ids in sorted order; a task's factor value is the index.
    values: Vec<Vec<String>>,
    /// Factor-value indices -> the tasks with exactly those values.
    cells: BTreeMap<Vec<usize>, Vec<usize>>,
    tasks: Vec<Arc<PoolTask>>,
    dims: (usize, usize),
    points: usize,
    pub norm: Normalizer,
}

/// Checks a task against the pool's factor names, point dimensions and draw size.
fn check_task(t: &Task, names: &[String], dims: (usize, usize), points: usize) -> Result<(), PoolError> {
    let bad = |reason: String| PoolError::BadTask { task: t.task_id.clone(), reason };
    let has: Vec<&str> = t.factors.factors.iter().map(|f| f.name.as_str()).collect();
    if has != names.iter().map(String::as_str).collect::<Vec<_>>() {
        return Err(bad(format!("factors {has:?}, the pool's first task has {names:?}")));
    }
    let (ni, nt) = (t.inputs.shape(), t.targets.shape());
    if ni.len() != 2 || nt.len() != 2 || (ni[1] as usize, nt[1] as usize) != dims || ni[0] != nt[0] {
        return Err(bad(format!("inputs {ni:?} and targets {nt:?}; the pool's points are {dims:?}")));
    }
    if (ni[0] as usize) < 2 * points {
        return Err(bad(format!("{} samples, fewer than the {} a draw takes", ni[0], 2 * points)));
    }
    Ok(())
}

type Index = (Vec<Vec<String>>, BTreeMap<Vec<usize>, Vec<usize>>);

/// Factor values (sorted ids) and grid cells of `tasks`; fails unless they form a full
/// grid with at least two values per factor.
fn index(names: &[String], tasks: &[Arc<PoolTask>]) -> Result<Index, PoolError> {
    let ids: Vec<Vec<&str>> =
        tasks.iter().map(|t| t.labels.factors.iter().map(|f| f.value_id.as_str()).collect()).collect();
    let mut values: Vec<Vec<String>> = vec![Vec::new(); names.len()];
    for (f, vals) in values.iter_mut().enumerate() {
        let set: std::collections::BTreeSet<&str> = ids.iter().map(|v| v[f]).collect();
        *vals = set.into_iter().map(str::to_string).collect();
        if vals.len() < 2 {
            return Err(PoolError::OneValue { factor: names[f].clone(), value: vals[0].clone() });
        }
    }
    let mut cells: BTreeMap<Vec<usize>, Vec<usize>> = BTreeMap::new();
    for (i, v) in ids.iter().enumerate() {
        let key = v.iter().zip(&values).map(|(id, vals)| vals.partition_point(|x| x.as_str() < *id)).collect();
        cells.entry(key).or_default().push(i);
    }
    let total: usize = values.iter().map(Vec::len).product();
    if cells.len() < total {
        let example = grid(&values).into_iter().find(|c| !cells.contains_key(c)).map(|c| {
            c.iter()
                .zip(names)
                .zip(&values)
                .map(|((&v, n), vals)| format!("{n}={}", vals[v]))
                .collect::<Vec<_>>()
                .join(", ")
        });
        return Err(PoolError::Incomplete {
            missing: total - cells.len(),
            cells: total,
            example: example.unwrap_or_default(),
        });
    }
    Ok((values, cells))
}

fn pool_task(t: Task, norm: &Normalizer) -> Arc<PoolTask> {
    let (mut x, mut y) = (t.inputs.to_vec(), t.targets.to_vec());
    normalize(&mut x, &norm.input_mean, &norm.input_std);
    normalize(&mut y, &norm.target_mean, &norm.target_std);
    Arc::new(PoolTask { id: t.task_id, labels: t.factors, n: t.inputs.shape()[0] as usize, x, y })
}

impl TaskPool {
    /// A pool of `tasks`; each draw samples `points` inner-loop and `points` meta-loss
    /// samples. `norm`: the normaliser to use (a resumed model's); `None` computes the
    /// pool's own.
    pub fn new(tasks: Vec<Task>, points: usize, norm: Option<Normalizer>) -> Result<TaskPool, PoolError> {
        let first = tasks.first().ok_or(PoolError::Empty)?;
        let names: Vec<String> = first.factors.factors.iter().map(|f| f.name.clone()).collect();
        let dims = (
            first.inputs.shape().get(1).copied().unwrap_or(0) as usize,
            first.targets.shape().get(1).copied().unwrap_or(0) as usize,
        );
        for t in &tasks {
            check_task(t, &names, dims, points)?;
        }
        let norm = match norm {
            Some(n) => {
                for (what, found, expected) in
                    [("inputs", n.input_mean.len(), dims.0), ("targets", n.target_mean.len(), dims.1)]
                {
                    if found != expected {
                        return Err(PoolError::NormDims { what, expected, found });
                    }
                }
                n
            }
            None => {
                let xs: Vec<Vec<f32>> = tasks.iter().map(|t| t.inputs.to_vec()).collect();
                let ys: Vec<Vec<f32>> = tasks.iter().map(|t| t.targets.to_vec()).collect();
                let (input_mean, input_std) = column_stats(&xs.iter().map(Vec::as_slice).collect::<Vec<_>>(), dims.0);
                let (target_mean, target_std) = column_stats(&ys.iter().map(Vec::as_slice).collect::<Vec<_>>(), dims.1);
                Normalizer { input_mean, input_std, target_mean, target_std }
            }
        };
        let tasks: Vec<Arc<PoolTask>> = tasks.into_iter().map(|t| pool_task(t, &norm)).collect();
        let (values, cells) = index(&names, &tasks)?;
        Ok(TaskPool { names, values, cells, tasks, dims, points, norm })
    }

    /// Whether `task` could join this pool (`extended`): its factors, point dimensions
    /// and sample count.
    pub fn check(&self, task: &Task) -> Result<(), PoolError> {
        check_task(task, &self.names, self.dims, self.points)
    }

    /// Whether `task` could share a pool with `like` (before any pool exists).
    pub fn check_like(like: &Task, task: &Task, points: usize) -> Result<(), PoolError> {
        let names: Vec<String> = like.factors.factors.iter().map(|f| f.name.clone()).collect();
        let dim = |s: &[u32]| s.get(1).copied().unwrap_or(0) as usize;
        check_task(task, &names, (dim(like.inputs.shape()), dim(like.targets.shape())), points)
    }

    /// This pool with `more` tasks, normalised like it (tasks arriving while training).
    /// Fails, leaving this pool as it is, on a task that does not fit or when the tasks
    /// together are not a full grid (e.g. a new terrain whose robots have not all arrived).
    pub fn extended(&self, more: Vec<Task>) -> Result<TaskPool, PoolError> {
        for t in &more {
            check_task(t, &self.names, self.dims, self.points)?;
        }
        let mut tasks = self.tasks.clone();
        tasks.extend(more.into_iter().map(|t| pool_task(t, &self.norm)));
        let (values, cells) = index(&self.names, &tasks)?;
        Ok(TaskPool { values, cells, tasks, ..self.clone() })
    }

    /// Value ids of each factor; a `SampledTask`'s factor value `v` names `values()[f][v]`.
    pub fn values(&self) -> &[Vec<String>] {
        &self.values
    }

    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }

    /// The ids of the pool's tasks, sorted.
    pub fn task_ids(&self) -> Vec<&str> {
        let mut ids: Vec<&str> = self.tasks.iter().map(|t| t.id.as_str()).collect();
        ids.sort_unstable();
        ids
    }

    /// The id of a task with these factor values (the first collected one).
    pub fn task_id(&self, factors: &[f64]) -> Option<&str> {
        let key = key(factors);
        self.cells.get(&key).and_then(|t| t.first()).map(|&i| self.tasks[i].id.as_str())
    }

    /// The labels of a task with these factor values (the first collected one).
    pub fn labels(&self, factors: &[f64]) -> Option<&FactorLabels> {
        self.cells.get(&key(factors)).and_then(|t| t.first()).map(|&i| &self.tasks[i].labels)
    }

    /// Every combination of factor values, in grid order.
    pub fn cells(&self) -> Vec<Vec<f64>> {
        self.cells.keys().map(|c| c.iter().map(|&v| v as f64).collect()).collect()
    }

    /// Adaptation and test points of a task with these factor values, disjoint:
    /// `points` each. `None` if the pool has no such task.
    pub fn split(&self, factors: &[f64], rng: &mut ChaCha8Rng) -> Option<(TaskData, TaskData)> {
        let cell = key(factors);
        self.cells.contains_key(&cell).then(|| self.draw(&cell, rng))
    }

    /// `2 * points` distinct samples of one task of the cell: (inner-loop, meta-loss).
    fn draw(&self, cell: &[usize], rng: &mut ChaCha8Rng) -> (TaskData, TaskData) {
        let candidates = &self.cells[cell];
        let t = &self.tasks[candidates[rng.random_range(0..candidates.len())]];
        let picked = rand::seq::index::sample(rng, t.n, 2 * self.points);
        let (di, dt) = self.dims;
        let take = |rows: &[usize]| TaskData {
            x: rows.iter().flat_map(|&r| t.x[r * di..(r + 1) * di].iter().copied()).collect(),
            y: rows.iter().flat_map(|&r| t.y[r * dt..(r + 1) * dt].iter().copied()).collect(),
            n: rows.len(),
        };
        let rows = picked.into_vec();
        (take(&rows[..self.points]), take(&rows[self.points..]))
    }

    fn task(&self, cell: Vec<usize>, rng: &mut ChaCha8Rng) -> SampledTask {
        let (train, test) = self.draw(&cell, rng);
        SampledTask { factors: cell.iter().map(|&v| v as f64).collect(), train, test, mislabeled: false }
    }
}

fn key(factors: &[f64]) -> Vec<usize> {
    factors.iter().map(|&v| v.max(0.0) as usize).collect()
}

fn grid(values: &[Vec<String>]) -> Vec<Vec<usize>> {
    values.iter().fold(vec![vec![]], |acc, vals| {
        acc.into_iter().flat_map(|c| (0..vals.len()).map(move |v| [c.clone(), vec![v]].concat())).collect()
    })
}

impl TaskSampler for TaskPool {
    fn factor_names(&self) -> Vec<String> {
        self.names.clone()
    }

    fn dims(&self) -> (usize, usize) {
        self.dims
    }

    fn first(&mut self, rng: &mut ChaCha8Rng) -> SampledTask {
        let cell = self.values.iter().map(|vals| rng.random_range(0..vals.len())).collect();
        self.task(cell, rng)
    }

    /// Each changed factor takes another of its values, uniformly; the grid is full, so
    /// the combination exists.
    fn next(&mut self, prev: &SampledTask, changed: &[usize], rng: &mut ChaCha8Rng) -> SampledTask {
        let mut cell = key(&prev.factors);
        for &f in changed {
            let n = self.values[f].len();
            cell[f] = (cell[f] + rng.random_range(1..n)) % n;
        }
        self.task(cell, rng)
    }

    fn test_data(&mut self, factors: &[f64], rng: &mut ChaCha8Rng) -> Option<TaskData> {
        let cell = key(factors);
        self.cells.contains_key(&cell).then(|| self.draw(&cell, rng).1)
    }
}
