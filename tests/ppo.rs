//! PPO: it learns a small control task; the Go1 environment's observation, contexts,
//! rewards and episode ends; the PPO learner trains on contexts extracted from a
//! meta-trained model, end to end.

use dmcm_actors::ppo::go1_env::BASE_OBS;
use dmcm_actors::ppo::observation::{ObservationKind, PAPER_OBS};
use dmcm_actors::ppo::{
    ContextBank, Go1Env, Go1EnvConfig, IterationStats, Ppo, PpoConfig, Precision, StepOut, UpdatePrecision, VecEnv,
};
use dmcm_common::schema::{ContextVectors, F32Array, TaskContexts};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Drive a point to a goal on a line: obs (x, goal), x moves by 0.1 x clip(action).
struct Reach {
    x: Vec<f32>,
    goal: Vec<f32>,
    t: Vec<u32>,
    rng: ChaCha8Rng,
}

impl Reach {
    fn new(n: usize) -> Reach {
        Reach { x: vec![0.0; n], goal: vec![0.0; n], t: vec![0; n], rng: ChaCha8Rng::seed_from_u64(1) }
    }
    fn begin(&mut self, i: usize) {
        self.x[i] = self.rng.random_range(-1.0..1.0);
        self.goal[i] = self.rng.random_range(-1.0..1.0);
        self.t[i] = 0;
    }
    fn obs(&self) -> Vec<f32> {
        self.x.iter().zip(&self.goal).flat_map(|(&x, &g)| [x, g]).collect()
    }
}

impl VecEnv for Reach {
    fn envs(&self) -> usize {
        self.x.len()
    }
    fn obs_dim(&self) -> usize {
        2
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn reset(&mut self) -> Vec<f32> {
        (0..self.envs()).for_each(|i| self.begin(i));
        self.obs()
    }
    fn step(&mut self, actions: &[f32]) -> StepOut {
        let (mut reward, mut done) = (vec![], vec![]);
        for (i, a) in actions.iter().enumerate() {
            self.x[i] += 0.1 * a.clamp(-1.0, 1.0);
            reward.push(-(self.x[i] - self.goal[i]).powi(2));
            self.t[i] += 1;
            let end = self.t[i] >= 20;
            if end {
                self.begin(i);
            }
            done.push(end);
        }
        StepOut { obs: self.obs(), reward, done, timeout: vec![] }
    }
}

#[test]
fn ppo_learns_to_reach_a_goal() {
    learns_to_reach_a_goal(UpdatePrecision::F32);
}

#[test]
fn ppo_with_the_updates_products_in_bf16_learns_to_reach_a_goal() {
    learns_to_reach_a_goal(UpdatePrecision::Bf16);
}

#[test]
fn a_topologys_update_precision_is_read_and_an_unknown_one_is_refused_naming_the_choices() {
    let cfg: PpoConfig = toml::from_str("update_precision = \"bf16\"").unwrap();
    assert_eq!(cfg.update_precision, UpdatePrecision::Bf16);
    assert_eq!(PpoConfig::default().update_precision, UpdatePrecision::Auto);
    let cfg: PpoConfig = toml::from_str("update_precision = \"f32\"").unwrap();
    let learner = Ppo::learner(cfg, 4, 2).unwrap();
    assert_eq!(learner.update_precision(), Precision::F32, "f32 stays f32 on any CPU");
    let e = toml::from_str::<PpoConfig>("update_precision = \"half\"").unwrap_err().to_string();
    assert!(e.contains("half") && e.contains("bf16"), "{e}");
}

fn learns_to_reach_a_goal(update_precision: UpdatePrecision) {
    let mut env = Reach::new(32);
    let cfg = PpoConfig {
        hidden: vec![32, 32],
        horizon: 20,
        seed: 3,
        init_std: 0.5,
        update_precision,
        ..PpoConfig::default()
    };
    let mut ppo = Ppo::new(cfg, &mut env).unwrap();
    let first: Vec<f64> = (0..3).map(|_| ppo.iterate(&mut env).episode_return.unwrap()).collect();
    for _ in 0..170 {
        ppo.iterate(&mut env);
    }
    let last: Vec<f64> = (0..3).map(|_| ppo.iterate(&mut env).episode_return.unwrap()).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    // Returns are negative: a quarter of the first ones' size means the point gets to its goal.
    assert!(mean(&last) > 0.25 * mean(&first), "episode return {first:?} -> {last:?}");
}

/// Reward 1 at every step, the same observation throughout, episodes cut after 20 steps:
/// as a timeout (not terminal) or as a terminal state.
struct Endless {
    t: Vec<u32>,
    timeouts: bool,
}

impl VecEnv for Endless {
    fn envs(&self) -> usize {
        self.t.len()
    }
    fn obs_dim(&self) -> usize {
        1
    }
    fn act_dim(&self) -> usize {
        1
    }
    fn reset(&mut self) -> Vec<f32> {
        self.t.iter_mut().for_each(|t| *t = 0);
        vec![1.0; self.envs()]
    }
    fn step(&mut self, _actions: &[f32]) -> StepOut {
        let done: Vec<bool> = self
            .t
            .iter_mut()
            .map(|t| {
                *t = (*t + 1) % 20;
                *t == 0
            })
            .collect();
        let timeout = if self.timeouts { done.clone() } else { vec![] };
        StepOut { obs: vec![1.0; self.envs()], reward: vec![1.0; self.envs()], done, timeout }
    }
}

#[test]
fn a_timeout_is_bootstrapped_and_a_terminal_state_is_not() {
    let value_after = |timeouts: bool| {
        // Staggered episode ends, as in a running batch of worlds.
        let mut env = Endless { t: (0..32).map(|i| i % 20).collect(), timeouts };
        let cfg = PpoConfig { hidden: vec![16], seed: 2, ..PpoConfig::default() };
        let mut ppo = Ppo::new(cfg, &mut env).unwrap();
        for _ in 0..50 {
            ppo.iterate(&mut env);
        }
        ppo.value(&tch::Tensor::from_slice(&[1.0f32]).view([1, 1])).double_value(&[0])
    };
    // Cut episodes: the return from a random step of 20 is at most 18.2 (gamma 0.99), about
    // 9.5 on average. Timeouts: the return goes on, towards 1 / (1 - gamma) = 100.
    let (terminal, timeout) = (value_after(false), value_after(true));
    assert!(terminal < 18.2, "terminal {terminal}");
    assert!(timeout > 50.0, "timeout {timeout}, terminal {terminal}");
}

fn env_cfg(envs: usize) -> Go1EnvConfig {
    toml::from_str(&format!("terrains = [0, 8]\nproperty_sets = 2\nenvs = {envs}\nepisode_s = 1.0")).unwrap()
}

/// A bank with a 3-wide terrain context and a 2-wide robot context for the grid of `env_cfg`.
fn grid_bank() -> ContextBank {
    let mut bank = ContextBank::default();
    let cfg = env_cfg(4);
    for t in cfg.terrains.clone().unwrap() {
        for p in 0..cfg.property_sets {
            let terrain = dmcm_actors::go1::Terrain::generate(cfg.terrain_set, t, cfg.seed).unwrap();
            let (pid, props) = cfg.property_set.sample(p, cfg.seed);
            let labels = dmcm_actors::go1::labels(&terrain, &pid, &props);
            let ctx = |name: &str, factor: &str, v: Vec<f32>| ContextVectors {
                name: name.into(),
                factors: vec![factor.into()],
                sets: F32Array::new(vec![1, v.len() as u32], &v).unwrap(),
            };
            bank.add(&TaskContexts {
                task_id: format!("{t}/{p}"),
                factors: labels,
                model: "meta/DMCM".into(),
                model_step: 1,
                contexts: vec![
                    ctx("terrain", "terrain", vec![t as f32; 3]),
                    ctx("robot", "robot", vec![p as f32 + 10.0; 2]),
                ],
                loss: vec![0.0],
            })
            .unwrap();
        }
    }
    bank
}

#[test]
fn the_go1_env_observes_its_contexts_and_ends_episodes() {
    let plain = Go1Env::new(env_cfg(4), ContextBank::default()).unwrap();
    assert_eq!(plain.obs_dim(), BASE_OBS);
    let bank = grid_bank();
    let mut env = Go1Env::new(env_cfg(4), bank).unwrap();
    assert_eq!((env.obs_dim(), env.act_dim(), env.envs()), (BASE_OBS + 5, 12, 4));
    let obs = env.reset();
    // Env i sits on grid cell i: terrains [0, 0, 8, 8] x robots [0, 1, 0, 1]; the contexts
    // at the end of its observation are those of its terrain and its robot.
    for (i, (t, p)) in [(0.0, 10.0), (0.0, 11.0), (8.0, 10.0), (8.0, 11.0)].into_iter().enumerate() {
        let o = &obs[i * env.obs_dim()..(i + 1) * env.obs_dim()];
        assert_eq!(&o[BASE_OBS..], &[t, t, t, p, p], "env {i}");
    }
    // Standing still at the home pose: episodes end after episode_s = 1 s = 50 steps.
    let mut ended = vec![0; 4];
    for step in 0..60 {
        let out = env.step(&[0.0; 4 * 12]);
        assert!(out.reward.iter().all(|r| r.is_finite()));
        for (i, &d) in out.done.iter().enumerate() {
            if d {
                ended[i] += 1;
                assert!(step + 1 == 50 || env.falls > 0, "env {i} ended at step {step}");
            }
        }
    }
    assert_eq!(ended, vec![1; 4]);
    // A grid cell with no contexts is refused, naming the missing value.
    let mut cfg = env_cfg(4);
    cfg.property_sets = 3;
    let e = Go1Env::new(cfg, grid_bank()).err().unwrap();
    assert!(e.to_string().contains("no contexts for robot = \"training-0002-s0\""), "{e}");
}

#[test]
fn the_papers_observation_adds_feet_and_the_frames_of_2_and_4_steps_ago() {
    let paper = |envs| Go1EnvConfig { observation: ObservationKind::Paper, ..env_cfg(envs) };
    let (mut base, mut env) =
        (Go1Env::new(env_cfg(4), grid_bank()).unwrap(), Go1Env::new(paper(4), grid_bank()).unwrap());
    assert_eq!((PAPER_OBS, env.obs_dim()), (129, 129 + 5));
    let (d, b) = (env.obs_dim(), base.obs_dim());
    // A frame of step t: last action (columns 36-47), joint positions (12-23), velocities (24-35).
    let frame = |o: &[f32]| [&o[36..48], &o[12..24], &o[24..36]].concat();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (mut seen, mut obs, mut base_obs) = (Vec::new(), env.reset(), base.reset());
    for t in 0..12 {
        for i in 0..4 {
            let (o, ob) = (&obs[i * d..(i + 1) * d], &base_obs[i * b..(i + 1) * b]);
            // The base columns and the contexts are the base observation's, at the same state.
            assert_eq!((&o[..BASE_OBS], &o[PAPER_OBS..]), (&ob[..BASE_OBS], &ob[BASE_OBS..]), "env {i} step {t}");
            if i == 0 {
                seen.push(o.to_vec());
            }
        }
        let o = &seen[t];
        // 2 and 4 steps ago; before the episode had that many steps, its first frame.
        let (two, four) = (&o[57..93], &o[93..129]);
        assert_eq!(two, frame(&seen[t.saturating_sub(2)]), "step {t}");
        assert_eq!(four, frame(&seen[t.saturating_sub(4)]), "step {t}");
        if t >= 4 {
            assert_ne!(two, four, "step {t}: the actions differ from step to step");
        }
        let actions: Vec<f32> = (0..4 * 12).map(|_| rng.random_range(-0.5..0.5)).collect();
        (obs, base_obs) = (env.step(&actions).obs, base.step(&actions).obs);
    }
    // Standing on flat ground (terrain 0) after the first steps: feet on the ground read
    // as contacts, within CONTACT_HEIGHT (x5 in the observation).
    let settled = &seen[11];
    for f in 0..4 {
        let (h, c) = (settled[49 + f], settled[53 + f]);
        assert_eq!(c, if h < 5.0 * 0.005 { 1.0 } else { 0.0 }, "foot {f}: height {h}");
    }
    assert!(settled[53..57].contains(&1.0), "no foot on the ground: {:?}", &settled[49..57]);
}

#[test]
fn ppo_with_the_same_seed_repeats_itself() {
    let run = || {
        let mut env = Reach::new(8);
        let cfg = PpoConfig { hidden: vec![8], horizon: 10, seed: 5, ..PpoConfig::default() };
        let mut ppo = Ppo::new(cfg, &mut env).unwrap();
        // Wall times differ from run to run; everything else repeats.
        (0..3)
            .map(|_| IterationStats { rollout_s: 0.0, env_s: 0.0, update_s: 0.0, ..ppo.iterate(&mut env) })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

#[test]
fn the_update_with_actor_and_critic_on_threads_of_their_own_is_the_update_one_after_the_other() {
    use dmcm_actors::ppo::UpdateThreads;
    let cfg = |update_threads| PpoConfig {
        hidden: vec![32, 16],
        horizon: 12,
        seed: 4,
        update_threads,
        ..PpoConfig::default()
    };
    let run = |update_threads: UpdateThreads, threads: i32| {
        // Apart, each network gets one libtorch thread: together on one thread runs the
        // very same products, so the weights must agree to the bit.
        tch::set_num_threads(threads);
        let mut env = Reach::new(16);
        let mut ppo = Ppo::new(cfg(update_threads), &mut env).unwrap();
        let stats: Vec<(f64, f64)> = (0..4).map(|_| ppo.iterate(&mut env)).map(|s| (s.kl, s.lr)).collect();
        let weights: Vec<(String, Vec<f32>)> =
            ppo.variables().into_iter().map(|(n, t)| (n, Vec::<f32>::try_from(t.flatten(0, -1)).unwrap())).collect();
        (stats, weights)
    };
    let (together, start) = (run(UpdateThreads::Together, 1), run(UpdateThreads::Together, 1));
    assert_eq!(together, start, "together repeats itself");
    let apart = run(UpdateThreads::Apart, 2);
    assert_eq!(apart.0, together.0, "KL and learning rate per iteration");
    for ((name, a), (_, t)) in apart.1.iter().zip(&together.1) {
        assert_eq!(a, t, "{name}");
    }
    // Both networks moved from their start: two critics left unstepped would agree too.
    let fresh = Ppo::new(cfg(UpdateThreads::Apart), &mut Reach::new(16)).unwrap().variables();
    for prefix in ["actor.", "critic."] {
        let moved = fresh
            .iter()
            .zip(&apart.1)
            .filter(|((n, _), _)| n.starts_with(prefix))
            .any(|((_, f), (_, a))| Vec::<f32>::try_from(f.flatten(0, -1)).unwrap() != *a);
        assert!(moved, "the {prefix} weights did not move");
    }
    let cfg: PpoConfig = toml::from_str("update_threads = \"together\"").unwrap();
    assert_eq!(
        (cfg.update_threads, PpoConfig::default().update_threads),
        (UpdateThreads::Together, UpdateThreads::Apart)
    );
    let e = toml::from_str::<PpoConfig>("update_threads = \"both\"").unwrap_err().to_string();
    assert!(e.contains("both") && e.contains("together"), "{e}");
}

#[test]
fn reward_scales_come_from_the_env_config() {
    let standing_reward = |rewards: &str| {
        let text = format!("terrains = [0]\nproperty_sets = 1\nenvs = 1\n[rewards]\n{rewards}");
        let mut env = Go1Env::new(toml::from_str(&text).unwrap(), ContextBank::default()).unwrap();
        env.reset();
        (0..10).map(|_| env.step(&[0.0; 12]).reward[0]).sum::<f32>()
    };
    // Standing at the home pose against a command of 0..1 m/s: the tracking terms pay a
    // little; with only the torque term the reward is the (negative) torque cost.
    let default = standing_reward("");
    let only = "tracking_lin_vel = 0.0\ntracking_ang_vel = 0.0\nlin_vel_z = 0.0\nang_vel_xy = 0.0\ndof_acc = 0.0\naction_rate = 0.0\nfeet_air_time = 0.0\ntorques = -1.0";
    let torques_only = standing_reward(&format!("{only}\nonly_positive_rewards = false"));
    assert!(default > 0.0 && torques_only < 0.0, "default {default}, torques only {torques_only}");
    // legged_gym's only-positive sums (the default) clip the torque cost to nothing.
    assert_eq!(standing_reward(only), 0.0);
    // The collision term: standing at the home pose the rear knees come down to the ground
    // within a second (tests/go1_world.rs), which only a collision scale makes cost.
    let standing_for = |rewards: &str, steps: usize| {
        let text = format!("terrains = [0]\nproperty_sets = 1\nenvs = 1\n[rewards]\n{rewards}");
        let mut env = Go1Env::new(toml::from_str(&text).unwrap(), ContextBank::default()).unwrap();
        env.reset();
        (0..steps).map(|_| env.step(&[0.0; 12]).reward[0]).sum::<f32>()
    };
    let none = "tracking_lin_vel = 0.0\ntracking_ang_vel = 0.0\nlin_vel_z = 0.0\nang_vel_xy = 0.0\ndof_acc = 0.0\naction_rate = 0.0\nfeet_air_time = 0.0\ntorques = 0.0\nonly_positive_rewards = false";
    assert_eq!(standing_for(none, 80), 0.0);
    let knees = standing_for(&format!("{none}\ncollision = -1.0"), 80);
    assert!(knees < -0.1, "80 steps with the rear knees down for most of them: {knees}");
    let e = toml::from_str::<Go1EnvConfig>("property_sets = 1\nenvs = 1\n[rewards]\ntorque = -1.0").unwrap_err();
    assert!(e.to_string().contains("unknown field `torque`"), "{e}");
}

#[test]
fn worlds_draw_their_cells_anew_with_the_stairs_share_and_follow_the_stair_limits() {
    // Flat ground and the steepest RL stair (0.27 m), 40 % of the draws on the stair, an
    // episode every 0.1 s (5 steps) so that cells are drawn often.
    let text = "terrain_set = \"rl\"\nterrains = [0, 37]\nproperty_sets = 1\nenvs = 4\nepisode_s = 0.1\nstairs_share = 0.4\ncommand_every_s = 0.04";
    let mut env = Go1Env::new(toml::from_str(text).unwrap(), ContextBank::default()).unwrap();
    env.reset();
    let (mut on_stairs, mut seen, mut changes) = (0, 0, 0);
    let mut last: Vec<(u32, usize)> = (0..4).map(|i| env.cell_of(i)).collect();
    let mut last_cmd: Vec<_> = (0..4).map(|i| env.command_of(i)).collect();
    let mut command_changes = 0;
    for _ in 0..150 {
        let out = env.step(&[0.0; 4 * 12]);
        for i in 0..4 {
            let (cell, c) = (env.cell_of(i), env.command_of(i));
            if cell.0 == 37 {
                on_stairs += 1;
                assert!((0.4..=0.6).contains(&c.vx) && c.vy == 0.0 && c.yaw_rate.abs() <= 0.6, "{c:?}");
            } else {
                assert!(c.vx.abs() <= 1.0 && c.vy.abs() <= 1.0 && c.yaw_rate.abs() <= std::f64::consts::PI);
            }
            seen += 1;
            changes += (cell != last[i]) as u32;
            command_changes += (!out.done[i] && c != last_cmd[i]) as u32;
            last[i] = cell;
            last_cmd[i] = c;
        }
    }
    let share = on_stairs as f64 / seen as f64;
    assert!((0.25..0.55).contains(&share), "share of world-steps on the stair: {share}");
    assert!(changes > 20, "cells changed {changes} times");
    // Within an episode, a new command every 2 steps.
    assert!(command_changes > 100, "commands changed {command_changes} times within episodes");
}

#[test]
fn the_wrong_context_variant_gives_each_world_contexts_of_other_values() {
    let bank = grid_bank().with_assignment(dmcm_actors::ppo::contexts::Assignment::Wrong);
    let mut env = Go1Env::new(env_cfg(4), bank).unwrap();
    let obs = env.reset();
    // Env i sits on cell i of terrains [0, 8] x robots [0, 1]; with two values of each,
    // the wrong context is the other value's.
    for (i, (t, p)) in [(8.0, 11.0), (8.0, 10.0), (0.0, 11.0), (0.0, 10.0)].into_iter().enumerate() {
        let o = &obs[i * env.obs_dim()..(i + 1) * env.obs_dim()];
        assert_eq!(&o[BASE_OBS..], &[t, t, t, p, p], "env {i}");
    }
}

#[test]
fn the_curriculum_moves_each_world_through_the_levels_of_its_own_family() {
    // The RL set's stairs up (ids 28..=37, levels 1..10) and flat ground (0..=3); with
    // `curriculum_up_m = -1` every episode counts as walked far, so levels climb.
    let text = "terrain_set = \"rl\"\nterrains = [0, 1, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37]\nproperty_sets = 1\nenvs = 2\nepisode_s = 0.04\ncurriculum = true\ncurriculum_up_m = -1.0";
    let mut env = Go1Env::new(toml::from_str(text).unwrap(), ContextBank::default()).unwrap();
    env.reset();
    assert_eq!(env.mean_level(), 1.0, "every world starts at its easiest level");
    let families: Vec<bool> = (0..2).map(|i| env.cell_of(i).0 >= 28).collect();
    assert_eq!(families, [false, true], "a family per world in turn");
    let mut stair_levels = Vec::new();
    for _ in 0..12 {
        env.step(&[0.0; 24]);
        let stairs = env.cell_of(1).0;
        assert!((28..=37).contains(&stairs), "world 1 left the stairs: terrain {stairs}");
        assert!(env.cell_of(0).0 <= 1, "world 0 left flat ground");
        stair_levels.push(stairs - 27);
    }
    // One level per 2-step episode: 1, 2, 2, 3, ... on the stairs.
    assert!(stair_levels.windows(2).all(|w| w[1] >= w[0]), "{stair_levels:?}");
    assert!(*stair_levels.last().unwrap() >= 6, "{stair_levels:?}");
    // The histogram: one world on flat ground, one at the stairs' level now.
    use dmcm_actors::go1::TerrainKind;
    let top = *stair_levels.last().unwrap();
    let counts = env.level_counts();
    assert_eq!(counts.iter().map(|c| c.2).sum::<usize>(), 2, "{counts:?}");
    assert!(counts.contains(&(TerrainKind::StairsUp, top, 1)), "{counts:?} at level {top}");
}

#[test]
fn a_cuda_device_that_is_not_there_is_refused_naming_it() {
    let mut env = Reach::new(2);
    let device = dmcm_actors::meta::device::DeviceSetting::Cuda(4096);
    let e = Ppo::new(PpoConfig { device, ..PpoConfig::default() }, &mut env).err().unwrap().to_string();
    assert!(e.contains("device \"cuda:4096\" was asked for, but"), "{e}");
    let e = toml::from_str::<PpoConfig>("device = \"tpu\"").unwrap_err().to_string();
    assert!(e.contains("device \"tpu\" is not one of"), "{e}");
}

#[test]
fn the_state_estimator_learns_the_true_velocity_and_height_beside_ppo() {
    tch::set_num_threads(1);
    let mut env = Go1Env::new(env_cfg(8), ContextBank::default()).unwrap();
    let estimator = Some(dmcm_actors::ppo::nets::EstimatorConfig { hidden: vec![32], ..Default::default() });
    let cfg = PpoConfig { hidden: vec![16], horizon: 12, seed: 2, estimator, ..PpoConfig::default() };
    let mut ppo = Ppo::new(cfg, &mut env).unwrap();
    let losses: Vec<f64> = (0..12).map(|_| ppo.iterate(&mut env).estimator_loss.unwrap()).collect();
    let (first, last) = (losses[0], losses[losses.len() - 1]);
    assert!(last < 0.5 * first, "the estimator's loss did not fall: {losses:?}");
    // Without one there is no loss to report.
    let mut env = Go1Env::new(env_cfg(2), ContextBank::default()).unwrap();
    let mut plain = Ppo::new(PpoConfig { hidden: vec![8], horizon: 4, ..PpoConfig::default() }, &mut env).unwrap();
    assert_eq!(plain.iterate(&mut env).estimator_loss, None);
}

#[test]
fn an_actor_that_reads_the_estimates_it_acted_on_sees_no_kl_from_the_estimators_steps() {
    use dmcm_actors::ppo::nets::{EstimatorConfig, UpdateReads};
    tch::set_num_threads(1);
    // The actor never steps (lr 0, no schedule): every bit of KL is the estimator's.
    let kl = |update_reads: UpdateReads| {
        let mut env = Go1Env::new(env_cfg(8), ContextBank::default()).unwrap();
        let estimator = Some(EstimatorConfig { hidden: vec![32], lr: 1e-2, update_reads, ..Default::default() });
        let cfg = PpoConfig {
            hidden: vec![16],
            horizon: 12,
            seed: 2,
            lr: 0.0,
            kl_target: 0.0,
            estimator,
            ..PpoConfig::default()
        };
        let mut ppo = Ppo::new(cfg, &mut env).unwrap();
        (0..3).map(|_| ppo.iterate(&mut env)).map(|s| (s.kl, s.estimator_loss.unwrap())).collect::<Vec<_>>()
    };
    let (learning, acted) = (kl(UpdateReads::Learning), kl(UpdateReads::Acted));
    assert!(learning.iter().all(|&(k, _)| k > 1e-3), "the learning estimator moved no KL: {learning:?}");
    // Not exactly 0: the rollout's means came from batches of 8 and the update's from all
    // 96 rows, and the CPU's matrix kernels round differently by batch size (about 2e-6
    // here, 0 on another machine). The estimator's steps move it over 1000 times more.
    let least = learning.iter().map(|&(k, _)| k).fold(f64::INFINITY, f64::min);
    assert!(
        acted.iter().all(|&(k, _)| k.abs() < 1e-4 && k.abs() < 1e-2 * least),
        "the acted estimates moved the KL: {acted:?} against {learning:?}"
    );
    // The estimator learns the same either way: only what the actor reads differs.
    let (l, a) = (learning[2].1, acted[2].1);
    assert!((l - a).abs() <= 1e-6 * l.max(1e-9), "estimator losses {l} and {a}");
}

/// A `Go1Env` seen only through `step`: a rollout steps it as a whole on its own thread.
struct Whole<'a>(&'a mut Go1Env);

impl VecEnv for Whole<'_> {
    fn envs(&self) -> usize {
        self.0.envs()
    }
    fn obs_dim(&self) -> usize {
        self.0.obs_dim()
    }
    fn act_dim(&self) -> usize {
        self.0.act_dim()
    }
    fn reset(&mut self) -> Vec<f32> {
        self.0.reset()
    }
    fn step(&mut self, actions: &[f32]) -> StepOut {
        self.0.step(actions)
    }
    fn tally(&self) -> dmcm_actors::ppo::Tally {
        self.0.tally()
    }
}

#[test]
fn a_rollout_in_parts_on_their_own_threads_is_the_whole_env_stepped_on_one() {
    use dmcm_actors::ppo::nets::Nets;
    use dmcm_actors::ppo::rollout::{collect, Acting};
    // 7 worlds on 3 threads: parts of 3, 3 and 1. 60 steps of 1 s episodes (50 steps):
    // every world's episode ends and starts again inside the rollout.
    let rollout = |threads: usize, whole: bool| {
        let mut env = Go1Env::new(Go1EnvConfig { threads, ..env_cfg(7) }, grid_bank()).unwrap();
        let nets = Nets::new(tch::Device::Cpu, &[32], env.obs_dim() as i64, 12, 0.5, 3);
        let mut acting = Acting::start(&mut env, 5, tch::Device::Cpu);
        let r = match whole {
            true => collect(&nets, &mut acting, &mut Whole(&mut env), 60, 0.99),
            false => collect(&nets, &mut acting, &mut env, 60, 0.99),
        };
        let mut m = r.to_message(0, 0).unwrap();
        m.counters.episode_returns.sort_by(f64::total_cmp);
        (m.counters.rollout_s, m.counters.env_s) = (0.0, 0.0);
        (m, env.tally(), acting.save().obs)
    };
    let (one, tally, last) = rollout(1, true);
    assert_eq!(one.obs.shape(), &[60, 7, env_cfg(7).observation.width() as u32 + 5][..]);
    assert!(tally.episodes >= 7, "{tally:?}");
    let gap = |a: &F32Array, b: &F32Array| {
        assert_eq!(a.shape(), b.shape());
        a.to_vec().iter().zip(b.to_vec()).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max)
    };
    for (threads, whole) in [(1, false), (3, false), (3, true)] {
        let (other, t, l) = rollout(threads, whole);
        let fields = [
            ("obs", &one.obs, &other.obs),
            ("actions", &one.actions, &other.actions),
            ("logp", &one.logp, &other.logp),
            ("values", &one.values, &other.values),
            ("rewards", &one.rewards, &other.rewards),
            ("dones", &one.dones, &other.dones),
            ("last_value", &one.last_value, &other.last_value),
        ];
        // A part's forward reads fewer rows than the whole batch's: libtorch's products may
        // round differently (about 5e-7 here), nothing more. A world in the wrong row, or
        // another world's noise, would be off by the width of the observation's values.
        let tolerance = if threads == 1 || whole { 0.0 } else { 1e-5 };
        for (name, a, b) in fields {
            assert!(gap(a, b) <= tolerance, "{name}: {} with {threads} threads, whole: {whole}", gap(a, b));
        }
        let (c, o) = (&one.counters, &other.counters);
        assert_eq!((c.episodes, c.falls, &c.episode_lengths), (o.episodes, o.falls, &o.episode_lengths));
        assert!((c.reward_sum - o.reward_sum).abs() < 1e-6 && (c.tracking_sq - o.tracking_sq).abs() < 1e-4);
        assert_eq!((t.episodes, t.falls, t.tracking_n), (tally.episodes, tally.falls, tally.tracking_n));
        assert_eq!(l.shape, last.shape);
        let last_gap = l.data.iter().zip(&last.data).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(last_gap <= tolerance, "the last observation: {last_gap}");
    }
}
