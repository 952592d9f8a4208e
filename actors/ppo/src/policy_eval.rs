//! The paper's policy evaluation (appendix "Evaluation Settings"): trials of one episode
//! each, every trial a fresh world with its own terrain draw (friction), robot and
//! commands, the same seeds for every policy. Per condition: the success counter (trials
//! that never fell; on a climbing condition, trials that also climbed out of the pit:
//! `climb_rule`), RMSE of the horizontal velocity against the command, the reward
//! without a termination term, the lifespan (share of the episode lived) and the
//! distance walked by the successful trials; beside them the yaw-rate error and the
//! heading drift, which the body-frame velocity error does not see.

use crate::algo::PolicySettings;
use crate::go1_env::ACTION_CLIP;
use crate::nets::{mlp, Mlp};
use crate::observation::{observe_measured, Measured, ObsHistory, ObservationKind};
use crate::rewards::{step_world, FeetAir, RewardScales};
use dmcm_go1::properties::{JointModel, NOMINAL_JOINTS};
use dmcm_go1::world::{home_pose, CONTROL_DT};
use dmcm_go1::{
    heading_yaw_rate, Command, CommandSchedule, NaiveTrot, Policy, PropertySet, Terrain, TerrainKind, TerrainSet,
    TrotParams, World,
};
use dmcm_schema::ModelCheckpoint;
use serde::Serialize;
use tch::nn::{self, Module};
use tch::{Device, Tensor};

/// Builds a thread's controller (each evaluation thread has its own).
pub type MakeController = dyn Fn() -> Result<Box<dyn Controller>, PolicyEvalError> + Sync;

/// What walks the robot in a trial: a world `Policy` (the collectors' trait) that also
/// says its action scale.
pub trait Controller: Policy {
    /// Joint-target offset per unit of action, so that the action-rate reward term reads
    /// every controller's targets in the same units.
    fn action_scale(&self) -> f64;

    /// Called once per trial on the trial's world before its episode (e.g. to adapt
    /// contexts on that world's data), with a seed of the trial's own.
    fn prepare(&mut self, _world: &World, _seed: u64) -> Result<(), PolicyEvalError> {
        Ok(())
    }

    /// What a controller that reads its contexts online counted over its trials (none
    /// for the others).
    fn online_counts(&self) -> Option<OnlineCounts> {
        None
    }
}

/// An online-context controller's counters, summed over the trials it ran.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct OnlineCounts {
    /// Adaptations made on the live window.
    pub updates: u64,
    /// Steps that acted on the newest online contexts.
    pub fresh_reads: u64,
    /// Steps that fell back to the episode-start contexts because the newest online ones
    /// were older than the bound (counted, never silent).
    pub stale_reads: u64,
    /// Steps before the first online contexts (the window was filling): the start ones.
    pub before_first: u64,
    /// Adaptations that failed (logged); the contexts stayed as they were.
    pub failed_updates: u64,
}

impl std::ops::AddAssign for OnlineCounts {
    fn add_assign(&mut self, o: OnlineCounts) {
        self.updates += o.updates;
        self.fresh_reads += o.fresh_reads;
        self.stale_reads += o.stale_reads;
        self.before_first += o.before_first;
        self.failed_updates += o.failed_updates;
    }
}

/// The naive trot (the data-collection policy): the paper's baseline row.
pub struct Trot(pub NaiveTrot);

impl Trot {
    pub fn new() -> Trot {
        Trot(NaiveTrot::new(TrotParams::default()))
    }
}

impl Default for Trot {
    fn default() -> Self {
        Self::new()
    }
}

/// The action scale of the PPO environment's default, used to read the trot's targets.
const TROT_ACTION_SCALE: f64 = 0.25;

impl Policy for Trot {
    fn reset(&mut self) {
        self.0.reset();
    }
    fn act(&mut self, world: &mut World, command: &Command) -> [f64; 12] {
        self.0.act(world, command)
    }
}

impl Controller for Trot {
    fn action_scale(&self) -> f64 {
        TROT_ACTION_SCALE
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PolicyEvalError {
    #[error("policy checkpoint: {0}")]
    Checkpoint(String),
    #[error(
        "the policy reads {0} context values, and nothing gives them here: policy-eval adapts them with a \
         dynamics model (--dynamics CKPT); collectors take policies without contexts only"
    )]
    NeedsContexts(usize),
    #[error("contexts: {0}")]
    Contexts(String),
    #[error("evaluation world: {0}")]
    World(String),
    #[error("{0}")]
    Bad(String),
}

/// A Go1 PPO checkpoint's settings, checked.
/// A Go1 PPO policy checkpoint's settings; another model's checkpoint is refused.
pub fn policy_settings(ck: &ModelCheckpoint) -> Result<PolicySettings, PolicyEvalError> {
    let bad = |e: String| PolicyEvalError::Checkpoint(e);
    if ck.model != "ppo/go1" {
        return Err(bad(format!("model `{}` is not a Go1 PPO policy (ppo/go1)", ck.model)));
    }
    let s: PolicySettings = ck.settings().map_err(|e| bad(format!("settings: {e}")))?;
    let base = s.env.observation.width();
    if s.obs_dim < base {
        return Err(bad(format!(
            "an observation of {} values, fewer than the {base} of its {:?} observation",
            s.obs_dim, s.env.observation
        )));
    }
    Ok(s)
}

/// A PPO policy from the PPO learner's checkpoint, acting on its mean action.
pub struct TrainedPolicy {
    _vs: nn::VarStore,
    actor: Mlp,
    /// The concurrent state estimator the policy was trained with (its estimates replace
    /// the simulator's velocity and height in what the actor reads).
    estimator: Option<crate::nets::Estimator>,
    scale: f64,
    observation: ObservationKind,
    last_action: [f64; 12],
    history: ObsHistory,
    obs: Vec<f32>,
    /// What the observation ends with: `context_width` values once set.
    contexts: Vec<f32>,
    context_width: usize,
    /// The contexts' names and widths it was trained with (empty if not recorded).
    context_layout: Vec<(String, usize)>,
    /// The observation's columns of the trunk's linear velocity and their scale, where
    /// the estimator estimates all three.
    lin_vel_columns: Option<[(i64, f64); 3]>,
    /// The estimator's estimate of it at the last `act_measured` (m/s, trunk frame).
    lin_vel_estimate: Option<[f64; 3]>,
}

impl TrainedPolicy {
    /// A policy without contexts (vanilla); one that reads contexts is refused, naming
    /// how many.
    pub fn from_checkpoint(ck: &ModelCheckpoint) -> Result<TrainedPolicy, PolicyEvalError> {
        let s = policy_settings(ck)?;
        if s.context_width() > 0 {
            return Err(PolicyEvalError::NeedsContexts(s.context_width()));
        }
        TrainedPolicy::from_checkpoint_with_contexts(ck)
    }

    /// Any Go1 PPO policy; one that reads contexts acts only once `set_contexts` gave them.
    pub fn from_checkpoint_with_contexts(ck: &ModelCheckpoint) -> Result<TrainedPolicy, PolicyEvalError> {
        let bad = |e: String| PolicyEvalError::Checkpoint(e);
        let s = policy_settings(ck)?;
        let mut vs = nn::VarStore::new(Device::Cpu);
        let actor = mlp(vs.root() / "actor", s.obs_dim as i64, &s.ppo.hidden, 12);
        let estimator = match &s.ppo.estimator {
            Some(e) => {
                e.check(s.obs_dim as i64).map_err(bad)?;
                Some(crate::nets::Estimator::new(vs.root() / "estimator", s.obs_dim as i64, e))
            }
            None => None,
        };
        let names: Vec<String> = vs.variables().into_keys().collect();
        let tensors = dmcm_meta::params::from_safetensors(&ck.safetensors, &names).map_err(|e| bad(e.to_string()))?;
        let mut vars = vs.variables();
        tch::no_grad(|| -> Result<(), PolicyEvalError> {
            for (name, t) in names.iter().zip(tensors) {
                let v = vars.get_mut(name).ok_or_else(|| bad(format!("no variable {name}")))?;
                if v.size() != t.size() {
                    return Err(bad(format!("{name}: shape {:?} in the file, {:?} in the policy", t.size(), v.size())));
                }
                v.copy_(&t);
            }
            Ok(())
        })?;
        vs.freeze();
        let lin_vel_columns = estimator.as_ref().and_then(|e| {
            let estimated = e.estimated();
            let cols = crate::observation::columns(s.env.observation);
            let at = |axis: &str| {
                let c = cols.iter().find(|c| c.name == format!("base_lin_vel.{axis}"))?;
                Some((c.index as i64, c.scale))
            };
            let idx = [at("x")?, at("y")?, at("z")?];
            idx.iter().all(|(i, _)| estimated.contains(i)).then_some(idx)
        });
        Ok(TrainedPolicy {
            _vs: vs,
            actor,
            estimator,
            lin_vel_columns,
            lin_vel_estimate: None,
            scale: s.env.action_scale,
            observation: s.env.observation,
            last_action: [0.0; 12],
            history: ObsHistory::default(),
            obs: Vec::new(),
            contexts: Vec::new(),
            context_width: s.context_width(),
            context_layout: s.contexts.clone(),
        })
    }

    /// The mean actions for `[N, obs]` observations (before the clip), as `act` takes
    /// them: what an exported policy computes.
    pub fn mean_actions(&self, obs: &Tensor) -> Tensor {
        self.actor.forward(&self.actor_input(obs))
    }

    /// What the actor reads of `[N, obs]` observations: the estimates in their columns.
    fn actor_input(&self, obs: &Tensor) -> Tensor {
        match &self.estimator {
            Some(e) => e.actor_input(obs),
            None => obs.shallow_clone(),
        }
    }

    /// The estimator's estimate of the trunk's linear velocity (m/s, trunk frame) at the
    /// last `act_measured`: what a robot that does not measure it logs in its place.
    /// None where the policy has no estimator or it does not estimate the velocity.
    pub fn lin_vel_estimate(&self) -> Option<[f64; 3]> {
        self.lin_vel_estimate
    }

    /// The estimator's `[N, estimated]` estimates for `[N, obs]` observations (none
    /// without one).
    pub fn estimates(&self, obs: &Tensor) -> Option<Tensor> {
        self.estimator.as_ref().map(|e| e.estimates(obs))
    }

    /// The actor's network and the estimator, for export.
    pub(crate) fn parts(&self) -> (&Mlp, Option<&crate::nets::Estimator>) {
        (&self.actor, self.estimator.as_ref())
    }

    /// How many context values the observation ends with (0: vanilla).
    pub fn context_width(&self) -> usize {
        self.context_width
    }

    pub fn contexts(&self) -> &[f32] {
        &self.contexts
    }

    /// The contexts' names and widths it was trained with (empty in checkpoints written
    /// before they were recorded: then only the width can be checked).
    pub fn context_layout(&self) -> &[(String, usize)] {
        &self.context_layout
    }

    /// The contexts the policy reads from now on.
    pub fn set_contexts(&mut self, contexts: Vec<f32>) -> Result<(), PolicyEvalError> {
        if contexts.len() != self.context_width {
            return Err(PolicyEvalError::Contexts(format!(
                "{} values given, the policy reads {}",
                contexts.len(),
                self.context_width
            )));
        }
        self.contexts = contexts;
        Ok(())
    }

    /// The action of the last step (clipped), which the next observation carries.
    pub fn last_action(&self) -> [f64; 12] {
        self.last_action
    }
}

/// A trained policy also drives the collectors through this trait (the paper collects its
/// dynamics data with a trained policy).
impl Policy for TrainedPolicy {
    fn reset(&mut self) {
        self.last_action = [0.0; 12];
        self.history.clear();
    }
    fn act(&mut self, world: &mut World, command: &Command) -> [f64; 12] {
        let m = Measured::of(world, self.observation);
        self.act_measured(&m, command)
    }
}

impl TrainedPolicy {
    /// The joint targets for what a robot measured (`Policy::act` on a simulated one).
    pub fn act_measured(&mut self, m: &Measured, command: &Command) -> [f64; 12] {
        self.obs.clear();
        let (kind, last) = (self.observation, &self.last_action);
        observe_measured(kind, m, command, last, &mut self.history, &self.contexts, &mut self.obs);
        let obs = Tensor::from_slice(&self.obs).view([1, -1]);
        let input = tch::no_grad(|| self.actor_input(&obs));
        let mean = tch::no_grad(|| self.actor.forward(&input));
        self.lin_vel_estimate =
            self.lin_vel_columns.map(|cols| cols.map(|(c, scale)| input.double_value(&[0, c]) / scale));
        let a = Vec::<f32>::try_from(mean.flatten(0, -1)).unwrap_or_else(|_| vec![0.0; 12]);
        let home = home_pose();
        let mut q = [0.0; 12];
        for j in 0..12 {
            // The clip of the training environment.
            self.last_action[j] = (a.get(j).copied().unwrap_or(0.0) as f64).clamp(-ACTION_CLIP, ACTION_CLIP);
            q[j] = home[j] + self.scale * self.last_action[j];
        }
        q
    }
}

impl Controller for TrainedPolicy {
    fn action_scale(&self) -> f64 {
        self.scale
    }
    fn prepare(&mut self, _world: &World, _seed: u64) -> Result<(), PolicyEvalError> {
        if self.contexts.len() != self.context_width {
            return Err(PolicyEvalError::NeedsContexts(self.context_width));
        }
        Ok(())
    }
}

/// One evaluation condition: a terrain (of the `eval` set for the paper's conditions), a
/// robot range (and a fixed payload where the sweep sets one), and the commands.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Condition {
    pub name: String,
    pub terrain_set: TerrainSet,
    pub terrain: u32,
    pub robots: PropertySet,
    pub payload_kg: Option<f64>,
    pub commands: CommandSchedule,
    /// A change of the robot in the middle of each trial (issue 15's scenarios).
    pub change: Option<Change>,
    /// A change of ground at a distance: the terrain's stairs begin this far ahead of the
    /// start (flat ground before); the readings "after the change" count from the step
    /// the trunk passes it.
    pub ground_from_m: Option<f64>,
    /// legged_gym's heading commands: each command's heading (rad, world frame) drawn
    /// in this range, the yaw-rate command 0.5 x the heading error clipped to the
    /// commands' yaw-rate range (as the stair training's env).
    pub heading: Option<[f64; 2]>,
    /// A climbing condition: a trial succeeds only by `climb_rule`.
    pub climb: bool,
    /// The joint model every trial's robot gets in place of its drawn one (issue 45's
    /// stiff joints and weak motor); none: the robot's own.
    pub joints: Option<JointModel>,
}

/// Issue 45's stiff joints: the damping and friction loss other Go1 models use, with
/// our armature.
pub const STIFF_JOINTS: JointModel =
    JointModel { damping: 2.0, friction_loss: 0.2, armature: 0.01, motor_strength: 1.0 };
/// Issue 45's weak motor: the nominal joints at 0.8 of the torque.
pub const WEAK_MOTOR: JointModel = JointModel { motor_strength: 0.8, ..NOMINAL_JOINTS };

/// The climbing rule: a trial on a pit of pyramid stairs succeeds when the ground under
/// the trunk reaches the pit's rim (every riser climbed: `steps x rise`) at some step and
/// the robot does not fall before the timeout. Standing at the first riser, or climbing
/// some steps and falling, is not a success. `max_gain` is the highest ground under the
/// trunk over the ground at the start, over the trial.
pub fn climb_rule(max_gain: f64, rim: f64, survived: bool) -> bool {
    survived && max_gain >= rim - 1e-6
}

/// The rim's height over the pit's floor: what a climb must gain (none where the
/// terrain is not a pit of pyramid stairs).
pub fn rim_height(t: &Terrain) -> Option<f64> {
    let steps = dmcm_go1::terrain::layout().ok()?.pyramid_steps;
    (t.spec.kind == TerrainKind::PyramidStairsUp).then_some(steps as f64 * t.spec.level)
}

/// The robot changes at `at_s` seconds into the trial: a payload of `add_payload_kg` is
/// attached and its PD stiffness moves by `add_kp` (the world is rebuilt with them and
/// the state carried over, so the robot walks on without a jump).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Change {
    pub at_s: f64,
    pub add_payload_kg: f64,
    pub add_kp: f64,
}

/// The paper's conditions. Commands are resampled every 10 s (legged_gym's default).
/// On the high stair (and on the payload sweep's stairs, read as a climb too) the paper's
/// stair limits: vx 0.4..0.6, vy 0, yaw rate -0.6..0.6; elsewhere its full ranges.
pub fn paper_conditions() -> Vec<Condition> {
    let climb = CommandSchedule { every_s: 10.0, vx: [0.4, 0.6], vy: [0.0, 0.0], yaw_rate: [-0.6, 0.6] };
    let c = |name: &str, terrain, robots, payload_kg, commands| Condition {
        name: name.into(),
        terrain_set: TerrainSet::Eval,
        terrain,
        robots,
        payload_kg,
        commands,
        change: None,
        ground_from_m: None,
        heading: None,
        climb: false,
        joints: None,
    };
    let mut out = vec![
        c("stairs_0.27", 0, PropertySet::Rl, None, climb),
        c("ood_terrain", 2, PropertySet::Rl, None, CommandSchedule::paper(10.0)),
        c("ood_robot", 0, PropertySet::RlOod, None, climb),
    ];
    for kg in [0.0, 3.0, 6.0, 9.0] {
        out.push(c(&format!("payload_{kg}kg"), 1, PropertySet::Rl, Some(kg), climb));
    }
    out
}

/// The walking check (issue 12): the default robot on flat ground (`rl` terrain 0) and
/// on 4 cm waves of 1 m wavelength (`rl` terrain 6), asked to walk straight ahead at
/// 0.5-1.0 m/s (one speed per 10 s, no sideways or turning command).
pub fn walk_conditions() -> Vec<Condition> {
    let ahead = CommandSchedule { every_s: 10.0, vx: [0.5, 1.0], vy: [0.0, 0.0], yaw_rate: [0.0, 0.0] };
    let c = |name: &str, terrain| Condition {
        name: name.into(),
        terrain_set: TerrainSet::Rl,
        terrain,
        robots: PropertySet::Default,
        payload_kg: None,
        commands: ahead,
        change: None,
        ground_from_m: None,
        heading: None,
        climb: false,
        joints: None,
    };
    vec![c("walk_flat", 0), c("walk_waves_0.04", 6)]
}

/// Issue 15's scenarios: the default robot walks, and a payload of 6 kg is attached at
/// 10 s; on flat ground (`rl` terrain 0) asked to walk ahead at 0.5-1.0 m/s as the
/// walking check, and on the payload sweep's 5 cm stairs (`eval` terrain 1) under its
/// climbing commands; on flat ground its Kp drops by 5 at 10 s (the paper's OOD robots:
/// Kp -5..-4); and a change of ground: flat for 5 m, then the 5 cm stairs.
pub fn online_conditions() -> Vec<Condition> {
    let change = Some(Change { at_s: 10.0, add_payload_kg: 6.0, add_kp: 0.0 });
    let kp_drop = Some(Change { at_s: 10.0, add_payload_kg: 0.0, add_kp: -5.0 });
    let flat = walk_conditions().swap_remove(0);
    let stairs = paper_conditions().into_iter().find(|c| c.name == "payload_0kg");
    let mut out = vec![
        Condition { name: "change_6kg_flat".into(), change, ..flat.clone() },
        Condition { name: "change_kp-5_flat".into(), change: kp_drop, ..flat },
    ];
    out.extend(stairs.clone().map(|c| Condition {
        name: "change_6kg_stairs_0.05".into(),
        robots: PropertySet::Default,
        payload_kg: None,
        change,
        ..c
    }));
    // Straight ahead at the climbing speeds, so that every trial meets the stairs (at
    // about 10 s).
    let ahead = CommandSchedule { every_s: 10.0, vx: [0.4, 0.6], vy: [0.0, 0.0], yaw_rate: [0.0, 0.0] };
    out.extend(stairs.map(|c| Condition {
        name: "change_ground_stairs_0.05_at_5m".into(),
        robots: PropertySet::Default,
        payload_kg: None,
        ground_from_m: Some(5.0),
        commands: ahead,
        ..c
    }));
    out
}

/// The walking check with robots of the paper's RL range (one drawn per trial), for the
/// policies trained on that range: the same ground and commands as `walk_conditions`.
pub fn rl_walk_conditions() -> Vec<Condition> {
    walk_conditions()
        .into_iter()
        .map(|c| Condition { name: format!("rl_{}", c.name), robots: PropertySet::Rl, ..c })
        .collect()
}

/// The paper's table as climbs (issue 41): the same stairs as pits of pyramid stairs
/// (`eval` terrains 3 and 4: 0.27 m and 5 cm risers, 0.31 m treads, eight steps to the
/// rim), success by `climb_rule`. Commands: the paper's stair limits (vx 0.4..0.6, vy 0,
/// yaw rate within +-0.6) with a heading drawn in [-pi, pi] every 10 s, as the stair
/// training's; OOD terrain is the paper's own condition (no climb there).
pub fn climb_conditions() -> Vec<Condition> {
    let pi = std::f64::consts::PI;
    let climb = CommandSchedule { every_s: 10.0, vx: [0.4, 0.6], vy: [0.0, 0.0], yaw_rate: [-0.6, 0.6] };
    let c = |name: &str, terrain, robots, payload_kg| Condition {
        name: name.into(),
        terrain_set: TerrainSet::Eval,
        terrain,
        robots,
        payload_kg,
        commands: climb,
        change: None,
        ground_from_m: None,
        heading: Some([-pi, pi]),
        climb: true,
        joints: None,
    };
    let mut out = vec![c("climb_0.27", 3, PropertySet::Rl, None), c("climb_ood_robot", 3, PropertySet::RlOod, None)];
    for kg in [0.0, 3.0, 6.0, 9.0] {
        out.push(c(&format!("climb_payload_{kg}kg"), 4, PropertySet::Rl, Some(kg)));
    }
    out
}

/// The climbs of every pit of the stair training's `climb` set, easiest first
/// (`climb_pit_0.05` .. `climb_pit_0.27`), as `climb_0.27`: to read the highest stair a
/// policy climbs in most trials.
pub fn climb_ladder_conditions() -> Vec<Condition> {
    let template = climb_conditions().swap_remove(0);
    let pits = dmcm_go1::terrain::terrain_set(TerrainSet::Climb).map(|all| {
        all.iter().filter(|s| s.kind == TerrainKind::PyramidStairsUp).map(|s| (s.id, s.level)).collect::<Vec<_>>()
    });
    pits.unwrap_or_default()
        .into_iter()
        .map(|(id, level)| Condition {
            name: format!("climb_pit_{level}"),
            terrain_set: TerrainSet::Climb,
            terrain: id,
            ..template.clone()
        })
        .collect()
}

/// The pit the joint conditions climb besides the paper's stair: 7 cm, the highest one
/// the climbers trained so far leave in most trials (`trot-s0/ladder-3875.txt`).
pub const JOINTS_PIT: &str = "climb_pit_0.07";

/// Issue 45's joint-model conditions beside the nominal robot's: the walking check's
/// flat ground (the default robot), the 0.27 m climb and the 7 cm pit (RL-range
/// robots), each with the nominal joints, the stiff joints and the weak motor.
pub fn joint_conditions() -> Vec<Condition> {
    let flat = walk_conditions().swap_remove(0);
    let climb = climb_conditions().swap_remove(0);
    let pit = climb_ladder_conditions().into_iter().find(|c| c.name == JOINTS_PIT);
    let mut out = Vec::new();
    for base in [Some(flat), Some(climb), pit].into_iter().flatten() {
        out.push(Condition { name: format!("{}_stiff_joints", base.name), joints: Some(STIFF_JOINTS), ..base.clone() });
        out.push(Condition { name: format!("{}_weak_motor", base.name), joints: Some(WEAK_MOTOR), ..base.clone() });
        out.insert(out.len() - 2, base);
    }
    out
}

/// Every condition of every suite (what a condition's name may pick from).
pub fn every_condition() -> Vec<Condition> {
    let suites_own = ["walk_flat", "climb_0.27", JOINTS_PIT];
    paper_conditions()
        .into_iter()
        .chain(climb_conditions())
        .chain(climb_ladder_conditions())
        .chain(joint_conditions().into_iter().filter(move |c| !suites_own.contains(&c.name.as_str())))
        .chain(walk_conditions())
        .chain(rl_walk_conditions())
        .chain(online_conditions())
        .collect()
}

/// The condition called `name`; an unknown one is refused, listing them.
pub fn condition_named(name: &str) -> Result<Condition, PolicyEvalError> {
    let all = every_condition();
    let names: Vec<String> = all.iter().map(|c| c.name.clone()).collect();
    all.into_iter()
        .find(|c| c.name == name)
        .ok_or_else(|| PolicyEvalError::Bad(format!("no condition `{name}`; the conditions are {}", names.join(", "))))
}

/// What the walking check asks of a policy: this share of trials without a fall and
/// this velocity RMSE or less.
pub const WALK_SUCCESS_SHARE: f64 = 0.95;
pub const WALK_RMSE: f64 = 0.15;

/// One condition's readings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConditionResult {
    pub name: String,
    pub trials: usize,
    /// Trials that never fell; on a climbing condition, trials that climbed by
    /// `climb_rule` (so a standing policy's count is never read as a climb).
    pub successes: usize,
    /// Trials that never fell (on a climbing condition, climbed or not).
    pub no_falls: usize,
    /// A climbing condition's rim height (m) that a success reached.
    pub climb_rim_m: Option<f64>,
    /// Over every control step before a fall, all trials (m/s).
    pub velocity_rmse: f64,
    /// The yaw rate against its command over the same steps (rad/s).
    pub yaw_rate_rmse: f64,
    /// Median over trials of |heading drift| at the end (degrees): the trunk's yaw
    /// against its start's plus the commanded yaw rates integrated.
    pub heading_drift_deg: f64,
    /// Mean over trials of the highest ground under the trunk over the start's (m).
    pub max_ground_gain_m: f64,
    /// Mean over trials of the episode's summed reward (times dt), no termination term.
    pub reward: f64,
    /// Mean share of the episode lived.
    pub lifespan: f64,
    /// Mean path length of the trunk over the ground (m) of the successful trials.
    pub distance_success: Option<f64>,
    /// Mean over trials of the ground height under the trunk at the end (or the fall)
    /// over that at the start (m): whether a stair was climbed, not only survived.
    pub ground_gain_m: f64,
    /// The trunk's mean height over the ground (m), over every control step before a
    /// fall, all trials (the paper's body-height-against-mass-context table).
    pub mean_body_height: f64,
    /// Share of those steps at which a thigh or calf touched anything (legged_gym's
    /// collision, `World::leg_collisions`): a policy that "walks" on its knees shows here.
    pub leg_contact_share: f64,
    /// Under a mid-episode change: the readings of the steps after it.
    pub after_change: Option<AfterChange>,
    /// An online-context controller's counters over these trials.
    pub online: Option<OnlineCounts>,
    /// The trunk's path in the first trials (for viewing; not serialised).
    #[serde(skip)]
    pub trajectories: Vec<Trajectory>,
}

/// The readings after a mid-episode change, over the trials that lived to it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AfterChange {
    /// Trials alive at the change.
    pub reached: usize,
    /// Of those, trials that then fell.
    pub fell_after: usize,
    /// Over every step after the change before a fall (m/s).
    pub velocity_rmse: f64,
    /// The trunk's mean height over the ground over those steps (m).
    pub mean_body_height: f64,
    /// Mean share of the time after the change lived, over the trials that reached it.
    pub lifespan: f64,
}

/// One trial's trunk poses, one per control step from the start: position (m) and
/// orientation as a (w, x, y, z) quaternion, in the world; and the steps of its terrain.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    pub trial: usize,
    pub fell: bool,
    pub poses: Vec<([f64; 3], [f64; 4])>,
    pub blocks: Vec<dmcm_go1::terrain::Block>,
}

/// One trial's readings (`Episode::end`).
pub struct Trial {
    path: Option<Trajectory>,
    lived: u64,
    survived: bool,
    sq_err: f64,
    steps: u64,
    reward: f64,
    distance: f64,
    ground_gain: f64,
    /// The highest ground under the trunk over the start's, over the trial.
    max_ground_gain: f64,
    /// Squared yaw-rate error summed over the counted steps.
    yaw_sq_err: f64,
    /// The trunk's heading at the end against where the commands turned it: its yaw at
    /// the start plus the commanded yaw rates integrated (rad, wrapped).
    heading_drift: f64,
    /// Summed trunk height over the ground at each counted step.
    height: f64,
    /// Counted steps with a thigh or calf touching.
    leg_contact_steps: u64,
    /// The commanded heading so far: the start's yaw plus the yaw-rate commands x dt.
    commanded_yaw: f64,
    /// After the change (if the trial has one and lived to it): steps, squared velocity
    /// error and height summed over them.
    after: Option<(u64, f64, f64)>,
    /// On a climbing condition: the pit's rim height over the start, which a success
    /// reaches (`climb_rule`).
    rim: Option<f64>,
}

impl Trial {
    /// Whether it lasted its episode without a fall.
    pub fn survived(&self) -> bool {
        self.survived
    }
    /// The success counter's rule: no fall, and on a climbing condition a climb.
    pub fn succeeded(&self) -> bool {
        match self.rim {
            Some(rim) => climb_rule(self.max_ground_gain, rim, self.survived),
            None => self.survived,
        }
    }
    /// Control steps lived (before a fall).
    pub fn lived(&self) -> u64 {
        self.lived
    }
    /// Velocity RMSE (m/s) and mean body height (m) over the steps after the change, and
    /// those steps; `None` without a change, or for a trial that fell before it.
    pub fn after_change(&self) -> Option<(f64, f64, u64)> {
        self.after.map(|(n, sq, h)| ((sq / n.max(1) as f64).sqrt(), h / n.max(1) as f64, n))
    }
}

fn trial_seed(seed: u64, i: usize) -> u64 {
    seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

fn trunk_pose(world: &World) -> ([f64; 3], [f64; 4]) {
    let q = world.data.qpos();
    (world.base_position(), [q[3], q[4], q[5], q[6]])
}

fn run_trial(
    cond: &Condition,
    ctl: &mut dyn Controller,
    i: usize,
    steps: u64,
    seed: u64,
    keep_path: bool,
) -> Result<Trial, PolicyEvalError> {
    let mut e = Episode::start(cond, ctl, i, steps, seed, keep_path)?;
    while e.step(ctl)? {}
    Ok(e.end())
}

/// One trial, a control step at a time (the evaluation runs it to the end; the live
/// `online_walker` actor steps it at the control rate): the world of trial `i` of a
/// condition, its commands, the mid-episode change, and the readings.
pub struct Episode {
    world: World,
    plan: dmcm_go1::CommandPlan,
    /// Heading commands: the heading by control step (in each command's `vx`).
    headings: Option<dmcm_go1::CommandPlan>,
    steps: u64,
    k: u64,
    change: Option<(u64, Change)>,
    ground_from_m: Option<f64>,
    scales: RewardScales,
    home: [f64; 12],
    /// The yaw-rate command's clip under heading commands.
    yaw_clip: [f64; 2],
    scale: f64,
    last: [f64; 12],
    feet: FeetAir,
    at: [f64; 3],
    start_ground: f64,
    t: Trial,
}

impl Episode {
    /// Builds trial `i`'s world, prepares `ctl` on it, and resets both.
    pub fn start(
        cond: &Condition,
        ctl: &mut dyn Controller,
        i: usize,
        steps: u64,
        seed: u64,
        keep_path: bool,
    ) -> Result<Episode, PolicyEvalError> {
        let s = trial_seed(seed, i);
        let mut terrain =
            Terrain::generate(cond.terrain_set, cond.terrain, s).map_err(|e| PolicyEvalError::World(e.to_string()))?;
        if let Some(at) = cond.ground_from_m {
            terrain =
                terrain.with_features_from(at).map_err(|e| PolicyEvalError::Bad(format!("{}: {e}", cond.name)))?;
        }
        let (_, mut props) = cond.robots.sample(i as u32, seed);
        if let Some(kg) = cond.payload_kg {
            props.payload_kg = kg;
        }
        if let Some(j) = cond.joints {
            props.joints = j;
        }
        let mut world = World::new(terrain, props).map_err(|e| PolicyEvalError::World(e.to_string()))?;
        // Its own stream: what a controller draws does not move the trial's commands.
        ctl.prepare(&world, s ^ 0xC0_47E7)?;
        world.reset().map_err(|e| PolicyEvalError::World(e.to_string()))?;
        let plan = cond.commands.plan(steps, s);
        // The headings of each command period, from a stream of their own.
        let headings = cond.heading.map(|range| {
            CommandSchedule { vx: range, vy: [0.0, 0.0], yaw_rate: [0.0, 0.0], ..cond.commands }.plan(steps, s ^ 0x4EAD)
        });
        ctl.reset();
        let mut t = Trial {
            path: keep_path.then(|| Trajectory {
                trial: i,
                fell: false,
                poses: vec![trunk_pose(&world)],
                blocks: world.terrain.blocks.clone(),
            }),
            lived: 0,
            survived: true,
            sq_err: 0.0,
            steps: 0,
            reward: 0.0,
            distance: 0.0,
            ground_gain: 0.0,
            max_ground_gain: 0.0,
            yaw_sq_err: 0.0,
            heading_drift: 0.0,
            height: 0.0,
            leg_contact_steps: 0,
            commanded_yaw: world.yaw(),
            after: None,
            rim: None,
        };
        t.rim = match (cond.climb, rim_height(&world.terrain)) {
            (false, _) => None,
            (true, Some(r)) => Some(r),
            (true, None) => {
                return Err(PolicyEvalError::Bad(format!(
                    "{}: a climbing condition needs a pit of pyramid stairs, not {}",
                    cond.name,
                    world.terrain.spec.label()
                )))
            }
        };
        Ok(Episode {
            start_ground: ground_under(&world),
            at: world.base_position(),
            world,
            plan,
            headings,
            steps,
            k: 0,
            change: cond.change.map(|c| ((c.at_s / CONTROL_DT).round() as u64, c)),
            ground_from_m: cond.ground_from_m,
            // legged_gym's scales: the same reward for every policy evaluated.
            scales: RewardScales::default(),
            home: home_pose(),
            yaw_clip: cond.commands.yaw_rate,
            scale: ctl.action_scale(),
            last: [0.0; 12],
            feet: FeetAir::default(),
            t,
        })
    }

    /// The world as it is now.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The world, to read what needs the model's kinematics (`World::feet`).
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Control steps taken.
    pub fn steps_taken(&self) -> u64 {
        self.k
    }

    /// Whether the robot has fallen (the episode is then over).
    pub fn fell(&self) -> bool {
        !self.t.survived
    }

    /// One control step with `ctl`; false once the episode is over (its length, or a fall).
    pub fn step(&mut self, ctl: &mut dyn Controller) -> Result<bool, PolicyEvalError> {
        if self.k >= self.steps || !self.t.survived {
            return Ok(false);
        }
        let k = self.k;
        if let Some((at, c)) = self.change {
            if k == at {
                self.world = changed_world(&self.world, &c)?;
                self.t.after = Some((0, 0.0, 0.0));
            }
        }
        let mut cmd = self.plan.at(k);
        if let Some(h) = &self.headings {
            cmd.yaw_rate = heading_yaw_rate(h.at(k).vx, self.world.yaw(), self.yaw_clip);
        }
        let q = ctl.act(&mut self.world, &cmd);
        let mut a = [0.0; 12];
        for j in 0..12 {
            a[j] = (q[j] - self.home[j]) / self.scale;
        }
        let (r, fell) = step_world(&self.scales, &mut self.world, &q, &cmd, &a, &self.last, &mut self.feet);
        self.last = a;
        self.k += 1;
        let t = &mut self.t;
        if let Some(p) = &mut t.path {
            p.poses.push(trunk_pose(&self.world));
        }
        let now = self.world.base_position();
        if self.ground_from_m.is_some_and(|at| now[0] >= at) && t.after.is_none() {
            t.after = Some((0, 0.0, 0.0));
        }
        t.distance += ((now[0] - self.at[0]).powi(2) + (now[1] - self.at[1]).powi(2)).sqrt();
        t.max_ground_gain = t.max_ground_gain.max(ground_under(&self.world) - self.start_ground);
        t.commanded_yaw += cmd.yaw_rate * CONTROL_DT;
        self.at = now;
        if fell {
            t.survived = false;
            return Ok(false);
        }
        t.lived = k + 1;
        t.reward += r.without_termination;
        t.sq_err += r.velocity_sq_err;
        t.yaw_sq_err += (self.world.state().ang_vel[2] - cmd.yaw_rate).powi(2);
        t.height += self.world.clearance();
        t.leg_contact_steps += u64::from(self.world.leg_collisions() > 0);
        t.steps += 1;
        if let Some((n, sq, h)) = &mut t.after {
            *n += 1;
            *sq += r.velocity_sq_err;
            *h += self.world.clearance();
        }
        Ok(self.k < self.steps)
    }

    /// The trial's readings.
    pub fn end(mut self) -> Trial {
        self.t.ground_gain = ground_under(&self.world) - self.start_ground;
        let pi = std::f64::consts::PI;
        self.t.heading_drift = (self.world.yaw() - self.t.commanded_yaw + pi).rem_euclid(2.0 * pi) - pi;
        if let Some(p) = &mut self.t.path {
            p.fell = !self.t.survived;
        }
        self.t
    }
}

fn ground_under(w: &World) -> f64 {
    let [x, y, _] = w.base_position();
    w.terrain.height_at(x, y)
}

/// `world` with the change's robot, in the same state (pose, velocities, the PD
/// controller's delayed targets).
pub fn changed_world(world: &World, c: &Change) -> Result<World, PolicyEvalError> {
    let bad = |e: &dyn std::fmt::Display| PolicyEvalError::World(e.to_string());
    let props = dmcm_go1::RobotProperties {
        payload_kg: world.props.payload_kg + c.add_payload_kg,
        kp: world.props.kp + c.add_kp,
        ..world.props
    };
    let saved = world.save_state();
    let mut next = World::new(world.terrain.clone(), props).map_err(|e| bad(&e))?;
    next.restore_state(&saved).map_err(|e| bad(&e))?;
    Ok(next)
}

/// The readings after the change (at step `at`; a change of ground comes at each
/// trial's own step: `at` = `steps`, and no lifespan after it is read), over the trials
/// that lived to it.
fn after_change(all: &[Trial], steps: u64, at: u64) -> AfterChange {
    let reached: Vec<(&Trial, (u64, f64, f64))> = all.iter().filter_map(|t| t.after.map(|a| (t, a))).collect();
    let (n, sq, h) = reached.iter().fold((0u64, 0.0, 0.0), |(n, s, h), (_, a)| (n + a.0, s + a.1, h + a.2));
    let left = (steps - at).max(1) as f64;
    let lifespan = if at < steps {
        reached.iter().map(|(_, a)| a.0 as f64 / left).sum::<f64>() / reached.len().max(1) as f64
    } else {
        f64::NAN
    };
    AfterChange {
        reached: reached.len(),
        fell_after: reached.iter().filter(|(t, _)| !t.survived).count(),
        velocity_rmse: (sq / n.max(1) as f64).sqrt(),
        mean_body_height: h / n.max(1) as f64,
        lifespan,
    }
}

/// Runs `trials` trials of `cond`, each `episode_s` long, over `threads` threads; each
/// thread builds its own controller with `make`. Trial `i` is the same world, robot and
/// commands for every controller (from `seed`). The trunk's path is kept for the first
/// `keep` trials.
pub fn evaluate(
    cond: &Condition,
    make: &MakeController,
    trials: usize,
    episode_s: f64,
    threads: usize,
    seed: u64,
    keep: usize,
) -> Result<ConditionResult, PolicyEvalError> {
    if trials == 0 || episode_s.is_nan() || episode_s <= 0.0 {
        return Err(PolicyEvalError::Bad(format!("trials ({trials}) and episode_s ({episode_s}) must be positive")));
    }
    let steps = (episode_s / CONTROL_DT).round().max(1.0) as u64;
    let threads = threads.clamp(1, trials);
    let per = trials.div_ceil(threads);
    type Thread = (Vec<Trial>, Option<OnlineCounts>);
    let results: Vec<Result<Thread, PolicyEvalError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|w| {
                scope.spawn(move || -> Result<Thread, PolicyEvalError> {
                    let mut ctl = make()?;
                    let trials = (w * per..((w + 1) * per).min(trials))
                        .map(|i| run_trial(cond, ctl.as_mut(), i, steps, seed, i < keep))
                        .collect::<Result<Vec<_>, _>>()?;
                    Ok((trials, ctl.online_counts()))
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
    });
    let mut all = Vec::with_capacity(trials);
    let mut online: Option<OnlineCounts> = None;
    for r in results {
        let (trials, counts) = r?;
        all.extend(trials);
        if let Some(c) = counts {
            *online.get_or_insert_with(OnlineCounts::default) += c;
        }
    }
    let trajectories = all.iter_mut().filter_map(|t| t.path.take()).collect();
    let n = all.len() as f64;
    let won: Vec<&Trial> = all.iter().filter(|t| t.succeeded()).collect();
    let (sq, cnt) = all.iter().fold((0.0, 0u64), |(s, c), t| (s + t.sq_err, c + t.steps));
    let yaw_sq: f64 = all.iter().map(|t| t.yaw_sq_err).sum();
    let mut drift: Vec<f64> = all.iter().map(|t| t.heading_drift.abs().to_degrees()).collect();
    drift.sort_by(f64::total_cmp);
    Ok(ConditionResult {
        name: cond.name.clone(),
        trials: all.len(),
        successes: won.len(),
        no_falls: all.iter().filter(|t| t.survived).count(),
        climb_rim_m: all.first().and_then(|t| t.rim),
        velocity_rmse: (sq / cnt.max(1) as f64).sqrt(),
        yaw_rate_rmse: (yaw_sq / cnt.max(1) as f64).sqrt(),
        heading_drift_deg: drift[drift.len() / 2],
        max_ground_gain_m: all.iter().map(|t| t.max_ground_gain).sum::<f64>() / n,
        reward: all.iter().map(|t| t.reward).sum::<f64>() / n,
        lifespan: all.iter().map(|t| t.lived as f64 / steps as f64).sum::<f64>() / n,
        distance_success: (!won.is_empty()).then(|| won.iter().map(|t| t.distance).sum::<f64>() / won.len() as f64),
        ground_gain_m: all.iter().map(|t| t.ground_gain).sum::<f64>() / n,
        mean_body_height: all.iter().map(|t| t.height).sum::<f64>() / cnt.max(1) as f64,
        leg_contact_share: all.iter().map(|t| t.leg_contact_steps).sum::<u64>() as f64 / cnt.max(1) as f64,
        after_change: cond
            .change
            .as_ref()
            .map(|c| after_change(&all, steps, ((c.at_s / CONTROL_DT).round() as u64).min(steps)))
            .or_else(|| cond.ground_from_m.map(|_| after_change(&all, steps, steps))),
        online,
        trajectories,
    })
}
