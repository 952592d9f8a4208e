//! The policy's observation, the same in training, in rollout workers and in evaluation.
//!
//! `base` (49 values): base linear velocity 3 (simulator truth, or the estimator's),
//! angular velocity 3, projected gravity 3, command 3, joint positions relative to home
//! 12, joint velocities 12, last action 12, trunk height over the ground 1.
//!
//! `paper` (129, the paper's table of observations): the base 49 in the same columns,
//! then the four foot heights (FR, FL, RR, RL, x5 as legged_gym scales its heights) and
//! the four foot contacts (1 within `CONTACT_HEIGHT`; the estimator's estimate of them is
//! the paper's contact probability), then the last action, joint positions and joint
//! velocities as they were observed 2 and then 4 control steps ago (72). Both end with the
//! contexts drawn for the episode.

use dmcm_go1::world::{contacts, home_pose};
use dmcm_go1::{Command, World};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Which observation a policy reads (`[env] observation`, `base` by default: the
/// shipped policies were trained on it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationKind {
    #[default]
    Base,
    Paper,
}

pub const BASE_OBS: usize = 49;
/// The paper's observation: the base, foot heights 4, contacts 4, two past frames of 36.
pub const PAPER_OBS: usize = BASE_OBS + 8 + 2 * FRAME;
/// The columns the paper's concurrent estimator gives the actor in `paper`: linear
/// velocity (0-2), body height (48), foot heights (49-52) and contacts (53-56).
pub const PAPER_ESTIMATED_COLUMNS: [i64; 12] = [0, 1, 2, 48, 49, 50, 51, 52, 53, 54, 55, 56];
/// The scales of the observed quantities (legged_gym's `obs_scales`; the command's
/// velocities and yaw rate take the linear and angular velocity's), read by `observe` and
/// by `columns` alike.
const LIN_VEL_SCALE: f64 = 2.0;
const ANG_VEL_SCALE: f64 = 0.25;
const JOINT_VEL_SCALE: f64 = 0.05;
const FOOT_HEIGHT_SCALE: f64 = 5.0;
/// One past frame: last action, joint positions from home, joint velocities (scaled as
/// in the base columns).
const FRAME: usize = 36;
/// The past frames the paper reads, in control steps ago.
const LAGS: [usize; 2] = [2, 4];

impl ObservationKind {
    /// Values before the contexts.
    pub const fn width(self) -> usize {
        match self {
            ObservationKind::Base => BASE_OBS,
            ObservationKind::Paper => PAPER_OBS,
        }
    }
}

/// The frames of the last observations of an episode, newest first (at most the
/// longest lag); cleared at each episode's start.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObsHistory {
    frames: VecDeque<Vec<f32>>,
}

impl ObsHistory {
    pub fn clear(&mut self) {
        self.frames.clear();
    }

    /// The frame `lag` observations ago; early in an episode the oldest there is, and at
    /// its first step the current one (legged_gym fills its history buffers with the
    /// first observation the same way).
    fn at<'a>(&'a self, lag: usize, current: &'a [f32]) -> &'a [f32] {
        match self.frames.len() {
            0 => current,
            n => &self.frames[lag.min(n) - 1],
        }
    }

    fn push(&mut self, frame: Vec<f32>) {
        self.frames.push_front(frame);
        self.frames.truncate(LAGS[LAGS.len() - 1]);
    }
}

/// One column of the observation, as an exported policy's interface describes it: the
/// value is `scale` x the quantity `name` says.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsColumn {
    pub index: usize,
    /// `group[i]` or `group.part` (`base_lin_vel.x`, `joint_pos[FR_hip_joint]`, …).
    pub name: String,
    pub scale: f64,
    /// Control steps ago the quantity was observed (0: this step).
    pub lag: usize,
}

/// The columns `observe` writes for `kind` before the contexts, in order; units: m, s,
/// rad, the trunk's frame for velocities and gravity, joints relative to the home pose.
pub fn columns(kind: ObservationKind) -> Vec<ObsColumn> {
    let mut out = Vec::with_capacity(kind.width());
    let mut push = |name: String, scale: f64, lag: usize| {
        out.push(ObsColumn { index: out.len(), name, scale, lag });
    };
    let joints = dmcm_go1::world::JOINT_NAMES;
    for (group, scale) in [("base_lin_vel", LIN_VEL_SCALE), ("base_ang_vel", ANG_VEL_SCALE), ("projected_gravity", 1.0)]
    {
        ["x", "y", "z"].iter().for_each(|a| push(format!("{group}.{a}"), scale, 0));
    }
    for (part, scale) in [("vx", LIN_VEL_SCALE), ("vy", LIN_VEL_SCALE), ("yaw_rate", ANG_VEL_SCALE)] {
        push(format!("command.{part}"), scale, 0);
    }
    let frame = |push: &mut dyn FnMut(String, f64, usize), group: &str, scale: f64, lag: usize| {
        joints.iter().for_each(|j| push(format!("{group}[{j}]"), scale, lag));
    };
    frame(&mut push, "joint_pos", 1.0, 0);
    frame(&mut push, "joint_vel", JOINT_VEL_SCALE, 0);
    frame(&mut push, "last_action", 1.0, 0);
    push("base_height".into(), 1.0, 0);
    if kind == ObservationKind::Paper {
        let feet = ["FR", "FL", "RR", "RL"];
        feet.iter().for_each(|f| push(format!("foot_height[{f}]"), FOOT_HEIGHT_SCALE, 0));
        feet.iter().for_each(|f| push(format!("foot_contact[{f}]"), 1.0, 0));
        for lag in LAGS {
            frame(&mut push, "last_action", 1.0, lag);
            frame(&mut push, "joint_pos", 1.0, lag);
            frame(&mut push, "joint_vel", JOINT_VEL_SCALE, lag);
        }
    }
    out
}

/// What an observation reads of a robot: joints and IMU, which a robot measures, and the
/// values a concurrent estimator stands in for on a robot (in simulation, the truth).
#[derive(Clone, Debug, PartialEq)]
pub struct Measured {
    pub q: [f64; 12],
    pub qd: [f64; 12],
    pub lin_vel: [f64; 3],
    pub ang_vel: [f64; 3],
    pub gravity: [f64; 3],
    pub base_height: f64,
    /// FR, FL, RR, RL; zero where the observation does not read them (`base`).
    pub foot_heights: [f64; 4],
    pub contacts: [bool; 4],
}

impl Measured {
    /// A simulated robot, all of it true (foot heights only where `kind` reads them).
    pub fn of(world: &mut World, kind: ObservationKind) -> Measured {
        let s = world.state();
        let foot_heights = if kind == ObservationKind::Paper { world.foot_heights() } else { [0.0; 4] };
        Measured {
            q: s.q,
            qd: s.qd,
            lin_vel: s.lin_vel,
            ang_vel: s.ang_vel,
            gravity: s.gravity,
            base_height: world.clearance(),
            foot_heights,
            contacts: contacts(foot_heights),
        }
    }
}

/// Appends the observation of `kind` to `out`, then `contexts`; `paper` also pushes this
/// step's frame into `history` (call once per control step).
pub fn observe(
    kind: ObservationKind,
    world: &mut World,
    command: &Command,
    last_action: &[f64; 12],
    history: &mut ObsHistory,
    contexts: &[f32],
    out: &mut Vec<f32>,
) {
    observe_measured(kind, &Measured::of(world, kind), command, last_action, history, contexts, out);
}

/// `observe` of what a robot measured.
pub fn observe_measured(
    kind: ObservationKind,
    m: &Measured,
    command: &Command,
    last_action: &[f64; 12],
    history: &mut ObsHistory,
    contexts: &[f32],
    out: &mut Vec<f32>,
) {
    let home = home_pose();
    let c = command;
    // On the stack: the base observation reads it and keeps nothing.
    let mut frame = [0.0f32; FRAME];
    for j in 0..12 {
        frame[j] = last_action[j] as f32;
        frame[12 + j] = (m.q[j] - home[j]) as f32;
        frame[24 + j] = (JOINT_VEL_SCALE * m.qd[j]) as f32;
    }
    let mut push = |v: f64| out.push(v as f32);
    m.lin_vel.iter().for_each(|&v| push(LIN_VEL_SCALE * v));
    m.ang_vel.iter().for_each(|&v| push(ANG_VEL_SCALE * v));
    m.gravity.iter().for_each(|&v| push(v));
    [LIN_VEL_SCALE * c.vx, LIN_VEL_SCALE * c.vy, ANG_VEL_SCALE * c.yaw_rate].into_iter().for_each(&mut push);
    out.extend_from_slice(&frame[12..]);
    out.extend_from_slice(&frame[..12]);
    out.push(m.base_height as f32);
    if kind == ObservationKind::Paper {
        out.extend(m.foot_heights.iter().map(|&h| (FOOT_HEIGHT_SCALE * h) as f32));
        out.extend(m.contacts.map(|c| if c { 1.0 } else { 0.0 }));
        for lag in LAGS {
            out.extend_from_slice(history.at(lag, &frame));
        }
        history.push(frame.to_vec());
    }
    out.extend_from_slice(contexts);
}
