//! Plays a recorded dataset (an MCAP file `dmcm collect` wrote) into a topology: its
//! tasks, in recorded order, on this actor's `task` stream, so a learner or a context
//! extractor gets collected tasks by the same road as live collectors' (the bus), and a
//! topology names every input it has. The file is read on a thread of its own a few
//! tasks ahead; a restart goes on from the first task not yet published.

use dmcm_common::actor::{Actor, ActorError, Ctx, Flow, Output, OutputSpec, Outputs};
use dmcm_common::bus::{stream_tasks, DatasetError, Qos};
use dmcm_common::schema::Task;
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use tokio::sync::mpsc::Receiver;

pub const TASKS: Output<Task> = Output::new("task", Plane::Data, Qos::TASKS);

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSourceConfig {
    pub dataset: PathBuf,
}

/// How many of the file's tasks are out (the snapshot).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Progress {
    published: u64,
}

pub struct DatasetSource {
    cfg: DatasetSourceConfig,
    progress: Progress,
    /// Opened at the first step, after a restart's snapshot is back.
    tasks: Option<Receiver<Result<Task, DatasetError>>>,
}

impl Actor for DatasetSource {
    type Config = DatasetSourceConfig;
    type State = Progress;
    const KIND: &'static str = "dataset_source";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![TASKS.spec()]
    }

    fn new(cfg: &Self::Config, _ctx: &Ctx) -> Result<Self, ActorError> {
        if !cfg.dataset.is_file() {
            return Err(ActorError::Config(format!("dataset_source: no file {}", cfg.dataset.display())));
        }
        Ok(Self { cfg: cfg.clone(), progress: Progress::default(), tasks: None })
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        let tasks = match &mut self.tasks {
            Some(t) => t,
            None => self.tasks.insert(
                stream_tasks(&self.cfg.dataset, self.progress.published, 4)
                    .map_err(|e| ActorError::Config(e.to_string()))?,
            ),
        };
        match tasks.recv().await {
            Some(Ok(task)) => {
                out.send(&TASKS, &task).await?;
                self.progress.published += 1;
                Ok(Flow::More)
            }
            Some(Err(e)) => Err(ActorError::Config(e.to_string())),
            None => Ok(Flow::Done),
        }
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        Ok(serde_json::json!({ "published": self.progress.published, "dataset": self.cfg.dataset }))
    }

    fn snapshot(&mut self) -> Option<Progress> {
        Some(self.progress.clone())
    }

    fn restore(&mut self, state: Progress) -> Result<(), ActorError> {
        self.progress = state;
        Ok(())
    }
}
