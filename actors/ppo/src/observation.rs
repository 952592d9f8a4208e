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
    let s = world.state();
    let home = home_pose();
    let c = command;
    // On the stack: the base observation reads it and keeps nothing.
    let mut frame = [0.0f32; FRAME];
    for j in 0..12 {
        frame[j] = last_action[j] as f32;
        frame[12 + j] = (s.q[j] - home[j]) as f32;
        frame[24 + j] = (0.05 * s.qd[j]) as f32;
    }
    let mut push = |v: f64| out.push(v as f32);
    s.lin_vel.iter().for_each(|&v| push(2.0 * v));
    s.ang_vel.iter().for_each(|&v| push(0.25 * v));
    s.gravity.iter().for_each(|&v| push(v));
    [2.0 * c.vx, 2.0 * c.vy, 0.25 * c.yaw_rate].into_iter().for_each(&mut push);
    out.extend_from_slice(&frame[12..]);
    out.extend_from_slice(&frame[..12]);
    out.push(world.clearance() as f32);
    if kind == ObservationKind::Paper {
        let feet = world.foot_heights();
        out.extend(feet.iter().map(|&h| (5.0 * h) as f32));
        out.extend(contacts(feet).map(|c| if c { 1.0 } else { 0.0 }));
        for lag in LAGS {
            out.extend_from_slice(history.at(lag, &frame));
        }
        history.push(frame.to_vec());
    }
    out.extend_from_slice(contexts);
}
