//! Policies map what the robot senses (and a velocity command) to joint targets at 50 Hz.
//! `NaiveTrot` is the data-collection policy: a trot that walks forward on most terrains,
//! imperfectly, at the paper's low gains (Kp 20). A trained PPO policy implements the same
//! trait (`dmcm_ppo::TrainedPolicy`) and can drive the collectors instead.

use super::kinematics::{inverse, jacobian, FRONT, LEG_OFFSET, SIDE};
use super::world::{State, World, CONTROL_DT};
use serde::{Deserialize, Serialize};

/// Desired base velocity: forward, sideways (m/s), yaw rate (rad/s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Command {
    pub vx: f64,
    pub vy: f64,
    pub yaw_rate: f64,
}

pub trait Policy: Send {
    /// Called after every reset of the world (a new episode).
    fn reset(&mut self);
    /// Joint targets for the next control step, from the world as it is now (what the
    /// robot senses, and for a trained policy its height over the ground).
    fn act(&mut self, world: &mut World, command: &Command) -> [f64; 12];
}

/// The trot's settings. Why each feedback term is there: an open-loop position trot makes
/// no progress at Kp 20 (FACTS.md §6): the stance legs sag and the feet slip. Feed-forward
/// stance forces (gravity shared by the stance feet, mapped through the leg Jacobian and
/// added to the targets as tau / Kp) carry the weight. Each stance foot moves against the
/// commanded twist at its hip (forward, sideways and the yaw rate's share, v + w x r), so
/// sideways and turning commands are walked, not only forward ones; a Raibert-style
/// touchdown offset from the velocity error keeps the speed; leg-length changes against
/// roll hold the trunk level; yaw-rate and heading feedback hold the turn.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrotParams {
    /// Gait frequency (Hz) and stance fraction of the cycle.
    pub frequency: f64,
    pub duty: f64,
    /// Swing foot lift (m) and nominal hip-to-foot height (m).
    pub lift: f64,
    pub height: f64,
    /// Share of the body weight carried by the feed-forward stance forces.
    pub weight_share: f64,
    /// The Kp the feed-forward offsets assume (the policy does not know the robot's).
    pub nominal_kp: f64,
    /// Robot mass the feed-forward assumes (kg).
    pub nominal_mass: f64,
    /// Touchdown offset per unit forward and sideways velocity error (m per m/s).
    pub velocity_gain: f64,
    pub lateral_gain: f64,
    /// Leg-length change per radian of pitch and of roll (m/rad).
    pub pitch_gain: f64,
    pub roll_gain: f64,
    /// Yaw rate added to the walked twist per rad/s of yaw-rate error.
    pub yaw_gain: f64,
    /// Yaw rate added per radian of heading drift (integrated from the gyro, held
    /// within `max_heading` so a turn the gait cannot follow does not wind it up).
    pub heading_gain: f64,
    pub max_heading: f64,
    /// The largest yaw rate (rad/s) and sideways speed (m/s) the trot tries to walk;
    /// larger commands are walked at these.
    pub max_yaw_rate: f64,
    pub max_vy: f64,
    /// The fastest a stance foot may sweep under the trunk (m/s): a command whose twist
    /// asks more at some hip (fast and turning) is walked scaled down to it, since a
    /// longer stride leaves the legs' reach.
    pub max_foot_speed: f64,
}

impl Default for TrotParams {
    fn default() -> Self {
        Self {
            frequency: 3.0,
            duty: 0.5,
            lift: 0.08,
            height: 0.25,
            weight_share: 0.9,
            nominal_kp: 20.0,
            nominal_mass: 12.743,
            velocity_gain: 0.15,
            lateral_gain: 0.1,
            pitch_gain: 0.05,
            roll_gain: 0.15,
            yaw_gain: 1.5,
            heading_gain: 3.0,
            max_heading: 1.0,
            max_yaw_rate: 3.2,
            max_vy: 0.6,
            max_foot_speed: 0.6,
        }
    }
}

/// Hip positions in the trunk frame (m), legs FR, FL, RR, RL (data/go1/go1.xml), with
/// the leg plane's sideways offset: where each foot stands at the home pose.
const HIP_X: f64 = 0.1881;
const HIP_Y: f64 = 0.04675 + LEG_OFFSET;

/// The twist the trot walks for a command: sideways speed and yaw rate within their
/// limits, then all of it scaled so that no hip's stance foot sweeps faster than
/// `max_foot_speed`.
fn walked(p: &TrotParams, cmd: &Command) -> (f64, f64, f64) {
    let (vx, vy, w) = (cmd.vx, cmd.vy.clamp(-p.max_vy, p.max_vy), cmd.yaw_rate.clamp(-p.max_yaw_rate, p.max_yaw_rate));
    let fastest = (0..4)
        .map(|leg| {
            let (rx, ry) = (FRONT[leg] * HIP_X, SIDE[leg] * HIP_Y);
            (vx - w * ry).hypot(vy + w * rx)
        })
        .fold(0.0, f64::max);
    let k = if fastest > p.max_foot_speed { p.max_foot_speed / fastest } else { 1.0 };
    (k * vx, k * vy, k * w)
}

/// Trot phase offsets (FR, FL, RR, RL): diagonal pairs together.
const PHASE: [f64; 4] = [0.0, 0.5, 0.5, 0.0];

pub struct NaiveTrot {
    pub params: TrotParams,
    t: f64,
    /// Heading drift from the command, integrated from the yaw rate (rad).
    heading: f64,
}

impl NaiveTrot {
    pub fn new(params: TrotParams) -> Self {
        Self { params, t: 0.0, heading: 0.0 }
    }
}

impl Policy for NaiveTrot {
    fn reset(&mut self) {
        self.t = 0.0;
        self.heading = 0.0;
    }

    fn act(&mut self, world: &mut World, cmd: &Command) -> [f64; 12] {
        self.act_on(&world.state(), cmd)
    }
}

impl NaiveTrot {
    /// The trot's targets from the sensed state alone.
    pub fn act_on(&mut self, s: &State, cmd: &Command) -> [f64; 12] {
        let p = &self.params;
        let g = s.gravity;
        let roll = g[1].atan2(-g[2]);
        let pitch = (-g[0]).atan2(-g[2]);
        let (vx_cmd, vy_cmd, yaw_cmd) = walked(p, cmd);
        let w = yaw_cmd - p.yaw_gain * (s.ang_vel[2] - yaw_cmd) - p.heading_gain * self.heading;
        let stance_s = p.duty / p.frequency;
        let mut q_des = [0.0; 12];
        let mut stance = [false; 4];
        for leg in 0..4 {
            let phase = (p.frequency * self.t + PHASE[leg]).rem_euclid(1.0);
            let dz = p.pitch_gain * pitch * FRONT[leg] + p.roll_gain * roll * SIDE[leg];
            // The ground under this foot moves at -(v + w x r) in the trunk frame.
            let (rx, ry) = (FRONT[leg] * HIP_X, SIDE[leg] * HIP_Y);
            let l = [(vx_cmd - w * ry) * stance_s, (vy_cmd + w * rx) * stance_s];
            let touchdown = [
                0.5 * l[0] + p.velocity_gain * (s.lin_vel[0] - vx_cmd),
                0.5 * l[1] + p.lateral_gain * (s.lin_vel[1] - vy_cmd),
            ];
            let z0 = -(p.height + dz);
            let (x, y, z) = if phase < p.duty {
                let u = phase / p.duty;
                stance[leg] = true;
                (touchdown[0] - l[0] * u, touchdown[1] - l[1] * u, z0)
            } else {
                // Cycloid forward, a raised cosine up and down.
                let u = (phase - p.duty) / (1.0 - p.duty);
                let c = 2.0 * std::f64::consts::PI * u;
                let ahead = u - c.sin() / (2.0 * std::f64::consts::PI);
                (
                    touchdown[0] - l[0] + l[0] * ahead,
                    touchdown[1] - l[1] + l[1] * ahead,
                    z0 + 0.5 * p.lift * (1.0 - c.cos()),
                )
            };
            let q = inverse([x, LEG_OFFSET * SIDE[leg] + y, z], SIDE[leg]);
            q_des[3 * leg..3 * leg + 3].copy_from_slice(&q);
        }
        let n = stance.iter().filter(|&&b| b).count().max(1) as f64;
        let fz = p.weight_share * p.nominal_mass * 9.81 / n;
        for leg in (0..4).filter(|&l| stance[l]) {
            let q = [s.q[3 * leg], s.q[3 * leg + 1], s.q[3 * leg + 2]];
            let j = jacobian(q, SIDE[leg]);
            // The foot pushes down with fz: tau = J^T (0, 0, -fz), sent as a target offset.
            for c in 0..3 {
                q_des[3 * leg + c] += j[2][c] * -fz / p.nominal_kp;
            }
        }
        self.t += CONTROL_DT;
        self.heading = (self.heading + (s.ang_vel[2] - yaw_cmd) * CONTROL_DT).clamp(-p.max_heading, p.max_heading);
        q_des
    }
}
