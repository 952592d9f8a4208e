//! `dmcm bench ppo`: env steps per second of the whole PPO training loop (simulation,
//! batched inference, the update) against the bare simulation of the same worlds on the
//! same threads, measured side by side in one run, for each thread count.
//!
//! The worlds are the walking topology's: the default robot on flat ground and 4 cm
//! waves (`data/topologies/policies/go1-walk.toml`). The bare simulation steps them towards the
//! home pose (the robots stand: `ratio`), and again with the very actions the training
//! loop's policy sent, from the worlds' state where each iteration began
//! (`ratio_same_actions`, like for like: the same contacts, save that a world that falls
//! within the iteration is not reset). Each iteration is timed right before its replay
//! and as many steps of the standing simulation, so that the machine's drift falls on
//! all alike. The loop's time is also split into the env's steps, the update and the rest
//! (inference, tensors), so that what the ratio loses can be told apart from what walking
//! costs the simulator over standing.

use dmcm_actors::ppo::{
    EnvPart, Go1Env, Go1EnvConfig, PartCounts, Ppo, PpoConfig, Precision, StepOut, Tally, UpdatePrecision,
    UpdateThreads, VecEnv,
};
use dmcm_common::actor::ActorError;
use serde::Serialize;
use std::time::Instant;

#[derive(Clone, Debug, Serialize)]
pub struct PpoThreadsRun {
    pub threads: usize,
    /// Env steps per second of the training loop (rollout and update).
    pub train_steps_per_s: f64,
    /// Control steps per second of the bare simulation of the same worlds, standing.
    pub sim_steps_per_s: f64,
    /// The same, replaying the training loop's actions from its starting state.
    pub replay_steps_per_s: f64,
    /// Steps per second of the env alone (simulation, observation, reward, episode
    /// ends) with home-pose actions and no policy: what the env adds to the simulation.
    pub env_steps_per_s: f64,
    /// Shares of the training loop's time in the env's steps (simulation, observation,
    /// reward) and in the update; the rest is the rollout's inference and bookkeeping.
    pub env_share: f64,
    pub update_share: f64,
    /// train / sim, the bare simulation standing (goal >= 0.6).
    pub ratio: f64,
    /// train / replay: the bare simulation of the same actions.
    pub ratio_same_actions: f64,
}

/// How the timed loop's rollout steps the worlds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RolloutSteps {
    /// Each thread's share of the worlds with its own policy forwards (`VecEnv::parts`).
    Parts,
    /// The whole env between forwards on the calling thread, the worlds split over the
    /// threads at every control step (the rollout before parts, for comparison).
    Whole,
}

/// The env, keeping every step's actions for the replay.
struct Recording<'a> {
    env: &'a mut Go1Env,
    steps: RolloutSteps,
    actions: Vec<Vec<f32>>,
    /// Each part's actions per step while a rollout runs in parts; `absorb` joins them.
    parted: Vec<Vec<Vec<f32>>>,
}

/// A part of the env, keeping its actions.
struct RecordingPart<'a> {
    part: Box<dyn EnvPart + 'a>,
    actions: &'a mut Vec<Vec<f32>>,
}

impl EnvPart for RecordingPart<'_> {
    fn envs(&self) -> usize {
        self.part.envs()
    }
    fn step(&mut self, actions: &[f32]) -> StepOut {
        self.actions.push(actions.to_vec());
        self.part.step(actions)
    }
    fn counts(&self) -> PartCounts {
        self.part.counts()
    }
}

impl VecEnv for Recording<'_> {
    fn envs(&self) -> usize {
        self.env.envs()
    }
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }
    fn act_dim(&self) -> usize {
        self.env.act_dim()
    }
    fn reset(&mut self) -> Vec<f32> {
        self.env.reset()
    }
    fn step(&mut self, actions: &[f32]) -> StepOut {
        self.actions.push(actions.to_vec());
        self.env.step(actions)
    }
    fn tally(&self) -> Tally {
        self.env.tally()
    }
    fn parts(&mut self) -> Option<Vec<Box<dyn EnvPart + '_>>> {
        if self.steps == RolloutSteps::Whole {
            return None;
        }
        let parts = self.env.parts()?;
        self.parted = vec![Vec::new(); parts.len()];
        let recorded = parts.into_iter().zip(self.parted.iter_mut());
        Some(
            recorded
                .map(|(part, actions)| Box::new(RecordingPart { part, actions }) as Box<dyn EnvPart + '_>)
                .collect(),
        )
    }
    fn absorb(&mut self, counts: &[PartCounts]) {
        let steps = self.parted.first().map_or(0, Vec::len);
        for t in 0..steps {
            self.actions.push(self.parted.iter().flat_map(|p| p.get(t).into_iter().flatten().copied()).collect());
        }
        self.parted.clear();
        self.env.absorb(counts);
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct PpoBench {
    pub envs: usize,
    pub horizon: usize,
    pub iterations: u64,
    /// The update's weight products, as `PpoConfig::update_precision` resolved on this
    /// machine (`auto`: bf16 on a CPU with bf16 dot products).
    pub update_precision: Precision,
    /// The update's networks side by side or one after the other (`PpoConfig::update_threads`).
    pub update_threads: UpdateThreads,
    pub rollout_steps: RolloutSteps,
    pub runs: Vec<PpoThreadsRun>,
    /// The ratio at the most threads timed.
    pub ratio: f64,
}

fn failed(e: impl std::fmt::Display) -> ActorError {
    ActorError::Failed(e.to_string())
}

fn env_config(envs: usize, threads: usize) -> Result<Go1EnvConfig, ActorError> {
    let text = format!(
        "terrain_set = \"rl\"\nterrains = [0, 6, 7]\nproperty_set = \"default\"\nproperty_sets = 1\nenvs = {envs}\nthreads = {threads}\n"
    );
    toml::from_str(&text).map_err(failed)
}

pub fn bench_ppo(
    envs: usize,
    iterations: u64,
    threads: &[usize],
    update_precision: UpdatePrecision,
    update_threads: UpdateThreads,
    rollout_steps: RolloutSteps,
) -> Result<PpoBench, ActorError> {
    let ppo_cfg = PpoConfig { horizon: 24, update_precision, update_threads, ..PpoConfig::default() };
    let mut runs = Vec::new();
    // The bench's networks are on the CPU (`PpoConfig::default().device`).
    let resolved = update_precision.on(tch::Device::Cpu);
    for &t in threads {
        let t = t.max(1);
        tch::set_num_threads(t as i32);
        let mut env = Go1Env::new(env_config(envs, t)?, Default::default()).map_err(failed)?;
        let mut ppo = Ppo::new(ppo_cfg.clone(), &mut env).map_err(failed)?;
        ppo.iterate(&mut env); // warm-up: allocations, compiled cells
        let mut replay = Go1Env::new(env_config(envs, t)?, Default::default()).map_err(failed)?;
        replay.simulate(1); // compiled cells, as the loop's warm-up had them
        let mut bare = Go1Env::new(env_config(envs, t)?, Default::default()).map_err(failed)?;
        bare.simulate(ppo_cfg.horizon as u64);
        let zeros = vec![0f32; envs * 12];
        // Each timed iteration is followed by its replay, the standing simulation and the
        // env alone for as many steps: a drift in the machine's speed (a shared VM's cores
        // change pace within minutes) then weighs on all four alike.
        let (mut train_s, mut replay_s, mut sim_s, mut env_s) = (0.0, 0.0, 0.0, 0.0);
        let (mut update_s, mut in_env_s, mut replayed) = (0.0, 0.0, 0usize);
        for _ in 0..iterations.max(1) {
            let began = env.save_state();
            let mut recording =
                Recording { env: &mut env, steps: rollout_steps, actions: Vec::new(), parted: Vec::new() };
            let start = Instant::now();
            let s = ppo.iterate(&mut recording);
            train_s += start.elapsed().as_secs_f64();
            (update_s, in_env_s) = (update_s + s.update_s, in_env_s + s.env_s);
            let actions = recording.actions;
            replay.restore_state(&began).map_err(failed)?;
            let start = Instant::now();
            replay.simulate_actions(&actions);
            replay_s += start.elapsed().as_secs_f64();
            replayed += actions.len() * envs;
            let start = Instant::now();
            bare.simulate(ppo_cfg.horizon as u64);
            sim_s += start.elapsed().as_secs_f64();
            let start = Instant::now();
            for _ in 0..ppo_cfg.horizon {
                bare.step(&zeros);
            }
            env_s += start.elapsed().as_secs_f64();
        }
        let steps = (iterations.max(1) * ppo_cfg.horizon as u64 * env.envs() as u64) as f64;
        let (train, sim, replayed) = (steps / train_s, steps / sim_s, replayed as f64 / replay_s);
        runs.push(PpoThreadsRun {
            threads: t,
            train_steps_per_s: train,
            sim_steps_per_s: sim,
            replay_steps_per_s: replayed,
            env_steps_per_s: steps / env_s,
            env_share: in_env_s / train_s,
            update_share: update_s / train_s,
            ratio: train / sim,
            ratio_same_actions: train / replayed,
        });
    }
    let ratio = runs.last().map(|r| r.ratio).unwrap_or(f64::NAN);
    Ok(PpoBench {
        envs,
        horizon: ppo_cfg.horizon,
        iterations,
        update_precision: resolved,
        update_threads,
        rollout_steps,
        runs,
        ratio,
    })
}
