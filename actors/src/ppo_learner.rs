//! The PPO-learner actor: trains a Go1 locomotion policy with PPO in its own MuJoCo
//! worlds. With `contexts = "inputs"` (multi-DMCM) its observation carries terrain and
//! robot contexts drawn per episode from the `TaskContexts` that arrive on its input (a
//! context extractor's stream): it trains once that input has ended; `assignment` picks
//! how each episode draws them (probabilistic, deterministic or wrong: the paper's policy
//! variants; a CAVIA extractor's one context gives single-CAVIA). With `"none"` it
//! trains a vanilla policy at once. Metrics every `metrics_every` iterations; at the end
//! the policy's weights go out as a `ModelCheckpoint` on its `policy` stream (and to
//! `policy_path`).
//!
//! With `[workers]` it steps no worlds of its own: rollout workers (`ppo_rollout_worker`,
//! in this process or others) act with the weights it publishes on `weights` after every
//! update, and it updates once `per_update` of their rollouts are in hand. A rollout
//! whose policy is more than `max_staleness` versions behind is dropped and counted; the
//! ones within the bound are corrected by PPO's own ratio (against the log-probabilities
//! of the policy that acted, which they carry). With contexts, the learner and its
//! workers each read the extractor's stream: training starts once it has ended, while the
//! rollout inputs stay open (`Actor::input_ended`).

use crate::ppo::contexts::Assignment;
use crate::ppo::{ContextBank, Go1Env, Go1EnvConfig, Ppo, PpoConfig, PpoError, Rollout};
use crate::ppo_curve::{CurveRow, CurveWriter};
use crate::ppo_resume;
use crate::ppo_window::{write_policy, Totals, Training, Window};
use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Schema, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{ModelCheckpoint, PolicyWeights, PpoRollout, TaskContexts};
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

pub const POLICY: Output<ModelCheckpoint> = Output::new("policy", Plane::Model, Qos::Reliable { depth: 4 });
/// The policy after every update, for rollout workers (only with `[workers]`).
pub const WEIGHTS: Output<PolicyWeights> = Output::new("weights", Plane::Model, Qos::Latest);

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ContextSource {
    /// No contexts in the observation (the paper's vanilla policy).
    None,
    /// Contexts from the `TaskContexts` arriving on the inputs (multi-DMCM).
    Inputs,
}

/// Rollouts from workers instead of worlds of the learner's own.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct WorkersConfig {
    /// Rollouts that make one update (with synchronous workers: one per worker).
    pub per_update: usize,
    /// A rollout whose policy version is more than this many updates behind the
    /// learner's is dropped and counted (0: only rollouts of the current policy).
    #[serde(default)]
    pub max_staleness: u64,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PpoLearnerConfig {
    pub env: Go1EnvConfig,
    #[serde(default)]
    pub ppo: PpoConfig,
    pub iterations: u64,
    pub contexts: ContextSource,
    /// How each episode's contexts are drawn (`probabilistic`, the paper's multi-DMCM;
    /// `deterministic`: from the world's own task; `wrong`: from other factor values).
    #[serde(default)]
    pub assignment: Assignment,
    /// Rollouts from `ppo_rollout_worker`s wired into this learner (see the module
    /// comment); `env` then only fixes the observation the policy reads.
    #[serde(default)]
    pub workers: Option<WorkersConfig>,
    #[serde(default = "default_metrics_every")]
    pub metrics_every: u64,
    #[serde(default)]
    pub policy_path: Option<PathBuf>,
    /// Where the best policy goes: the weights of the metrics window (`metrics_every`
    /// iterations) with the highest mean episode return, as the paper selects its
    /// policies ("the highest reward after training"); the last one if no episode ended.
    #[serde(default)]
    pub best_policy_path: Option<PathBuf>,
    /// Every this many iterations (a multiple of `metrics_every`) the policy is also kept
    /// as `<policy_path stem>-<iteration>.ckpt`, so that a curve's points can be evaluated
    /// afterwards (`dmcm go1 policy-eval`).
    #[serde(default)]
    pub snapshot_every: Option<u64>,
    /// Where the training state goes after every metrics window (`ppo_resume.rs`).
    #[serde(default)]
    pub state_path: Option<PathBuf>,
    /// Continue from `state_path` where it exists (a training stopped or restarted
    /// repeats the iterations it would have run); the curve keeps its earlier rows.
    #[serde(default)]
    pub resume: bool,
    /// Start from this trained policy (a `.ckpt` a PPO learner wrote) instead of fresh
    /// weights: its actor, critic and action noise, with zero weights on any context
    /// inputs it did not read, so training begins from exactly its behaviour (a robot
    /// range widened after a walk was learned on one robot). Ignored when resuming.
    #[serde(default)]
    pub init_policy: Option<PathBuf>,
    /// Where the training curve goes: a CSV row per metrics window (`ppo_curve.rs`).
    #[serde(default)]
    pub curve_path: Option<PathBuf>,
    #[serde(default = "default_threads")]
    pub torch_threads: i32,
}

fn default_metrics_every() -> u64 {
    5
}
fn default_threads() -> i32 {
    1
}

/// Rollouts received from workers and what became of them.
#[derive(Default)]
struct FromWorkers {
    pending: Vec<PpoRollout>,
    used: u64,
    stale_dropped: u64,
    /// Rollouts that arrived after the last update (the training was over).
    late: u64,
    /// The last weights went out (`last = true`): the workers finish.
    ended: bool,
}

pub struct PpoLearner {
    cfg: PpoLearnerConfig,
    worker: Worker<Option<Training>>,
    bank: ContextBank,
    /// Context messages received (one per task).
    context_tasks: u64,
    /// Every `TaskContexts` input has ended: the bank is complete.
    contexts_ended: bool,
    iteration: u64,
    from_workers: FromWorkers,
    /// When this process's training began, the wall time of earlier runs it resumed,
    /// and the curve file.
    started: Instant,
    wall_offset: f64,
    curve: Option<CurveWriter>,
}

fn build(cfg: &PpoLearnerConfig, bank: ContextBank) -> Result<Training, ActorError> {
    let bank = bank.with_assignment(cfg.assignment);
    // The observation ends with the contexts, whoever steps the worlds.
    let (obs_dim, contexts) = (cfg.env.observation.width() + bank.width(), bank.layout());
    let config = |e: PpoError| match e {
        PpoError::Device(e) => ActorError::Config(e),
        e => ActorError::Failed(format!("building the policy: {e}")),
    };
    let (ppo, env) = if cfg.workers.is_some() {
        (Ppo::learner(cfg.ppo.clone(), obs_dim, 12).map_err(config)?, None)
    } else {
        let mut env = Go1Env::new(cfg.env.clone(), bank).map_err(|e| ActorError::Config(e.to_string()))?;
        (Ppo::new(cfg.ppo.clone(), &mut env).map_err(config)?, Some(env))
    };
    let mut ppo = ppo;
    if let Some(path) = &cfg.init_policy {
        start_from(&mut ppo, path)?;
    }
    Ok(Training {
        ppo,
        env,
        obs_dim,
        contexts,
        first: None,
        last: None,
        best: None,
        window: Window::default(),
        totals: Totals::default(),
    })
}

/// `init_policy`'s weights into a fresh learner.
fn start_from(ppo: &mut Ppo, path: &std::path::Path) -> Result<(), ActorError> {
    let bad = |why: String| ActorError::Config(format!("init_policy {}: {why}", path.display()));
    let ck = ModelCheckpoint::read(path).map_err(|e| bad(e.to_string()))?;
    crate::ppo::policy_eval::policy_settings(&ck).map_err(|e| bad(e.to_string()))?;
    let names: Vec<String> = ppo.variables().into_iter().map(|(n, _)| n).collect();
    let tensors = crate::meta::params::from_safetensors(&ck.safetensors, &names).map_err(|e| bad(e.to_string()))?;
    let named: Vec<(String, tch::Tensor)> = names.into_iter().zip(tensors).collect();
    ppo.start_from(&named).map_err(|e| bad(e.to_string()))
}

/// Whether a metrics window ends after `iteration` updates.
fn window_ends(cfg: &PpoLearnerConfig, iteration: u64) -> bool {
    iteration.is_multiple_of(cfg.metrics_every.max(1)) || iteration >= cfg.iterations
}

impl PpoLearner {
    async fn start(&mut self) -> Result<(), ActorError> {
        if self.cfg.contexts == ContextSource::Inputs && self.bank.is_empty() {
            return Err(ActorError::Config("contexts = \"inputs\" but no TaskContexts arrived on the input".into()));
        }
        if self.cfg.workers.is_some() && self.cfg.resume {
            return Err(ActorError::Config(
                "resume = true with [workers]: the workers keep acting with versions a restarted learner has not \
                 made; resume a learner with worlds of its own"
                    .into(),
            ));
        }
        let saved = match (&self.cfg.state_path, self.cfg.resume) {
            (Some(path), true) if path.exists() => {
                Some(ppo_resume::load(path).map_err(|e| ActorError::Config(e.to_string()))?)
            }
            _ => None,
        };
        let resumed_at = saved.as_ref().map(|s| s.ppo.iteration);
        self.wall_offset = saved.as_ref().map_or(0.0, |s| s.wall_s);
        if let Some(path) = &self.cfg.curve_path {
            let w = match resumed_at {
                Some(n) => CurveWriter::resume(path, n),
                None => CurveWriter::create(path),
            };
            self.curve = Some(w.map_err(|e| ActorError::Config(format!("{}: {e}", path.display())))?);
        }
        self.started = Instant::now();
        let (cfg, bank) = (self.cfg.clone(), std::mem::take(&mut self.bank));
        self.worker
            .call(move |t| -> Result<(), ActorError> {
                let mut training = build(&cfg, bank)?;
                if let Some(s) = &saved {
                    training.restore(s)?;
                }
                *t = Some(training);
                Ok(())
            })
            .await??;
        if let Some(n) = resumed_at {
            tracing::info!(iteration = n, "resumed the PPO training from its saved state");
            self.iteration = n;
        }
        Ok(())
    }

    /// Publishes the current policy for the workers (`last`: the training is over).
    async fn send_weights(&mut self, out: &Outputs, last: bool) -> Result<(), ActorError> {
        let cfg = self.cfg.clone();
        let weights = self
            .worker
            .call(move |t| -> Result<PolicyWeights, ActorError> {
                let t = t.as_ref().ok_or_else(|| ActorError::Failed("no policy".into()))?;
                let policy = t.checkpoint(&cfg, t.ppo.iteration, &t.ppo.variables())?;
                Ok(PolicyWeights { version: t.ppo.iteration, last, policy })
            })
            .await??;
        self.from_workers.ended |= last;
        tracing::debug!(version = weights.version, last, "weights sent");
        out.send(&WEIGHTS, &weights).await
    }

    /// Own worlds: iterations up to the window's end, then the window's row.
    async fn own_window(&mut self) -> Result<CurveRow, ActorError> {
        let (cfg, clock) = (self.cfg.clone(), (self.started, self.wall_offset));
        self.worker
            .call(move |t| -> Result<CurveRow, ActorError> {
                let t = t.as_mut().ok_or_else(|| ActorError::Failed("no policy".into()))?;
                loop {
                    let env = t.env.as_mut().ok_or_else(|| ActorError::Failed("no worlds".into()))?;
                    let s = t.ppo.iterate(env);
                    let steps = cfg.ppo.horizon as u64 * env.envs_count() as u64;
                    t.record(s, steps);
                    if window_ends(&cfg, t.ppo.iteration) {
                        return t.close_window(&cfg, clock);
                    }
                }
            })
            .await?
    }

    /// Workers: drops what fell behind the bound, then one update if enough rollouts are
    /// in hand (`None`: wait for more), and the row if a window ended.
    async fn worker_update(&mut self, out: &Outputs) -> Result<Option<Option<CurveRow>>, ActorError> {
        let Some(w) = self.cfg.workers.clone() else { return Ok(None) };
        let now = self.iteration;
        let f = &mut self.from_workers;
        let before = f.pending.len();
        f.pending.retain(|r| now.saturating_sub(r.policy_version) <= w.max_staleness);
        f.stale_dropped += (before - f.pending.len()) as u64;
        if f.pending.len() < w.per_update.max(1) {
            return Ok(None);
        }
        let mut batch: Vec<PpoRollout> = f.pending.drain(..w.per_update.max(1)).collect();
        // The order of arrival varies between runs; the order of the update must not.
        batch.sort_by_key(|r| (r.worker, r.policy_version));
        f.used += batch.len() as u64;
        let (cfg, clock) = (self.cfg.clone(), (self.started, self.wall_offset));
        let row = self
            .worker
            .call(move |t| -> Result<Option<CurveRow>, ActorError> {
                let t = t.as_mut().ok_or_else(|| ActorError::Failed("no policy".into()))?;
                let rollouts = batch
                    .iter()
                    .map(|m| Rollout::from_message(m, t.obs_dim, 12, tch::Device::Cpu))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| ActorError::Failed(format!("a worker's rollout: {e}")))?;
                let steps = rollouts.iter().map(|r| r.shape()).map(|(a, b)| (a * b) as u64).sum();
                let s = t.ppo.update(&rollouts);
                t.record(s, steps);
                if window_ends(&cfg, t.ppo.iteration) {
                    return t.close_window(&cfg, clock).map(Some);
                }
                Ok(None)
            })
            .await??;
        self.iteration += 1;
        let last = self.iteration >= self.cfg.iterations;
        self.send_weights(out, last).await?;
        Ok(Some(row))
    }

    async fn publish_row(&mut self, row: &CurveRow, out: &Outputs) -> Result<(), ActorError> {
        if let Some(w) = &self.curve {
            w.append(row).map_err(|e| ActorError::Failed(format!("writing the curve: {e}")))?;
        }
        let mut values = vec![("mean_reward", row.mean_reward), ("lr", row.lr), ("kl", row.kl)];
        values.extend([("action_std", row.action_std), ("falls", row.falls as f64), ("episodes", row.episodes as f64)]);
        values.push(("velocity_rmse", row.velocity_rmse));
        if self.cfg.env.curriculum {
            values.push(("terrain_level", row.terrain_level));
        }
        if let Some(r) = row.episode_return {
            values.push(("episode_return", r));
        }
        if let Some(l) = row.episode_length {
            values.push(("episode_length", l));
        }
        if self.cfg.workers.is_some() {
            values.push(("rollouts_stale_dropped", self.from_workers.stale_dropped as f64));
        }
        out.metrics(row.iteration + 1, &values).await
    }
}

impl Actor for PpoLearner {
    type Config = PpoLearnerConfig;
    type State = ();
    const KIND: &'static str = "ppo_learner";

    fn outputs(cfg: &Self::Config) -> Vec<OutputSpec> {
        match cfg.workers {
            Some(_) => vec![POLICY.spec(), WEIGHTS.spec()],
            None => vec![POLICY.spec()],
        }
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        // Contexts retained: a restarted learner gets its whole bank back.
        vec![Input::<TaskContexts>::retained(), Input::<PpoRollout>::port()]
    }

    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError> {
        let threads = cfg.torch_threads.max(1);
        let worker = Worker::spawn(&format!("{}-ppo", ctx.id), move || {
            tch::set_num_threads(threads);
            None
        })?;
        Ok(Self {
            cfg: cfg.clone(),
            worker,
            bank: ContextBank::default(),
            context_tasks: 0,
            contexts_ended: false,
            iteration: 0,
            from_workers: FromWorkers::default(),
            started: Instant::now(),
            wall_offset: 0.0,
            curve: None,
        })
    }

    async fn handle(&mut self, msg: Inbound<'_>, _out: &Outputs) -> Result<(), ActorError> {
        if msg.envelope.is::<PpoRollout>() {
            let r: PpoRollout = msg.decode()?;
            tracing::debug!(worker = r.worker, version = r.policy_version, "rollout received");
            let f = &mut self.from_workers;
            if self.cfg.workers.is_none() {
                return Err(ActorError::Config("a rollout arrived, but this learner has no [workers] table".into()));
            }
            if f.ended {
                f.late += 1;
            } else if r.policy_version > self.iteration {
                return Err(ActorError::Failed(format!(
                    "worker {} sent a rollout of policy version {}, but this learner is at {} (another learner's worker?)",
                    r.worker, r.policy_version, self.iteration
                )));
            } else {
                f.pending.push(r);
            }
            return Ok(());
        }
        let c: TaskContexts = msg.decode()?;
        if self.cfg.contexts == ContextSource::Inputs {
            self.bank.add(&c).map_err(|e| ActorError::Config(e.to_string()))?;
            self.context_tasks += 1;
        }
        Ok(())
    }

    fn input_ended(&mut self, schema: Schema) {
        self.contexts_ended |= schema.is::<TaskContexts>();
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        let workers = self.cfg.workers.is_some();
        if self.iteration >= self.cfg.iterations {
            if workers && !self.from_workers.ended {
                self.send_weights(out, true).await?;
            }
            return Ok(Flow::Done);
        }
        let ready = self.worker.call(|t| t.is_some()).await?;
        if !ready {
            if self.cfg.contexts == ContextSource::Inputs && !self.contexts_ended {
                return Ok(Flow::Waiting);
            }
            self.start().await?;
            // A resumed state may have run every iteration asked for already.
            if self.iteration >= self.cfg.iterations {
                return Ok(Flow::Done);
            }
            if workers {
                self.send_weights(out, false).await?;
                return Ok(Flow::More);
            }
        }
        let row = if workers {
            match self.worker_update(out).await? {
                None => return Ok(Flow::Waiting),
                Some(row) => row,
            }
        } else {
            let row = self.own_window().await?;
            self.iteration = row.iteration + 1;
            Some(row)
        };
        if let Some(row) = row {
            self.publish_row(&row, out).await?;
        }
        Ok(Flow::More)
    }

    async fn finish(&mut self, out: &Outputs) -> Result<serde_json::Value, ActorError> {
        let cfg = self.cfg.clone();
        let done = self
            .worker
            .call(move |t| -> Result<Option<(ModelCheckpoint, serde_json::Value)>, ActorError> {
                let Some(t) = t.as_ref() else { return Ok(None) };
                let ck = t.checkpoint(&cfg, t.ppo.iteration, &t.ppo.variables())?;
                if let Some(path) = &cfg.best_policy_path {
                    match &t.best {
                        Some(b) => write_policy(path, &t.checkpoint(&cfg, b.iteration, &b.variables)?)?,
                        // No episode ended in any window: nothing to choose by, the last policy stands.
                        None => write_policy(path, &ck)?,
                    }
                }
                let (episodes, falls, sq, n) = match &t.env {
                    Some(e) => (e.episodes, e.falls, e.tracking_sq, e.tracking_n),
                    None => (t.totals.episodes, t.totals.falls, t.totals.tracking_sq, t.totals.tracking_n),
                };
                let summary = serde_json::json!({
                    "iterations": t.ppo.iteration,
                    "env_steps": t.env_steps(&cfg),
                    "obs_dim": t.obs_dim,
                    "context_width": t.obs_dim - cfg.env.observation.width(),
                    "first": t.first,
                    "last": t.last,
                    "episodes": episodes,
                    "falls": falls,
                    "velocity_rmse": (sq / n.max(1) as f64).sqrt(),
                    "best_iteration": t.best.as_ref().map(|b| b.iteration),
                    "best_episode_return": t.best.as_ref().map(|b| b.episode_return),
                });
                Ok(Some((ck, summary)))
            })
            .await??;
        let Some((ck, mut summary)) = done else {
            return Ok(serde_json::json!({ "iterations": 0 }));
        };
        if let Some(path) = &self.cfg.policy_path {
            write_policy(path, &ck)?;
        }
        out.send(&POLICY, &ck).await?;
        if let Some(o) = summary.as_object_mut() {
            o.insert("context_tasks".into(), self.context_tasks.into());
            o.insert("wall_s".into(), (self.wall_offset + self.started.elapsed().as_secs_f64()).into());
            if self.cfg.workers.is_some() {
                let f = &self.from_workers;
                o.insert("rollouts_used".into(), f.used.into());
                o.insert("rollouts_stale_dropped".into(), f.stale_dropped.into());
                o.insert("rollouts_late".into(), f.late.into());
                o.insert("rollouts_pending".into(), (f.pending.len() as u64).into());
            }
        }
        Ok(summary)
    }
}
