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
use crate::ppo::{ContextBank, Go1Env, Go1EnvConfig, IterationStats, PolicySettings, Ppo, PpoConfig, PpoError};
use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{ModelCheckpoint, TaskContexts};
use dmcm_common::topics::Plane;
use serde::Deserialize;
use std::path::PathBuf;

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
fn keep_if_best(t: &mut Training, returns: &[f64]) {
    if returns.is_empty() {
        return;
    }
    let mean = returns.iter().sum::<f64>() / returns.len() as f64;
    if t.best.as_ref().is_none_or(|b| mean > b.episode_return) {
        let variables = t.ppo.variables().into_iter().map(|(n, v)| (n, v.detach().copy())).collect();
        t.best = Some(Best { iteration: t.ppo.iteration, episode_return: mean, variables });
    }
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
        let (cfg, bank) = (self.cfg.clone(), std::mem::take(&mut self.bank));
        self.worker
            .call(move |t| -> Result<(), ActorError> {
                *t = Some(build(&cfg, bank)?);
                Ok(())
            })
            .await?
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
        }
        let chunk = self.cfg.metrics_every.max(1).min(self.cfg.iterations - self.iteration);
        let stats = self
            .worker
            .call(move |t| {
                let t = t.as_mut()?;
                let mut last = None;
                let mut returns = Vec::new();
                for _ in 0..chunk {
                    let s = t.ppo.iterate(&mut t.env);
                    t.first.get_or_insert_with(|| s.clone());
                    returns.extend(s.episode_return);
                    last = Some(s);
                }
                t.last.clone_from(&last);
                keep_if_best(t, &returns);
                last.map(|s| (s, t.env.falls, t.env.episodes, t.env.mean_level()))
            })
            .await?
            .ok_or_else(|| ActorError::Failed("no policy".into()))?;
        let (s, falls, episodes, level) = stats;
        self.iteration = s.iteration + 1;
        let mut values = vec![("mean_reward", s.mean_reward), ("lr", s.lr), ("kl", s.kl), ("action_std", s.action_std)];
        values.push(("falls", falls as f64));
        values.push(("episodes", episodes as f64));
        if self.cfg.env.curriculum {
            values.push(("terrain_level", level));
        }
        if let Some(r) = s.episode_return {
            values.push(("episode_return", r));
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
