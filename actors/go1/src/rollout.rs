//! A rollout: one world, one policy, a fixed number of control steps, recorded as the
//! paper's samples. Input (45): the state at t-1 (33) and the joint targets sent at t-1
//! (12); target (33): the state at t. A fall resets the robot to the start and is
//! counted; the transition across a reset is not a sample.

use super::commands::CommandPlan;
use super::policy::Policy;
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

/// Runs `steps` control steps from a reset and returns the samples and statistics.
pub fn rollout(
    world: &mut World,
    policy: &mut dyn Policy,
    commands: &CommandPlan,
    steps: u64,
    record: bool,
) -> Result<(Samples, RolloutStats), super::WorldError> {
    let clock = Instant::now();
    world.reset()?;
    policy.reset();
    let mut stats = RolloutStats { control_steps: steps, ..Default::default() };
    let mut out = Samples::default();
    if record {
        out.inputs.reserve(steps as usize * INPUT_DIM);
        out.targets.reserve(steps as usize * STATE_DIM);
    }
    let mut start_x = world.base_position()[0];
    let finish = |x: f64, stats: &mut RolloutStats, start: f64| {
        let d = x - start;
        stats.distance_m += d;
        stats.best_episode_m = stats.best_episode_m.max(d);
    };
    let mut state = world.state();
    for step in 0..steps {
        let q_des = policy.act(&state, &commands.at(step));
        world.step(&q_des);
        let next = world.state();
        if world.fallen() {
            stats.falls += 1;
            finish(world.base_position()[0], &mut stats, start_x);
            world.reset()?;
            policy.reset();
            start_x = world.base_position()[0];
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
    finish(world.base_position()[0], &mut stats, start_x);
    stats.sim_wall_s = clock.elapsed().as_secs_f64();
    Ok((out, stats))
}
