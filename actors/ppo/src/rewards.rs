//! The locomotion reward: legged_gym's terms (`LeggedRobotCfg.rewards`), each with its
//! scale in the config (`[env.rewards]`), the defaults legged_gym's. A step's reward is
//! the scaled sum times the control dt, as legged_gym's. Feet touch the ground when
//! within `CONTACT_HEIGHT` of it (legged_gym reads contact forces). Two terms default
//! to zero here where legged_gym's are not (collision -1, and its Go1-like robots'
//! dof_pos_limits -10): the shipped topologies were trained and measured without them,
//! so a topology turns them on in `[env.rewards]`.

use dmcm_go1::world::{home_pose, CONTROL_DT};
use dmcm_go1::{Command, State, World};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardScales {
    /// exp(-|v_xy - command|^2 / sigma).
    pub tracking_lin_vel: f64,
    /// exp(-(w_z - command)^2 / sigma).
    pub tracking_ang_vel: f64,
    pub tracking_sigma: f64,
    /// v_z^2.
    pub lin_vel_z: f64,
    /// |w_xy|^2.
    pub ang_vel_xy: f64,
    /// |projected gravity_xy|^2 (the trunk's tilt).
    pub orientation: f64,
    /// Sum of squared joint torques.
    pub torques: f64,
    /// Sum of squared joint accelerations.
    pub dof_acc: f64,
    /// Sum of squared action changes.
    pub action_rate: f64,
    /// (trunk height over the ground - target)^2.
    pub base_height: f64,
    pub base_height_target: f64,
    /// Sum of squared joint velocities.
    pub dof_vel: f64,
    /// Thighs and calves touching anything with more than 0.1 N (`World::leg_collisions`).
    pub collision: f64,
    /// Sum over joints of how far (rad) each is past its soft limit.
    pub dof_pos_limits: f64,
    /// The soft limits: this share of each joint's range, about its middle.
    pub soft_dof_pos_limit: f64,
    /// Sum of |q - home pose| while the command asks for less than 0.1 m/s.
    pub stand_still: f64,
    /// legged_gym's feet air time: at each touchdown, the foot's time in the air minus
    /// 0.5 s, summed over the feet, while the command asks for more than 0.1 m/s.
    pub feet_air_time: f64,
    /// Isaac Lab's (and DreamWaQ's) foot clearance, as a penalty: the sum over feet of
    /// (height over the ground under the foot - target)^2 x tanh(2 |foot v_xy|), so that a
    /// foot moving forward swings at the target height and a planted one is not asked to.
    /// Blind, a climber meets a riser with its feet: a swing high enough steps onto it.
    pub foot_clearance: f64,
    pub foot_clearance_target: f64,
    /// On terrains to climb (stairs up, pits), the clearance target is at least the
    /// world's riser plus this (m): a fixed 8 cm target costs a swing high enough for a
    /// 13 cm riser as much as it costs one that drags. The reward reads the riser (it is
    /// the critic's kind of knowledge), the blind policy does not. None: the fixed target.
    pub foot_clearance_over_riser: Option<f64>,
    /// walk-these-ways' feet slip, as a penalty: the sum over touching feet of their
    /// squared horizontal speed, so that a foot that moves leaves the ground to do it.
    pub feet_slip: f64,
    /// Isaac Lab's Spot gait reward for a trot, while the command asks for more than
    /// 0.1 m/s: the diagonal pairs (FR with RL, FL with RR) lift and land together and
    /// each pair does the opposite of the other, read from the feet's current air and
    /// contact times (`FeetAir::trot`). In (0, 1]; 1 for a perfect trot. Needs no clock
    /// in the observation, which the paper's has not.
    pub gait_trot: f64,
    /// The trot term's kernel width (s^2) and the cap on each squared time difference (s).
    pub gait_std: f64,
    pub gait_max_err: f64,
    /// 1 on the step the robot falls.
    pub termination: f64,
    /// legged_gym's `only_positive_rewards`: a step's sum of terms (before the
    /// termination term) is clipped at zero, so that early in training the penalties do
    /// not make an early fall the best policy.
    pub only_positive_rewards: bool,
}

impl RewardScales {
    /// The scales on a terrain of `kind` whose level is `level` (for stairs, the riser
    /// in m): the fixed ones, except where the clearance target follows the riser.
    pub fn on_terrain(&self, kind: dmcm_go1::TerrainKind, level: f64) -> std::borrow::Cow<'_, RewardScales> {
        use dmcm_go1::TerrainKind::{PyramidStairsUp, StairsUp};
        match self.foot_clearance_over_riser {
            Some(margin) if matches!(kind, StairsUp | PyramidStairsUp) => std::borrow::Cow::Owned(RewardScales {
                foot_clearance_target: self.foot_clearance_target.max(level + margin),
                ..self.clone()
            }),
            _ => std::borrow::Cow::Borrowed(self),
        }
    }
}

/// Each foot's time in the air, for the feet-air-time term (legged_gym's bookkeeping:
/// a contact counts if it is there now or was at the last step).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FeetAir {
    air: [f64; 4],
    last_contact: [bool; 4],
    /// The feet's horizontal positions at the last step (None after a reset: no speed).
    #[serde(default)]
    last_xy: Option<[[f64; 2]; 4]>,
    /// Each foot's time in its current phase (s): in the air since it lifted, on the
    /// ground since it landed (the other 0), for the trot term.
    #[serde(default)]
    in_air: [f64; 4],
    #[serde(default)]
    on_ground: [f64; 4],
}

/// The trot's pairs: FR with RL and FL with RR (leg order FR, FL, RR, RL).
const TROT_PAIRS: [[usize; 2]; 2] = [[0, 3], [1, 2]];

impl FeetAir {
    /// After a control step with these contacts: the sum over touching-down feet of
    /// their air time minus 0.5 s.
    pub fn step(&mut self, contact: [bool; 4]) -> f64 {
        let mut sum = 0.0;
        for ((air, &now), &before) in self.air.iter_mut().zip(&contact).zip(&self.last_contact) {
            let filtered = now || before;
            *air += CONTROL_DT;
            if filtered && *air > CONTROL_DT {
                sum += *air - 0.5;
            }
            if filtered {
                *air = 0.0;
            }
        }
        self.last_contact = contact;
        for f in 0..4 {
            if contact[f] {
                (self.on_ground[f], self.in_air[f]) = (self.on_ground[f] + CONTROL_DT, 0.0);
            } else {
                (self.in_air[f], self.on_ground[f]) = (self.in_air[f] + CONTROL_DT, 0.0);
            }
        }
        sum
    }

    /// Isaac Lab's Spot `GaitReward` for a trot, from the phase times `step` keeps: the
    /// product of exp(-(squared time differences, each capped at max_err^2) / std) over
    /// the two diagonal pairs kept in step (air with air, contact with contact) and over
    /// the four cross pairs kept out of step (one's air with the other's contact).
    pub fn trot(&self, std: f64, max_err: f64) -> f64 {
        let cap = max_err * max_err;
        let d = |a: f64, b: f64| (a - b).powi(2).min(cap);
        let (air, on) = (&self.in_air, &self.on_ground);
        let sync = |[a, b]: [usize; 2]| (-(d(air[a], air[b]) + d(on[a], on[b])) / std).exp();
        let unsync = |a: usize, b: usize| (-(d(air[a], on[b]) + d(on[a], air[b])) / std).exp();
        let [p, q] = TROT_PAIRS;
        sync(p) * sync(q) * unsync(p[0], q[0]) * unsync(p[1], q[1]) * unsync(p[0], q[1]) * unsync(q[0], p[1])
    }

    /// The feet's horizontal speeds (m/s) since the last call (0 after a reset).
    fn speeds(&mut self, xy: [[f64; 2]; 4]) -> [f64; 4] {
        let last = self.last_xy.replace(xy).unwrap_or(xy);
        std::array::from_fn(|f| (xy[f][0] - last[f][0]).hypot(xy[f][1] - last[f][1]) / CONTROL_DT)
    }

    /// After a control step with the feet at these heights over the ground and these
    /// horizontal positions: the foot clearance term's sum (see `RewardScales`).
    pub fn swing(&mut self, heights: [f64; 4], xy: [[f64; 2]; 4], target: f64) -> f64 {
        swing_sum(heights, self.speeds(xy), target)
    }

    /// After a control step: the foot clearance sum (`swing`) and the feet slip sum (the
    /// squared speeds of the feet that touch), from one reading of the feet's speeds.
    pub fn swing_and_slip(&mut self, heights: [f64; 4], xy: [[f64; 2]; 4], target: f64) -> (f64, f64) {
        let speeds = self.speeds(xy);
        let contact = dmcm_go1::world::contacts(heights);
        let slip = (0..4).filter(|&f| contact[f]).map(|f| speeds[f] * speeds[f]).sum();
        (swing_sum(heights, speeds, target), slip)
    }
}

fn swing_sum(heights: [f64; 4], speeds: [f64; 4], target: f64) -> f64 {
    (0..4).map(|f| (heights[f] - target).powi(2) * (2.0 * speeds[f]).tanh()).sum()
}

impl Default for RewardScales {
    fn default() -> Self {
        RewardScales {
            tracking_lin_vel: 1.0,
            tracking_ang_vel: 0.5,
            tracking_sigma: 0.25,
            lin_vel_z: -2.0,
            ang_vel_xy: -0.05,
            orientation: 0.0,
            torques: -1e-5,
            dof_acc: -2.5e-7,
            action_rate: -0.01,
            base_height: 0.0,
            base_height_target: 0.3,
            feet_air_time: 1.0,
            foot_clearance: 0.0,
            foot_clearance_target: 0.08,
            foot_clearance_over_riser: None,
            feet_slip: 0.0,
            gait_trot: 0.0,
            gait_std: 0.1,
            gait_max_err: 0.2,
            dof_vel: 0.0,
            collision: 0.0,
            dof_pos_limits: 0.0,
            soft_dof_pos_limit: 1.0,
            stand_still: 0.0,
            termination: 0.0,
            only_positive_rewards: true,
        }
    }
}

/// What the terms read after one control step.
pub struct Reading<'a> {
    pub state: &'a State,
    pub command: &'a Command,
    pub action: &'a [f64; 12],
    pub last_action: &'a [f64; 12],
    pub torques: &'a [f64],
    /// Joint velocities before the step.
    pub last_qd: &'a [f64; 12],
    pub clearance: f64,
    /// `FeetAir::step` of this step.
    pub touchdown_air: f64,
    /// `FeetAir::swing` of this step (0 when the term is off).
    pub foot_swing: f64,
    /// The feet slip sum of this step (`FeetAir::swing_and_slip`; 0 when the term is off).
    pub feet_slip: f64,
    /// `FeetAir::trot` after this step (0 when the term is off).
    pub gait: f64,
    /// `World::leg_collisions` after this step.
    pub leg_collisions: usize,
    /// The joints' ranges (rad), for the limit term.
    pub joint_ranges: &'a [[f64; 2]; 12],
    pub fell: bool,
}

/// One step's reward, with and without the termination term (the paper reports the
/// latter), and the squared horizontal velocity error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReward {
    pub total: f64,
    pub without_termination: f64,
    pub velocity_sq_err: f64,
}

fn sq(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().map(|x| x * x).sum()
}

/// legged_gym's `_reward_dof_pos_limits`: how far past the soft limits the joints are.
pub fn past_soft_limits(q: &[f64; 12], ranges: &[[f64; 2]; 12], soft: f64) -> f64 {
    q.iter()
        .zip(ranges)
        .map(|(&q, &[lo, hi])| {
            let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo) * soft);
            (mid - half - q).max(0.0) + (q - mid - half).max(0.0)
        })
        .sum()
}

pub fn step_reward(k: &RewardScales, r: &Reading) -> StepReward {
    let (s, c) = (r.state, r.command);
    let err_xy = (s.lin_vel[0] - c.vx).powi(2) + (s.lin_vel[1] - c.vy).powi(2);
    let err_yaw = (s.ang_vel[2] - c.yaw_rate).powi(2);
    let sigma = k.tracking_sigma.max(1e-9);
    let acc = (0..12).map(|j| (s.qd[j] - r.last_qd[j]) / CONTROL_DT);
    let rate = (0..12).map(|j| r.action[j] - r.last_action[j]);
    let still = c.vx.hypot(c.vy) < 0.1;
    let off_home: f64 = s.q.iter().zip(home_pose()).map(|(q, h)| (q - h).abs()).sum();
    let rate_sum = k.tracking_lin_vel * (-err_xy / sigma).exp()
        + k.tracking_ang_vel * (-err_yaw / sigma).exp()
        + k.lin_vel_z * s.lin_vel[2].powi(2)
        + k.ang_vel_xy * (s.ang_vel[0].powi(2) + s.ang_vel[1].powi(2))
        + k.orientation * (s.gravity[0].powi(2) + s.gravity[1].powi(2))
        + k.torques * sq(r.torques.iter().copied())
        + k.dof_acc * sq(acc)
        + k.action_rate * sq(rate)
        + k.base_height * (r.clearance - k.base_height_target).powi(2)
        + k.dof_vel * sq(s.qd.iter().copied())
        + k.collision * r.leg_collisions as f64
        + k.foot_clearance * r.foot_swing
        + k.dof_pos_limits * past_soft_limits(&s.q, r.joint_ranges, k.soft_dof_pos_limit)
        + if still { k.stand_still * off_home } else { 0.0 }
        + k.feet_slip * r.feet_slip
        + if c.vx.hypot(c.vy) > 0.1 { k.feet_air_time * r.touchdown_air + k.gait_trot * r.gait } else { 0.0 };
    let without = if k.only_positive_rewards { rate_sum.max(0.0) } else { rate_sum } * CONTROL_DT;
    let termination = if r.fell { k.termination * CONTROL_DT } else { 0.0 };
    StepReward { total: without + termination, without_termination: without, velocity_sq_err: err_xy }
}

/// One control step of `world` towards `q_des` and its reward: the one path training
/// and evaluation both take. `action` is `q_des` in the policy's units (for the
/// action-rate term); `feet` carries the feet's air times from step to step. Also says
/// whether the robot fell.
pub fn step_world(
    k: &RewardScales,
    world: &mut World,
    q_des: &[f64; 12],
    command: &Command,
    action: &[f64; 12],
    last_action: &[f64; 12],
    feet: &mut FeetAir,
) -> (StepReward, bool) {
    let last_qd = world.state().qd;
    world.step(q_des);
    let state = world.state();
    let fell = world.fallen();
    let (heights, xy) = world.feet();
    let touchdown_air = feet.step(dmcm_go1::world::contacts(heights));
    let (foot_swing, feet_slip) = if k.foot_clearance != 0.0 || k.feet_slip != 0.0 {
        feet.swing_and_slip(heights, xy, k.foot_clearance_target)
    } else {
        (0.0, 0.0)
    };
    let gait = if k.gait_trot != 0.0 { feet.trot(k.gait_std, k.gait_max_err) } else { 0.0 };
    let reading = Reading {
        state: &state,
        command,
        action,
        last_action,
        torques: world.data.ctrl(),
        last_qd: &last_qd,
        clearance: world.clearance(),
        touchdown_air,
        foot_swing,
        feet_slip,
        gait,
        // Read from the contact list only when the term counts.
        leg_collisions: if k.collision != 0.0 { world.leg_collisions() } else { 0 },
        joint_ranges: world.joint_ranges(),
        fell,
    };
    (step_reward(k, &reading), fell)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Wide enough that the zero pose of `state` is inside every soft limit.
    const RANGES: [[f64; 2]; 12] = [[-3.0, 3.0]; 12];

    fn state() -> State {
        State { q: [0.0; 12], qd: [0.0; 12], gravity: [0.0, 0.0, -1.0], lin_vel: [0.5, 0.0, 0.0], ang_vel: [0.0; 3] }
    }

    #[test]
    fn perfect_tracking_at_rest_earns_the_tracking_scales_and_each_penalty_its_own() {
        let (s, c, zero) = (state(), Command { vx: 0.5, vy: 0.0, yaw_rate: 0.0 }, [0.0; 12]);
        let read = |torques, fell| Reading {
            state: &s,
            command: &c,
            action: &zero,
            last_action: &zero,
            torques,
            last_qd: &zero,
            clearance: 0.3,
            touchdown_air: 0.0,
            foot_swing: 0.0,
            feet_slip: 0.0,
            gait: 0.0,
            leg_collisions: 0,
            joint_ranges: &RANGES,
            fell,
        };
        let k = RewardScales { termination: -100.0, ..RewardScales::default() };
        let r = step_reward(&k, &read(&[0.0; 12], false));
        assert!((r.total - 1.5 * CONTROL_DT).abs() < 1e-12, "{r:?}");
        let r = step_reward(&k, &read(&[10.0; 12], true));
        let torque = -1e-5 * 1200.0;
        assert!((r.without_termination - (1.5 + torque) * CONTROL_DT).abs() < 1e-12, "{r:?}");
        assert!((r.total - r.without_termination + 100.0 * CONTROL_DT).abs() < 1e-12, "{r:?}");
    }

    #[test]
    fn only_positive_rewards_clips_the_sum_of_terms_but_not_the_termination() {
        let (s, c, zero) = (state(), Command { vx: -1.0, vy: 0.0, yaw_rate: 0.0 }, [0.0; 12]);
        // Tracking lost (1.5 m/s off) and large torques: the terms sum below zero.
        let read = Reading {
            state: &s,
            command: &c,
            action: &zero,
            last_action: &zero,
            torques: &[100.0; 12],
            last_qd: &zero,
            clearance: 0.3,
            touchdown_air: 0.0,
            foot_swing: 0.0,
            feet_slip: 0.0,
            gait: 0.0,
            leg_collisions: 0,
            joint_ranges: &RANGES,
            fell: true,
        };
        let k = RewardScales { termination: -100.0, only_positive_rewards: false, ..RewardScales::default() };
        let raw = step_reward(&k, &read);
        assert!(raw.without_termination < -0.01, "{raw:?}");
        let clipped = step_reward(&RewardScales { only_positive_rewards: true, ..k }, &read);
        assert_eq!(clipped.without_termination, 0.0);
        assert!((clipped.total + 100.0 * CONTROL_DT).abs() < 1e-12, "{clipped:?}");
    }

    #[test]
    fn the_joint_limit_term_pays_only_past_the_soft_limits() {
        let ranges = [[-1.0, 1.0]; 12];
        let mut q = [0.0; 12];
        assert_eq!(past_soft_limits(&q, &ranges, 0.9), 0.0);
        q[0] = 0.95; // 0.05 past +0.9
        q[5] = -1.0; // 0.1 past -0.9
        q[7] = 0.85; // inside
        assert!((past_soft_limits(&q, &ranges, 0.9) - 0.15).abs() < 1e-12);
        // At the full range (legged_gym's default share of 1) only q[5]'s -1.0 is at the edge.
        assert_eq!(past_soft_limits(&q, &ranges, 1.0), 0.0);
    }

    #[test]
    fn collisions_joint_limits_joint_speed_and_standing_still_each_pay_their_scale() {
        // Hips in [-1, 1]; thighs and knees wide enough that the home pose is inside.
        let ranges: [[f64; 2]; 12] = std::array::from_fn(|j| if j % 3 == 0 { [-1.0, 1.0] } else { [-3.0, 5.0] });
        let mut s = state();
        s.q = home_pose();
        s.q[0] = 0.95; // the hip joint past its soft limit 0.9 by 0.05 (home is 0.0 there)
        s.qd[3] = 2.0;
        let zero = [0.0; 12];
        let still = Command { vx: 0.0, vy: 0.0, yaw_rate: 0.0 };
        let read = |c: &'_ Command, legs| {
            step_reward(
                &RewardScales {
                    tracking_lin_vel: 0.0,
                    tracking_ang_vel: 0.0,
                    lin_vel_z: 0.0,
                    ang_vel_xy: 0.0,
                    torques: 0.0,
                    dof_acc: 0.0,
                    action_rate: 0.0,
                    feet_air_time: 0.0,
                    dof_vel: -0.5,
                    collision: -1.0,
                    dof_pos_limits: -10.0,
                    soft_dof_pos_limit: 0.9,
                    stand_still: -3.0,
                    only_positive_rewards: false,
                    ..RewardScales::default()
                },
                &Reading {
                    state: &s,
                    command: c,
                    action: &zero,
                    last_action: &zero,
                    torques: &zero,
                    last_qd: &s.qd,
                    clearance: 0.3,
                    touchdown_air: 0.0,
                    foot_swing: 0.0,
                    feet_slip: 0.0,
                    gait: 0.0,
                    leg_collisions: legs,
                    joint_ranges: &ranges,
                    fell: false,
                },
            )
            .total
                / CONTROL_DT
        };
        let off_home = 0.95; // only q[0] moved from the home pose
        let expected = -0.5 * 4.0 - 2.0 - 10.0 * 0.05 - 3.0 * off_home;
        assert!((read(&still, 2) - expected).abs() < 1e-9, "{}", read(&still, 2));
        // Walking asked for: no stand-still cost.
        let walk = Command { vx: 0.5, ..still };
        assert!((read(&walk, 2) - (expected + 3.0 * off_home)).abs() < 1e-9);
        // Each colliding body costs one collision scale.
        assert!((read(&walk, 3) - read(&walk, 2) + 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_foot_pays_its_air_time_past_half_a_second_when_it_touches_down() {
        let mut feet = FeetAir::default();
        let down = [true; 4];
        let mut lifted = down;
        lifted[0] = false;
        assert_eq!(feet.step(down), 0.0, "standing: no touchdown");
        // 0.8 s (40 steps) in the air, then down: 0.8 - 0.5, with the step of the lift
        // counted as contact (the last step's contact still holds).
        let mut paid = 0.0;
        for _ in 0..40 {
            paid += feet.step(lifted);
        }
        paid += feet.step(down);
        assert!((paid - (0.8 - 0.5)).abs() < 1e-9, "{paid}");
    }

    #[test]
    fn the_clearance_target_follows_the_riser_only_on_terrains_to_climb() {
        use dmcm_go1::TerrainKind::{Flat, PyramidStairsDown, PyramidStairsUp, StairsUp};
        let fixed = RewardScales::default();
        assert_eq!(fixed.on_terrain(PyramidStairsUp, 0.2).foot_clearance_target, 0.08);
        let k = RewardScales { foot_clearance_over_riser: Some(0.05), ..RewardScales::default() };
        assert!((k.on_terrain(PyramidStairsUp, 0.13).foot_clearance_target - 0.18).abs() < 1e-12);
        assert!((k.on_terrain(StairsUp, 0.27).foot_clearance_target - 0.32).abs() < 1e-12);
        // A low riser keeps the fixed target; walking down and flat ground keep it too.
        assert_eq!(k.on_terrain(PyramidStairsUp, 0.02).foot_clearance_target, 0.08);
        assert_eq!(k.on_terrain(PyramidStairsDown, 0.2).foot_clearance_target, 0.08);
        assert_eq!(k.on_terrain(Flat, 0.0).foot_clearance_target, 0.08);
        assert_eq!(k.on_terrain(StairsUp, 0.27).collision, k.collision);
    }

    #[test]
    fn foot_clearance_asks_a_moving_foot_for_the_target_height_and_nothing_of_a_planted_one() {
        let t = 0.08;
        let mut feet = FeetAir::default();
        let start = [[0.0, 0.0], [0.0, 0.2], [-0.4, 0.0], [-0.4, 0.2]];
        // The first step after a reset has no speed to read.
        assert_eq!(feet.swing([0.0; 4], start, t), 0.0);
        // Foot 0 drags forward 1 cm a step (0.5 m/s) on the ground, foot 1 swings at the
        // target, feet 2 and 3 stay planted.
        let mut next = start;
        next[0][0] += 0.01;
        next[1][0] += 0.01;
        let got = feet.swing([0.0, t, 0.0, 0.0], next, t);
        let drag = t * t * (2.0f64 * 0.5).tanh();
        assert!((got - drag).abs() < 1e-12, "{got} vs {drag}");
        // The penalty reaches the step's reward with its scale.
        let k = RewardScales { foot_clearance: -10.0, only_positive_rewards: false, ..RewardScales::default() };
        let (s, c, zero) = (state(), Command { vx: 0.5, vy: 0.0, yaw_rate: 0.0 }, [0.0; 12]);
        let read = |foot_swing| Reading {
            state: &s,
            command: &c,
            action: &zero,
            last_action: &zero,
            torques: &[0.0; 12],
            last_qd: &zero,
            clearance: 0.3,
            touchdown_air: 0.0,
            foot_swing,
            feet_slip: 0.0,
            gait: 0.0,
            leg_collisions: 0,
            joint_ranges: &RANGES,
            fell: false,
        };
        let d = step_reward(&k, &read(got)).total - step_reward(&k, &read(0.0)).total;
        assert!((d + 10.0 * drag * CONTROL_DT).abs() < 1e-12, "{d}");
    }

    /// Ten control steps per half cycle: 0.2 s in the air, 0.2 s on the ground.
    fn gait(pattern: impl Fn(usize) -> [bool; 4]) -> f64 {
        let mut feet = FeetAir::default();
        for k in 0..60 {
            feet.step(pattern(k / 10));
        }
        feet.trot(0.1, 0.2)
    }

    #[test]
    fn the_trot_term_pays_a_trot_and_not_a_pace_or_standing() {
        let odd = |half: usize| half % 2 == 1;
        // FR, FL, RR, RL: the diagonals FR+RL and FL+RR take turns.
        let trot = gait(|h| [odd(h), !odd(h), !odd(h), odd(h)]);
        // The lateral pairs FR+RR and FL+RL take turns: each diagonal is out of step.
        let pace = gait(|h| [odd(h), !odd(h), odd(h), !odd(h)]);
        let stand = gait(|_| [true; 4]);
        assert!(trot > 0.99, "{trot}");
        assert!(pace < 0.05, "{pace}");
        // All four down: the pairs agree, but no pair is in the air while the other stands.
        assert!(stand < 0.05 && stand > 0.0, "{stand}");
        // The term reaches the step's reward with its scale, only while walking is asked.
        let k = RewardScales { gait_trot: 2.0, only_positive_rewards: false, ..RewardScales::default() };
        let s = state();
        let zero = [0.0; 12];
        let read = |c: &'_ Command| {
            step_reward(
                &k,
                &Reading {
                    state: &s,
                    command: c,
                    action: &zero,
                    last_action: &zero,
                    torques: &[0.0; 12],
                    last_qd: &zero,
                    clearance: 0.3,
                    touchdown_air: 0.0,
                    foot_swing: 0.0,
                    feet_slip: 0.0,
                    gait: trot,
                    leg_collisions: 0,
                    joint_ranges: &RANGES,
                    fell: false,
                },
            )
            .total
        };
        let base = |c: &'_ Command| {
            step_reward(
                &RewardScales { gait_trot: 0.0, ..k.clone() },
                &Reading {
                    state: &s,
                    command: c,
                    action: &zero,
                    last_action: &zero,
                    torques: &[0.0; 12],
                    last_qd: &zero,
                    clearance: 0.3,
                    touchdown_air: 0.0,
                    foot_swing: 0.0,
                    feet_slip: 0.0,
                    gait: trot,
                    leg_collisions: 0,
                    joint_ranges: &RANGES,
                    fell: false,
                },
            )
            .total
        };
        let walk = Command { vx: 0.5, vy: 0.0, yaw_rate: 0.0 };
        let still = Command { vx: 0.0, ..walk };
        assert!((read(&walk) - base(&walk) - 2.0 * trot * CONTROL_DT).abs() < 1e-12);
        assert_eq!(read(&still), base(&still), "standing asked for: no gait term");
    }

    #[test]
    fn feet_slip_costs_a_touching_foot_that_slides_and_not_one_that_swings() {
        let mut feet = FeetAir::default();
        let start = [[0.0, 0.0], [0.0, 0.2], [-0.4, 0.0], [-0.4, 0.2]];
        assert_eq!(feet.swing_and_slip([0.0; 4], start, 0.08).1, 0.0, "no speed after a reset");
        // Foot 0 slides 1 cm on the ground (0.5 m/s), foot 1 moves as far 6 cm up.
        let mut next = start;
        next[0][0] += 0.01;
        next[1][0] += 0.01;
        let (_, slip) = feet.swing_and_slip([0.0, 0.06, 0.0, 0.0], next, 0.08);
        assert!((slip - 0.25).abs() < 1e-9, "{slip}");
    }
}
