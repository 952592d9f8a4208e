//! Blocking work (a MuJoCo step, a tch update) runs on dedicated threads, never on the
//! async executor. A [`Worker`] owns state that must stay on one thread (a tch model is
//! `Send` but not `Sync`) and runs closures on it.

use super::ActorError;
use std::sync::mpsc;
use tokio::sync::oneshot;

type Job<S> = Box<dyn FnOnce(&mut S) + Send>;

/// A thread that owns `S` and runs jobs on it in order.
pub struct Worker<S> {
    jobs: mpsc::Sender<Job<S>>,
}

impl<S: 'static> Worker<S> {
    /// Starts the thread; `init` builds the state on it.
    pub fn spawn<F>(name: &str, init: F) -> Result<Self, ActorError>
    where
        F: FnOnce() -> S + Send + 'static,
    {
        let (tx, rx) = mpsc::channel::<Job<S>>();
        std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || {
                let mut state = init();
                while let Ok(job) = rx.recv() {
                    job(&mut state);
                }
            })
            .map_err(|e| ActorError::Failed(format!("spawning worker thread {name}: {e}")))?;
        Ok(Self { jobs: tx })
    }

    /// Runs `f` on the worker's thread and waits for its result without blocking the executor.
    pub async fn call<R, F>(&self, f: F) -> Result<R, ActorError>
    where
        R: Send + 'static,
        F: FnOnce(&mut S) -> R + Send + 'static,
    {
        let (tx, rx) = oneshot::channel();
        let job: Job<S> = Box::new(move |s| {
            let _ = tx.send(f(s));
        });
        self.jobs.send(job).map_err(|_| ActorError::Failed("worker thread is gone".into()))?;
        rx.await.map_err(|_| ActorError::Failed("worker thread panicked".into()))
    }
}

/// Runs one blocking closure on tokio's blocking pool.
pub async fn run_blocking<R, F>(f: F) -> Result<R, ActorError>
where
    R: Send + 'static,
    F: FnOnce() -> R + Send + 'static,
{
    tokio::task::spawn_blocking(f).await.map_err(|e| ActorError::Failed(format!("blocking task: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn worker_keeps_state_on_its_thread() {
        let w = Worker::spawn("test-worker", || 0u64).unwrap();
        for _ in 0..3 {
            w.call(|n| *n += 1).await.unwrap();
        }
        let (n, name) = w.call(|n| (*n, std::thread::current().name().map(String::from))).await.unwrap();
        assert_eq!((n, name.as_deref()), (3, Some("test-worker")));
    }
}
