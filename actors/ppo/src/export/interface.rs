//! `policy.json`: everything a robot-side program needs to run an exported policy
//! without dmcm: what each observation column is, what an action means, the control
//! loop's rate and gains, and the robots the policy was trained on.

use crate::algo::PolicySettings;
use crate::go1_env::ACTION_CLIP;
use crate::observation::{columns, ObsColumn, ObservationKind};
use dmcm_go1::properties::{PropertyRanges, DEFAULT_KD, DEFAULT_KP, DEFAULT_TORQUE_LIMIT};
use dmcm_go1::world::{home_pose, CONTACT_HEIGHT, CONTROL_DT, JOINT_NAMES};
use serde::{Deserialize, Serialize};

/// The version of this layout; a reader refuses another.
pub const INTERFACE_FORMAT: u32 = 1;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyInterface {
    pub format: u32,
    /// The checkpoint's model (`ppo/go1`) and its PPO iteration.
    pub model: String,
    pub iteration: u64,
    pub files: ExportedFiles,
    pub observation: ObservationSpec,
    pub action: ActionSpec,
    pub control: ControlSpec,
}

/// The files beside `policy.json`, by name. `policy` maps `obs` `[batch, width]` f32 to
/// `actions` `[batch, 12]` (the estimator inside, where the policy has one);
/// `estimator` maps `obs` to `estimates` `[batch, estimated]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExportedFiles {
    pub policy_torchscript: String,
    pub policy_onnx: String,
    pub estimator_torchscript: Option<String>,
    pub estimator_onnx: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationSpec {
    pub kind: ObservationKind,
    pub width: usize,
    /// Every column before the contexts, in order.
    pub columns: Vec<ObsColumn>,
    /// The contexts the observation ends with: name and first column, in order.
    pub contexts: Vec<ContextColumns>,
    /// Columns the policy's own estimator fills in (whatever the robot writes there is
    /// replaced): its inputs are every other column.
    pub estimated: Vec<usize>,
    /// A column below this height (m) over the ground is a foot in contact.
    pub contact_height_m: f64,
    /// No column is clipped or normalised beyond its scale.
    pub clip: Option<f64>,
    /// The lagged columns (`lag` > 0) repeat the frame of that many control steps ago;
    /// in an episode's first steps the oldest frame there is, at its first the current.
    pub history: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContextColumns {
    pub name: String,
    pub first: usize,
    pub width: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionSpec {
    pub joints: Vec<String>,
    /// Radians, in `joints`' order.
    pub default_joint_angles: Vec<f64>,
    pub scale: f64,
    pub clip: f64,
    /// How an action becomes the PD controller's targets, and what the next observation's
    /// `last_action` columns hold.
    pub target: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlSpec {
    pub rate_hz: f64,
    /// The nominal robot's joint PD: tau = kp (q_target - q) - kd qd, clipped.
    pub kp: f64,
    pub kd: f64,
    pub torque_limit_nm: f64,
    /// The robots the policy trained on (`property_set`): gains and limit as offsets
    /// around the nominal ones, the delay from a control step to its targets.
    pub trained_property_set: String,
    pub trained_ranges: PropertyRanges,
}

impl PolicyInterface {
    pub fn new(s: &PolicySettings, iteration: u64, files: ExportedFiles, estimated: Vec<usize>) -> PolicyInterface {
        let kind = s.env.observation;
        let mut first = kind.width();
        let contexts = s
            .contexts
            .iter()
            .map(|(name, width)| {
                let c = ContextColumns { name: name.clone(), first, width: *width };
                first += width;
                c
            })
            .collect();
        PolicyInterface {
            format: INTERFACE_FORMAT,
            model: "ppo/go1".into(),
            iteration,
            files,
            observation: ObservationSpec {
                kind,
                width: s.obs_dim,
                columns: columns(kind),
                contexts,
                estimated,
                contact_height_m: CONTACT_HEIGHT,
                clip: None,
                history: "a column with lag k repeats that quantity from k control steps ago; \
                          early in an episode the oldest there is, at its first step the current"
                    .into(),
            },
            action: ActionSpec {
                joints: JOINT_NAMES.iter().map(|j| j.to_string()).collect(),
                default_joint_angles: home_pose().to_vec(),
                scale: s.env.action_scale,
                clip: ACTION_CLIP,
                target: "q_target = default_joint_angles + scale * clip(action, -clip, clip); \
                         the clipped action is the next observation's last_action"
                    .into(),
            },
            control: ControlSpec {
                rate_hz: 1.0 / CONTROL_DT,
                kp: DEFAULT_KP,
                kd: DEFAULT_KD,
                torque_limit_nm: DEFAULT_TORQUE_LIMIT,
                trained_property_set: s.env.property_set.name().into(),
                trained_ranges: s.env.property_set.ranges(),
            },
        }
    }
}
