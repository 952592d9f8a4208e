//! The online context extractor (issue 15): subscribes to a running robot's transitions,
//! keeps a sliding window of the newest, re-adapts the contexts it is told to on that
//! window every `every` transitions (`meta::online::OnlineAdapter`), and publishes the
//! robot's contexts on a latest-value stream its policy reads at its next step. The other
//! contexts stay at the values the robot announced it starts from (its `start_contexts`
//! stream: contexts adapted offline), as in the paper's real-world case, where the robot
//! context adapts on flat ground.
//!
//! One robot per extractor: transitions of another robot are refused, naming both.

use crate::meta::online::{quantile, OnlineAdapter, OnlineSettings};
use crate::meta::Learner;
use crate::meta_learner::read_checkpoint;
use dmcm_common::actor::{Actor, ActorError, Ctx, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Worker};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{RobotContexts, RobotTransition};
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::PathBuf;

pub const CONTEXTS: Output<RobotContexts> = Output::new("contexts", Plane::Data, Qos::Latest);

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OnlineContextConfig {
    /// The dynamics model (a meta-learner checkpoint of CAVIA or DMCM).
    pub checkpoint: PathBuf,
    /// Transitions in the window (the newest).
    pub window: usize,
    /// New transitions between two adaptations (10: every 200 ms at 50 Hz).
    pub every: usize,
    /// Sequential rounds per adaptation (with one online context, one is the same).
    #[serde(default = "one_round")]
    pub rounds: usize,
    /// The contexts adapted online, by name (the paper's real-world case: `["robot"]`).
    pub adapt: Vec<String>,
    /// libtorch threads of the adaptation (1: the loop is meant to keep up on one core).
    #[serde(default = "one")]
    pub torch_threads: i32,
}

fn one() -> i32 {
    1
}
fn one_round() -> usize {
    1
}

impl OnlineContextConfig {
    fn settings(&self) -> OnlineSettings {
        OnlineSettings { window: self.window, every: self.every, rounds: self.rounds, adapt: self.adapt.clone() }
    }
}

/// What the adaptation thread owns: the model until the start contexts arrive, then the
/// adapter built on it.
enum Slot {
    Model(Box<Learner>),
    Adapting(Box<OnlineAdapter>),
    Empty,
}

pub struct OnlineContext {
    cfg: OnlineContextConfig,
    worker: Worker<Slot>,
    names: Vec<String>,
    robot: Option<String>,
    started: bool,
    /// Transitions that came before the start contexts (the newest `window`).
    early: VecDeque<RobotTransition>,
    transitions: u64,
    updates: u64,
    adapt_ms: Vec<f64>,
}

impl OnlineContext {
    /// Feeds one transition to the adapter and publishes the contexts it adapts.
    async fn push(&mut self, t: RobotTransition, out: &Outputs) -> Result<(), ActorError> {
        let (input, target) = (t.input, t.target);
        let update = self
            .worker
            .call(move |slot| match slot {
                Slot::Adapting(a) => a.push(&input, &target).map_err(|e| ActorError::Failed(e.to_string())),
                _ => Err(ActorError::Failed("no online adapter".into())),
            })
            .await??;
        let Some(u) = update else { return Ok(()) };
        self.updates += 1;
        self.adapt_ms.push(u.seconds * 1e3);
        let msg = RobotContexts {
            robot: t.robot,
            sample: t.sample,
            sample_t_s: t.t_s,
            sample_sent_unix_ns: t.sent_unix_ns,
            names: self.names.clone(),
            contexts: u.contexts,
            adapt_s: u.seconds,
        };
        out.send(&CONTEXTS, &msg).await?;
        let values = [("loss_before", u.loss_before), ("loss_after", u.loss_after), ("adapt_ms", u.seconds * 1e3)];
        out.metrics(msg.sample, &values).await?;
        Ok(())
    }

    fn check_robot(&mut self, robot: &str) -> Result<(), ActorError> {
        match &self.robot {
            Some(r) if r != robot => Err(ActorError::Config(format!(
                "online_context follows one robot, {r:?}; a stream of {robot:?} is wired in too"
            ))),
            Some(_) => Ok(()),
            None => {
                self.robot = Some(robot.to_string());
                Ok(())
            }
        }
    }
}

impl Actor for OnlineContext {
    type Config = OnlineContextConfig;
    type State = ();
    const KIND: &'static str = "online_context";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![CONTEXTS.spec()]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        vec![Input::<RobotTransition>::port(), Input::<RobotContexts>::port()]
    }

    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError> {
        let ck = read_checkpoint(&cfg.checkpoint)?;
        let bad = |e: String| ActorError::Config(format!("online_context {}: {e}", cfg.checkpoint.display()));
        let (learner, _) = Learner::from_checkpoint(&ck).map_err(|e| bad(e.to_string()))?;
        let names: Vec<String> = learner.cfg.contexts.iter().map(|c| c.name.clone()).collect();
        // Refuses unknown context names and empty windows here, before any stream.
        let zeros = learner.spec.contexts.iter().map(|c| vec![0.0; c.dim]).collect();
        let learner =
            OnlineAdapter::new(learner, cfg.settings(), zeros, None).map_err(|e| bad(e.to_string()))?.into_learner();
        let threads = cfg.torch_threads.max(1);
        let mut model = Some(learner);
        let worker = Worker::spawn(&format!("{}-adapt", ctx.id), move || {
            tch::set_num_threads(threads);
            model.take().map_or(Slot::Empty, |l| Slot::Model(Box::new(l)))
        })?;
        Ok(Self {
            cfg: cfg.clone(),
            worker,
            names,
            robot: None,
            started: false,
            early: VecDeque::new(),
            transitions: 0,
            updates: 0,
            adapt_ms: Vec::new(),
        })
    }

    async fn handle(&mut self, msg: Inbound<'_>, out: &Outputs) -> Result<(), ActorError> {
        if msg.envelope.is::<RobotContexts>() {
            let start: RobotContexts = msg.decode()?;
            self.check_robot(&start.robot)?;
            if self.started {
                return Ok(());
            }
            if start.names != self.names {
                return Err(ActorError::Config(format!(
                    "the robot starts from contexts {:?}, the model adapts {:?}",
                    start.names, self.names
                )));
            }
            let settings = self.cfg.settings();
            self.worker
                .call(move |slot| {
                    let learner = match std::mem::replace(slot, Slot::Empty) {
                        Slot::Model(l) => *l,
                        Slot::Adapting(a) => a.into_learner(),
                        Slot::Empty => return Err(ActorError::Failed("the model is gone".into())),
                    };
                    let a = OnlineAdapter::new(learner, settings, start.contexts, None)
                        .map_err(|e| ActorError::Config(e.to_string()))?;
                    *slot = Slot::Adapting(Box::new(a));
                    Ok(())
                })
                .await??;
            self.started = true;
            for t in std::mem::take(&mut self.early) {
                self.push(t, out).await?;
            }
            return Ok(());
        }
        let t: RobotTransition = msg.decode()?;
        self.check_robot(&t.robot)?;
        self.transitions += 1;
        if !self.started {
            self.early.push_back(t);
            if self.early.len() > self.cfg.window {
                self.early.pop_front();
            }
            return Ok(());
        }
        self.push(t, out).await
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        let pick = |p: f64| quantile(&self.adapt_ms, p);
        Ok(serde_json::json!({
            "robot": self.robot,
            "transitions": self.transitions,
            "updates": self.updates,
            "adapt_ms_median": pick(0.5),
            "adapt_ms_p99": pick(0.99),
            "cadence_ms": self.cfg.every as f64 * crate::go1::world::CONTROL_DT * 1e3,
            "window": self.cfg.window,
            "adapt": self.cfg.adapt,
        }))
    }
}
