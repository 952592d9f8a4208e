//! Robot-specific properties of a task (trunk payload, COM shift, action delay, PD gains,
//! torque limit, and the joint model: damping, friction loss, armature, motor strength),
//! the paper's named ranges for them, and stable ids for sampled sets.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Defaults the offsets are taken around (the paper's Go1 appendix).
pub const DEFAULT_KP: f64 = 20.0;
pub const DEFAULT_KD: f64 = 0.5;
pub const DEFAULT_TORQUE_LIMIT: f64 = 30.0;
/// The joint model of `data/go1/go1.xml` (its `<joint>` default) and a motor at full
/// strength: what every robot had before the joint model was drawn.
pub const NOMINAL_JOINTS: JointModel =
    JointModel { damping: 0.1, friction_loss: 0.1, armature: 0.01, motor_strength: 1.0 };

/// How the joints themselves behave, beyond the PD controller: MuJoCo's viscous damping
/// (N m s/rad), dry friction loss (N m) and armature (rotor inertia reflected through the
/// gearbox, kg m^2), and a scale on the PD torque before its clip (legged_gym's and
/// walk-these-ways' `motor_strength`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JointModel {
    pub damping: f64,
    pub friction_loss: f64,
    pub armature: f64,
    pub motor_strength: f64,
}

impl Default for JointModel {
    fn default() -> Self {
        NOMINAL_JOINTS
    }
}

impl JointModel {
    /// The values a MuJoCo model and the PD controller can take, or the one that cannot,
    /// by name.
    pub fn check(&self) -> Result<(), &'static str> {
        let j = self;
        let checks = [
            (j.damping.is_finite() && j.damping >= 0.0, "joint damping must be finite and not negative"),
            (
                j.friction_loss.is_finite() && j.friction_loss >= 0.0,
                "joint friction loss must be finite and not negative",
            ),
            (j.armature.is_finite() && j.armature >= 0.0, "joint armature must be finite and not negative"),
            (
                j.motor_strength.is_finite() && j.motor_strength > 0.0 && j.motor_strength <= 2.0,
                "motor strength must be a torque scale in (0, 2]",
            ),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, why)) => Err(why),
            None => Ok(()),
        }
    }
}

/// One robot: what the scene and the PD controller apply to a task.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotProperties {
    /// Added to the trunk's 5.204 kg (negative: lighter).
    pub payload_kg: f64,
    /// Added to the trunk's centre of mass, trunk frame (x, y; z stays).
    pub com_shift_m: [f64; 2],
    /// How long after a control step its joint targets reach the PD controller.
    pub action_delay_s: f64,
    pub kp: f64,
    pub kd: f64,
    /// Symmetric clip of every joint torque (N m).
    pub torque_limit: f64,
    /// Robots saved before the joint model was drawn read as the nominal one.
    #[serde(default)]
    pub joints: JointModel,
}

impl Default for RobotProperties {
    fn default() -> Self {
        Self {
            payload_kg: 0.0,
            com_shift_m: [0.0, 0.0],
            action_delay_s: 0.0,
            kp: DEFAULT_KP,
            kd: DEFAULT_KD,
            torque_limit: DEFAULT_TORQUE_LIMIT,
            joints: NOMINAL_JOINTS,
        }
    }
}

impl RobotProperties {
    /// The values as a factor label carries them, in `NAMES` order.
    pub fn values(&self) -> Vec<f64> {
        vec![
            self.payload_kg,
            self.com_shift_m[0],
            self.com_shift_m[1],
            self.action_delay_s,
            self.kp,
            self.kd,
            self.torque_limit,
            self.joints.damping,
            self.joints.friction_loss,
            self.joints.armature,
            self.joints.motor_strength,
        ]
    }

    pub const NAMES: [&'static str; 11] = [
        "payload_kg",
        "com_x_m",
        "com_y_m",
        "action_delay_s",
        "kp",
        "kd",
        "torque_limit",
        "joint_damping",
        "joint_friction_loss",
        "joint_armature",
        "motor_strength",
    ];
}

/// Closed intervals `[lo, hi]` of each property; gains and torque limit as offsets
/// around the defaults.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PropertyRanges {
    pub payload_kg: [f64; 2],
    pub com_shift_m: [f64; 2],
    pub action_delay_s: [f64; 2],
    pub kp_offset: [f64; 2],
    pub kd_offset: [f64; 2],
    pub torque_limit_offset: [f64; 2],
    /// The joint model's ranges; none: the nominal joints (every set of the paper's).
    pub joints: Option<JointRanges>,
}

/// Ranges of the joint model, drawn per robot. Damping is drawn log-uniformly (its range
/// spans a factor of 50), the others uniformly.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointRanges {
    pub damping: [f64; 2],
    pub friction_loss: [f64; 2],
    pub armature: [f64; 2],
    pub motor_strength: [f64; 2],
}

/// The joint model drawn for `rl_joints` robots (issue 45), chosen to cover both the
/// joints of `go1.xml` and the stiffer ones of other Go1 models:
/// - damping 0.05..2.5 N m s/rad: our MJCF's 0.1, and the 2 that MuJoCo Menagerie-style
///   Go1 models use (the "stiff" evaluation condition);
/// - friction loss 0..0.3 N m: ours 0.1, theirs 0.2;
/// - armature 0.005..0.02 kg m^2: the Go1's rotor inertia through its 6.33:1 hip and
///   9.33:1 knee gears is about 0.005-0.01;
/// - motor strength 0.8..1.1: walk-these-ways draws 0.9..1.1; we reach down to the
///   0.8 "weak motor" condition so that it lies inside what training saw.
pub const RL_JOINT_RANGES: JointRanges = JointRanges {
    damping: [0.05, 2.5],
    friction_loss: [0.0, 0.3],
    armature: [0.005, 0.02],
    motor_strength: [0.8, 1.1],
};

impl JointRanges {
    /// Ranges a robot can be drawn from, or the one that is not, by name (a range that
    /// is reversed or leaves physical limits).
    pub fn check(&self) -> Result<(), String> {
        let named = [
            ("damping", self.damping),
            ("friction_loss", self.friction_loss),
            ("armature", self.armature),
            ("motor_strength", self.motor_strength),
        ];
        for (name, [lo, hi]) in named {
            if !(lo <= hi) {
                return Err(format!("joint range {name} [{lo}, {hi}] is reversed or not a number"));
            }
        }
        for corner in [0, 1] {
            let j = JointModel {
                damping: self.damping[corner],
                friction_loss: self.friction_loss[corner],
                armature: self.armature[corner],
                motor_strength: self.motor_strength[corner],
            };
            j.check().map_err(|why| format!("joint ranges leave physical limits: {why}"))?;
        }
        if self.damping[0] <= 0.0 {
            return Err("joint range damping is drawn log-uniformly: its low end must be above 0".into());
        }
        Ok(())
    }
}

/// The paper's named ranges.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PropertySet {
    /// Dynamics-model training: mass -1..+4 kg, COM +-5 cm, delay 0..20 ms, Kp +-4.5,
    /// Kd +-0.2, torque limit +-4.
    Training,
    /// Context data for RL: the same, but Kp +-2.5 and no torque-limit change.
    Rl,
    /// Out-of-distribution evaluation: mass +5..+6 kg and Kp -5..-4.
    Ood,
    /// The paper's OOD policy evaluation: the RL range with mass +5..+6 kg and Kp -5..-4.
    RlOod,
    /// Every property at its default (one set).
    Default,
    /// The RL range with the joint model drawn too (`RL_JOINT_RANGES`, issue 45): what
    /// the stair training and its context data use.
    RlJoints,
    /// The default robot with only the joint model drawn (`RL_JOINT_RANGES`): a walk
    /// made robust to the joints and nothing else.
    DefaultJoints,
}

impl PropertySet {
    pub fn name(self) -> &'static str {
        match self {
            Self::Training => "training",
            Self::Rl => "rl",
            Self::Ood => "ood",
            Self::RlOod => "rl_ood",
            Self::Default => "default",
            Self::RlJoints => "rl_joints",
            Self::DefaultJoints => "default_joints",
        }
    }

    pub fn ranges(self) -> PropertyRanges {
        let training = PropertyRanges {
            payload_kg: [-1.0, 4.0],
            com_shift_m: [-0.05, 0.05],
            action_delay_s: [0.0, 0.02],
            kp_offset: [-4.5, 4.5],
            kd_offset: [-0.2, 0.2],
            torque_limit_offset: [-4.0, 4.0],
            joints: None,
        };
        match self {
            Self::Training => training,
            Self::Rl => PropertyRanges { kp_offset: [-2.5, 2.5], torque_limit_offset: [0.0, 0.0], ..training },
            Self::Ood => PropertyRanges { payload_kg: [5.0, 6.0], kp_offset: [-5.0, -4.0], ..training },
            Self::RlOod => PropertyRanges { payload_kg: [5.0, 6.0], kp_offset: [-5.0, -4.0], ..Self::Rl.ranges() },
            Self::Default => PropertyRanges {
                payload_kg: [0.0, 0.0],
                com_shift_m: [0.0, 0.0],
                action_delay_s: [0.0, 0.0],
                kp_offset: [0.0, 0.0],
                kd_offset: [0.0, 0.0],
                torque_limit_offset: [0.0, 0.0],
                joints: None,
            },
            Self::RlJoints => PropertyRanges { joints: Some(RL_JOINT_RANGES), ..Self::Rl.ranges() },
            Self::DefaultJoints => PropertyRanges { joints: Some(RL_JOINT_RANGES), ..Self::Default.ranges() },
        }
    }

    /// Property set `index` of this range: deterministic from (set, index, seed), with a
    /// stable id such as `training-0042-s7`. The joint model is drawn from a stream of
    /// its own, after the rest, so a set with joint ranges draws the same other
    /// properties as the set without them would.
    pub fn sample(self, index: u32, seed: u64) -> (String, RobotProperties) {
        let r = self.ranges();
        let base = match self {
            Self::RlJoints => Self::Rl,
            Self::DefaultJoints => Self::Default,
            other => other,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (index as u64) ^ ((base as u64) << 40),
        );
        let mut u = |[lo, hi]: [f64; 2]| if hi > lo { rng.random_range(lo..=hi) } else { lo };
        let p = RobotProperties {
            payload_kg: u(r.payload_kg),
            com_shift_m: [u(r.com_shift_m), u(r.com_shift_m)],
            action_delay_s: u(r.action_delay_s),
            kp: DEFAULT_KP + u(r.kp_offset),
            kd: DEFAULT_KD + u(r.kd_offset),
            torque_limit: DEFAULT_TORQUE_LIMIT + u(r.torque_limit_offset),
            joints: r.joints.map_or(NOMINAL_JOINTS, |j| draw_joints(&j, &mut rng)),
        };
        (format!("{}-{index:04}-s{seed}", self.name()), p)
    }
}

fn draw_joints(j: &JointRanges, rng: &mut ChaCha8Rng) -> JointModel {
    let mut u = |[lo, hi]: [f64; 2]| if hi > lo { rng.random_range(lo..=hi) } else { lo };
    let damping = (u([j.damping[0].ln(), j.damping[1].ln()])).exp();
    JointModel {
        damping,
        friction_loss: u(j.friction_loss),
        armature: u(j.armature),
        motor_strength: u(j.motor_strength),
    }
}

/// A robot given by its values (the paper's Mass+ / MassX datasets: +1.5 kg, or none):
/// offsets from the defaults; what is not given stays at the default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FixedRobot {
    /// Its id in task labels and task ids, e.g. `mass+1.5kg`.
    pub name: String,
    #[serde(default)]
    pub payload_kg: f64,
    #[serde(default)]
    pub com_x_m: f64,
    #[serde(default)]
    pub com_y_m: f64,
    #[serde(default)]
    pub action_delay_s: f64,
    #[serde(default)]
    pub kp_offset: f64,
    #[serde(default)]
    pub kd_offset: f64,
    #[serde(default)]
    pub torque_limit_offset: f64,
    /// The joint model (default: the nominal one).
    #[serde(default)]
    pub joints: JointModel,
}

#[derive(Debug, thiserror::Error)]
#[error("robot {name:?}: {reason}")]
pub struct FixedRobotError {
    pub name: String,
    pub reason: String,
}

impl FixedRobot {
    /// Exactly these values, or an error naming the robot and the value that cannot be.
    pub fn properties(&self) -> Result<RobotProperties, FixedRobotError> {
        let bad = |reason: String| FixedRobotError { name: self.name.clone(), reason };
        if self.name.is_empty() || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || "+-_.".contains(c)) {
            return Err(bad("a name is one or more of A-Z a-z 0-9 + - _ .".into()));
        }
        let p = RobotProperties {
            payload_kg: self.payload_kg,
            com_shift_m: [self.com_x_m, self.com_y_m],
            action_delay_s: self.action_delay_s,
            kp: DEFAULT_KP + self.kp_offset,
            kd: DEFAULT_KD + self.kd_offset,
            torque_limit: DEFAULT_TORQUE_LIMIT + self.torque_limit_offset,
            joints: self.joints,
        };
        p.joints.check().map_err(|why| bad(why.to_string()))?;
        let checks = [
            (p.values().iter().all(|v| v.is_finite()), "every value must be finite"),
            (p.payload_kg > -5.0, "payload_kg must leave the trunk a mass (above -5 kg)"),
            (p.action_delay_s >= 0.0, "action_delay_s must not be negative"),
            (p.kp > 0.0, "kp_offset leaves Kp at or below 0"),
            (p.kd >= 0.0, "kd_offset leaves Kd below 0"),
            (p.torque_limit > 0.0, "torque_limit_offset leaves the torque limit at or below 0"),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, why)) => Err(bad(why.to_string())),
            None => Ok(p),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fixed_robot_applies_exactly_its_values_and_names_a_bad_one() {
        let r: FixedRobot = toml::from_str("name = \"mass+1.5kg\"\npayload_kg = 1.5\nkp_offset = -4.0").unwrap();
        let p = r.properties().unwrap();
        assert_eq!(p, RobotProperties { payload_kg: 1.5, kp: 16.0, ..RobotProperties::default() });
        let x: FixedRobot = toml::from_str("name = \"massX\"").unwrap();
        assert_eq!(x.properties().unwrap(), RobotProperties::default());
        let e = FixedRobot { kp_offset: -25.0, ..r.clone() }.properties().unwrap_err().to_string();
        assert_eq!(e, "robot \"mass+1.5kg\": kp_offset leaves Kp at or below 0");
        let e = FixedRobot { name: "a b".into(), ..r }.properties().unwrap_err().to_string();
        assert!(e.contains("a name is one or more of"), "{e}");
    }

    #[test]
    fn samples_are_stable_and_inside_their_ranges() {
        let (id, a) = PropertySet::Training.sample(3, 7);
        assert_eq!(id, "training-0003-s7");
        assert_eq!(PropertySet::Training.sample(3, 7).1, a);
        assert_ne!(PropertySet::Training.sample(4, 7).1, a);
        for i in 0..50 {
            let (_, p) = PropertySet::Ood.sample(i, 1);
            assert!((5.0..=6.0).contains(&p.payload_kg) && (15.0..=16.0).contains(&p.kp), "{p:?}");
            let (_, p) = PropertySet::Rl.sample(i, 1);
            assert_eq!(p.torque_limit, DEFAULT_TORQUE_LIMIT);
            assert!((17.5..=22.5).contains(&p.kp));
            // The paper's OOD policy evaluation: the RL range, heavier and softer.
            let (_, p) = PropertySet::RlOod.sample(i, 1);
            assert!((5.0..=6.0).contains(&p.payload_kg) && (15.0..=16.0).contains(&p.kp), "{p:?}");
            assert_eq!(p.torque_limit, DEFAULT_TORQUE_LIMIT);
        }
        assert_eq!(PropertySet::Default.sample(0, 0).1, RobotProperties::default());
    }

    #[test]
    fn rl_joints_robots_are_the_rl_robots_with_a_joint_model_drawn_inside_its_ranges() {
        let j = RL_JOINT_RANGES;
        j.check().unwrap();
        let inside = |[lo, hi]: [f64; 2], v: f64| (lo..=hi).contains(&v);
        let mut dampings = Vec::new();
        for i in 0..200 {
            let (id, p) = PropertySet::RlJoints.sample(i, 3);
            let (_, rl) = PropertySet::Rl.sample(i, 3);
            assert!(id.starts_with("rl_joints-"), "{id}");
            assert_eq!(RobotProperties { joints: NOMINAL_JOINTS, ..p }, rl, "the other properties are the RL set's");
            let m = p.joints;
            assert!(inside(j.damping, m.damping) && inside(j.friction_loss, m.friction_loss), "{m:?}");
            assert!(inside(j.armature, m.armature) && inside(j.motor_strength, m.motor_strength), "{m:?}");
            dampings.push(m.damping);
            // The paper's sets keep the nominal joints.
            assert_eq!(PropertySet::RlOod.sample(i, 3).1.joints, NOMINAL_JOINTS);
        }
        // Log-uniform: about half the draws below the range's geometric middle (0.35).
        let low = dampings.iter().filter(|&&d| d < (0.05f64 * 2.5).sqrt()).count();
        assert!((70..130).contains(&low), "{low} of 200 below the geometric middle");
        assert_eq!(PropertySet::RlJoints.sample(5, 3), PropertySet::RlJoints.sample(5, 3));
        // `default_joints`: the default robot, only its joints drawn (and varied).
        let (id, d) = PropertySet::DefaultJoints.sample(7, 3);
        assert!(id.starts_with("default_joints-"), "{id}");
        assert_eq!(RobotProperties { joints: NOMINAL_JOINTS, ..d }, PropertySet::Default.sample(0, 0).1);
        assert_ne!(d.joints, PropertySet::DefaultJoints.sample(8, 3).1.joints);
        assert!(inside(j.damping, d.joints.damping), "{:?}", d.joints);
    }

    #[test]
    fn joint_ranges_and_joint_models_outside_physical_limits_are_refused_by_name() {
        let bad = |r: JointRanges| r.check().unwrap_err();
        let e = bad(JointRanges { damping: [-0.1, 1.0], ..RL_JOINT_RANGES });
        assert!(e.contains("damping"), "{e}");
        let e = bad(JointRanges { friction_loss: [0.3, 0.1], ..RL_JOINT_RANGES });
        assert!(e.contains("friction_loss") && e.contains("reversed"), "{e}");
        let e = bad(JointRanges { motor_strength: [0.0, 1.0], ..RL_JOINT_RANGES });
        assert!(e.contains("motor strength"), "{e}");
        let e = bad(JointRanges { armature: [0.01, f64::NAN], ..RL_JOINT_RANGES });
        assert!(e.contains("armature"), "{e}");
        let r: FixedRobot =
            toml::from_str("name = \"stiff\"\njoints = { damping = 2.0, friction_loss = 0.2 }").unwrap();
        let p = r.properties().unwrap();
        assert_eq!(p.joints, JointModel { damping: 2.0, friction_loss: 0.2, ..NOMINAL_JOINTS });
        let r: FixedRobot = toml::from_str("name = \"x\"\njoints = { friction_loss = -1.0 }").unwrap();
        let e = r.properties().unwrap_err().to_string();
        assert!(e.contains("friction loss"), "{e}");
        assert!(toml::from_str::<FixedRobot>("name = \"x\"\njoints = { dampin = 1.0 }").is_err(), "a misspelt field");
    }
}
