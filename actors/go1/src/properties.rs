//! Robot-specific properties of a task (trunk payload, COM shift, action delay, PD gains,
//! torque limit), the paper's named ranges for them, and stable ids for sampled sets.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Defaults the offsets are taken around (the paper's Go1 appendix).
pub const DEFAULT_KP: f64 = 20.0;
pub const DEFAULT_KD: f64 = 0.5;
pub const DEFAULT_TORQUE_LIMIT: f64 = 30.0;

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
        ]
    }

    pub const NAMES: [&'static str; 7] =
        ["payload_kg", "com_x_m", "com_y_m", "action_delay_s", "kp", "kd", "torque_limit"];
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
}

impl PropertySet {
    pub fn name(self) -> &'static str {
        match self {
            Self::Training => "training",
            Self::Rl => "rl",
            Self::Ood => "ood",
            Self::RlOod => "rl_ood",
            Self::Default => "default",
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
            },
        }
    }

    /// Property set `index` of this range: deterministic from (set, index, seed), with a
    /// stable id such as `training-0042-s7`.
    pub fn sample(self, index: u32, seed: u64) -> (String, RobotProperties) {
        let r = self.ranges();
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (index as u64) ^ ((self as u64) << 40),
        );
        let mut u = |[lo, hi]: [f64; 2]| if hi > lo { rng.random_range(lo..=hi) } else { lo };
        let p = RobotProperties {
            payload_kg: u(r.payload_kg),
            com_shift_m: [u(r.com_shift_m), u(r.com_shift_m)],
            action_delay_s: u(r.action_delay_s),
            kp: DEFAULT_KP + u(r.kp_offset),
            kd: DEFAULT_KD + u(r.kd_offset),
            torque_limit: DEFAULT_TORQUE_LIMIT + u(r.torque_limit_offset),
        };
        (format!("{}-{index:04}-s{seed}", self.name()), p)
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
        };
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
}
