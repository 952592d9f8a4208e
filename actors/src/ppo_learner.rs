//! The PPO-learner actor: trains a Go1 locomotion policy with PPO in its own MuJoCo
//! worlds. With `contexts = "inputs"` (multi-DMCM) its observation carries terrain and
//! robot contexts drawn per episode from the `TaskContexts` that arrive on its input (a
//! context extractor's stream): it trains once that input has ended; `assignment` picks
//! how each episode draws them (probabilistic, deterministic or wrong: the paper's policy
//! variants; a CAVIA extractor's one context gives single-CAVIA). With `"none"` it
//! trains a vanilla policy at once. Metrics every `metrics_every` iterations; at the end
//! the policy's weights go out as a `ModelCheckpoint` on its `policy` stream (and to
//! `policy_path`).

use crate::meta::params::to_safetensors;
use crate::ppo::contexts::Assignment;
use crate::ppo::state::NamedTensor;
use crate::ppo::{ContextBank, Go1Env, Go1EnvConfig, IterationStats, PolicySettings, Ppo, PpoConfig, PpoError};
use crate::ppo_curve::{CurveRow, CurveWriter};
use crate::ppo_resume;
use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{ModelCheckpoint, TaskContexts};
use dmcm_common::topics::Plane;
use serde::Deserialize;
use std::path::PathBuf;
use std::time::Instant;

pub const POLICY: Output<ModelCheckpoint> = Output::new("policy", Plane::Model, Qos::Reliable { depth: 4 });

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContextSource {
    /// No contexts in the observation (the paper's vanilla policy).
    None,
    /// Contexts from the `TaskContexts` arriving on the inputs (multi-DMCM).
    Inputs,
}

#[derive(Clone, Debug, Deserialize)]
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

/// The best metrics window so far: its last iteration, mean episode return, and the
/// weights at its end.
struct Best {
    iteration: u64,
    episode_return: f64,
    variables: Vec<(String, tch::Tensor)>,
}

struct Training {
    ppo: Ppo,
    env: Go1Env,
    first: Option<IterationStats>,
    last: Option<IterationStats>,
    best: Option<Best>,
}

pub struct PpoLearner {
    cfg: PpoLearnerConfig,
    worker: Worker<Option<Training>>,
    bank: ContextBank,
    /// Context messages received (one per task).
    context_tasks: u64,
    inputs_ended: bool,
    iteration: u64,
    /// When this process's training began, the wall time of earlier runs it resumed,
    /// and the curve file.
    started: Instant,
    wall_offset: f64,
    curve: Option<CurveWriter>,
}

fn build(cfg: &PpoLearnerConfig, bank: ContextBank) -> Result<Training, ActorError> {
    let bank = bank.with_assignment(cfg.assignment);
    let mut env = Go1Env::new(cfg.env.clone(), bank).map_err(|e| ActorError::Config(e.to_string()))?;
    let ppo = Ppo::new(cfg.ppo.clone(), &mut env).map_err(|e| match e {
        PpoError::Device(e) => ActorError::Config(e),
        e => ActorError::Failed(format!("building the policy: {e}")),
    })?;
    Ok(Training { ppo, env, first: None, last: None, best: None })
}

/// Keeps the weights if this window's mean episode return is the best so far.
fn keep_if_best(t: &mut Training, window_return: Option<f64>) {
    let Some(mean) = window_return else { return };
    if t.best.as_ref().is_none_or(|b| mean > b.episode_return) {
        let variables = t.ppo.variables().into_iter().map(|(n, v)| (n, v.detach().copy())).collect();
        t.best = Some(Best { iteration: t.ppo.iteration, episode_return: mean, variables });
    }
}

/// `chunk` iterations, the window's curve row, and the checkpoints as they stand (the
/// last policy to `policy_path`, the best to `best_policy_path`), so that a run stopped
/// early leaves both.
fn run_window(
    t: &mut Training,
    cfg: &PpoLearnerConfig,
    chunk: u64,
    (started, wall_offset): (Instant, f64),
) -> Result<CurveRow, ActorError> {
    let (falls0, episodes0) = (t.env.falls, t.env.episodes);
    let (sq0, n0) = (t.env.tracking_sq, t.env.tracking_n);
    let (mut last, mut returns, mut lengths) = (None, Vec::new(), Vec::new());
    let mut reward = 0.0;
    for _ in 0..chunk {
        let s = t.ppo.iterate(&mut t.env);
        t.first.get_or_insert_with(|| s.clone());
        reward += s.mean_reward;
        if let (Some(r), Some(l)) = (s.episode_return, s.episode_length) {
            returns.push((r, s.episodes));
            lengths.push((l, s.episodes));
        }
        last = Some(s);
    }
    let s = last.ok_or_else(|| ActorError::Failed("an empty metrics window".into()))?;
    t.last = Some(s.clone());
    let weighted = |v: &[(f64, u64)]| {
        let n: u64 = v.iter().map(|p| p.1).sum();
        (n > 0).then(|| v.iter().map(|&(x, k)| x * k as f64).sum::<f64>() / n as f64)
    };
    let episode_return = weighted(&returns);
    keep_if_best(t, episode_return);
    let obs_dim = crate::ppo::go1_env::BASE_OBS + t.env.context_width();
    if let Some(path) = &cfg.policy_path {
        let latest = policy_checkpoint(cfg, obs_dim, t.ppo.iteration, &t.ppo.variables())?;
        write_policy(path, &latest)?;
        if cfg.snapshot_every.is_some_and(|every| every > 0 && t.ppo.iteration.is_multiple_of(every)) {
            let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            write_policy(&path.with_file_name(format!("{stem}-{}.ckpt", t.ppo.iteration)), &latest)?;
        }
    }
    if let (Some(path), Some(b)) = (&cfg.best_policy_path, &t.best) {
        if b.iteration == t.ppo.iteration {
            write_policy(path, &policy_checkpoint(cfg, obs_dim, b.iteration, &b.variables)?)?;
        }
    }
    let wall_s = wall_offset + started.elapsed().as_secs_f64();
    if let Some(path) = &cfg.state_path {
        ppo_resume::save(path, &learner_state(t, wall_s)).map_err(|e| ActorError::Failed(e.to_string()))?;
    }
    let n = t.env.tracking_n - n0;
    Ok(CurveRow {
        iteration: s.iteration,
        env_steps: t.ppo.iteration * cfg.ppo.horizon as u64 * t.env.envs_count() as u64,
        wall_s,
        mean_reward: reward / chunk as f64,
        episode_return,
        episode_length: weighted(&lengths),
        episodes: t.env.episodes - episodes0,
        falls: t.env.falls - falls0,
        velocity_rmse: ((t.env.tracking_sq - sq0) / n.max(1) as f64).sqrt(),
        terrain_level: t.env.mean_level(),
        lr: s.lr,
        kl: s.kl,
        action_std: s.action_std,
    })
}

fn write_policy(path: &std::path::Path, ck: &ModelCheckpoint) -> Result<(), ActorError> {
    ck.write(path).map_err(|e| ActorError::Failed(format!("writing {}: {e}", path.display())))
}

fn policy_checkpoint(
    cfg: &PpoLearnerConfig,
    obs_dim: usize,
    step: u64,
    vars: &[(String, tch::Tensor)],
) -> Result<ModelCheckpoint, ActorError> {
    let named: Vec<(String, &tch::Tensor)> = vars.iter().map(|(n, v)| (n.clone(), v)).collect();
    let settings = PolicySettings { ppo: cfg.ppo.clone(), env: cfg.env.clone(), obs_dim };
    let weights = to_safetensors(&named).map_err(|e| ActorError::Failed(e.to_string()))?;
    ModelCheckpoint::with_settings("ppo/go1".into(), step, &settings, weights)
        .map_err(|e| ActorError::Failed(e.to_string()))
}

impl PpoLearner {
    async fn start(&mut self) -> Result<(), ActorError> {
        if self.cfg.contexts == ContextSource::Inputs && self.bank.is_empty() {
            return Err(ActorError::Config("contexts = \"inputs\" but no TaskContexts arrived on the input".into()));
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
                    restore(&mut training, s)?;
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
}

fn restore(t: &mut Training, s: &ppo_resume::LearnerState) -> Result<(), ActorError> {
    let bad = |e: String| ActorError::Config(format!("resuming: {e}"));
    t.ppo.restore_state(&s.ppo).map_err(|e| bad(e.to_string()))?;
    t.env.restore_state(&s.env).map_err(|e| bad(e.to_string()))?;
    t.best = match &s.best {
        Some(b) => {
            let variables = b
                .variables
                .iter()
                .map(|n| n.tensor(tch::Device::Cpu).map(|v| (n.name.clone(), v)))
                .collect::<Result<Vec<_>, _>>()
                .map_err(bad)?;
            Some(Best { iteration: b.iteration, episode_return: b.episode_return, variables })
        }
        None => None,
    };
    t.first.clone_from(&s.first);
    t.last.clone_from(&s.last);
    Ok(())
}

fn learner_state(t: &Training, wall_s: f64) -> ppo_resume::LearnerState {
    ppo_resume::LearnerState {
        ppo: t.ppo.save_state(),
        env: t.env.save_state(),
        best: t.best.as_ref().map(|b| ppo_resume::BestState {
            iteration: b.iteration,
            episode_return: b.episode_return,
            variables: b.variables.iter().map(|(n, v)| NamedTensor::of(n, v)).collect(),
        }),
        first: t.first.clone(),
        last: t.last.clone(),
        wall_s,
    }
}

impl Actor for PpoLearner {
    type Config = PpoLearnerConfig;
    type State = ();
    const KIND: &'static str = "ppo_learner";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![POLICY.spec()]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        vec![Input::<TaskContexts>::port()]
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
            inputs_ended: false,
            iteration: 0,
            started: Instant::now(),
            wall_offset: 0.0,
            curve: None,
        })
    }

    async fn handle(&mut self, msg: Inbound<'_>, _out: &Outputs) -> Result<(), ActorError> {
        let c: TaskContexts = msg.decode()?;
        if self.cfg.contexts == ContextSource::Inputs {
            self.bank.add(&c).map_err(|e| ActorError::Config(e.to_string()))?;
            self.context_tasks += 1;
        }
        Ok(())
    }

    fn inputs_ended(&mut self) {
        self.inputs_ended = true;
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if self.iteration >= self.cfg.iterations {
            return Ok(Flow::Done);
        }
        let ready = self.worker.call(|t| t.is_some()).await?;
        if !ready {
            if self.cfg.contexts == ContextSource::Inputs && !self.inputs_ended {
                return Ok(Flow::Waiting);
            }
            self.start().await?;
            // A resumed state may have run every iteration asked for already.
            if self.iteration >= self.cfg.iterations {
                return Ok(Flow::Done);
            }
        }
        let chunk = self.cfg.metrics_every.max(1).min(self.cfg.iterations - self.iteration);
        let (cfg, clock) = (self.cfg.clone(), (self.started, self.wall_offset));
        let row = self
            .worker
            .call(move |t| -> Result<CurveRow, ActorError> {
                let t = t.as_mut().ok_or_else(|| ActorError::Failed("no policy".into()))?;
                run_window(t, &cfg, chunk, clock)
            })
            .await??;
        self.iteration = row.iteration + 1;
        if let Some(w) = &self.curve {
            w.append(&row).map_err(|e| ActorError::Failed(format!("writing the curve: {e}")))?;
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
        out.metrics(self.iteration, &values).await?;
        Ok(Flow::More)
    }

    async fn finish(&mut self, out: &Outputs) -> Result<serde_json::Value, ActorError> {
        let cfg = self.cfg.clone();
        let done = self
            .worker
            .call(move |t| -> Result<Option<(ModelCheckpoint, serde_json::Value)>, ActorError> {
                let Some(t) = t.as_ref() else { return Ok(None) };
                let obs_dim = crate::ppo::go1_env::BASE_OBS + t.env.context_width();
                let ck = policy_checkpoint(&cfg, obs_dim, t.ppo.iteration, &t.ppo.variables())?;
                if let Some(path) = &cfg.best_policy_path {
                    let write = |c: &ModelCheckpoint| c.write(path).map_err(|e| ActorError::Failed(e.to_string()));
                    match &t.best {
                        Some(b) => write(&policy_checkpoint(&cfg, obs_dim, b.iteration, &b.variables)?)?,
                        // No episode ended in any window: nothing to choose by, the last policy stands.
                        None => write(&ck)?,
                    }
                }
                let e = &t.env;
                let summary = serde_json::json!({
                    "iterations": t.ppo.iteration,
                    "env_steps": t.ppo.iteration * cfg.ppo.horizon as u64 * e.envs_count() as u64,
                    "obs_dim": crate::ppo::go1_env::BASE_OBS + e.context_width(),
                    "context_width": e.context_width(),
                    "first": t.first,
                    "last": t.last,
                    "episodes": e.episodes,
                    "falls": e.falls,
                    "velocity_rmse": (e.tracking_sq / e.tracking_n.max(1) as f64).sqrt(),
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
            ck.write(path).map_err(|e| ActorError::Failed(e.to_string()))?;
        }
        out.send(&POLICY, &ck).await?;
        if let Some(o) = summary.as_object_mut() {
            o.insert("context_tasks".into(), self.context_tasks.into());
        }
        Ok(summary)
    }
}
