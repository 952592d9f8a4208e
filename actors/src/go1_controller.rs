//! The robot bridge's controller: reads a robot's `RobotState` (a real Go1 through its
//! SDK, or `mujoco_robot`), runs an exported-grade dmcm policy with its contexts, and
//! answers each state with `JointTargets`. A watchdog damps the robot (kp 0, a damping
//! kd, the last good angles as targets) when a state is older than `stale_periods`
//! control periods or holds a NaN, says so on the metrics plane and in the log, and stays
//! damped (a robot that lost its controller's trust needs a person to look at it).

use crate::meta_learner::read_checkpoint;
use crate::ppo::observation::Measured;
use crate::ppo::policy_eval::TrainedPolicy;
use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{ControlMode, JointTargets, RobotState};
use dmcm_common::topics::Plane;
use dmcm_go1::properties::{DEFAULT_KD, DEFAULT_KP};
use dmcm_go1::world::CONTROL_DT;
use dmcm_go1::Command;
use dmcm_meta::online::quantile;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::{Duration, Instant};

pub const JOINT_TARGETS: Output<JointTargets> = Output::new("joint_targets", Plane::Data, Qos::Latest);

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Go1ControllerConfig {
    /// A PPO learner's policy checkpoint.
    pub policy: PathBuf,
    /// The contexts a context policy reads, in its order (`dmcm go1 adapt` prints them).
    #[serde(default)]
    pub contexts: Vec<f32>,
    /// The PD gains sent with the policy's targets (the nominal Go1's by default).
    #[serde(default = "kp")]
    pub kp: f64,
    #[serde(default = "kd")]
    pub kd: f64,
    /// The watchdog's damping gain (kp is 0 then).
    #[serde(default = "damping_kd")]
    pub damping_kd: f64,
    /// A state older than this many control periods (20 ms) damps the robot.
    #[serde(default = "stale_periods")]
    pub stale_periods: f64,
    /// Seconds without any state after which the controller gives up and finishes (its
    /// robot is gone); it sends damping targets until then.
    #[serde(default = "give_up_s")]
    pub give_up_s: f64,
}

fn kp() -> f64 {
    DEFAULT_KP
}
fn kd() -> f64 {
    DEFAULT_KD
}
fn damping_kd() -> f64 {
    1.0
}
fn stale_periods() -> f64 {
    2.0
}
fn give_up_s() -> f64 {
    5.0
}

/// Why the watchdog damped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DampReason {
    /// No state for longer than `stale_periods` control periods.
    Stale,
    /// A state with a NaN or infinity in it.
    NotFinite,
}

/// What a robot's state means to the policy's observation: a real robot's IMU and joints,
/// the simulator's truth where it sends one (the estimator, if any, replaces those
/// columns; without truth they read 0).
pub fn measured(s: &RobotState) -> Measured {
    let arr12 = |v: &[f32; 12]| std::array::from_fn(|j| v[j] as f64);
    let arr3 = |v: &[f32; 3]| std::array::from_fn(|j| v[j] as f64);
    let (lin_vel, base_height, foot_heights) = match &s.truth {
        Some(t) => (arr3(&t.lin_vel), t.base_height as f64, std::array::from_fn(|j| t.foot_height[j] as f64)),
        None => ([0.0; 3], 0.0, [0.0; 4]),
    };
    Measured {
        q: arr12(&s.q),
        qd: arr12(&s.qd),
        lin_vel,
        ang_vel: arr3(&s.gyro),
        gravity: arr3(&s.gravity),
        base_height,
        foot_heights,
        contacts: s.foot_contact,
    }
}

pub struct Go1Controller {
    cfg: Go1ControllerConfig,
    worker: Worker<Option<TrainedPolicy>>,
    started: bool,
    /// When the last state arrived, and the last good one.
    last_arrival: Option<Instant>,
    last_good: Option<RobotState>,
    damped: Option<DampReason>,
    /// The last damping command sent (one a control period while damped and silent).
    last_damping_sent: Option<Instant>,
    states: u64,
    answered: u64,
    damping_sent: u64,
    /// From a state's arrival to its targets handed to the bus (ms).
    compute_ms: Vec<f64>,
    inputs_ended: bool,
    gave_up: bool,
}

impl Go1Controller {
    fn damping(&self) -> JointTargets {
        let (stamp, q) = self.last_good.as_ref().map_or((0, [0.0; 12]), |s| (s.stamp_ns, s.q));
        JointTargets {
            state_stamp_ns: stamp,
            q,
            kp: 0.0,
            kd: self.cfg.damping_kd as f32,
            mode: ControlMode::Damping,
            lin_vel_estimate: None,
        }
    }

    async fn damp(&mut self, reason: DampReason, out: &Outputs) -> Result<(), ActorError> {
        if self.damped.is_none() {
            let since = self.last_arrival.map_or(0.0, |t| t.elapsed().as_secs_f64() * 1e3);
            tracing::warn!(?reason, since_last_state_ms = since, "watchdog: damping the robot");
            let code = match reason {
                DampReason::Stale => 1.0,
                DampReason::NotFinite => 2.0,
            };
            out.metrics(self.states, &[("watchdog_damping", code), ("since_last_state_ms", since)]).await?;
            self.damped = Some(reason);
        }
        let cmd = self.damping();
        out.send(&JOINT_TARGETS, &cmd).await?;
        self.damping_sent += 1;
        self.last_damping_sent = Some(Instant::now());
        Ok(())
    }

    fn period(&self) -> Duration {
        Duration::from_secs_f64(CONTROL_DT)
    }
}

impl Actor for Go1Controller {
    type Config = Go1ControllerConfig;
    type State = ();
    const KIND: &'static str = "go1_controller";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![JOINT_TARGETS.spec()]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        vec![Input::<RobotState>::port()]
    }

    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError> {
        let bad = |e: String| ActorError::Config(format!("go1_controller: {e}"));
        for (name, v) in [("kp", cfg.kp), ("kd", cfg.kd), ("damping_kd", cfg.damping_kd)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(format!("{name} = {v}: a gain is finite and not negative")));
            }
        }
        let periods_ok = cfg.stale_periods.is_finite() && cfg.stale_periods >= 1.0;
        if !periods_ok || cfg.give_up_s.is_nan() || cfg.give_up_s <= 0.0 {
            return Err(bad(format!(
                "stale_periods = {} (at least 1) and give_up_s = {} (positive)",
                cfg.stale_periods, cfg.give_up_s
            )));
        }
        let ck = read_checkpoint(&cfg.policy)?;
        let mut policy = TrainedPolicy::from_checkpoint_with_contexts(&ck).map_err(|e| bad(e.to_string()))?;
        if policy.context_width() > 0 || !cfg.contexts.is_empty() {
            policy.set_contexts(cfg.contexts.clone()).map_err(|e| bad(format!("contexts: {e}")))?;
        }
        let worker = Worker::spawn(&format!("{}-policy", ctx.id), move || {
            tch::set_num_threads(1);
            Some(policy)
        })?;
        Ok(Go1Controller {
            cfg: cfg.clone(),
            worker,
            started: false,
            last_arrival: None,
            last_good: None,
            damped: None,
            last_damping_sent: None,
            states: 0,
            answered: 0,
            damping_sent: 0,
            compute_ms: Vec::new(),
            inputs_ended: false,
            gave_up: false,
        })
    }

    async fn handle(&mut self, msg: Inbound<'_>, out: &Outputs) -> Result<(), ActorError> {
        let arrived = Instant::now();
        let state: RobotState = msg.decode()?;
        self.states += 1;
        self.last_arrival = Some(arrived);
        if !state.is_finite() {
            return self.damp(DampReason::NotFinite, out).await;
        }
        if self.damped.is_some() {
            self.last_good = Some(state);
            return self.damp(DampReason::Stale, out).await;
        }
        let m = measured(&state);
        let command =
            Command { vx: state.command[0] as f64, vy: state.command[1] as f64, yaw_rate: state.command[2] as f64 };
        let (q, estimate) = self
            .worker
            .call(move |p| p.as_mut().map(|p| (p.act_measured(&m, &command), p.lin_vel_estimate())))
            .await?
            .ok_or_else(|| ActorError::Failed("the policy's thread lost it".into()))?;
        let targets = JointTargets {
            state_stamp_ns: state.stamp_ns,
            q: q.map(|v| v as f32),
            kp: self.cfg.kp as f32,
            kd: self.cfg.kd as f32,
            mode: ControlMode::Policy,
            lin_vel_estimate: estimate.map(|v| v.map(|x| x as f32)),
        };
        out.send(&JOINT_TARGETS, &targets).await?;
        self.compute_ms.push(arrived.elapsed().as_secs_f64() * 1e3);
        self.answered += 1;
        self.last_good = Some(state);
        Ok(())
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        if !self.started {
            self.started = true;
            tracing::info!(policy = %self.cfg.policy.display(), "controller up, waiting for the robot's state");
        }
        if self.inputs_ended || self.gave_up {
            return Ok(Flow::Finish);
        }
        if let Some(at) = self.last_arrival {
            let silent = at.elapsed();
            if silent.as_secs_f64() > self.cfg.give_up_s {
                tracing::warn!(silent_s = silent.as_secs_f64(), "no state from the robot: the controller gives up");
                self.gave_up = true;
                return Ok(Flow::Finish);
            }
            let stale = silent.as_secs_f64() > self.cfg.stale_periods * CONTROL_DT;
            let due = self.last_damping_sent.is_none_or(|t| t.elapsed() >= self.period());
            if stale && due {
                self.damp(DampReason::Stale, out).await?;
            }
        }
        // Short, so that a state waits at most this long for its turn (the runtime hands
        // inputs over between two steps).
        tokio::time::sleep(Duration::from_micros(500)).await;
        Ok(Flow::More)
    }

    fn inputs_ended(&mut self) {
        self.inputs_ended = true;
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        Ok(serde_json::json!({
            "states": self.states,
            "answered": self.answered,
            "damping_sent": self.damping_sent,
            "damped": self.damped,
            "gave_up": self.gave_up,
            "compute_ms_median": quantile(&self.compute_ms, 0.5),
            "compute_ms_p99": quantile(&self.compute_ms, 0.99),
        }))
    }
}
