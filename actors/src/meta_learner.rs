//! The meta-learner actor: a thin adapter over `meta::Training`. It feeds arriving tasks
//! into an `Inbox` (source `inputs`), trains in chunks of `metrics_every` meta-steps on a
//! `Worker` thread (tch tensors are `Send`, not `Sync`), publishes metrics and model
//! checkpoints (safetensors weights + Adam state) on `checkpoint`, and writes the last good
//! checkpoint to disk. A checkpoint resumes training bit-identically. A non-finite loss
//! stops training with a diagnostic; the weights and the file stay those of the last good
//! step.

use crate::meta::inbox::InboxReport;
use crate::meta::{DeviceSetting, FinalEval, Inbox, MetaConfig, MetaError, SourceConfig, TaskPool, Timing, Training};
pub use crate::meta_curve::CurvePoint;
use crate::meta_curve::{read_curve, write_curve};
use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{ModelCheckpoint, Task, TaskView};
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub use crate::meta::{InputsSourceConfig, RegionConfig, SineSourceConfig};

pub const CHECKPOINTS: Output<ModelCheckpoint> = Output::new("checkpoint", Plane::Model, Qos::Reliable { depth: 4 });

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MetaLearnerConfig {
    pub meta: MetaConfig,
    pub source: SourceConfig,
    /// Meta-steps to train in total (a resumed run counts the steps it resumed from).
    pub steps: u64,
    #[serde(default = "default_metrics_every")]
    pub metrics_every: u64,
    /// Publish (and write) a checkpoint every this many meta-steps, and at the end.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// The last good checkpoint is kept here (written atomically).
    #[serde(default)]
    pub checkpoint_path: Option<PathBuf>,
    /// Start from this checkpoint file instead of fresh weights.
    #[serde(default)]
    pub resume_from: Option<PathBuf>,
    /// Go on from `checkpoint_path` when that file is there (a training spread over
    /// several starts: stop it, start the same topology again); fresh weights when it is
    /// not. The checkpoint's own settings are the run's (as with `resume_from`).
    #[serde(default)]
    pub resume: bool,
    /// Tasks of the final evaluation (the paper's fixed set; 0 skips it).
    #[serde(default = "default_eval_tasks")]
    pub eval_tasks: usize,
    /// Evaluate along training, every this many meta-steps (0: only at the end), as the
    /// final evaluation does: a learning curve in the report and as metrics.
    #[serde(default)]
    pub eval_every: u64,
    /// Also write that curve here as CSV (`dmcm go1 curves` plots it), after every
    /// evaluation; a resumed run keeps the file's rows up to the checkpoint's step.
    #[serde(default)]
    pub curve_csv: Option<PathBuf>,
    /// libtorch intra-op threads (the sine network's tensors are too small for more).
    #[serde(default = "default_threads")]
    pub torch_threads: i32,
    /// Where the model trains: "cpu" (default), "cuda", "cuda:N".
    #[serde(default)]
    pub device: DeviceSetting,
}

fn default_metrics_every() -> u64 {
    10
}
fn default_checkpoint_every() -> u64 {
    100
}
fn default_threads() -> i32 {
    1
}
fn default_eval_tasks() -> usize {
    crate::meta::eval::EVAL_TASKS
}

impl MetaLearnerConfig {
    /// The checkpoint file to start from: `resume_from`, or with `resume` the
    /// `checkpoint_path` if it is there.
    pub fn resume_path(&self) -> Result<Option<PathBuf>, ActorError> {
        match (&self.resume_from, self.resume, &self.checkpoint_path) {
            (Some(_), true, _) => Err(ActorError::Config(
                "both resume_from and resume are set: resume goes on from checkpoint_path; give one".into(),
            )),
            (None, true, None) => Err(ActorError::Config("resume = true needs a checkpoint_path to go on from".into())),
            (None, true, Some(p)) => Ok(p.exists().then(|| p.clone())),
            (from, false, _) => Ok(from.clone()),
        }
    }

    /// The upstream actor whose tasks are the final evaluation's, if any.
    pub fn eval_from(&self) -> Option<&str> {
        match &self.source {
            SourceConfig::Inputs(s) => s.eval_from.as_deref(),
            SourceConfig::Sine(_) => None,
        }
    }
}

/// What survives a restart: the last checkpoint and the losses so far. Arrived tasks are
/// not in it: their input is retained, and the supervisor replays it after a restart.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Progress {
    checkpoint: Option<ModelCheckpoint>,
    last_loss: Option<f64>,
    stopped: Option<String>,
    resumed_at: u64,
    /// The evaluation along training so far.
    #[serde(default)]
    curve: Vec<CurvePoint>,
}

/// The actor's report.
#[derive(Serialize)]
struct Report {
    method: &'static str,
    steps: u64,
    resumed_at: u64,
    last_loss: Option<f64>,
    checkpoint_step: Option<u64>,
    stopped: Option<String>,
    timing: Option<Timing>,
    curve: Vec<CurvePoint>,
    #[serde(flatten)]
    eval: FinalEval,
    #[serde(flatten)]
    store: Option<InboxReport>,
}

pub struct MetaLearner {
    cfg: MetaLearnerConfig,
    worker: Worker<Option<Training>>,
    step: u64,
    progress: Progress,
    /// Source `inputs`: the arrived tasks; training is built when they first form a pool,
    /// from `resume` if set.
    inbox: Option<Inbox>,
    resume: Option<ModelCheckpoint>,
    /// The checkpoint step of the last snapshot: a new snapshot is due with a new checkpoint.
    snapshotted: Option<u64>,
    /// A test's fault plan: NaN targets at this meta-step.
    nan_at_step: Option<u64>,
}

fn failed(e: MetaError) -> ActorError {
    ActorError::Failed(e.to_string())
}

fn config(e: MetaError) -> ActorError {
    ActorError::Config(e.to_string())
}

/// A resumed run's curve so far: the rows of `curve_csv` up to the checkpoint's step.
fn resumed_curve(cfg: &MetaLearnerConfig, resume: Option<&ModelCheckpoint>) -> Result<Vec<CurvePoint>, ActorError> {
    match (resume, &cfg.curve_csv) {
        (Some(ck), Some(path)) => {
            let curve = read_curve(path).map_err(|e| ActorError::Config(e.to_string()))?;
            Ok(curve.into_iter().filter(|p| p.step <= ck.step).collect())
        }
        _ => Ok(vec![]),
    }
}

/// A checkpoint file, or a config error naming it.
pub(crate) fn read_checkpoint(path: &Path) -> Result<ModelCheckpoint, ActorError> {
    ModelCheckpoint::read(path).map_err(|e| ActorError::Config(e.to_string()))
}

impl MetaLearner {
    /// Trains from `pool` from now on: builds the training on the first pool, swaps the
    /// sampler (and, without an evaluation dataset, the evaluation pool) afterwards.
    async fn install(&mut self, pool: TaskPool) -> Result<(), ActorError> {
        let (cfg, resume, keep_eval) = (self.cfg.clone(), self.resume.clone(), self.cfg.eval_from().is_some());
        self.step = self
            .worker
            .call(move |t: &mut Option<Training>| -> Result<u64, ActorError> {
                match t {
                    Some(t) => t.swap_pool(pool, keep_eval),
                    None => {
                        let device = cfg.device.device().map_err(config)?;
                        let training = Training::new(&cfg.meta, &cfg.source, resume.as_ref(), Some(pool), device);
                        *t = Some(training.map_err(config)?)
                    }
                }
                Ok(t.as_ref().map_or(0, Training::step))
            })
            .await??;
        Ok(())
    }

    async fn publish_checkpoint(&mut self, out: &Outputs) -> Result<(), ActorError> {
        let ck = self
            .worker
            .call(|t| t.as_ref().map(Training::checkpoint))
            .await?
            .ok_or_else(|| ActorError::Failed("no learner".into()))?
            .map_err(failed)?;
        if let Some(path) = &self.cfg.checkpoint_path {
            ck.write(path).map_err(|e| ActorError::Failed(e.to_string()))?;
        }
        out.send(&CHECKPOINTS, &ck).await?;
        self.progress.checkpoint = Some(ck);
        Ok(())
    }

    /// The evaluation tasks as the evaluation pool, if a separate set has arrived.
    async fn install_eval_pool(&mut self) -> Result<(), ActorError> {
        if let Some(eval) = self.inbox.as_ref().and_then(Inbox::eval_pool) {
            let eval = eval.map_err(|e| ActorError::Config(format!("the evaluation tasks: {e}")))?;
            self.worker.call(move |t| t.as_mut().map(|t| t.eval = crate::meta::EvalSource::Pool(eval))).await?;
        }
        Ok(())
    }

    /// One point of the learning curve: the final evaluation at this step.
    async fn evaluate_along(&mut self, step: u64, out: &Outputs) -> Result<(), ActorError> {
        self.install_eval_pool().await?;
        let tasks = self.cfg.eval_tasks;
        let eval = self
            .worker
            .call(move |t| t.as_mut().map(|t| t.final_eval(tasks)).transpose())
            .await?
            .map_err(failed)?
            .unwrap_or_default();
        let mut values = vec![];
        for (name, v) in [
            ("eval_mse", eval.eval_mse),
            ("eval_recombined_mse", eval.eval_recombined_mse),
            ("eval_random_context_mse", eval.eval_random_context_mse),
            ("eval_gap", eval.eval_gap),
        ] {
            values.extend(v.map(|v| (name, v)));
        }
        out.metrics(step, &values).await?;
        self.progress.curve.push(CurvePoint { step, eval });
        if let Some(path) = &self.cfg.curve_csv {
            write_curve(path, &self.progress.curve).map_err(|e| ActorError::Failed(e.to_string()))?;
        }
        Ok(())
    }

    /// Source `inputs`: installs a grown pool; `false` while no pool has formed yet.
    async fn pool_ready(&mut self, out: &Outputs) -> Result<bool, ActorError> {
        let Some(inbox) = &mut self.inbox else { return Ok(true) };
        if let Some(pool) = inbox.grow() {
            let tasks = pool.len();
            self.install(pool).await?;
            out.metrics(self.step, &[("pool_tasks", tasks as f64)]).await?;
            return Ok(true);
        }
        let Some(inbox) = &self.inbox else { return Ok(true) };
        if inbox.pool().is_none() && inbox.ended {
            return Err(ActorError::Config(format!(
                "the inputs ended with {} tasks that never formed a pool: {}",
                inbox.pending(),
                inbox.waiting_for.as_deref().unwrap_or("no task arrived")
            )));
        }
        Ok(inbox.pool().is_some())
    }
}

impl Actor for MetaLearner {
    type Config = MetaLearnerConfig;
    type State = Progress;
    const KIND: &'static str = "meta_learner";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![CHECKPOINTS.spec()]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        vec![Input::<Task>::retained()]
    }

    fn named_senders(cfg: &Self::Config) -> Vec<String> {
        cfg.eval_from().map(str::to_string).into_iter().collect()
    }

    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError> {
        // A device that is not there fails the actor at once, not when tasks have come.
        let device = cfg.device.device().map_err(config)?;
        let resume = cfg.resume_path()?.as_deref().map(read_checkpoint).transpose()?;
        let (training, inbox) = match &cfg.source {
            SourceConfig::Inputs(src) => (None, Some(Inbox::for_source(src, resume.as_ref()).map_err(config)?)),
            SourceConfig::Sine(_) => {
                (Some(Training::new(&cfg.meta, &cfg.source, resume.as_ref(), None, device).map_err(config)?), None)
            }
        };
        let step = training.as_ref().map_or(resume.as_ref().map_or(0, |c| c.step), Training::step);
        let threads = cfg.torch_threads.max(1);
        let worker = Worker::spawn(&format!("{}-learner", ctx.id), move || {
            tch::set_num_threads(threads);
            training
        })?;
        Ok(Self {
            cfg: cfg.clone(),
            worker,
            step,
            progress: Progress { resumed_at: step, curve: resumed_curve(cfg, resume.as_ref())?, ..Progress::default() },
            inbox,
            resume,
            snapshotted: None,
            nan_at_step: ctx.faults.nan_targets_at_step,
        })
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if self.step >= self.cfg.steps || self.progress.stopped.is_some() {
            return Ok(Flow::Done);
        }
        if !self.pool_ready(out).await? {
            return Ok(Flow::Waiting);
        }
        let chunk = self.cfg.metrics_every.max(1).min(self.cfg.steps - self.step);
        let poison = self.nan_at_step;
        let outcome = self
            .worker
            .call(move |t| match t.as_mut() {
                Some(t) => t.train(chunk, poison).map(|loss| (loss, t.step())),
                None => Err((MetaError::Config("no learner".into()), 0)),
            })
            .await?;
        match outcome {
            Ok((Some(loss), step)) => {
                self.step = step;
                let (basic, recomb) = (loss.basic[0], loss.recombination[0]);
                self.progress.last_loss = Some(basic + recomb);
                out.metrics(step, &[("meta_loss", basic), ("recombination_loss", recomb)]).await?;
                if self.cfg.eval_every > 0 && step.is_multiple_of(self.cfg.eval_every) {
                    self.evaluate_along(step, out).await?;
                }
                if step.is_multiple_of(self.cfg.checkpoint_every.max(1)) || step >= self.cfg.steps {
                    self.publish_checkpoint(out).await?;
                }
                Ok(Flow::More)
            }
            Ok((None, _)) => Ok(Flow::Done),
            Err((e @ MetaError::NonFinite { .. }, step)) => {
                tracing::error!(actor = "meta_learner", error = %e, "training stopped; the last good checkpoint is kept");
                out.metrics(step, &[("non_finite_loss", 1.0)]).await?;
                self.step = step;
                self.progress.stopped = Some(e.to_string());
                Ok(Flow::Done)
            }
            Err((e, _)) => Err(failed(e)),
        }
    }

    async fn handle(&mut self, msg: Inbound<'_>, _out: &Outputs) -> Result<(), ActorError> {
        let Some(inbox) = &mut self.inbox else {
            tracing::warn!(
                actor = "meta_learner",
                key = msg.key,
                "a message arrived but the source is not `inputs`; ignored"
            );
            return Ok(());
        };
        // Read in place: the samples go from the message straight into the store.
        let task: TaskView = msg.envelope.decode_view::<Task, TaskView>()?;
        let for_eval = self.cfg.eval_from() == Some(msg.envelope.sender.as_str());
        if let Err(e) = inbox.offer(&task, for_eval) {
            tracing::warn!(actor = "meta_learner", task = %task.task_id, error = %e, "task refused: it can never join the pool");
        }
        Ok(())
    }

    fn inputs_ended(&mut self) {
        if let Some(inbox) = &mut self.inbox {
            inbox.ended = true;
        }
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        self.install_eval_pool().await?;
        let tasks = self.cfg.eval_tasks;
        let (eval, timing) = self
            .worker
            .call(move |t| match t.as_mut() {
                Some(t) => t.final_eval(tasks).map(|e| (e, Some(t.timing().clone()))),
                None => Ok((FinalEval::default(), None)),
            })
            .await?
            .map_err(failed)?;
        let report = Report {
            method: self.cfg.meta.method.name(),
            steps: self.step,
            resumed_at: self.progress.resumed_at,
            last_loss: self.progress.last_loss,
            checkpoint_step: self.progress.checkpoint.as_ref().map(|c| c.step),
            stopped: self.progress.stopped.clone(),
            timing,
            curve: self.progress.curve.clone(),
            eval,
            store: self.inbox.as_ref().map(Inbox::report),
        };
        serde_json::to_value(report).map_err(|e| ActorError::Failed(e.to_string()))
    }

    fn snapshot(&mut self) -> Option<Progress> {
        self.snapshotted = self.progress.checkpoint.as_ref().map(|c| c.step);
        Some(self.progress.clone())
    }

    /// Between checkpoints a restart resumes from the last one anyway.
    fn snapshot_due(&self) -> bool {
        self.progress.checkpoint.as_ref().map(|c| c.step) != self.snapshotted
    }

    fn restore(&mut self, state: Progress) -> Result<(), ActorError> {
        self.progress = state;
        self.snapshotted = self.progress.checkpoint.as_ref().map(|c| c.step);
        let Some(ck) = self.progress.checkpoint.clone() else { return Ok(()) };
        match &self.cfg.source {
            // The supervisor replays every arrived task into a fresh inbox next; the pool
            // they form resumes from the last checkpoint.
            SourceConfig::Inputs(src) => {
                self.inbox = Some(Inbox::for_source(src, Some(&ck)).map_err(config)?);
                self.step = ck.step;
                self.resume = Some(ck);
            }
            SourceConfig::Sine(_) => {
                let device = self.cfg.device.device().map_err(config)?;
                let training =
                    Training::new(&self.cfg.meta, &self.cfg.source, Some(&ck), None, device).map_err(config)?;
                self.step = training.step();
                self.worker = Worker::spawn("meta-learner-restored", move || Some(training))?;
            }
        }
        Ok(())
    }
}
