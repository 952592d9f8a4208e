//! One simulated Go1 on one terrain with one robot's properties: MuJoCo physics at the
//! model's timestep, the PD controller at every physics step, control at 50 Hz.

use super::kinematics::HOME_LEG;
use super::pd::Pd;
use super::properties::RobotProperties;
use super::scene::{scene_xml, scene_xml_parts, SceneError, HOME_HEIGHT};
use super::spawn::StartPose;
use super::terrain::Terrain;
use mujoco_rs::prelude::{MjData, MjModel};
use mujoco_rs::wrappers::mj_model::MjtObjBase;
use std::sync::{Arc, Mutex};

/// Control period (s): 50 Hz.
pub const CONTROL_DT: f64 = 0.02;
/// State size: q 12, qdot 12, projected gravity 3, base linear and angular velocity 3 + 3.
pub const STATE_DIM: usize = 33;

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("MuJoCo could not compile the scene: {0}")]
    Compile(String),
    #[error("the model's timestep {0} s does not divide the 0.02 s control period")]
    Timestep(f64),
    #[error("the scene has no home keyframe")]
    Keyframe,
    #[error("saved world state: {0}")]
    State(String),
    #[error("the scene has no foot site {0:?}")]
    NoFoot(&'static str),
    #[error("the scene has no {0} named {1:?}")]
    Missing(&'static str, String),
}

/// The 12 leg hinges of `data/go1/go1.xml` in the order of every joint array here (`q`,
/// `qd`, joint targets, actions): legs FR, FL, RR, RL, each hip, thigh, calf. A model
/// whose hinges are named otherwise is refused (`hinge_ranges`).
pub const JOINT_NAMES: [&str; 12] = [
    "FR_hip_joint",
    "FR_thigh_joint",
    "FR_calf_joint",
    "FL_hip_joint",
    "FL_thigh_joint",
    "FL_calf_joint",
    "RR_hip_joint",
    "RR_thigh_joint",
    "RR_calf_joint",
    "RL_hip_joint",
    "RL_thigh_joint",
    "RL_calf_joint",
];

/// The foot sites of `data/go1/go1.xml` (the centres of the foot spheres), in leg order.
const FOOT_SITES: [&str; 4] = ["FR", "FL", "RR", "RL"];
/// The bodies whose contacts legged_gym's collision term penalises (`penalize_contacts_on
/// = ["thigh", "calf"]`); the foot sphere on each calf is left out.
const LEG_BODIES: [&str; 8] =
    ["FR_thigh", "FR_calf", "FL_thigh", "FL_calf", "RR_thigh", "RR_calf", "RL_thigh", "RL_calf"];
const FOOT_GEOMS: [&str; 4] = ["FR_foot", "FL_foot", "RR_foot", "RL_foot"];
/// A contact force above this norm (N) counts as a collision, as in legged_gym.
const COLLISION_FORCE: f64 = 0.1;
/// The foot spheres' radius (m).
const FOOT_RADIUS: f64 = 0.023;
/// A foot this close to the ground (m, sphere bottom to ground) counts as in contact.
pub const CONTACT_HEIGHT: f64 = 0.005;

/// Which of these foot heights (`World::foot_heights`) touch the ground.
pub fn contacts(heights: [f64; 4]) -> [bool; 4] {
    heights.map(|h| h < CONTACT_HEIGHT)
}

/// MuJoCo's XML compiler is not safe to run on two threads at once: worlds built side by
/// side on PPO threads failed with "unknown error in attribute 'elevation'" on the
/// heightfield. One compile at a time in the process; stepping stays parallel.
static COMPILE: Mutex<()> = Mutex::new(());

/// A compiled scene, shared by the worlds built on it.
pub type Model = Arc<MjModel>;

/// The MuJoCo model of `terrain` with `props`' robot. A heightfield's elevation is set in
/// the compiled model rather than parsed from the XML: MuJoCo's parser fails a long
/// `elevation` with "unknown error in attribute" when errno is set during the parse (it
/// did in `dmcm run`, on 512 worlds over the climb set, and not in a bare program), and
/// skipping the parse of 32,000 numbers is faster too. The values are the same (test
/// `the_elevation_set_after_compiling_is_the_one_the_xml_would_carry`).
pub fn compile(terrain: &Terrain, props: &RobotProperties) -> Result<Model, WorldError> {
    let xml = scene_xml_parts(terrain, props, false)?;
    let _one = COMPILE.lock().unwrap_or_else(|e| e.into_inner());
    let mut model = MjModel::from_xml_string(&xml).map_err(|e| WorldError::Compile(e.to_string()))?;
    if let Some(elevation) = terrain.hfield_elevation() {
        let data = model.hfield_data_mut();
        if data.len() != elevation.len() {
            return Err(WorldError::Compile(format!(
                "the heightfield holds {} values, the terrain has {}",
                data.len(),
                elevation.len()
            )));
        }
        data.copy_from_slice(&elevation);
    }
    Ok(Arc::new(model))
}

/// `compile` with the elevation parsed from the XML, as before (for the test that the
/// two agree).
pub fn compile_from_full_xml(terrain: &Terrain, props: &RobotProperties) -> Result<Model, WorldError> {
    let xml = scene_xml(terrain, props)?;
    let _one = COMPILE.lock().unwrap_or_else(|e| e.into_inner());
    Ok(Arc::new(MjModel::from_xml_string(&xml).map_err(|e| WorldError::Compile(e.to_string()))?))
}

/// What the robot senses, in the trunk frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    pub q: [f64; 12],
    pub qd: [f64; 12],
    /// Unit gravity direction in the trunk frame ((0, 0, -1) when level).
    pub gravity: [f64; 3],
    pub lin_vel: [f64; 3],
    pub ang_vel: [f64; 3],
}

impl State {
    /// The 33 numbers of a sample, in the paper's order.
    pub fn write(&self, out: &mut Vec<f32>) {
        for v in self.q.iter().chain(&self.qd).chain(&self.gravity).chain(&self.lin_vel).chain(&self.ang_vel) {
            out.push(*v as f32);
        }
    }
}

/// Rotates world vector `v` into the frame of unit quaternion `q` (w, x, y, z).
pub fn to_body(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    // R^T v, R from the quaternion.
    let r = [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ];
    [0, 1, 2].map(|c| r[0][c] * v[0] + r[1][c] * v[1] + r[2][c] * v[2])
}

/// Everything a world's next steps depend on beyond its model: MuJoCo's integration
/// state (positions, velocities, controls, the solver's warm start, time) and the PD
/// controller's delay line. Restored into a world of the same cell, it steps on exactly
/// as the saved one would have.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WorldState {
    pub mujoco: Vec<f64>,
    pub pending: Vec<[f64; 12]>,
}

const SAVED: u32 = mujoco_rs::wrappers::mj_data::MjtState::mjSTATE_INTEGRATION as u32;

pub struct World {
    pub data: MjData<Arc<MjModel>>,
    pub pd: Pd,
    pub terrain: Terrain,
    pub props: RobotProperties,
    substeps: usize,
    feet: [usize; 4],
    /// For each geom, the index in `LEG_BODIES` of its body, when a contact on it is a
    /// collision.
    leg_of_geom: Vec<Option<usize>>,
    /// The 12 joints' ranges (rad), leg order.
    joint_ranges: [[f64; 2]; 12],
}

impl World {
    pub fn new(terrain: Terrain, props: RobotProperties) -> Result<World, WorldError> {
        let model = compile(&terrain, &props)?;
        World::from_model(model, terrain, props)
    }

    /// A world on a model compiled before by `compile(&terrain, &props)` (worlds of one
    /// cell share it: a new episode on a cell seen before compiles nothing).
    pub fn from_model(model: Model, terrain: Terrain, props: RobotProperties) -> Result<World, WorldError> {
        let dt = model.opt().timestep;
        let substeps = (CONTROL_DT / dt).round() as usize;
        if substeps == 0 || ((substeps as f64) * dt - CONTROL_DT).abs() > 1e-9 {
            return Err(WorldError::Timestep(dt));
        }
        let delay_steps = (props.action_delay_s / dt).round() as usize;
        let mut pd = Pd::new(props.kp, props.kd, props.torque_limit, delay_steps, home_pose());
        pd.strength = props.joints.motor_strength;
        let mut feet = [0; 4];
        for (f, name) in feet.iter_mut().zip(FOOT_SITES) {
            *f = model.name_to_id(MjtObjBase::mjOBJ_SITE, name).ok_or(WorldError::NoFoot(name))?;
        }
        let (leg_of_geom, joint_ranges) = (collision_geoms(&model)?, hinge_ranges(&model)?);
        let mut w = World { data: MjData::new(model), pd, terrain, props, substeps, feet, leg_of_geom, joint_ranges };
        w.reset()?;
        Ok(w)
    }

    /// Back to the home keyframe at the start of the course, targets at the home pose.
    pub fn reset(&mut self) -> Result<(), WorldError> {
        self.reset_to(StartPose::default())
    }

    /// The home keyframe moved to `pose`: the trunk at its home height over the highest
    /// ground under its feet (so no foot starts inside a step), turned to the heading.
    pub fn reset_to(&mut self, pose: StartPose) -> Result<(), WorldError> {
        self.data.reset_keyframe(0).map_err(|_| WorldError::Keyframe)?;
        let (c, s) = (pose.yaw.cos(), pose.yaw.sin());
        let ground = FOOTPRINT
            .iter()
            .map(|&[bx, by]| self.terrain.height_at(pose.x + c * bx - s * by, pose.y + s * bx + c * by))
            .fold(f64::NEG_INFINITY, f64::max);
        let qp = self.data.qpos_mut();
        qp[0] = pose.x;
        qp[1] = pose.y;
        qp[2] = HOME_HEIGHT + ground + 0.02;
        let half = 0.5 * pose.yaw;
        qp[3..7].copy_from_slice(&[half.cos(), 0.0, 0.0, half.sin()]);
        self.pd.reset(home_pose());
        self.data.forward();
        Ok(())
    }

    pub fn save_state(&self) -> WorldState {
        WorldState { mujoco: self.data.state(SAVED).into_vec(), pending: self.pd.pending() }
    }

    pub fn restore_state(&mut self, s: &WorldState) -> Result<(), WorldError> {
        let size = self.data.model().state_size(SAVED);
        if s.mujoco.len() != size {
            return Err(WorldError::State(format!("{} MuJoCo state values for a model of {size}", s.mujoco.len())));
        }
        self.data.set_state(&s.mujoco, SAVED).map_err(|e| WorldError::State(e.to_string()))?;
        self.pd.set_pending(&s.pending).map_err(|n| {
            WorldError::State(format!("{n} delayed targets for a delay of {} steps", self.pd.delay_steps()))
        })?;
        Ok(())
    }

    pub fn physics_dt(&self) -> f64 {
        self.data.model().opt().timestep
    }

    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// One control step: `q_des` goes to the PD controller (through its delay), which
    /// sets the joint torques at each of the physics steps.
    pub fn step(&mut self, q_des: &[f64; 12]) {
        for _ in 0..self.substeps {
            self.physics_step(q_des);
        }
    }

    fn physics_step(&mut self, q_des: &[f64; 12]) {
        let (q, qd) = self.joints();
        let tau = self.pd.torque(q_des, &q, &qd);
        self.data.ctrl_mut().copy_from_slice(&tau);
        self.data.step();
    }

    fn joints(&self) -> ([f64; 12], [f64; 12]) {
        let (mut q, mut qd) = ([0.0; 12], [0.0; 12]);
        q.copy_from_slice(&self.data.qpos()[7..19]);
        qd.copy_from_slice(&self.data.qvel()[6..18]);
        (q, qd)
    }

    pub fn state(&self) -> State {
        let (q, qd) = self.joints();
        let qp = self.data.qpos();
        let qv = self.data.qvel();
        let quat = [qp[3], qp[4], qp[5], qp[6]];
        State {
            q,
            qd,
            gravity: to_body(quat, [0.0, 0.0, -1.0]),
            // The free joint's linear velocity is in the world frame, its angular one in the body's.
            lin_vel: to_body(quat, [qv[0], qv[1], qv[2]]),
            ang_vel: [qv[3], qv[4], qv[5]],
        }
    }

    /// Trunk position in the world.
    pub fn base_position(&self) -> [f64; 3] {
        let qp = self.data.qpos();
        [qp[0], qp[1], qp[2]]
    }

    /// The trunk's heading: its yaw about the world's vertical (rad).
    pub fn yaw(&self) -> f64 {
        let qp = self.data.qpos();
        let (w, x, y, z) = (qp[3], qp[4], qp[5], qp[6]);
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }

    /// Trunk height over the ground under it.
    pub fn clearance(&self) -> f64 {
        let [x, y, z] = self.base_position();
        z - self.terrain.height_at(x, y)
    }

    /// Each foot's height over the ground under it (m, the sphere's bottom), leg order
    /// FR, FL, RR, RL: the paper's foot heights. The sites' positions are computed here
    /// from the state as it is: mj_step leaves them at the state before its integration,
    /// and a restored world has none; only the readers of the feet pay for it.
    pub fn foot_heights(&mut self) -> [f64; 4] {
        self.data.kinematics();
        let xpos = self.data.site_xpos();
        self.feet.map(|i| {
            let [x, y, z] = xpos[i];
            z - FOOT_RADIUS - self.terrain.height_at(x, y)
        })
    }

    /// `foot_heights` and the feet's horizontal positions (m, world frame), from one
    /// computation of the sites.
    pub fn feet(&mut self) -> ([f64; 4], [[f64; 2]; 4]) {
        let h = self.foot_heights();
        let xpos = self.data.site_xpos();
        (h, self.feet.map(|i| [xpos[i][0], xpos[i][1]]))
    }

    /// Which feet touch the ground (within `CONTACT_HEIGHT`).
    pub fn foot_contacts(&mut self) -> [bool; 4] {
        contacts(self.foot_heights())
    }

    /// How many of the thighs and calves (feet left out) touch anything with more than
    /// 0.1 N, from the contacts of the last physics step: legged_gym's collision count.
    pub fn leg_collisions(&self) -> usize {
        self.leg_collision_bodies().iter().filter(|&&h| h).count()
    }

    /// Which leg bodies collide, in the order FR thigh, FR calf, FL thigh, ... RL calf.
    pub fn leg_collision_bodies(&self) -> [bool; 8] {
        let mut hit = [false; 8];
        for (i, c) in self.data.contact().iter().enumerate() {
            let legs = c.geom.map(|g| usize::try_from(g).ok().and_then(|g| self.leg_of_geom.get(g).copied().flatten()));
            if legs.iter().all(Option::is_none) {
                continue;
            }
            let f = self.data.contact_force(i);
            if (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt() > COLLISION_FORCE {
                for leg in legs.into_iter().flatten() {
                    hit[leg] = true;
                }
            }
        }
        hit
    }

    /// The 12 joints' ranges (rad) of the model, leg order.
    pub fn joint_ranges(&self) -> &[[f64; 2]; 12] {
        &self.joint_ranges
    }

    /// Fallen: tilted past 60 degrees, or the trunk within 12 cm of the ground.
    pub fn fallen(&self) -> bool {
        let qp = self.data.qpos();
        to_body([qp[3], qp[4], qp[5], qp[6]], [0.0, 0.0, -1.0])[2] > -0.5 || self.clearance() < 0.12
    }
}

/// For each geom of `model`, the index in `LEG_BODIES` of its body when a contact on it
/// is a collision (thighs and calves, feet left out).
fn collision_geoms(model: &MjModel) -> Result<Vec<Option<usize>>, WorldError> {
    let id = |kind, what: &'static str, name: &str| {
        model.name_to_id(kind, name).ok_or_else(|| WorldError::Missing(what, name.to_string()))
    };
    let bodies = LEG_BODIES.iter().map(|b| id(MjtObjBase::mjOBJ_BODY, "body", b)).collect::<Result<Vec<_>, _>>()?;
    let feet = FOOT_GEOMS.iter().map(|f| id(MjtObjBase::mjOBJ_GEOM, "geom", f)).collect::<Result<Vec<_>, _>>()?;
    Ok(model
        .geom_bodyid()
        .iter()
        .enumerate()
        .map(|(g, &b)| {
            let body = usize::try_from(b).ok()?;
            (!feet.contains(&g)).then(|| bodies.iter().position(|&l| l == body)).flatten()
        })
        .collect())
}

/// The ranges of the 12 leg hinges: joint 0 is the trunk's free joint, the hinges follow
/// in `JOINT_NAMES`' order (checked by name).
fn hinge_ranges(model: &MjModel) -> Result<[[f64; 2]; 12], WorldError> {
    for (i, name) in JOINT_NAMES.iter().enumerate() {
        if model.name_to_id(MjtObjBase::mjOBJ_JOINT, name) != Some(i + 1) {
            return Err(WorldError::Missing("joint", format!("{name} as hinge {i}")));
        }
    }
    let hinges =
        model.jnt_range().get(1..13).ok_or_else(|| WorldError::Missing("joint", "the 12 leg hinges".into()))?;
    let mut ranges = [[0.0; 2]; 12];
    ranges.copy_from_slice(hinges);
    Ok(ranges)
}

/// Points under the trunk (trunk frame, m) whose ground a start clears: the feet of the
/// home pose, the trunk's corners and its centre.
const FOOTPRINT: [[f64; 2]; 9] = [
    [0.0, 0.0],
    [0.19, 0.13],
    [0.19, -0.13],
    [-0.19, 0.13],
    [-0.19, -0.13],
    [0.3, 0.1],
    [0.3, -0.1],
    [-0.3, 0.1],
    [-0.3, -0.1],
];

/// The home pose of all four legs.
pub fn home_pose() -> [f64; 12] {
    let mut q = [0.0; 12];
    for leg in 0..4 {
        q[3 * leg..3 * leg + 3].copy_from_slice(&HOME_LEG);
    }
    q
}
