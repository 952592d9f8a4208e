//! The meta-learner actor: trains a `meta::Learner` from a task sampler, publishes
//! metrics every few meta-steps and model checkpoints (safetensors weights + Adam state)
//! on its `checkpoint` stream, and writes the last good checkpoint to disk. A checkpoint
//! resumes training bit-identically. A non-finite loss stops training with a diagnostic;
//! the weights and the file stay those of the last good step.
//!
//! The learner lives on a `Worker` thread (tch tensors are `Send`, not `Sync`).

use crate::meta::eval::{eval_set, summarize, EVAL_SEED};
use crate::meta::pool_eval::POOL_EVAL_SEED;
use crate::meta::{evaluate_pool, Learner, MetaConfig, MetaError, SineConfig, TaskPool, TaskSampler};
use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{ModelCheckpoint, Task, TaskView};
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

mod inbox;
mod source;

use inbox::Inbox;
use source::sine_sampler;
pub use source::{InputsSourceConfig, RegionConfig, SineSourceConfig, SourceConfig, Start};

pub const CHECKPOINTS: Output<ModelCheckpoint> = Output::new("checkpoint", Plane::Model, Qos::Reliable { depth: 4 });

#[derive(Clone, Debug, Deserialize)]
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
    /// Tasks of the final evaluation (the paper's fixed set; 0 skips it).
    #[serde(default = "default_eval_tasks")]
    pub eval_tasks: usize,
    /// libtorch intra-op threads (the sine network's tensors are too small for more).
    #[serde(default = "default_threads")]
    pub torch_threads: i32,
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

/// Wraps a sampler to poison one step's targets (NaN) when a test's fault plan asks,
/// for the non-finite-loss path; disarmed otherwise.
struct Poisoned {
    inner: Box<dyn TaskSampler>,
    armed: Arc<AtomicBool>,
}

impl Poisoned {
    fn poison(&self, mut t: crate::meta::SampledTask) -> crate::meta::SampledTask {
        if self.armed.load(Ordering::Relaxed) {
            t.test.y.iter_mut().for_each(|v| *v = f32::NAN);
        }
        t
    }
}

impl TaskSampler for Poisoned {
    fn factor_names(&self) -> Vec<String> {
        self.inner.factor_names()
    }
    fn dims(&self) -> (usize, usize) {
        self.inner.dims()
    }
    fn first(&mut self, rng: &mut rand_chacha::ChaCha8Rng) -> crate::meta::SampledTask {
        let t = self.inner.first(rng);
        self.poison(t)
    }
    fn next(
        &mut self,
        prev: &crate::meta::SampledTask,
        changed: &[usize],
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> crate::meta::SampledTask {
        let t = self.inner.next(prev, changed, rng);
        self.poison(t)
    }
    fn test_data(&mut self, factors: &[f64], rng: &mut rand_chacha::ChaCha8Rng) -> Option<crate::meta::TaskData> {
        self.inner.test_data(factors, rng)
    }
}

struct Training {
    learner: Learner,
    samplers: Vec<Box<dyn TaskSampler>>,
    names: Vec<String>,
    poison: Arc<AtomicBool>,
    /// What the final evaluation reads.
    eval: EvalSource,
}

enum EvalSource {
    /// The paper's fixed sine set.
    Sine(SineConfig),
    /// Targets drawn from a pool (the training pool, or a separate collection).
    Pool(TaskPool),
}

/// What survives a restart: the last checkpoint and the losses so far. Arrived tasks are
/// not in it: their input is retained, and the supervisor replays it after a restart.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Progress {
    checkpoint: Option<ModelCheckpoint>,
    last_loss: Option<f64>,
    stopped: Option<String>,
    resumed_at: u64,
}

pub struct MetaLearner {
    cfg: MetaLearnerConfig,
    worker: Worker<Option<Training>>,
    step: u64,
    progress: Progress,
    /// Source `inputs`: the arrived tasks, and the checkpoint to resume from once they
    /// form a pool.
    inbox: Option<Inbox>,
    resume: Option<ModelCheckpoint>,
    /// Arrived tasks that could never join the pool.
    refused: u64,
    /// The checkpoint step of the last snapshot: a new snapshot is due with a new checkpoint.
    snapshotted: Option<u64>,
    /// A test's fault plan: NaN targets at this meta-step.
    nan_at_step: Option<u64>,
}

/// FNV-1a over the sorted task ids: equal digests, equal task sets.
fn digest(ids: &[&str]) -> u64 {
    ids.iter()
        .flat_map(|id| id.bytes().chain([0]))
        .fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

fn err(e: MetaError) -> ActorError {
    ActorError::Failed(e.to_string())
}

/// A checkpoint file, or a config error naming it.
pub(crate) fn read_checkpoint(path: &Path) -> Result<ModelCheckpoint, ActorError> {
    ModelCheckpoint::read(path).map_err(|e| ActorError::Config(e.to_string()))
}

/// The training state from the config, a checkpoint to resume, and (source `inputs`)
/// the pool the arrived tasks formed.
fn build(
    cfg: &MetaLearnerConfig,
    from: Option<&ModelCheckpoint>,
    arrived: Option<TaskPool>,
) -> Result<Training, ActorError> {
    let resumed =
        from.map(|ck| Learner::from_checkpoint(ck).map_err(|e| ActorError::Config(e.to_string()))).transpose()?;
    let (sampler, eval): (Box<dyn TaskSampler>, EvalSource) = match &cfg.source {
        SourceConfig::Sine(src) => (sine_sampler(src)?, EvalSource::Sine(src.sine())),
        SourceConfig::Inputs(_) => {
            let pool = arrived.ok_or_else(|| ActorError::Failed("no tasks have arrived yet".into()))?;
            // The evaluation tasks (`eval_from`) replace this at the end.
            let eval = pool.clone();
            (Box::new(pool), EvalSource::Pool(eval))
        }
    };
    let names = sampler.factor_names();
    let mut learner = match resumed {
        Some((l, trained_on)) => {
            l.check_fits(&trained_on, &names, sampler.dims()).map_err(|e| ActorError::Config(e.to_string()))?;
            l
        }
        None => {
            Learner::new(cfg.meta.clone(), &names, sampler.dims(), 1).map_err(|e| ActorError::Config(e.to_string()))?
        }
    };
    if let EvalSource::Pool(pool) = &eval {
        learner.normalizer = Some(pool.norm.clone());
    }
    let poison = Arc::new(AtomicBool::new(false));
    let samplers: Vec<Box<dyn TaskSampler>> = vec![Box::new(Poisoned { inner: sampler, armed: poison.clone() })];
    Ok(Training { learner, samplers, names, poison, eval })
}

/// The final evaluation as the report's JSON fields.
fn final_eval(t: &mut Training, tasks: usize) -> Result<serde_json::Value, MetaError> {
    if tasks == 0 {
        return Ok(serde_json::json!({}));
    }
    match &mut t.eval {
        EvalSource::Sine(sine) => {
            let set = eval_set(sine.family, sine.shots, tasks, EVAL_SEED, None)?;
            let s = summarize(&t.learner.evaluate(&set.train, &set.test)?[0]);
            Ok(serde_json::json!({ "eval_mse": s.mean, "eval_ci95": s.ci95 }))
        }
        EvalSource::Pool(pool) => {
            let e = evaluate_pool(&t.learner, pool, tasks, POOL_EVAL_SEED)?;
            Ok(serde_json::json!({
                "eval_mse": e.self_adapted.mean,
                "eval_ci95": e.self_adapted.ci95,
                "eval_recombined_mse": e.recombined.map(|s| s.mean),
                "eval_recombined_ci95": e.recombined.map(|s| s.ci95),
                "eval_random_context_mse": e.random_context.map(|s| s.mean),
                "eval_random_context_ci95": e.random_context.map(|s| s.ci95),
            }))
        }
    }
}

fn inbox_for(src: &InputsSourceConfig, resume: Option<&ModelCheckpoint>) -> Result<Inbox, ActorError> {
    let norm = match resume {
        Some(ck) => Learner::from_checkpoint(ck).map_err(|e| ActorError::Config(e.to_string()))?.0.normalizer,
        None => None,
    };
    Ok(Inbox::new(src.points, src.min_tasks, src.start == Start::InputsEnded, norm))
}

impl MetaLearner {
    /// Trains from `pool` from now on: builds the learner on the first pool, swaps the
    /// sampler (and, without an evaluation dataset, the evaluation pool) afterwards.
    async fn install(&mut self, pool: TaskPool) -> Result<(), ActorError> {
        let cfg = self.cfg.clone();
        let resume = self.resume.clone();
        let separate_eval = matches!(&cfg.source, SourceConfig::Inputs(s) if s.eval_from.is_some());
        let step = self
            .worker
            .call(move |t: &mut Option<Training>| -> Result<u64, ActorError> {
                match t {
                    Some(t) => {
                        if !separate_eval {
                            t.eval = EvalSource::Pool(pool.clone());
                        }
                        t.samplers[0] = Box::new(Poisoned { inner: Box::new(pool), armed: t.poison.clone() });
                        Ok(t.learner.step)
                    }
                    None => {
                        let training = build(&cfg, resume.as_ref(), Some(pool))?;
                        let step = training.learner.step;
                        *t = Some(training);
                        Ok(step)
                    }
                }
            })
            .await??;
        self.step = step;
        Ok(())
    }

    async fn publish_checkpoint(&mut self, out: &Outputs) -> Result<(), ActorError> {
        let ck = self
            .worker
            .call(|t| t.as_ref().map(|t| t.learner.checkpoint(&t.names)))
            .await?
            .ok_or_else(|| ActorError::Failed("no learner".into()))?
            .map_err(err)?;
        if let Some(path) = &self.cfg.checkpoint_path {
            ck.write(path).map_err(|e| ActorError::Failed(e.to_string()))?;
        }
        out.send(&CHECKPOINTS, &ck).await?;
        self.progress.checkpoint = Some(ck);
        Ok(())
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

    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError> {
        let resume = cfg.resume_from.as_deref().map(read_checkpoint).transpose()?;
        let (training, inbox) = match &cfg.source {
            // The learner is built when the arrived tasks first form a pool.
            SourceConfig::Inputs(src) => (None, Some(inbox_for(src, resume.as_ref())?)),
            _ => (Some(build(cfg, resume.as_ref(), None)?), None),
        };
        let step = training.as_ref().map_or(resume.as_ref().map_or(0, |c| c.step), |t| t.learner.step);
        let threads = cfg.torch_threads.max(1);
        let worker = Worker::spawn(&format!("{}-learner", ctx.id), move || {
            tch::set_num_threads(threads);
            training
        })?;
        Ok(Self {
            cfg: cfg.clone(),
            worker,
            step,
            progress: Progress { resumed_at: step, ..Progress::default() },
            inbox,
            resume,
            refused: 0,
            snapshotted: None,
            nan_at_step: ctx.faults.nan_targets_at_step,
        })
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if self.step >= self.cfg.steps || self.progress.stopped.is_some() {
            return Ok(Flow::Done);
        }
        if let Some(inbox) = &mut self.inbox {
            if let Some(pool) = inbox.grow() {
                let tasks = pool.len();
                self.install(pool).await?;
                out.metrics(self.step, &[("pool_tasks", tasks as f64)]).await?;
            }
        }
        if let Some(inbox) = &self.inbox {
            if inbox.pool().is_none() {
                if inbox.ended {
                    return Err(ActorError::Config(format!(
                        "the inputs ended with {} tasks that never formed a pool: {}",
                        inbox.pending(),
                        inbox.waiting_for.as_deref().unwrap_or("no task arrived")
                    )));
                }
                return Ok(Flow::Waiting);
            }
        }
        let chunk = self.cfg.metrics_every.max(1).min(self.cfg.steps - self.step);
        let poison = self.nan_at_step;
        let (outcome, step) = self
            .worker
            .call(move |t| {
                let Some(t) = t.as_mut() else { return (Err(MetaError::Config("no learner".into())), 0) };
                let mut last = None;
                for _ in 0..chunk {
                    let at = t.learner.step;
                    t.poison.store(poison == Some(at), Ordering::Relaxed);
                    match t.learner.meta_step(&mut t.samplers) {
                        Ok(l) => last = Some(l),
                        Err(e) => return (Err(e), at),
                    }
                }
                (Ok(last), t.learner.step)
            })
            .await?;
        match outcome {
            Ok(Some(loss)) => {
                self.step = step;
                let (basic, recomb) = (loss.basic[0], loss.recombination[0]);
                self.progress.last_loss = Some(basic + recomb);
                out.metrics(step, &[("meta_loss", basic), ("recombination_loss", recomb)]).await?;
                if step.is_multiple_of(self.cfg.checkpoint_every.max(1)) || step >= self.cfg.steps {
                    self.publish_checkpoint(out).await?;
                }
                Ok(Flow::More)
            }
            Ok(None) => Ok(Flow::Done),
            Err(e @ MetaError::NonFinite { .. }) => {
                tracing::error!(actor = "meta_learner", error = %e, "training stopped; the last good checkpoint is kept");
                out.metrics(step, &[("non_finite_loss", 1.0)]).await?;
                self.step = step;
                self.progress.stopped = Some(e.to_string());
                Ok(Flow::Done)
            }
            Err(e) => Err(err(e)),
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
        let for_eval = matches!(&self.cfg.source, SourceConfig::Inputs(s) if s.eval_from.as_deref() == Some(msg.envelope.sender.as_str()));
        if let Err(e) = inbox.offer(&task, for_eval) {
            self.refused += 1;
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
        if let Some(eval) = self.inbox.as_ref().and_then(Inbox::eval_pool) {
            let eval = eval.map_err(|e| ActorError::Config(format!("the evaluation tasks: {e}")))?;
            self.worker.call(move |t| t.as_mut().map(|t| t.eval = EvalSource::Pool(eval))).await?;
        }
        let eval_tasks = self.cfg.eval_tasks;
        let eval = self
            .worker
            .call(move |t| t.as_mut().map(|t| final_eval(t, eval_tasks)).transpose())
            .await?
            .map_err(err)?
            .unwrap_or_else(|| serde_json::json!({}));
        let timing = self.worker.call(|t| t.as_ref().map(|t| t.learner.timing.clone())).await?;
        let mut report = serde_json::json!({
            "method": self.cfg.meta.method.name(),
            "steps": self.step,
            "resumed_at": self.progress.resumed_at,
            "last_loss": self.progress.last_loss,
            "eval_mse": null,
            "eval_ci95": null,
            "checkpoint_step": self.progress.checkpoint.as_ref().map(|c| c.step),
            "stopped": self.progress.stopped,
            "timing": timing,
        });
        if let (Some(r), Some(inbox)) = (report.as_object_mut(), &self.inbox) {
            r.insert("pool_tasks".into(), inbox.pool().map_or(0, TaskPool::len).into());
            r.insert("pool_ids_digest".into(), inbox.pool().map_or(0, |p| digest(&p.task_ids())).into());
            r.insert("pending_tasks".into(), inbox.pending().into());
            r.insert("repeated_tasks".into(), inbox.repeated.into());
            let store = inbox.store().read().unwrap_or_else(std::sync::PoisonError::into_inner);
            r.insert("store_samples".into(), store.samples().into());
            r.insert("store_bytes".into(), store.bytes().into());
            r.insert("refused_tasks".into(), self.refused.into());
        }
        if let (Some(r), serde_json::Value::Object(e)) = (report.as_object_mut(), eval) {
            r.extend(e);
        }
        Ok(report)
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
        if let SourceConfig::Inputs(src) = &self.cfg.source {
            // The supervisor replays every arrived task into a fresh inbox next; the
            // pool they form resumes from the last checkpoint.
            if let Some(ck) = self.progress.checkpoint.clone() {
                self.inbox = Some(inbox_for(src, Some(&ck))?);
                self.step = ck.step;
                self.resume = Some(ck);
            }
            return Ok(());
        }
        if let Some(ck) = self.progress.checkpoint.clone() {
            let training = build(&self.cfg, Some(&ck), None)?;
            self.step = training.learner.step;
            self.worker = Worker::spawn("meta-learner-restored", move || Some(training))?;
        }
        Ok(())
    }
}
