//! `dmcm go1 adapt --offline N --robot-from TOPOLOGY`: the contexts adapted on a robot's
//! log, read against offline readings of the same robot. The robot is the one the bridge
//! topology simulates (its `mujoco_robot`'s ground and robot, with the gains its
//! `go1_controller` sends). An offline reading walks that robot in simulation and adapts
//! the contexts on its own samples, walked one of two ways (`--offline-walker`):
//! - `trot`: as `dmcm go1 eval` reads a task's own samples: the naive trot that collected
//!   the model's data walks 40 s of the paper's commands, and 700 of its points adapt;
//! - `policy`: as the log was made: the controller's policy walks the robot's command,
//!   and as many points adapt as on the log.
//!
//! The spread of the readings is the yardstick: a log's context lies within it when it
//! is no farther from their mean than the farthest of them is from the mean of the
//! others. The nominal Go1's readings, walked the same way on the same ground, say how
//! far another robot lies on the same scale.

use crate::file::Topology;
use crate::registry::ActorKind;
use anyhow::{bail, Context, Result};
use dmcm_actors::go1::{CommandSchedule, FixedRobot, RobotProperties, Terrain, World};
use dmcm_actors::meta::online::split_contexts;
use dmcm_actors::ppo::{ContextAdapter, ContextData, TrainedPolicy};
use dmcm_common::schema::ModelCheckpoint;
use serde::Serialize;
use std::path::Path;

/// One context of the log, against the offline readings.
#[derive(Debug, Serialize)]
pub struct ContextSpread {
    pub name: String,
    /// The mean of the robot's offline readings.
    pub offline_mean: Vec<f32>,
    /// Each offline reading's distance to the mean of the others.
    pub offline_distances: Vec<f64>,
    /// The log's context's distance to the mean of all offline readings.
    pub log_distance: f64,
    /// Offline readings at least as far from the others' mean as the log's context is.
    pub offline_as_far: usize,
    /// The log's context lies within the spread (no farther than the farthest reading).
    pub within: bool,
    /// The nominal Go1's offline mean on the same ground, its distance to this robot's.
    pub nominal_distance: f64,
}

/// Who walks the offline readings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum OfflineWalker {
    /// The naive trot under the paper's commands, 40 s and 700 points (`dmcm go1 eval`).
    Trot,
    /// The controller's policy under the robot's command, the log's length and points.
    Policy,
}

/// The log's contexts against offline readings of the robot of `robot_from`.
#[derive(Debug, Serialize)]
pub struct OfflineCheck {
    pub robot_from: String,
    pub robot: RobotProperties,
    pub walker: OfflineWalker,
    pub readings: usize,
    /// Control steps walked and points adapted on per reading.
    pub steps: u64,
    pub points: usize,
    pub contexts: Vec<ContextSpread>,
}

/// What a bridge topology simulates: the robot's ground and properties (with the
/// controller's gains), its command, and the controller's policy.
pub struct BridgeRobot {
    pub terrain: Terrain,
    pub props: RobotProperties,
    pub command: [f64; 3],
    pub policy: std::path::PathBuf,
}

/// The robot a bridge topology simulates: the robot the log at hand came from.
pub fn bridge_robot(topology: &Path) -> Result<BridgeRobot> {
    let t = Topology::load(topology)?;
    let find = |want: &'static str| t.actors.iter().find(|a| a.kind.name() == want);
    let (Some(robot), Some(controller)) = (find("mujoco_robot"), find("go1_controller")) else {
        bail!("--robot-from {}: needs a mujoco_robot and a go1_controller actor", topology.display());
    };
    let (ActorKind::MujocoRobot(r), ActorKind::Go1Controller(c)) = (&robot.kind, &controller.kind) else {
        bail!("--robot-from {}: the actors are not of their kinds", topology.display());
    };
    let props = r.robot.as_ref().map(FixedRobot::properties).transpose()?.unwrap_or_default();
    // The simulated robot tracks the gains the controller sends, whatever its own.
    let props = RobotProperties { kp: c.kp, kd: c.kd, ..props };
    let terrain = Terrain::generate(r.terrain_set, r.terrain, r.seed)
        .with_context(|| format!("--robot-from {}: the robot's terrain", topology.display()))?;
    Ok(BridgeRobot { terrain, props, command: r.command, policy: c.policy.clone() })
}

/// Euclidean distance between two contexts.
pub fn distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(p, q)| ((p - q) as f64).powi(2)).sum::<f64>().sqrt()
}

fn mean<'a>(rows: impl Iterator<Item = &'a Vec<f32>>, dim: usize) -> Vec<f32> {
    let (mut sum, mut n) = (vec![0.0f64; dim], 0usize);
    for r in rows {
        sum.iter_mut().zip(r).for_each(|(s, v)| *s += *v as f64);
        n += 1;
    }
    sum.into_iter().map(|s| (s / n.max(1) as f64) as f32).collect()
}

/// `readings` offline readings of each robot (seeds `seed..seed + readings`), split
/// into contexts.
fn readings(
    adapter: &mut ContextAdapter,
    world: &World,
    readings: usize,
    seed: u64,
    dims: &[usize],
) -> Result<Vec<Vec<Vec<f32>>>> {
    (0..readings as u64).map(|i| Ok(split_contexts(&adapter.contexts(world, seed + i)?, dims))).collect()
}

/// The adapter that makes the offline readings: walked by `walker`, over as many points
/// as `log_points` where it walks as the log was made.
fn adapter(
    ck: &ModelCheckpoint,
    bridge: &BridgeRobot,
    walker: OfflineWalker,
    log_points: usize,
) -> Result<ContextAdapter> {
    Ok(match walker {
        OfflineWalker::Trot => ContextAdapter::from_checkpoint(ck, ContextData::default())?,
        OfflineWalker::Policy => {
            let p = ModelCheckpoint::read(&bridge.policy)
                .with_context(|| format!("the controller's policy {}", bridge.policy.display()))?;
            let [vx, vy, yaw] = bridge.command;
            let commands = CommandSchedule { every_s: 0.0, vx: [vx, vx], vy: [vy, vy], yaw_rate: [yaw, yaw] };
            // A step more than the points twice over: the last state has no successor.
            let data = ContextData { steps: 2 * log_points as u64 + 1, points: log_points, commands };
            ContextAdapter::with_walker(ck, data, Box::new(TrainedPolicy::from_checkpoint(&p)?))?
        }
    })
}

/// The log's contexts `flat` (in the model's order, adapted on `log_points` points)
/// against `n` offline readings of the robot of `robot_from` and as many of the nominal
/// Go1 on the same ground, walked by `walker`.
pub fn check(
    flat: &[f32],
    log_points: usize,
    dynamics: &Path,
    robot_from: &Path,
    walker: OfflineWalker,
    n: usize,
    seed: u64,
) -> Result<OfflineCheck> {
    if n < 3 {
        bail!("--offline {n}: at least 3 readings give a spread");
    }
    let bridge = bridge_robot(robot_from)?;
    let ck = ModelCheckpoint::read(dynamics).with_context(|| format!("--dynamics {}", dynamics.display()))?;
    let mut adapter = adapter(&ck, &bridge, walker, log_points)?;
    let data = adapter.data();
    let (terrain, robot) = (bridge.terrain, bridge.props);
    let layout = adapter.layout();
    let dims: Vec<usize> = layout.iter().map(|(_, d)| *d).collect();
    if flat.len() != dims.iter().sum::<usize>() {
        bail!("{} context values, the model adapts {}", flat.len(), dims.iter().sum::<usize>());
    }
    let own = readings(&mut adapter, &World::new(terrain.clone(), robot)?, n, seed, &dims)?;
    let nominal = readings(&mut adapter, &World::new(terrain, RobotProperties::default())?, n, seed, &dims)?;
    let logged = split_contexts(flat, &dims);
    let contexts = layout
        .iter()
        .enumerate()
        .map(|(j, (name, dim))| {
            let offline_mean = mean(own.iter().map(|r| &r[j]), *dim);
            let offline_distances: Vec<f64> = (0..n)
                .map(|i| {
                    let others = mean(own.iter().enumerate().filter(|(k, _)| *k != i).map(|(_, r)| &r[j]), *dim);
                    distance(&own[i][j], &others)
                })
                .collect();
            let log_distance = distance(&logged[j], &offline_mean);
            let offline_as_far = offline_distances.iter().filter(|d| **d >= log_distance).count();
            let nominal_mean = mean(nominal.iter().map(|r| &r[j]), *dim);
            ContextSpread {
                name: name.clone(),
                nominal_distance: distance(&nominal_mean, &offline_mean),
                offline_mean,
                within: offline_as_far > 0,
                offline_as_far,
                log_distance,
                offline_distances,
            }
        })
        .collect();
    Ok(OfflineCheck {
        robot_from: robot_from.display().to_string(),
        robot,
        walker,
        readings: n,
        steps: data.steps,
        points: data.points,
        contexts,
    })
}

pub fn text(c: &OfflineCheck) -> String {
    let walked = match c.walker {
        OfflineWalker::Trot => "the naive trot under the paper's commands (as `dmcm go1 eval`)",
        OfflineWalker::Policy => "the controller's policy under the robot's command (as the log)",
    };
    let mut out = format!(
        "against {} offline readings of the robot of {} (payload {:+} kg, Kp {}, Kd {}), each {} steps walked by \
         {walked} and adapted on {} points, and as many of the nominal Go1 on the same ground:\n",
        c.readings, c.robot_from, c.robot.payload_kg, c.robot.kp, c.robot.kd, c.steps, c.points
    );
    out += "  context   log to offline mean   offline readings to the others' mean (median / max)   \
            within   nominal robot's mean\n";
    for s in &c.contexts {
        let mut d = s.offline_distances.clone();
        d.sort_by(f64::total_cmp);
        out += &format!(
            "  {:<8}  {:>19.4}   {:>23.4} / {:<6.4} ({} of {} as far)   {:>6}   {:>20.4}\n",
            s.name,
            s.log_distance,
            d[d.len() / 2],
            d[d.len() - 1],
            s.offline_as_far,
            d.len(),
            if s.within { "yes" } else { "no" },
            s.nominal_distance
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bridge_robot_carries_its_payload_and_the_controllers_gains() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let b = bridge_robot(&root.join("data/topologies/online/go1-bridge-ood.toml")).unwrap();
        assert_eq!((b.props.payload_kg, b.props.kp, b.props.kd), (1.5, 16.0, 0.5));
        assert_eq!(b.command, [0.5, 0.0, 0.0]);
        assert!(b.policy.ends_with("acted-s0/climb-1750.ckpt"), "{}", b.policy.display());
        let nominal = bridge_robot(&root.join("data/topologies/online/go1-bridge.toml")).unwrap();
        assert_eq!(nominal.props, RobotProperties::default());
    }

    #[test]
    fn a_topology_without_a_simulated_robot_is_refused_by_what_it_lacks() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let e = bridge_robot(&root.join("data/topologies/online/go1-online.toml")).err().unwrap();
        assert!(e.to_string().contains("needs a mujoco_robot and a go1_controller actor"), "{e}");
    }

    #[test]
    fn the_mean_and_distance_are_the_plain_ones() {
        let rows = [vec![0.0, 2.0], vec![2.0, 4.0]];
        assert_eq!(mean(rows.iter(), 2), vec![1.0, 3.0]);
        assert_eq!(distance(&[0.0, 0.0], &[3.0, 4.0]), 5.0);
    }
}
