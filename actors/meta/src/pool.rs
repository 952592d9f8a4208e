//! A pool of collected tasks (Go1 rollouts) as a `TaskSampler`. Each task carries its
//! factor labels (terrain id, robot-property-set id); a chain's next task keeps every
//! factor of the previous one but the changed ones, so the pool must hold every
//! combination of the factor values it has (a full grid), which `TaskPool::new` checks.
//! Inputs and targets are normalised by the pool's mean and standard deviation (the
//! paper's "normalised by the training set's mean and std"), once, in the store; each
//! draw samples fresh points: `points` for the inner loop and `points` others for the
//! meta-loss.
//!
//! The samples live in a `TaskStore` (once each); a pool is an index over the store's
//! tasks at the moment they formed a full grid, so growing it copies no sample.

use super::sampler::{cell_of, Cell, FactorValue, SampledTask, TaskData, TaskSampler, ValueId};
use super::store::TaskStore;
use dmcm_schema::{FactorLabels, Task};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::{Arc, PoisonError, RwLock, RwLockReadGuard};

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
    #[error("the store's samples are normalised already, by another normaliser")]
    Renormalize,
}

/// Per-column mean and standard deviation of inputs and targets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub input_mean: Vec<f32>,
    pub input_std: Vec<f32>,
    pub target_mean: Vec<f32>,
    pub target_std: Vec<f32>,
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

/// A store shared between the pools over it (a live learner's grows while it trains).
pub type SharedStore = Arc<RwLock<TaskStore>>;

/// One task of a pool (copied from the store, so lookups need no lock). A pool holds
/// every task its store held when it was made, in order: its task i is the store's task i.
struct PoolTask {
    id: String,
    labels: FactorLabels,
    rows: usize,
}

/// Cheap to clone: the samples are in the shared store, the index behind an `Arc`.
#[derive(Clone)]
pub struct TaskPool {
    store: SharedStore,
    names: Vec<String>,
    /// Per factor, its value ids in sorted order; a `ValueId` is an index into it.
    values: Arc<Vec<Vec<String>>>,
    /// Cells -> the tasks (indices into `tasks`) with exactly those values.
    cells: Arc<BTreeMap<Cell, Vec<usize>>>,
    tasks: Arc<Vec<PoolTask>>,
    dims: (usize, usize),
    points: usize,
    pub norm: Normalizer,
    /// Every combination of factor values has a task (chains can go anywhere).
    full: bool,
}

fn read(store: &SharedStore) -> RwLockReadGuard<'_, TaskStore> {
    // A panic elsewhere while appending leaves whole tasks only: the store stays usable.
    store.read().unwrap_or_else(PoisonError::into_inner)
}

type Index = (Vec<Vec<String>>, BTreeMap<Cell, Vec<usize>>);

/// Factor values (sorted ids) and grid cells of `tasks`; with `full`, fails unless they
/// form a full grid with at least two values per factor.
fn index(names: &[String], tasks: &[PoolTask], full: bool) -> Result<Index, PoolError> {
    let ids: Vec<Vec<&str>> =
        tasks.iter().map(|t| t.labels.factors.iter().map(|f| f.value_id.as_str()).collect()).collect();
    let mut values: Vec<Vec<String>> = vec![Vec::new(); names.len()];
    for (f, vals) in values.iter_mut().enumerate() {
        let set: std::collections::BTreeSet<&str> = ids.iter().map(|v| v[f]).collect();
        *vals = set.into_iter().map(str::to_string).collect();
        if full && vals.len() < 2 {
            return Err(PoolError::OneValue { factor: names[f].clone(), value: vals[0].clone() });
        }
    }
    let mut cells: BTreeMap<Cell, Vec<usize>> = BTreeMap::new();
    for (i, v) in ids.iter().enumerate() {
        let key = v
            .iter()
            .zip(&values)
            .map(|(id, vals)| ValueId(vals.partition_point(|x| x.as_str() < *id) as u32))
            .collect();
        cells.entry(key).or_default().push(i);
    }
    let total: usize = values.iter().map(Vec::len).product();
    if full && cells.len() < total {
        let example = grid(&values).into_iter().find(|c| !cells.contains_key(c)).map(|c| {
            c.iter()
                .zip(names)
                .zip(&values)
                .map(|((&v, n), vals)| format!("{n}={}", vals[v.0 as usize]))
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

impl TaskPool {
    /// A pool of `tasks`; each draw samples `points` inner-loop and `points` meta-loss
    /// samples. `norm`: the normaliser to use (a resumed model's); `None` computes the
    /// pool's own.
    pub fn new(tasks: Vec<Task>, points: usize, norm: Option<Normalizer>) -> Result<TaskPool, PoolError> {
        let mut store = TaskStore::new(points);
        for t in &tasks {
            store.add_task(t)?;
        }
        TaskPool::over(Arc::new(RwLock::new(store)), points, norm)
    }

    /// A pool of every task in `store` (they must form a full grid). The store's samples
    /// are normalised by `norm` (a resumed model's), or by their own statistics if
    /// `None`: in place, once, unless they carry that normalisation already.
    pub fn over(store: SharedStore, points: usize, norm: Option<Normalizer>) -> Result<TaskPool, PoolError> {
        Self::indexed(store, points, norm, true)
    }

    /// A pool of every task in `store`, whatever grid they form: for reading tasks one
    /// by one (own-sample context extraction needs no other task). Chains need a full
    /// grid: such a pool's `first` and `next` draw any of its cells.
    pub fn over_tasks(store: SharedStore, points: usize, norm: Option<Normalizer>) -> Result<TaskPool, PoolError> {
        Self::indexed(store, points, norm, false)
    }

    fn indexed(store: SharedStore, points: usize, norm: Option<Normalizer>, full: bool) -> Result<TaskPool, PoolError> {
        let mut s = store.write().unwrap_or_else(PoisonError::into_inner);
        if s.is_empty() {
            return Err(PoolError::Empty);
        }
        let (names, dims) = (s.names().to_vec(), s.dims());
        let tasks: Vec<PoolTask> =
            s.tasks().iter().map(|t| PoolTask { id: t.id.clone(), labels: t.labels.clone(), rows: t.rows }).collect();
        let (values, cells) = index(&names, &tasks, full)?;
        let full = full || cells.len() == values.iter().map(Vec::len).product::<usize>();
        let norm = norm.unwrap_or_else(|| s.normalizer());
        s.normalize(&norm)?;
        drop(s);
        Ok(TaskPool {
            store,
            names,
            values: Arc::new(values),
            cells: Arc::new(cells),
            tasks: Arc::new(tasks),
            dims,
            points,
            norm,
            full,
        })
    }

    /// Points per draw (adaptation; as many for the meta-loss).
    pub fn points(&self) -> usize {
        self.points
    }

    /// Whether every combination of the factor values has a task.
    pub fn is_full_grid(&self) -> bool {
        self.full
    }

    /// The store this pool indexes.
    pub fn store(&self) -> &SharedStore {
        &self.store
    }

    /// This pool with `more` tasks, normalised like it (tasks arriving while training).
    /// The tasks go into the shared store (ids it holds are skipped); the pool grows only
    /// if the store then holds a full grid, and otherwise fails, leaving this pool as it
    /// is (e.g. a new terrain whose robots have not all arrived).
    pub fn extended(&self, more: Vec<Task>) -> Result<TaskPool, PoolError> {
        {
            let mut store = self.store.write().unwrap_or_else(PoisonError::into_inner);
            for t in &more {
                store.add_task(t)?;
            }
        }
        TaskPool::over(self.store.clone(), self.points, Some(self.norm.clone()))
    }

    /// Value ids of each factor; a `ValueId(v)` of factor `f` names `values()[f][v]`.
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

    /// The id of a task of this cell (the first collected one).
    pub fn task_id(&self, cell: &[ValueId]) -> Option<&str> {
        self.cells.get(cell).and_then(|t| t.first()).map(|&i| self.tasks[i].id.as_str())
    }

    /// The labels of a task of this cell (the first collected one).
    pub fn labels(&self, cell: &[ValueId]) -> Option<&FactorLabels> {
        self.cells.get(cell).and_then(|t| t.first()).map(|&i| &self.tasks[i].labels)
    }

    /// Every cell, in grid order.
    pub fn cells(&self) -> Vec<Cell> {
        self.cells.keys().cloned().collect()
    }

    /// Per factor, how many values it has.
    pub fn sizes(&self) -> Vec<usize> {
        self.values.iter().map(Vec::len).collect()
    }

    /// Adaptation and test points of a task of this cell, disjoint: `points` each.
    /// `None` if the pool has no such task.
    pub fn split(&self, cell: &[ValueId], rng: &mut ChaCha8Rng) -> Option<(TaskData, TaskData)> {
        self.cells.contains_key(cell).then(|| self.draw(cell, rng))
    }

    /// Test points of a task of this cell (as `TaskSampler::test_data`).
    pub fn test_points(&self, cell: &[ValueId], rng: &mut ChaCha8Rng) -> Option<TaskData> {
        self.split(cell, rng).map(|(_, test)| test)
    }

    /// Adaptation and test points of a task of this cell, disjoint, all from one window
    /// of `window` consecutive samples at a random start (the paper's "20 seconds within
    /// the 40"): `points` to adapt on, the window's other samples to test on (at most
    /// `points`). `None` if the pool has no such task, the task is shorter than the
    /// window, or the window leaves nothing to test on.
    pub fn split_window(&self, cell: &[ValueId], window: usize, rng: &mut ChaCha8Rng) -> Option<(TaskData, TaskData)> {
        let candidates = self.cells.get(cell)?;
        let i = candidates[rng.random_range(0..candidates.len())];
        let rows = self.tasks[i].rows;
        if window > rows || window <= self.points {
            return None;
        }
        let start = rng.random_range(0..=rows - window);
        let test = self.points.min(window - self.points);
        let picked = rand::seq::index::sample(rng, window, self.points + test).into_iter().map(|r| start + r);
        let picked: Vec<usize> = picked.collect();
        Some(self.take(i, &picked))
    }

    /// `2 * points` distinct samples of one task of the cell: (inner-loop, meta-loss),
    /// gathered from the store (normalised there).
    fn draw(&self, cell: &[ValueId], rng: &mut ChaCha8Rng) -> (TaskData, TaskData) {
        let candidates = &self.cells[cell];
        let i = candidates[rng.random_range(0..candidates.len())];
        let rows = rand::seq::index::sample(rng, self.tasks[i].rows, 2 * self.points).into_vec();
        self.take(i, &rows)
    }

    /// Task `i`'s rows `rows`: the first `points` for adaptation, the rest for the test.
    fn take(&self, i: usize, rows: &[usize]) -> (TaskData, TaskData) {
        let store = read(&self.store);
        let take = |rows: &[usize]| {
            let (di, dt) = self.dims;
            let (mut x, mut y) = (Vec::with_capacity(rows.len() * di), Vec::with_capacity(rows.len() * dt));
            store.gather(i, rows, &mut x, &mut y);
            TaskData { x, y, n: rows.len() }
        };
        (take(&rows[..self.points]), take(&rows[self.points..]))
    }

    fn task(&self, cell: Cell, rng: &mut ChaCha8Rng) -> SampledTask {
        let (train, test) = self.draw(&cell, rng);
        SampledTask { factors: cell.into_iter().map(FactorValue::Id).collect(), train, test, mislabeled: None }
    }
}

fn grid(values: &[Vec<String>]) -> Vec<Cell> {
    values.iter().fold(vec![vec![]], |acc, vals| {
        acc.into_iter()
            .flat_map(|c| (0..vals.len() as u32).map(move |v| [c.clone(), vec![ValueId(v)]].concat()))
            .collect()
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
        if !self.full {
            let cell = self.cells.keys().nth(rng.random_range(0..self.cells.len())).cloned().unwrap_or_default();
            return self.task(cell, rng);
        }
        // Drawn as usize, as before ids were typed: the same seeds give the same chains.
        let cell = self.values.iter().map(|vals| ValueId(rng.random_range(0..vals.len()) as u32)).collect();
        self.task(cell, rng)
    }

    /// Each changed factor takes another of its values, uniformly; the grid is full, so
    /// the combination exists.
    fn next(&mut self, prev: &SampledTask, changed: &[usize], rng: &mut ChaCha8Rng) -> SampledTask {
        // A task of another sampler (no cell of this pool) starts a fresh chain.
        let Some(mut cell) = cell_of(&prev.factors).filter(|c| self.full && self.cells.contains_key(c)) else {
            return self.first(rng);
        };
        for &f in changed {
            cell[f] = cell[f].other(self.values[f].len(), rng);
        }
        self.task(cell, rng)
    }

    fn test_data(&mut self, factors: &[FactorValue], rng: &mut ChaCha8Rng) -> Option<TaskData> {
        self.test_points(&cell_of(factors)?, rng)
    }
}
