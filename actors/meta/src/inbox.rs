//! Tasks arriving on the meta-learner's inputs go straight into its `TaskStore` (read in
//! place from the message, one copy). The store knows at once whether they form a full
//! grid of factor values (a chain needs every combination); when they do and new tasks
//! have come since, the training pool becomes an index over all of them.

use crate::source::{InputsSourceConfig, Start};
use crate::{Learner, MetaError, Normalizer, PoolError, SharedStore, TaskPool, TaskStore};
use dmcm_schema::{ModelCheckpoint, TaskView};
use serde::Serialize;
use std::sync::{Arc, PoisonError, RwLock};

pub struct Inbox {
    points: usize,
    min_tasks: usize,
    /// Train only once the inputs have ended (a recorded dataset, as one pool).
    at_end: bool,
    store: SharedStore,
    /// The final evaluation's tasks (`eval_from`), apart from the training tasks.
    pub eval: SharedStore,
    pool: Option<TaskPool>,
    /// A resumed model's normalisation, used for the first pool.
    norm: Option<Normalizer>,
    /// Why the stored tasks could not form a pool yet.
    pub waiting_for: Option<String>,
    pub ended: bool,
    /// Arrivals whose id the store held already.
    pub repeated: u64,
    /// Arrivals that could never join the pool.
    pub refused: u64,
}

/// What arrived and what the pool holds.
#[derive(Clone, Debug, Serialize)]
pub struct InboxReport {
    pub pool_tasks: usize,
    /// FNV-1a over the pool's sorted task ids: equal digests, equal task sets.
    pub pool_ids_digest: u64,
    pub pending_tasks: usize,
    pub repeated_tasks: u64,
    pub refused_tasks: u64,
    pub store_samples: usize,
    pub store_bytes: usize,
}

fn digest(ids: &[&str]) -> u64 {
    ids.iter()
        .flat_map(|id| id.bytes().chain([0]))
        .fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

impl Inbox {
    pub fn new(points: usize, min_tasks: usize, at_end: bool, norm: Option<Normalizer>) -> Inbox {
        let store = || Arc::new(RwLock::new(TaskStore::new(points)));
        Inbox {
            points,
            min_tasks,
            at_end,
            store: store(),
            eval: store(),
            pool: None,
            norm,
            waiting_for: None,
            ended: false,
            repeated: 0,
            refused: 0,
        }
    }

    /// An empty inbox for `src`; a resumed model's normaliser is kept for the first pool.
    pub fn for_source(src: &InputsSourceConfig, resume: Option<&ModelCheckpoint>) -> Result<Inbox, MetaError> {
        let norm = resume.map(Learner::from_checkpoint).transpose()?.and_then(|(l, _)| l.normalizer);
        Ok(Inbox::new(src.points, src.min_tasks, src.start == Start::InputsEnded, norm))
    }

    pub fn report(&self) -> InboxReport {
        let store = self.store.read().unwrap_or_else(PoisonError::into_inner);
        InboxReport {
            pool_tasks: self.pool.as_ref().map_or(0, TaskPool::len),
            pool_ids_digest: self.pool.as_ref().map_or(0, |p| digest(&p.task_ids())),
            pending_tasks: store.len() - self.pool.as_ref().map_or(0, TaskPool::len),
            repeated_tasks: self.repeated,
            refused_tasks: self.refused,
            store_samples: store.samples(),
            store_bytes: store.bytes(),
        }
    }

    /// Stores an arrived task, or refuses one that can never join the pool (other
    /// factors, other point dimensions, too few samples), saying why.
    pub fn offer(&mut self, task: &TaskView<'_>, for_eval: bool) -> Result<(), PoolError> {
        let store = if for_eval { &self.eval } else { &self.store };
        let mut store = store.write().unwrap_or_else(PoisonError::into_inner);
        match store.add_view(task) {
            Ok(true) => {}
            Ok(false) => self.repeated += 1,
            Err(e) => {
                self.refused += 1;
                return Err(e);
            }
        }
        Ok(())
    }

    /// The evaluation tasks as a pool normalised like the training pool, if any came.
    pub fn eval_pool(&self) -> Option<Result<TaskPool, PoolError>> {
        let pool = self.pool.as_ref()?;
        let empty = self.eval.read().unwrap_or_else(PoisonError::into_inner).is_empty();
        (!empty).then(|| TaskPool::over(self.eval.clone(), self.points, Some(pool.norm.clone())))
    }

    pub fn pool(&self) -> Option<&TaskPool> {
        self.pool.as_ref()
    }

    pub fn store(&self) -> &SharedStore {
        &self.store
    }

    /// Stored tasks not in the pool yet.
    pub fn pending(&self) -> usize {
        let stored = self.store.read().unwrap_or_else(PoisonError::into_inner).len();
        stored - self.pool.as_ref().map_or(0, TaskPool::len)
    }

    /// The pool over every stored task, when tasks came since the last one and they all
    /// form a full grid; `None` otherwise (the reason is kept in `waiting_for`).
    pub fn grow(&mut self) -> Option<TaskPool> {
        let (total, full) = {
            let store = self.store.read().unwrap_or_else(PoisonError::into_inner);
            (store.len(), store.is_full_grid())
        };
        if total == self.pool.as_ref().map_or(0, TaskPool::len) {
            return None;
        }
        if self.at_end && !self.ended {
            self.waiting_for = Some("training starts once the inputs have ended".into());
            return None;
        }
        if total < self.min_tasks {
            self.waiting_for = Some(format!("{total} tasks of the {} to wait for", self.min_tasks));
            return None;
        }
        // The full check (and its message) only when the counts say it can pass, or to
        // say why once the inputs have ended.
        if !full && !self.ended {
            self.waiting_for = Some("the stored tasks are not a full grid yet".into());
            return None;
        }
        let norm = self.pool.as_ref().map(|p| p.norm.clone()).or_else(|| self.norm.clone());
        match TaskPool::over(self.store.clone(), self.points, norm) {
            Ok(pool) => {
                self.waiting_for = None;
                self.pool = Some(pool.clone());
                Some(pool)
            }
            Err(e) => {
                self.waiting_for = Some(e.to_string());
                None
            }
        }
    }
}
