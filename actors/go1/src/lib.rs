//! The Go1 world in MuJoCo: our MJCF (`data/go1/go1.xml`), the terrain sets, robot
//! properties, the PD controller, the naive walking policy and rollouts that turn into
//! factor-labelled tasks.

pub mod commands;
pub mod kinematics;
pub mod labels;
pub mod pd;
pub mod policy;
pub mod properties;
pub mod rollout;
pub mod scene;
pub mod spawn;
pub mod terrain;
pub mod world;

pub use commands::{heading_yaw_rate, CommandPlan, CommandSchedule};
pub use labels::{default_property_set, default_terrain_set, labels};
pub use policy::{Command, NaiveTrot, Policy, TrotParams};
pub use properties::{FixedRobot, FixedRobotError, JointModel, PropertySet, RobotProperties};
pub use spawn::{Spawn, Spawner, StartPose};
pub use terrain::{Terrain, TerrainKind, TerrainSet, TerrainSpec};
pub use world::{compile, Model, State, World, WorldError, WorldState};
