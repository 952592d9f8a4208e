//! A rollout: one world, one policy, a fixed number of control steps, recorded as the
//! paper's samples. Input (45): the state at t-1 (33) and the joint targets sent at t-1
//! (12); target (33): the state at t. A fall resets the robot to a new start (the
//! spawner's) and is counted; the transition across a reset is not a sample.

use super::commands::CommandPlan;
use super::policy::Policy;
use super::spawn::{Spawner, StartPose};
use super::world::{World, STATE_DIM};
pub use dmcm_schema::RolloutStats;
use std::time::Instant;

pub const INPUT_DIM: usize = STATE_DIM + 12;

/// Samples of one rollout, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Samples {
    pub inputs: Vec<f32>,
    pub targets: Vec<f32>,
}

impl Samples {
    pub fn len(&self) -> usize {
        self.targets.len() / STATE_DIM
    }
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }
}

/// Runs `steps` control steps from a start of `spawner` and returns the samples and
/// statistics. An episode's progress is measured along the heading it started with.
pub fn rollout(
    world: &mut World,
    policy: &mut dyn Policy,
    commands: &CommandPlan,
    spawner: &mut Spawner,
    steps: u64,
    record: bool,
) -> Result<(Samples, RolloutStats), super::WorldError> {
    let clock = Instant::now();
    let mut start = spawner.draw();
    world.reset_to(start)?;
    policy.reset();
    let mut stats = RolloutStats { control_steps: steps, ..Default::default() };
    let mut out = Samples::default();
    if record {
        out.inputs.reserve(steps as usize * INPUT_DIM);
        out.targets.reserve(steps as usize * STATE_DIM);
    }
    let finish = |p: [f64; 3], stats: &mut RolloutStats, s: &StartPose| {
        let d = (p[0] - s.x) * s.yaw.cos() + (p[1] - s.y) * s.yaw.sin();
        stats.distance_m += d;
        stats.best_episode_m = stats.best_episode_m.max(d);
    };
    let mut state = world.state();
    for step in 0..steps {
        let q_des = policy.act(world, &commands.at(step));
        world.step(&q_des);
        let next = world.state();
        if world.fallen() {
            stats.falls += 1;
            finish(world.base_position(), &mut stats, &start);
            start = spawner.draw();
            world.reset_to(start)?;
            policy.reset();
            state = world.state();
            continue;
        }
        if record {
            state.write(&mut out.inputs);
            out.inputs.extend(q_des.iter().map(|&v| v as f32));
            next.write(&mut out.targets);
        }
        stats.samples += 1;
        state = next;
    }
    finish(world.base_position(), &mut stats, &start);
    stats.sim_wall_s = clock.elapsed().as_secs_f64();
    Ok((out, stats))
}
