//! A simulated Go1 that speaks the robot bridge's two messages, as a real one would
//! through its SDK: once a control period it publishes its `RobotState` (joints, IMU,
//! contacts, the command, and the simulator's truth) and tracks the newest
//! `JointTargets` with the gains they carry. With `realtime` it keeps the wall clock's
//! 50 Hz and holds its last targets when an answer is late; without, it waits for each
//! answer (lockstep, for tests that want every step answered). `stall_at_s` and
//! `nan_at_s` break it on purpose, for the controller's watchdog.

use dmcm_common::actor::{
    Actor, ActorError, Ctx, Flow, Inbound, Input, InputPort, Output, OutputSpec, Outputs, Worker,
};
use dmcm_common::bus::Qos;
use dmcm_common::schema::{ControlMode, JointTargets, RobotState, StateTruth};
use dmcm_common::topics::Plane;
use dmcm_go1::world::{contacts, home_pose, CONTROL_DT};
use dmcm_go1::{FixedRobot, Terrain, TerrainSet, World};
use dmcm_meta::online::quantile;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

pub const ROBOT_STATE: Output<RobotState> = Output::new("robot_state", Plane::Data, Qos::Latest);

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MujocoRobotConfig {
    /// The ground (flat: the `rl` set's terrain 0, the default).
    #[serde(default = "rl")]
    pub terrain_set: TerrainSet,
    #[serde(default)]
    pub terrain: u32,
    #[serde(default)]
    pub seed: u64,
    /// The robot (the default Go1 if left out); its gains are the controller's to send.
    #[serde(default)]
    pub robot: Option<FixedRobot>,
    /// The velocity command it reports: vx, vy (m/s), yaw rate (rad/s).
    #[serde(default = "command")]
    pub command: [f64; 3],
    pub seconds: f64,
    #[serde(default = "yes")]
    pub realtime: bool,
    /// From this time on (s) it stops sending states and goes on tracking what arrives.
    #[serde(default)]
    pub stall_at_s: Option<f64>,
    /// At this time (s) it sends one state with a NaN joint velocity.
    #[serde(default)]
    pub nan_at_s: Option<f64>,
    /// Whether its states carry the simulator's truth (`truth`); without, it measures
    /// only what a real Go1 does (joints, IMU, contacts), and a policy needs its
    /// estimator for the rest.
    #[serde(default = "yes")]
    pub truth: bool,
}

fn rl() -> TerrainSet {
    TerrainSet::Rl
}
fn command() -> [f64; 3] {
    [0.5, 0.0, 0.0]
}
fn yes() -> bool {
    true
}

/// The world on the robot's thread, and the targets it tracks.
struct Sim {
    world: World,
    targets: [f64; 12],
}

/// One step's readings, from the robot's thread.
struct Reading {
    state: RobotState,
    fallen: bool,
    x: f64,
}

/// What a robot measures of `world`, with the simulator's truth, as this robot sends it
/// (stamped when it goes out).
pub fn robot_state(world: &mut World, command: [f64; 3]) -> RobotState {
    let s = world.state();
    let feet = world.foot_heights();
    let f3 = |v: [f64; 3]| v.map(|x| x as f32);
    RobotState {
        stamp_ns: 0,
        q: s.q.map(|x| x as f32),
        qd: s.qd.map(|x| x as f32),
        gyro: f3(s.ang_vel),
        gravity: f3(s.gravity),
        foot_contact: contacts(feet),
        command: f3(command),
        truth: Some(StateTruth {
            lin_vel: f3(s.lin_vel),
            base_height: world.clearance() as f32,
            foot_height: feet.map(|x| x as f32),
        }),
    }
}

fn read(world: &mut World, command: [f64; 3]) -> Reading {
    Reading { state: robot_state(world, command), fallen: world.fallen(), x: world.base_position()[0] }
}

pub struct MujocoRobot {
    cfg: MujocoRobotConfig,
    worker: Worker<Option<Sim>>,
    started: Option<Instant>,
    steps: u64,
    total: u64,
    /// Stamps of the states sent and not yet answered, with when they went out.
    sent: VecDeque<(u64, Instant)>,
    newest: Option<JointTargets>,
    states_sent: u64,
    answered: u64,
    policy_targets: u64,
    damping_targets: u64,
    first_damping_s: Option<f64>,
    /// Steps that found no answer to the previous state and held their targets.
    held: u64,
    latency_ms: Vec<f64>,
    fell_at_s: Option<f64>,
    start_x: f64,
    last_x: f64,
}

impl MujocoRobot {
    fn now_s(&self) -> f64 {
        self.steps as f64 * CONTROL_DT
    }

    fn stamp(&self) -> u64 {
        self.started.map_or(0, |t| t.elapsed().as_nanos() as u64)
    }

    async fn begin(&mut self, out: &Outputs) -> Result<(), ActorError> {
        let cfg = self.cfg.clone();
        let bad = |e: String| ActorError::Config(format!("mujoco_robot: {e}"));
        let first = self
            .worker
            .call(move |slot| -> Result<Reading, String> {
                let props = cfg.robot.as_ref().map(FixedRobot::properties).transpose().map_err(|e| e.to_string())?;
                let terrain = Terrain::generate(cfg.terrain_set, cfg.terrain, cfg.seed).map_err(|e| e.to_string())?;
                let mut world = World::new(terrain, props.unwrap_or_default()).map_err(|e| e.to_string())?;
                world.reset().map_err(|e| e.to_string())?;
                let r = read(&mut world, cfg.command);
                *slot = Some(Sim { world, targets: home_pose() });
                Ok(r)
            })
            .await?
            .map_err(bad)?;
        self.started = Some(Instant::now());
        (self.start_x, self.last_x) = (first.x, first.x);
        self.publish(first.state, out).await
    }

    async fn publish(&mut self, mut state: RobotState, out: &Outputs) -> Result<(), ActorError> {
        if self.cfg.stall_at_s.is_some_and(|t| self.now_s() >= t) {
            return Ok(());
        }
        if self.cfg.nan_at_s.is_some_and(|t| (self.now_s() - t).abs() < CONTROL_DT / 2.0) {
            state.qd[0] = f32::NAN;
        }
        if !self.cfg.truth {
            state.truth = None;
        }
        state.stamp_ns = self.stamp();
        self.sent.push_back((state.stamp_ns, Instant::now()));
        // Only the last few can still be answered in time.
        while self.sent.len() > 16 {
            self.sent.pop_front();
        }
        tracing::debug!(stamp = state.stamp_ns, step = self.steps, "state");
        out.send(&ROBOT_STATE, &state).await?;
        self.states_sent += 1;
        Ok(())
    }

    /// One control period: track the newest targets, step, read, publish.
    async fn step(&mut self, out: &Outputs) -> Result<(), ActorError> {
        let targets = self.newest.take();
        if targets.is_none() {
            self.held += 1;
        }
        let command = self.cfg.command;
        let r = self
            .worker
            .call(move |slot| {
                slot.as_mut().map(|sim| {
                    if let Some(t) = targets {
                        sim.targets = t.q.map(|v| v as f64);
                        // The gains the controller sent, as a Go1's low-level command carries them.
                        (sim.world.pd.kp, sim.world.pd.kd) = (t.kp as f64, t.kd as f64);
                    }
                    sim.world.step(&sim.targets);
                    read(&mut sim.world, command)
                })
            })
            .await?
            .ok_or_else(|| ActorError::Failed("the robot's thread lost its world".into()))?;
        self.steps += 1;
        self.last_x = r.x;
        if r.fallen && self.fell_at_s.is_none() {
            self.fell_at_s = Some(self.now_s());
            tracing::warn!(t_s = self.now_s(), "the robot fell");
        }
        if self.steps < self.total {
            self.publish(r.state, out).await?;
        }
        Ok(())
    }
}

impl Actor for MujocoRobot {
    type Config = MujocoRobotConfig;
    type State = ();
    const KIND: &'static str = "mujoco_robot";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![ROBOT_STATE.spec()]
    }

    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        vec![Input::<JointTargets>::port()]
    }

    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError> {
        let bad = |e: String| ActorError::Config(format!("mujoco_robot: {e}"));
        if !(cfg.seconds.is_finite() && cfg.seconds > 0.0) {
            return Err(bad(format!("seconds = {}: a positive duration", cfg.seconds)));
        }
        if cfg.stall_at_s.is_some() && !cfg.realtime {
            return Err(bad("stall_at_s needs realtime = true (in lockstep a silent robot would wait forever)".into()));
        }
        if let Some(r) = &cfg.robot {
            r.properties().map_err(|e| bad(e.to_string()))?;
        }
        let worker = Worker::spawn(&format!("{}-world", ctx.id), || None)?;
        Ok(MujocoRobot {
            cfg: cfg.clone(),
            worker,
            started: None,
            steps: 0,
            total: (cfg.seconds / CONTROL_DT).round().max(1.0) as u64,
            sent: VecDeque::new(),
            newest: None,
            states_sent: 0,
            answered: 0,
            policy_targets: 0,
            damping_targets: 0,
            first_damping_s: None,
            held: 0,
            latency_ms: Vec::new(),
            fell_at_s: None,
            start_x: 0.0,
            last_x: 0.0,
        })
    }

    async fn handle(&mut self, msg: Inbound<'_>, _out: &Outputs) -> Result<(), ActorError> {
        let t: JointTargets = msg.decode()?;
        tracing::debug!(stamp = t.state_stamp_ns, mode = ?t.mode, "targets");
        if let Some(i) = self.sent.iter().position(|(s, _)| *s == t.state_stamp_ns) {
            if t.mode == ControlMode::Policy {
                self.latency_ms.push(self.sent[i].1.elapsed().as_secs_f64() * 1e3);
                self.answered += 1;
            }
            self.sent.remove(i);
        }
        match t.mode {
            ControlMode::Policy => self.policy_targets += 1,
            ControlMode::Damping => {
                self.damping_targets += 1;
                self.first_damping_s.get_or_insert(self.now_s());
            }
        }
        self.newest = Some(t);
        Ok(())
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        let Some(started) = self.started else {
            self.begin(out).await?;
            return Ok(Flow::More);
        };
        if self.steps >= self.total {
            return Ok(Flow::Finish);
        }
        let due = if self.cfg.realtime {
            started.elapsed() >= Duration::from_secs_f64((self.steps + 1) as f64 * CONTROL_DT)
        } else {
            // Lockstep: the answer to the last state (an answered state leaves `sent`), or a
            // second without one.
            self.sent.back().is_none_or(|(_, at)| at.elapsed() > Duration::from_secs(1))
                || self.newest.as_ref().is_some_and(|t| t.mode == ControlMode::Damping)
        };
        if due {
            self.step(out).await?;
        } else {
            tokio::time::sleep(Duration::from_micros(200)).await;
        }
        Ok(Flow::More)
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        Ok(serde_json::json!({
            "steps": self.steps,
            "states_sent": self.states_sent,
            "answered": self.answered,
            "policy_targets": self.policy_targets,
            "damping_targets": self.damping_targets,
            "first_damping_s": self.first_damping_s,
            "held": self.held,
            "fell_at_s": self.fell_at_s,
            "distance_m": self.last_x - self.start_x,
            "latency_ms_median": quantile(&self.latency_ms, 0.5),
            "latency_ms_p99": quantile(&self.latency_ms, 0.99),
            "latency_ms_max": quantile(&self.latency_ms, 1.0),
        }))
    }
}
