//! The policy actor of the online loop (issue 15): one Go1 acting in its MuJoCo world at
//! the control rate (50 Hz of wall time with `realtime`), one trial of a policy-eval
//! condition (its terrain draw, robot, commands and mid-episode change, the same seeds
//! as `dmcm go1 policy-eval`). Each control step goes out on `transitions`; a context
//! policy starts from contexts adapted offline on its world (announced on
//! `start_contexts`) and, with `contexts = "online"`, reads the newest contexts arriving
//! on its input (an `online_context` extractor's stream) at its next step. Contexts older
//! than `max_age_s` (by the episode clock of the newest sample they were adapted on) are
//! not used: the policy falls back to its start contexts and counts it.
//!
//! It reports the trial (success, lifespan, velocity RMSE and body height after the
//! change) and the latency from a transition's publication to the first step that acts on
//! contexts adapted up to it (wall clock: one machine, or clocks kept in step).

use crate::meta_learner::read_checkpoint;
use crate::ppo::policy_eval::{condition_named, policy_settings, Controller, Episode, PolicyEvalError, TrainedPolicy};
use crate::ppo::{ContextAdapter, ContextData};
use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{unix_ns, RobotContexts, RobotTransition};
use dmcm_common::topics::Plane;
use dmcm_go1::world::CONTROL_DT;
use dmcm_go1::{Command, Policy, World};
use dmcm_meta::online::{quantile, split_contexts, ContextReader};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Duration;

pub const TRANSITIONS: Output<RobotTransition> = Output::new("transitions", Plane::Data, Qos::Reliable { depth: 256 });
pub const START_CONTEXTS: Output<RobotContexts> =
    Output::new("start_contexts", Plane::Data, Qos::Reliable { depth: 4 });

/// Whether the policy reads the online stream or keeps its start contexts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ContextMode {
    Online,
    Fixed,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OnlineWalkerConfig {
    /// A PPO learner's policy checkpoint (vanilla, or one that reads contexts).
    pub policy: PathBuf,
    /// A context policy: the dynamics model that adapts its start contexts offline.
    #[serde(default)]
    pub dynamics: Option<PathBuf>,
    /// The policy that walks for those contexts' data (the trot if left out).
    #[serde(default)]
    pub context_policy: Option<PathBuf>,
    /// Seconds of that walk and points adapted on (the paper: 40 s, 700).
    #[serde(default = "context_s")]
    pub context_s: f64,
    #[serde(default = "context_points")]
    pub context_points: usize,
    /// A policy-eval condition by name (e.g. `change_6kg_flat`), and which trial of it.
    pub condition: String,
    #[serde(default)]
    pub trial: usize,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "episode_s")]
    pub episode_s: f64,
    #[serde(default = "mode")]
    pub contexts: ContextMode,
    #[serde(default = "max_age_s")]
    pub max_age_s: f64,
    /// Step at 50 Hz of wall time (a robot's pace); off: as fast as it goes.
    #[serde(default = "yes")]
    pub realtime: bool,
}

fn context_s() -> f64 {
    40.0
}
fn context_points() -> usize {
    700
}
fn episode_s() -> f64 {
    20.0
}
fn mode() -> ContextMode {
    ContextMode::Online
}
fn max_age_s() -> f64 {
    0.5
}
fn yes() -> bool {
    true
}

/// The trained policy with contexts read through a `ContextReader` (start contexts as
/// its fallback), remembering its last joint targets for the transition. A context
/// policy adapts its start contexts on the trial's world when the episode is prepared
/// (the same seed as policy-eval's `AdaptedContextPolicy`).
struct StreamPolicy {
    policy: TrainedPolicy,
    /// The offline adaptation of the start contexts (none for a vanilla policy).
    start: Option<ContextAdapter>,
    /// Read the online stream (`contexts = "online"`), with this age bound (s).
    online: Option<f64>,
    start_contexts: Vec<f32>,
    reader: Option<ContextReader>,
    now: f64,
    last_q: [f64; 12],
    fresh: bool,
}

impl Policy for StreamPolicy {
    fn reset(&mut self) {
        self.policy.reset();
    }
    fn act(&mut self, world: &mut World, command: &Command) -> [f64; 12] {
        if let Some(r) = &mut self.reader {
            let before = r.fresh_reads;
            let c = r.read(self.now);
            if c != self.policy.contexts() {
                // Same width as the start contexts (checked when they arrive).
                let _ = self.policy.set_contexts(c.to_vec());
            }
            self.fresh = r.fresh_reads > before;
        }
        self.last_q = self.policy.act(world, command);
        self.last_q
    }
}

impl Controller for StreamPolicy {
    fn action_scale(&self) -> f64 {
        self.policy.action_scale()
    }
    fn prepare(&mut self, world: &World, seed: u64) -> Result<(), PolicyEvalError> {
        let Some(adapter) = &mut self.start else { return Ok(()) };
        self.start_contexts = adapter.contexts(world, seed)?;
        self.policy.set_contexts(self.start_contexts.clone())?;
        self.reader = self.online.map(|max_age| ContextReader::new(max_age, self.start_contexts.clone()));
        Ok(())
    }
}

/// What lives on the walker's thread.
struct Walk {
    episode: Episode,
    ctl: StreamPolicy,
    dims: Vec<usize>,
}

/// One step's outcome, sent back from the walker's thread.
struct Stepped {
    transition: Option<(Vec<f32>, Vec<f32>)>,
    more: bool,
    /// The step acted on the newest online contexts.
    fresh: bool,
    /// What `metrics` shows live: the trunk's height over the ground and forward speed,
    /// the robot's payload, the newest online contexts' age.
    height: f64,
    vx: f64,
    payload_kg: f64,
    context_age_s: Option<f64>,
}

/// Live readings go out on the metrics plane every this many steps (5 Hz).
const METRICS_EVERY: u64 = 10;

pub struct OnlineWalker {
    cfg: OnlineWalkerConfig,
    robot: String,
    worker: Worker<Option<Walk>>,
    names: Vec<String>,
    started: Option<tokio::time::Instant>,
    steps: u64,
    /// The newest contexts received and not yet handed to the policy.
    newest: Option<RobotContexts>,
    /// The newest handed over, not yet acted on: its sample and publication time.
    pending: Option<(u64, u64)>,
    received: u64,
    /// From a transition's publication to the arrival of contexts adapted up to it.
    arrival_ms: Vec<f64>,
    /// ... to the first step that acts on them.
    latency_ms: Vec<f64>,
    latency_steps: Vec<f64>,
    done: Option<serde_json::Value>,
}

fn failed(e: PolicyEvalError) -> ActorError {
    ActorError::Failed(e.to_string())
}

/// A trial built: the walk, and the policy's context layout and start contexts (empty
/// for a vanilla policy).
struct Started {
    walk: Walk,
    layout: Vec<(String, usize)>,
    start: Vec<f32>,
}

/// Builds the trial and its policy (the start contexts adapted offline if it reads any).
fn start_walk(cfg: &OnlineWalkerConfig) -> Result<Started, ActorError> {
    let config = |e: String| ActorError::Config(format!("online_walker: {e}"));
    let cond = condition_named(&cfg.condition).map_err(|e| config(e.to_string()))?;
    let ck = read_checkpoint(&cfg.policy)?;
    let policy = TrainedPolicy::from_checkpoint_with_contexts(&ck).map_err(|e| config(e.to_string()))?;
    let start = if policy.context_width() > 0 {
        let dyn_path =
            cfg.dynamics.as_ref().ok_or_else(|| config("the policy reads contexts: set `dynamics`".into()))?;
        let dyn_ck = read_checkpoint(dyn_path)?;
        let data = ContextData {
            steps: (cfg.context_s / CONTROL_DT).round() as u64,
            points: cfg.context_points,
            ..ContextData::default()
        };
        let walker = match &cfg.context_policy {
            None => None,
            Some(p) => {
                let w = read_checkpoint(p)?;
                // Refused naming the file; `walked_by`'s errors do not know it.
                policy_settings(&w).map_err(|e| config(format!("{}: {e}", p.display())))?;
                Some(w)
            }
        };
        let adapter = ContextAdapter::walked_by(&dyn_ck, data, walker.as_ref()).map_err(|e| config(e.to_string()))?;
        adapter.check_policy(&policy).map_err(|e| config(e.to_string()))?;
        Some(adapter)
    } else if cfg.contexts == ContextMode::Online {
        return Err(config("contexts = \"online\" for a policy that reads no contexts (use \"fixed\")".into()));
    } else {
        None
    };
    let layout = start.as_ref().map(ContextAdapter::layout).unwrap_or_default();
    let online = (cfg.contexts == ContextMode::Online).then_some(cfg.max_age_s);
    let mut ctl = StreamPolicy {
        policy,
        start,
        online,
        start_contexts: Vec::new(),
        reader: None,
        now: 0.0,
        last_q: [0.0; 12],
        fresh: false,
    };
    let steps = (cfg.episode_s / CONTROL_DT).round().max(1.0) as u64;
    // Prepares `ctl` on the trial's world: the start contexts.
    let episode = Episode::start(&cond, &mut ctl, cfg.trial, steps, cfg.seed, false).map_err(failed)?;
    let start = ctl.start_contexts.clone();
    let dims = layout.iter().map(|(_, d)| *d).collect();
    Ok(Started { walk: Walk { episode, ctl, dims }, layout, start })
}

impl OnlineWalker {
    /// Builds the trial and announces the start contexts.
    async fn begin(&mut self, out: &Outputs) -> Result<(), ActorError> {
        let cfg = self.cfg.clone();
        let (layout, start) = self
            .worker
            .call(move |slot| -> Result<_, ActorError> {
                let s = start_walk(&cfg)?;
                *slot = Some(s.walk);
                Ok((s.layout, s.start))
            })
            .await??;
        self.names = layout.iter().map(|(n, _)| n.clone()).collect();
        if !layout.is_empty() {
            let dims: Vec<usize> = layout.iter().map(|(_, d)| *d).collect();
            let contexts = split_contexts(&start, &dims);
            let msg = RobotContexts {
                robot: self.robot.clone(),
                sample: 0,
                sample_t_s: 0.0,
                sample_sent_unix_ns: unix_ns(),
                names: self.names.clone(),
                contexts,
                adapt_s: 0.0,
            };
            out.send(&START_CONTEXTS, &msg).await?;
        }
        self.started = Some(tokio::time::Instant::now());
        Ok(())
    }

    fn summary(&self, walk: WalkEnd) -> serde_json::Value {
        serde_json::json!({
            "robot": self.robot,
            "condition": self.cfg.condition,
            "trial": self.cfg.trial,
            "contexts": format!("{:?}", self.cfg.contexts).to_lowercase(),
            "survived": walk.survived,
            "lived_s": walk.lived as f64 * CONTROL_DT,
            "after_change": walk.after.map(|(rmse, height, steps)| serde_json::json!({
                "velocity_rmse": rmse, "mean_body_height": height, "steps": steps,
            })),
            "transitions_sent": self.steps,
            "contexts_received": self.received,
            "contexts_used": self.latency_ms.len(),
            "fresh_reads": walk.reads.0,
            "stale_reads": walk.reads.1,
            "before_first_reads": walk.reads.2,
            "arrival_ms_median": quantile(&self.arrival_ms, 0.5),
            "arrival_ms_p99": quantile(&self.arrival_ms, 0.99),
            "latency_ms_median": quantile(&self.latency_ms, 0.5),
            "latency_ms_p99": quantile(&self.latency_ms, 0.99),
            "latency_steps_median": quantile(&self.latency_steps, 0.5),
            "latency_steps_max": quantile(&self.latency_steps, 1.0),
        })
    }
}

/// The trial's end, read on the walker's thread.
struct WalkEnd {
    survived: bool,
    lived: u64,
    after: Option<(f64, f64, u64)>,
    /// Fresh, stale and before-the-first reads of the online contexts.
    reads: (u64, u64, u64),
}

impl Actor for OnlineWalker {
    type Config = OnlineWalkerConfig;
    type State = ();
    const KIND: &'static str = "online_walker";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![TRANSITIONS.spec(), START_CONTEXTS.spec()]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        vec![Input::<RobotContexts>::port()]
    }

    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError> {
        if cfg.max_age_s.is_nan() || cfg.max_age_s <= 0.0 || cfg.episode_s.is_nan() || cfg.episode_s <= 0.0 {
            return Err(ActorError::Config(format!(
                "online_walker: max_age_s ({}) and episode_s ({}) must be positive",
                cfg.max_age_s, cfg.episode_s
            )));
        }
        condition_named(&cfg.condition).map_err(|e| ActorError::Config(format!("online_walker: {e}")))?;
        let worker = Worker::spawn(&format!("{}-walk", ctx.id), || {
            tch::set_num_threads(1);
            None
        })?;
        Ok(Self {
            cfg: cfg.clone(),
            robot: ctx.id.clone(),
            worker,
            names: Vec::new(),
            started: None,
            steps: 0,
            newest: None,
            pending: None,
            received: 0,
            arrival_ms: Vec::new(),
            latency_ms: Vec::new(),
            latency_steps: Vec::new(),
            done: None,
        })
    }

    async fn handle(&mut self, msg: Inbound<'_>, _out: &Outputs) -> Result<(), ActorError> {
        let c: RobotContexts = msg.decode()?;
        if c.robot != self.robot {
            return Ok(()); // another robot's contexts on a shared stream
        }
        self.received += 1;
        self.arrival_ms.push(unix_ns().saturating_sub(c.sample_sent_unix_ns) as f64 / 1e6);
        if self.newest.as_ref().is_none_or(|n| c.sample > n.sample) {
            self.newest = Some(c);
        }
        Ok(())
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if self.done.is_some() {
            return Ok(Flow::Finish);
        }
        let Some(started) = self.started else {
            self.begin(out).await?;
            return Ok(Flow::More);
        };
        if self.cfg.realtime {
            tokio::time::sleep_until(started + Duration::from_secs_f64(self.steps as f64 * CONTROL_DT)).await;
        }
        let offer = self.newest.take();
        if let (Some(c), false) = (&offer, self.names.is_empty()) {
            if c.names != self.names {
                return Err(ActorError::Config(format!(
                    "contexts {:?} arrived for a policy that reads {:?}",
                    c.names, self.names
                )));
            }
            self.pending = Some((c.sample, c.sample_sent_unix_ns));
        }
        let now = self.steps as f64 * CONTROL_DT;
        let stepped = self
            .worker
            .call(move |slot| -> Result<Stepped, ActorError> {
                let w = slot.as_mut().ok_or_else(|| ActorError::Failed("no trial".into()))?;
                if let (Some(c), Some(r)) = (offer, &mut w.ctl.reader) {
                    let widths: Vec<usize> = c.contexts.iter().map(Vec::len).collect();
                    if widths != w.dims {
                        return Err(ActorError::Config(format!(
                            "contexts of widths {widths:?}, the policy's are {:?}",
                            w.dims
                        )));
                    }
                    r.update(c.sample_t_s, c.contexts.concat());
                }
                w.ctl.now = now;
                let (mut input, mut target) = (Vec::with_capacity(45), Vec::with_capacity(33));
                w.episode.world().state().write(&mut input);
                let before = w.episode.steps_taken();
                let more = w.episode.step(&mut w.ctl).map_err(failed)?;
                input.extend(w.ctl.last_q.iter().map(|&v| v as f32));
                w.episode.world().state().write(&mut target);
                // A step that ended in a fall is not a transition of the walking robot.
                let took = w.episode.steps_taken() > before && !w.episode.fell();
                let transition = took.then_some((input, target));
                let world = w.episode.world();
                Ok(Stepped {
                    transition,
                    more,
                    fresh: w.ctl.fresh,
                    height: world.clearance(),
                    vx: world.state().lin_vel[0],
                    payload_kg: world.props.payload_kg,
                    context_age_s: w.ctl.reader.as_ref().and_then(|r| r.age(now)),
                })
            })
            .await??;
        self.steps += 1;
        if stepped.fresh {
            if let Some((sample, sent)) = self.pending.take() {
                self.latency_ms.push(unix_ns().saturating_sub(sent) as f64 / 1e6);
                self.latency_steps.push(self.steps as f64 - 1.0 - sample as f64);
            }
        }
        if self.steps.is_multiple_of(METRICS_EVERY) {
            let mut values = vec![
                ("body_height", stepped.height),
                ("forward_speed", stepped.vx),
                ("payload_kg", stepped.payload_kg),
            ];
            values.extend(stepped.context_age_s.map(|a| ("context_age_s", a)));
            out.metrics(self.steps, &values).await?;
        }
        if let Some((input, target)) = stepped.transition {
            let msg = RobotTransition {
                robot: self.robot.clone(),
                sample: self.steps,
                t_s: self.steps as f64 * CONTROL_DT,
                sent_unix_ns: unix_ns(),
                input,
                target,
            };
            out.send(&TRANSITIONS, &msg).await?;
        }
        if !stepped.more {
            let end = self
                .worker
                .call(|slot| {
                    slot.take().map(|w| {
                        let reads =
                            w.ctl.reader.as_ref().map_or((0, 0, 0), |r| (r.fresh_reads, r.stale_reads, r.empty_reads));
                        let t = w.episode.end();
                        WalkEnd { survived: t.survived(), lived: t.lived(), after: t.after_change(), reads }
                    })
                })
                .await?
                .ok_or_else(|| ActorError::Failed("no trial".into()))?;
            self.done = Some(self.summary(end));
            return Ok(Flow::Finish);
        }
        Ok(Flow::More)
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        Ok(self.done.clone().unwrap_or_else(|| serde_json::json!({ "robot": self.robot, "finished": false })))
    }
}
