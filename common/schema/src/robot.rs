//! The two messages between a robot and its controller (the `go1_controller` actor): the
//! robot's state once a control period, and the joint targets that answer it. A robot-side
//! program (the Unitree SDK, a ROS 2 node) speaks only these; docs/deploy.md gives their
//! JSON Schemas (`JSON_SCHEMA`) and the rates.

use crate::Message;
use serde::{Deserialize, Serialize};

/// What a robot measures in one control period. Joint arrays are in the order of
/// `dmcm_go1::world::JOINT_NAMES` (FR, FL, RR, RL; hip, thigh, calf), feet FR, FL, RR, RL.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// The robot's clock when it measured (ns; monotonic, any epoch): the targets that
    /// answer carry it back.
    pub stamp_ns: u64,
    /// Joint angles (rad) and velocities (rad/s).
    pub q: [f32; 12],
    pub qd: [f32; 12],
    /// The IMU: the trunk's angular velocity (rad/s) and the unit gravity direction,
    /// both in the trunk's frame ((0, 0, -1) when level).
    pub gyro: [f32; 3],
    pub gravity: [f32; 3],
    /// Which feet touch the ground.
    pub foot_contact: [bool; 4],
    /// The velocity command to follow: vx, vy (m/s, trunk frame), yaw rate (rad/s).
    pub command: [f32; 3],
    /// What a simulator knows and a robot does not measure. Only a policy without a state
    /// estimator for these columns needs it; a real robot sends none.
    pub truth: Option<StateTruth>,
}

/// The simulator's true values of the columns a concurrent estimator estimates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateTruth {
    /// The trunk's linear velocity (m/s, trunk frame).
    pub lin_vel: [f32; 3],
    /// The trunk's height over the ground under it (m).
    pub base_height: f32,
    /// Each foot's height over the ground (m).
    pub foot_height: [f32; 4],
}

/// How the robot is to track `JointTargets`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlMode {
    /// The policy's targets with its gains.
    Policy,
    /// The watchdog's: `kp` 0 and a damping `kd`, the targets the last good angles; the
    /// robot sinks slowly instead of acting on stale or broken state.
    Damping,
}

/// The controller's answer to one `RobotState`: PD targets and gains for every joint,
/// tau = kp (q - q_measured) - kd qd_measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointTargets {
    /// The `stamp_ns` of the state these answer (that of the last good state in damping).
    pub state_stamp_ns: u64,
    pub q: [f32; 12],
    pub kp: f32,
    pub kd: f32,
    pub mode: ControlMode,
    /// The policy's concurrent estimate of the trunk's linear velocity (m/s, trunk
    /// frame) for the state answered, where its estimator makes one: a log of a robot
    /// that does not measure the velocity adapts contexts on it (`dmcm go1 adapt`).
    /// Optional: a robot side may leave it out, and logs from before it read as none.
    #[serde(default)]
    pub lin_vel_estimate: Option<[f32; 3]>,
}

impl RobotState {
    /// Whether every number is finite (the controller damps otherwise).
    pub fn is_finite(&self) -> bool {
        let truth = self.truth.iter().flat_map(|t| t.lin_vel.iter().chain(&t.foot_height).chain([&t.base_height]));
        self.q
            .iter()
            .chain(&self.qd)
            .chain(&self.gyro)
            .chain(&self.gravity)
            .chain(&self.command)
            .chain(truth)
            .all(|v| v.is_finite())
    }

    /// The JSON Schema of the message as JSON (`serde_json` of it).
    pub const JSON_SCHEMA: &'static str = r#"{"title":"dmcm.RobotState","type":"object","required":["stamp_ns","q","qd","gyro","gravity","foot_contact","command","truth"],"additionalProperties":false,"properties":{"stamp_ns":{"type":"integer","minimum":0},"q":{"type":"array","items":{"type":"number"},"minItems":12,"maxItems":12},"qd":{"type":"array","items":{"type":"number"},"minItems":12,"maxItems":12},"gyro":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},"gravity":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},"foot_contact":{"type":"array","items":{"type":"boolean"},"minItems":4,"maxItems":4},"command":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},"truth":{"type":["object","null"],"required":["lin_vel","base_height","foot_height"],"additionalProperties":false,"properties":{"lin_vel":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},"base_height":{"type":"number"},"foot_height":{"type":"array","items":{"type":"number"},"minItems":4,"maxItems":4}}}}}"#;
}

impl JointTargets {
    pub const JSON_SCHEMA: &'static str = r#"{"title":"dmcm.JointTargets","type":"object","required":["state_stamp_ns","q","kp","kd","mode"],"additionalProperties":false,"properties":{"state_stamp_ns":{"type":"integer","minimum":0},"q":{"type":"array","items":{"type":"number"},"minItems":12,"maxItems":12},"kp":{"type":"number","minimum":0},"kd":{"type":"number","minimum":0},"mode":{"enum":["policy","damping"]},"lin_vel_estimate":{"type":["array","null"],"items":{"type":"number"},"minItems":3,"maxItems":3}}}"#;
}

impl Message for RobotState {
    const SCHEMA: &'static str = "dmcm.RobotState";
    const VERSION: u16 = 1;
}

impl Message for JointTargets {
    const SCHEMA: &'static str = "dmcm.JointTargets";
    const VERSION: u16 = 1;
}
