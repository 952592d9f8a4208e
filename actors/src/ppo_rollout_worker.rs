//! The PPO rollout-worker actor: MuJoCo worlds of its own, stepped with the latest policy
//! a `ppo_learner` with `[workers]` publishes on its `weights` stream; each rollout goes
//! out on `rollout`, stamped with the policy version that acted. It runs in the
//! learner's process or on another machine over zenoh: the topology is the same.
//!
//! Synchronous (`sync = true`, the default): one rollout per policy version, so the
//! training is on-policy and repeats itself exactly, wherever the workers run. With
//! `sync = false` a worker rolls out continuously with whatever version it has last
//! received, and the learner's `max_staleness` bounds how old a rollout it uses.
//!
//! With `contexts = "inputs"` (multi-DMCM, single-CAVIA) a worker also reads the context
//! extractor's stream, as its learner does, and builds its worlds once that stream has
//! ended; its worlds draw each episode's contexts by `assignment`, and it refuses a policy
//! that reads other contexts.

use crate::ppo::contexts::Assignment;
use crate::ppo::{ContextBank, Go1Env, Go1EnvConfig, PolicySettings, RolloutWorker};
use crate::ppo_learner::ContextSource;
use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Schema, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{PolicyWeights, PpoRollout, TaskContexts};
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};

pub const ROLLOUTS: Output<PpoRollout> = Output::new("rollout", Plane::Data, Qos::Reliable { depth: 2 });

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RolloutWorkerConfig {
    /// This worker's worlds. Worlds and action noise are drawn from `env.seed + worker`
    /// and `seed + worker`, so workers differ and worker 0 with the learner's seeds acts
    /// as the learner's own worlds would.
    pub env: Go1EnvConfig,
    /// The worker's index (0-based): its seeds, and its place in an update's order.
    pub worker: u32,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_sync")]
    pub sync: bool,
    #[serde(default = "default_threads")]
    pub torch_threads: i32,
    /// `"inputs"`: the observation ends with contexts from the `TaskContexts` wired in
    /// (the learner's `contexts`); `"none"`: a vanilla policy's.
    #[serde(default = "default_contexts")]
    pub contexts: ContextSource,
    /// How each episode draws its contexts (the learner's `assignment`).
    #[serde(default)]
    pub assignment: Assignment,
}

fn default_contexts() -> ContextSource {
    ContextSource::None
}

fn default_sync() -> bool {
    true
}
fn default_threads() -> i32 {
    1
}

pub struct PpoRolloutWorker {
    cfg: RolloutWorkerConfig,
    worker: Worker<Option<RolloutWorker<Go1Env>>>,
    /// The contexts received (`contexts = "inputs"`), until the worlds take them.
    bank: ContextBank,
    /// Every `TaskContexts` input has ended.
    contexts_ended: bool,
    /// The contexts its worlds give, once they are built.
    worlds: Option<Vec<(String, usize)>>,
    /// The newest weights received and not loaded yet.
    next: Option<PolicyWeights>,
    /// The version of the last rollout sent.
    sent_version: Option<u64>,
    last_received: bool,
    rollouts: u64,
    env_steps: u64,
    versions_skipped: u64,
}

impl PpoRolloutWorker {
    /// Loads the newest weights received (building the worlds the first time).
    async fn load_next(&mut self) -> Result<(), ActorError> {
        let Some(w) = self.next.take() else { return Ok(()) };
        let mut env_cfg = self.cfg.env.clone();
        env_cfg.seed += self.cfg.worker as u64;
        let seed = self.cfg.seed + self.cfg.worker as u64;
        let bank = std::mem::take(&mut self.bank).with_assignment(self.cfg.assignment);
        if self.cfg.contexts == ContextSource::Inputs && bank.is_empty() && self.worlds.is_none() {
            return Err(ActorError::Config("contexts = \"inputs\" but no TaskContexts arrived on the input".into()));
        }
        let layout = self
            .worker
            .call(move |slot| -> Result<Vec<(String, usize)>, ActorError> {
                if slot.is_none() {
                    let env = Go1Env::new(env_cfg, bank).map_err(|e| ActorError::Config(e.to_string()))?;
                    *slot = Some(RolloutWorker::new(env, seed));
                }
                let rw = slot.as_mut().ok_or_else(|| ActorError::Failed("no worlds".into()))?;
                let layout = rw.env().context_layout();
                same_contexts(&w, &layout)?;
                rw.load(w.version, &w.policy).map_err(|e| ActorError::Config(e.to_string()))?;
                Ok(layout)
            })
            .await??;
        self.worlds = Some(layout);
        Ok(())
    }
}

/// Refuses weights of a policy that reads other contexts (names, widths or order) than
/// `ours`, the contexts this worker's worlds give.
fn same_contexts(w: &PolicyWeights, ours: &[(String, usize)]) -> Result<(), ActorError> {
    let settings: PolicySettings =
        w.policy.settings().map_err(|e| ActorError::Config(format!("policy version {}: {e}", w.version)))?;
    if settings.contexts != ours {
        return Err(ActorError::Config(format!(
            "the policy reads contexts {:?}, this worker's worlds give {ours:?} (wire the learner's context \
             stream into the worker, with the same `contexts` setting)",
            settings.contexts
        )));
    }
    Ok(())
}

impl Actor for PpoRolloutWorker {
    type Config = RolloutWorkerConfig;
    type State = ();
    const KIND: &'static str = "ppo_rollout_worker";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![ROLLOUTS.spec()]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        // Retained: a restarted worker gets every context back before it builds worlds.
        vec![Input::<PolicyWeights>::port(), Input::<TaskContexts>::retained()]
    }

    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError> {
        let threads = cfg.torch_threads.max(1);
        let worker = Worker::spawn(&format!("{}-rollouts", ctx.id), move || {
            tch::set_num_threads(threads);
            None
        })?;
        Ok(Self {
            cfg: cfg.clone(),
            worker,
            bank: ContextBank::default(),
            contexts_ended: false,
            worlds: None,
            next: None,
            sent_version: None,
            last_received: false,
            rollouts: 0,
            env_steps: 0,
            versions_skipped: 0,
        })
    }

    async fn handle(&mut self, msg: Inbound<'_>, _out: &Outputs) -> Result<(), ActorError> {
        if msg.envelope.is::<TaskContexts>() {
            let c: TaskContexts = msg.decode()?;
            if self.cfg.contexts == ContextSource::Inputs {
                self.bank.add(&c).map_err(|e| ActorError::Config(e.to_string()))?;
            }
            return Ok(());
        }
        let w: PolicyWeights = msg.decode()?;
        // Checked on arrival where the contexts are known, so that a wrong wiring fails on
        // this message (redelivered after each restart) and does not leave the learner
        // waiting; otherwise when the worlds are built.
        let known = self.worlds.clone().or_else(|| match self.cfg.contexts {
            ContextSource::None => Some(Vec::new()),
            ContextSource::Inputs => self.contexts_ended.then(|| self.bank.layout()),
        });
        if let (Some(ours), false) = (known, w.last) {
            same_contexts(&w, &ours)?;
        }
        tracing::debug!(version = w.version, last = w.last, "weights received");
        if w.last {
            self.last_received = true;
            return Ok(());
        }
        let newest = self.next.as_ref().map(|n| n.version).or(self.sent_version);
        if newest.is_none_or(|v| w.version > v) {
            if self.next.is_some() {
                self.versions_skipped += 1;
            }
            self.next = Some(w);
        }
        Ok(())
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if self.last_received {
            // The learner ends after its workers (it waits for their end of stream).
            return Ok(Flow::Finish);
        }
        if self.cfg.contexts == ContextSource::Inputs && !self.contexts_ended {
            // The worlds need every context first; the weights wait in `next`.
            return Ok(Flow::Waiting);
        }
        self.load_next().await?;
        let version = self.worker.call(|w| w.as_ref().and_then(|w| w.version())).await?;
        let Some(version) = version else { return Ok(Flow::Waiting) };
        if self.cfg.sync && self.sent_version == Some(version) {
            return Ok(Flow::Waiting);
        }
        let index = self.cfg.worker;
        let msg = self
            .worker
            .call(move |w| -> Result<PpoRollout, ActorError> {
                let w = w.as_mut().ok_or_else(|| ActorError::Failed("no worlds".into()))?;
                let r = w.collect().map_err(|e| ActorError::Failed(e.to_string()))?;
                r.to_message(index, version).map_err(|e| ActorError::Failed(e.to_string()))
            })
            .await??;
        let (t, n) = (msg.rewards.shape()[0] as u64, msg.rewards.shape()[1] as u64);
        tracing::debug!(version, "rollout sent");
        out.send(&ROLLOUTS, &msg).await?;
        self.sent_version = Some(version);
        self.rollouts += 1;
        self.env_steps += t * n;
        Ok(Flow::More)
    }

    fn input_ended(&mut self, schema: Schema) {
        self.contexts_ended |= schema.is::<TaskContexts>();
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        Ok(serde_json::json!({
            "worker": self.cfg.worker,
            "rollouts": self.rollouts,
            "env_steps": self.env_steps,
            "last_version": self.sent_version,
            "versions_skipped": self.versions_skipped,
        }))
    }
}
