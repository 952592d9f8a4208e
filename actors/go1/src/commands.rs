//! Velocity commands for a collection rollout: one constant command, or commands drawn
//! uniformly within ranges and resampled every few seconds (the paper collects its data
//! under random commands, so the model sees turning, sideways and backward motion).

use crate::policy::Command;
use crate::world::CONTROL_DT;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Where commands come from. `every_s = 0`: the low ends of the ranges, held throughout.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandSchedule {
    /// Seconds between resamplings (0: one command for the whole rollout).
    #[serde(default)]
    pub every_s: f64,
    /// Closed ranges of forward and sideways velocity (m/s) and yaw rate (rad/s).
    pub vx: [f64; 2],
    #[serde(default)]
    pub vy: [f64; 2],
    #[serde(default)]
    pub yaw_rate: [f64; 2],
}

impl CommandSchedule {
    /// Forward at `vx`, nothing else, throughout.
    pub fn constant(vx: f64) -> Self {
        Self { every_s: 0.0, vx: [vx, vx], vy: [0.0, 0.0], yaw_rate: [0.0, 0.0] }
    }

    /// The paper's ranges: vx and vy in [-1, 1] m/s, yaw rate in [-pi, pi], every `every_s`.
    pub fn paper(every_s: f64) -> Self {
        let pi = std::f64::consts::PI;
        Self { every_s, vx: [-1.0, 1.0], vy: [-1.0, 1.0], yaw_rate: [-pi, pi] }
    }

    /// Checks the ranges, naming the first bad one.
    pub fn check(&self) -> Result<(), String> {
        if !(self.every_s.is_finite() && self.every_s >= 0.0) {
            return Err(format!("commands: every_s {} must be 0 or more", self.every_s));
        }
        for (name, [lo, hi]) in [("vx", self.vx), ("vy", self.vy), ("yaw_rate", self.yaw_rate)] {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(format!("commands: {name} range [{lo}, {hi}] is not a finite [low, high]"));
            }
        }
        Ok(())
    }

    /// The commands of a rollout of `steps` control steps, drawn from `seed`.
    pub fn plan(&self, steps: u64, seed: u64) -> CommandPlan {
        if self.every_s <= 0.0 {
            return CommandPlan(vec![(0, Command { vx: self.vx[0], vy: self.vy[0], yaw_rate: self.yaw_rate[0] })]);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut u = |[lo, hi]: [f64; 2]| if hi > lo { rng.random_range(lo..=hi) } else { lo };
        let every = ((self.every_s / CONTROL_DT).round() as u64).max(1);
        CommandPlan(
            (0..steps.div_ceil(every).max(1))
                .map(|i| (i * every, Command { vx: u(self.vx), vy: u(self.vy), yaw_rate: u(self.yaw_rate) }))
                .collect(),
        )
    }
}

/// legged_gym's heading command (`heading_command = True`): the yaw-rate command that
/// turns a robot at `yaw` towards `heading` (rad, world frame), 0.5 x the heading error
/// wrapped to (-pi, pi], clipped to `[lo, hi]`.
pub fn heading_yaw_rate(heading: f64, yaw: f64, [lo, hi]: [f64; 2]) -> f64 {
    let pi = std::f64::consts::PI;
    let err = (heading - yaw + pi).rem_euclid(2.0 * pi) - pi;
    (0.5 * err).clamp(lo, hi)
}

/// Commands by control step: each holds from its step until the next one's.
#[derive(Clone, Debug, PartialEq)]
pub struct CommandPlan(pub Vec<(u64, Command)>);

impl CommandPlan {
    /// The command in force at control step `step`.
    pub fn at(&self, step: u64) -> Command {
        let i = self.0.partition_point(|(from, _)| *from <= step);
        self.0[i.saturating_sub(1)].1
    }
}

impl From<Command> for CommandPlan {
    fn from(c: Command) -> Self {
        CommandPlan(vec![(0, c)])
    }
}

#[cfg(test)]
mod heading_tests {
    use super::heading_yaw_rate;

    #[test]
    fn the_heading_command_turns_the_short_way_at_half_the_error_within_its_clip() {
        assert!((heading_yaw_rate(0.4, 0.0, [-1.0, 1.0]) - 0.2).abs() < 1e-12);
        assert!((heading_yaw_rate(0.0, 0.4, [-1.0, 1.0]) + 0.2).abs() < 1e-12);
        // From 3 rad to -3 rad is 0.28 rad the other way round, not 6.
        let pi = std::f64::consts::PI;
        assert!((heading_yaw_rate(-3.0, 3.0, [-1.0, 1.0]) - 0.5 * (2.0 * pi - 6.0)).abs() < 1e-12);
        assert_eq!(heading_yaw_rate(3.0, 0.0, [-0.6, 0.6]), 0.6);
        assert_eq!(heading_yaw_rate(-3.0, 0.0, [-0.6, 0.6]), -0.6);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_resamples_on_schedule_within_its_ranges() {
        let s = CommandSchedule::paper(4.0);
        let plan = s.plan(2000, 3);
        assert_eq!(plan.0.len(), 10, "40 s at a new command every 4 s");
        assert_eq!(plan.0[1].0, 200);
        assert_eq!(plan.at(199), plan.0[0].1);
        assert_eq!(plan.at(200), plan.0[1].1);
        assert_ne!(plan.0[0].1, plan.0[1].1);
        for (_, c) in &plan.0 {
            assert!(c.vx.abs() <= 1.0 && c.vy.abs() <= 1.0 && c.yaw_rate.abs() <= std::f64::consts::PI, "{c:?}");
        }
        assert_eq!(s.plan(2000, 3), plan, "the same seed, the same commands");
        let one = CommandSchedule::constant(0.5).plan(2000, 3);
        assert_eq!(one.0, vec![(0, Command { vx: 0.5, vy: 0.0, yaw_rate: 0.0 })]);
        let bad = CommandSchedule { vy: [1.0, -1.0], ..s };
        assert_eq!(bad.check().unwrap_err(), "commands: vy range [1, -1] is not a finite [low, high]");
    }
}
