//! Tasks arriving on the meta-learner's inputs, on their way into its pool. They wait
//! until, together with the pool, they form a full grid of factor values (a chain needs
//! every combination); then the pool grows by all of them at once.

use crate::meta::{Normalizer, PoolError, TaskPool};
use dmcm_common::schema::Task;

pub struct Inbox {
    points: usize,
    min_tasks: usize,
    pending: Vec<Task>,
    pool: Option<TaskPool>,
    /// A resumed model's normalisation, used for the first pool.
    norm: Option<Normalizer>,
    /// Why the pending tasks could not join yet.
    pub waiting_for: Option<String>,
    pub ended: bool,
}

impl Inbox {
    pub fn new(points: usize, min_tasks: usize, norm: Option<Normalizer>) -> Inbox {
        Inbox { points, min_tasks, pending: Vec::new(), pool: None, norm, waiting_for: None, ended: false }
    }

    /// Takes an arrived task, or refuses one that can never join the pool (other
    /// factors, other point dimensions, too few samples), saying why.
    pub fn offer(&mut self, task: Task) -> Result<(), PoolError> {
        if let Some(pool) = &self.pool {
            pool.check(&task)?;
        } else if let Some(first) = self.pending.first() {
            TaskPool::check_like(first, &task, self.points)?;
        } else {
            TaskPool::check_like(&task, &task, self.points)?;
        }
        self.pending.push(task);
        Ok(())
    }

    pub fn pool(&self) -> Option<&TaskPool> {
        self.pool.as_ref()
    }

    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// The pool grown by the pending tasks, when they complete a grid; `None` while
    /// they do not (the reason is kept in `waiting_for`).
    pub fn grow(&mut self) -> Option<TaskPool> {
        if self.pending.is_empty() {
            return None;
        }
        let total = self.pending.len() + self.pool.as_ref().map_or(0, TaskPool::len);
        if total < self.min_tasks {
            self.waiting_for = Some(format!("{total} tasks of the {} to wait for", self.min_tasks));
            return None;
        }
        let grown = match &self.pool {
            None => TaskPool::new(self.pending.clone(), self.points, self.norm.clone()),
            Some(pool) => pool.extended(self.pending.clone()),
        };
        match grown {
            Ok(pool) => {
                self.pending.clear();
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
