//! The paper's policy evaluation (`dmcm go1 policy-eval`): its readings mean what they
//! say on controllers whose behaviour is known, trials repeat from their seed, and a
//! saved PPO policy acts as it did in training.

use dmcm::go1_policy_eval::{Plan, Suite};
use dmcm_actors::go1::world::home_pose;
use dmcm_actors::go1::{Command, Policy, World};
use dmcm_actors::meta::params::to_safetensors;
use dmcm_actors::ppo::observation::{observe, ObsHistory, ObservationKind};
use dmcm_actors::ppo::policy_eval::{evaluate, PolicyEvalError};
use dmcm_actors::ppo::{paper_conditions, Condition, Controller, Go1Env, Go1EnvConfig, PolicySettings, Ppo, PpoConfig};
use dmcm_actors::ppo::{AdaptedContextPolicy, ContextAdapter, ContextBank, ContextData, TrainedPolicy, Trot};
use dmcm_common::schema::ModelCheckpoint;

/// Holds the home pose: stands where it starts.
struct Stand;

impl Policy for Stand {
    fn reset(&mut self) {}
    fn act(&mut self, _world: &mut World, _command: &Command) -> [f64; 12] {
        home_pose()
    }
}

impl Controller for Stand {
    fn action_scale(&self) -> f64 {
        0.25
    }
}

fn condition(name: &str) -> Condition {
    paper_conditions().into_iter().find(|c| c.name == name).unwrap()
}

fn stand() -> Result<Box<dyn Controller>, PolicyEvalError> {
    Ok(Box::new(Stand))
}

fn trot() -> Result<Box<dyn Controller>, PolicyEvalError> {
    Ok(Box::new(Trot::new()))
}

#[test]
fn a_robot_that_stands_survives_every_trial_and_goes_nowhere() {
    let c = condition("stairs_0.27");
    let r = evaluate(&c, &stand, 6, 4.0, 2, 0, 0).unwrap();
    assert_eq!((r.trials, r.successes), (6, 6), "{r:?}");
    assert!((r.lifespan - 1.0).abs() < 1e-12, "{r:?}");
    assert!(r.distance_success.unwrap() < 0.3 && r.ground_gain_m.abs() < 1e-9, "{r:?}");
    // Standing against commands of 0.4-0.6 m/s forward: the error is the command itself.
    assert!(r.velocity_rmse > 0.38 && r.velocity_rmse < 0.65, "{r:?}");
}

#[test]
fn the_trot_walks_the_low_stairs_and_a_heavy_payload_costs_it_lifespan() {
    let light = evaluate(&condition("payload_0kg"), &trot, 8, 10.0, 2, 0, 0).unwrap();
    let heavy = evaluate(&condition("payload_9kg"), &trot, 8, 10.0, 2, 0, 0).unwrap();
    assert!(light.distance_success.unwrap_or(0.0) > 2.0, "{light:?}");
    assert!(light.lifespan > heavy.lifespan + 0.2, "0 kg {light:?}\n9 kg {heavy:?}");
    assert!(light.reward > heavy.reward, "0 kg {light:?}\n9 kg {heavy:?}");
}

#[test]
fn trials_repeat_from_their_seed() {
    let c = condition("ood_terrain");
    let a = evaluate(&c, &trot, 4, 3.0, 2, 7, 0).unwrap();
    assert_eq!(a, evaluate(&c, &trot, 4, 3.0, 1, 7, 0).unwrap(), "threads must not change the trials");
    assert_ne!(a, evaluate(&c, &trot, 4, 3.0, 2, 8, 0).unwrap());
}

fn saved_policy(env: &Go1EnvConfig, ppo: &Ppo, obs_dim: usize) -> ModelCheckpoint {
    saved_policy_with(env, ppo, obs_dim, Vec::new())
}

fn saved_policy_with(env: &Go1EnvConfig, ppo: &Ppo, obs_dim: usize, contexts: Vec<(String, usize)>) -> ModelCheckpoint {
    let vars = ppo.variables();
    let named: Vec<(String, &tch::Tensor)> = vars.iter().map(|(n, v)| (n.clone(), v)).collect();
    let settings = PolicySettings { ppo: ppo.cfg.clone(), env: env.clone(), obs_dim, contexts };
    ModelCheckpoint::with_settings("ppo/go1".into(), 3, &settings, to_safetensors(&named).unwrap()).unwrap()
}

#[test]
fn a_saved_policy_acts_as_the_trained_one() {
    saved_acts_as_trained(ObservationKind::Base, None);
}

#[test]
fn a_saved_policy_with_a_state_estimator_acts_as_the_trained_one() {
    saved_acts_as_trained(
        ObservationKind::Base,
        Some(dmcm_actors::ppo::nets::EstimatorConfig { hidden: vec![16], ..Default::default() }),
    );
}

#[test]
fn a_saved_policy_on_the_papers_observation_with_its_estimator_acts_as_the_trained_one() {
    let columns = dmcm_actors::ppo::observation::PAPER_ESTIMATED_COLUMNS.to_vec();
    let estimator = dmcm_actors::ppo::nets::EstimatorConfig { hidden: vec![16], columns, ..Default::default() };
    saved_acts_as_trained(ObservationKind::Paper, Some(estimator));
}

fn saved_acts_as_trained(kind: ObservationKind, estimator: Option<dmcm_actors::ppo::nets::EstimatorConfig>) {
    let cfg = Go1EnvConfig {
        observation: kind,
        ..toml::from_str("terrains = [0]\nproperty_sets = 1\nenvs = 2\nepisode_s = 1.0").unwrap()
    };
    let mut env = Go1Env::new(cfg.clone(), ContextBank::default()).unwrap();
    let ppo =
        Ppo::new(PpoConfig { hidden: vec![32, 16], seed: 5, estimator, ..PpoConfig::default() }, &mut env).unwrap();
    let ck = saved_policy(&cfg, &ppo, kind.width());
    let mut policy = TrainedPolicy::from_checkpoint(&ck).unwrap();

    let terrain = dmcm_actors::go1::Terrain::generate(cfg.terrain_set, 0, 0).unwrap();
    let mut world = World::new(terrain, Default::default()).unwrap();
    world.reset().unwrap();
    let command = Command { vx: 0.5, vy: 0.1, yaw_rate: -0.3 };
    policy.reset();
    let mut history = ObsHistory::default();
    // Past the paper's longest lag (4 steps), so the past frames differ from the present.
    for _ in 0..7 {
        let mut obs = Vec::new();
        // The observation after the previous action: the last action is the policy's own.
        let last = policy.last_action();
        observe(kind, &mut world, &command, &last, &mut history, &[], &mut obs);
        assert_eq!(obs.len(), kind.width());
        let mean = ppo.act(&tch::Tensor::from_slice(&obs).view([1, -1]));
        let want: Vec<f32> = Vec::try_from(mean.flatten(0, -1)).unwrap();
        let q = policy.act(&mut world, &command);
        let home = home_pose();
        for j in 0..12 {
            let a = (q[j] - home[j]) / cfg.action_scale;
            assert!((a - (want[j] as f64).clamp(-10.0, 10.0)).abs() < 1e-5, "joint {j}: {a} vs {}", want[j]);
        }
        world.step(&q);
    }
}

#[test]
fn a_policy_that_reads_contexts_is_refused_with_the_reason() {
    let cfg: Go1EnvConfig = toml::from_str("terrains = [0]\nproperty_sets = 1\nenvs = 1").unwrap();
    let mut env = Go1Env::new(cfg.clone(), ContextBank::default()).unwrap();
    let ppo = Ppo::new(PpoConfig { hidden: vec![8], ..PpoConfig::default() }, &mut env).unwrap();
    let ck = saved_policy(&cfg, &ppo, dmcm_actors::ppo::go1_env::BASE_OBS + 40);
    let e = TrainedPolicy::from_checkpoint(&ck).err().unwrap().to_string();
    assert!(e.contains("40 context values"), "{e}");
    let meta = ModelCheckpoint { model: "meta/DMCM".into(), ..ck };
    let e = TrainedPolicy::from_checkpoint(&meta).err().unwrap().to_string();
    assert!(e.contains("meta/DMCM") && e.contains("ppo/go1"), "{e}");
}

#[test]
fn an_unknown_condition_is_named_with_the_ones_there_are() {
    let only = ["stairs".to_string()];
    let plan = Plan {
        suite: Suite::Paper,
        policy: "trot",
        trials: 1,
        episode_s: 1.0,
        threads: 1,
        seed: 0,
        only: &only,
        contexts: None,
        keep: 0,
    };
    let e = dmcm::go1_policy_eval::run(&plan).unwrap_err().to_string();
    assert!(e.contains("`stairs`") && e.contains("stairs_0.27") && e.contains("payload_9kg"), "{e}");
    assert!(e.contains("walk_flat") && e.contains("walk_waves_0.04") && e.contains("rl_walk_flat"), "{e}");
}

const VANILLA: &str = r#"
run = "vanilla"
[[actor]]
name = "policy"
[actor.ppo_learner]
iterations = 6
contexts = "none"
metrics_every = 1
policy_path = "FINAL"
best_policy_path = "BEST"
[actor.ppo_learner.env]
terrains = [0]
property_sets = 2
envs = 4
episode_s = 0.5
[actor.ppo_learner.ppo]
hidden = [16]
horizon = 10
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ppo_learner_keeps_its_best_policy_and_policy_eval_reads_it() {
    let dir = tempfile::tempdir().unwrap();
    let (final_path, best_path) = (dir.path().join("final.ckpt"), dir.path().join("best.ckpt"));
    let text = VANILLA.replace("FINAL", final_path.to_str().unwrap()).replace("BEST", best_path.to_str().unwrap());
    let p = &run_vanilla(&text).await.unwrap();
    let best = p["best_episode_return"].as_f64().unwrap();
    for end in ["first", "last"] {
        if let Some(r) = p[end]["episode_return"].as_f64() {
            assert!(best >= r, "best {best} below the {end} window's {r}: {p}");
        }
    }
    let (best_ck, final_ck) = (ModelCheckpoint::read(&best_path).unwrap(), ModelCheckpoint::read(&final_path).unwrap());
    assert_eq!(Some(best_ck.step), p["best_iteration"].as_u64(), "{p}");
    assert_eq!(final_ck.step, 6);
    let only = ["stairs_0.27".to_string()];
    let plan = Plan {
        suite: Suite::Paper,
        policy: best_path.to_str().unwrap(),
        trials: 2,
        episode_s: 0.5,
        threads: 1,
        seed: 0,
        only: &only,
        contexts: None,
        keep: 0,
    };
    let e = dmcm::go1_policy_eval::run(&plan).unwrap();
    assert_eq!((e.conditions.len(), e.conditions[0].trials), (1, 2));
}

async fn run_vanilla(text: &str) -> Result<serde_json::Value, String> {
    let t = dmcm::Topology::parse(std::path::Path::new("vanilla.toml"), text).map_err(|e| e.to_string())?;
    let report = dmcm::run_in_process(&t, std::sync::Arc::new(dmcm_common::bus::InProcessBus::new()))
        .await
        .map_err(|e| format!("{e:#}"))?;
    Ok(report.actors["policy"].summary.clone())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_learner_started_from_a_policy_acts_as_it_and_other_shapes_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let at = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let with = |final_: &str, init: Option<&str>, hidden: &str| {
        let t = VANILLA.replace("FINAL", &at(final_)).replace("BEST", &at(&format!("best-{final_}")));
        let t = t.replace("hidden = [16]", &format!("hidden = {hidden}"));
        match init {
            Some(p) => t.replace("\npolicy_path = ", &format!("\ninit_policy = \"{p}\"\npolicy_path = ")),
            None => t,
        }
    };
    run_vanilla(&with("trained.ckpt", None, "[16]")).await.unwrap();
    let first_reward = |p: &serde_json::Value| p["first"]["mean_reward"].as_f64().unwrap();
    let fresh = run_vanilla(&with("fresh.ckpt", None, "[16]")).await.unwrap();
    let started = run_vanilla(&with("started.ckpt", Some(&at("trained.ckpt")), "[16]")).await.unwrap();
    // The same seed: only the starting weights differ, so the first rollouts do too.
    assert_ne!(first_reward(&fresh), first_reward(&started), "{fresh} / {started}");
    let e = run_vanilla(&with("other.ckpt", Some(&at("trained.ckpt")), "[8]")).await.unwrap_err();
    assert!(e.contains("init_policy") && e.contains("trained.ckpt") && e.contains("shape"), "{e}");
    let e = run_vanilla(&with("none.ckpt", Some(&at("missing.ckpt")), "[16]")).await.unwrap_err();
    assert!(e.contains("init_policy") && e.contains("missing.ckpt"), "{e}");
}

#[test]
fn a_payload_lowers_the_standing_robots_mean_body_height() {
    // The same robots (trial by trial) with 0 and 9 kg on their back: the PD joints give.
    let light = evaluate(&condition("payload_0kg"), &stand, 4, 2.0, 2, 0, 0).unwrap();
    let heavy = evaluate(&condition("payload_9kg"), &stand, 4, 2.0, 2, 0, 0).unwrap();
    assert!(heavy.mean_body_height < light.mean_body_height - 0.002, "{light:?} / {heavy:?}");
    assert!(light.mean_body_height > 0.15 && light.mean_body_height < 0.45, "{light:?}");
}

#[test]
fn kept_trials_go_to_an_mcap_that_foxglove_reads() {
    let c = condition("stairs_0.27");
    let r = evaluate(&c, &stand, 3, 1.0, 2, 0, 2).unwrap();
    assert_eq!(r.trajectories.iter().map(|t| t.trial).collect::<Vec<_>>(), [0, 1]);
    let t = &r.trajectories[0];
    assert_eq!(t.poses.len(), 51, "the start and one pose per control step");
    assert!(!t.blocks.is_empty(), "the stairs' steps go with the trial");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("watch.mcap");
    let n = dmcm::go1_trajectories::write(&path, &[(c.name.clone(), r.trajectories.clone())]).unwrap();
    assert_eq!(n, 2 * (51 + 1));
    let bytes = std::fs::read(&path).unwrap();
    let mut trunk = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!((schema.encoding.as_str(), m.channel.message_encoding.as_str()), ("jsonschema", "json"));
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if m.channel.topic == "/stairs_0.27/trial_0/trunk" {
            assert_eq!(schema.name, "foxglove.FrameTransform");
            trunk.push([v["translation"]["x"].as_f64().unwrap(), v["translation"]["z"].as_f64().unwrap()]);
        } else if m.channel.topic == "/stairs_0.27/trial_0/scene" {
            assert_eq!(schema.name, "foxglove.SceneUpdate");
            assert_eq!(v["entities"][1]["cubes"].as_array().unwrap().len(), t.blocks.len());
        }
    }
    assert_eq!(trunk.len(), 51);
    assert_eq!(trunk[50], [t.poses[50].0[0], t.poses[50].0[2]]);
}

#[test]
fn the_walking_check_asks_the_default_robot_to_walk_ahead_on_flat_ground_and_4_cm_waves() {
    use dmcm_actors::go1::{PropertySet, Terrain, TerrainKind};
    let walk = dmcm_actors::ppo::walk_conditions();
    let kinds: Vec<(TerrainKind, f64)> = walk
        .iter()
        .map(|c| {
            let t = Terrain::generate(c.terrain_set, c.terrain, 0).unwrap();
            (t.spec.kind, t.spec.level)
        })
        .collect();
    assert_eq!(kinds, [(TerrainKind::Flat, 0.0), (TerrainKind::Wavy, 0.04)]);
    for c in &walk {
        assert_eq!((c.robots, c.payload_kg), (PropertySet::Default, None));
        let plan = c.commands.plan(1000, 7);
        for k in (0..1000).step_by(50) {
            let cmd = plan.at(k);
            assert!((0.5..=1.0).contains(&cmd.vx) && cmd.vy == 0.0 && cmd.yaw_rate == 0.0, "{cmd:?}");
        }
    }
    // The RL-range check: the same ground and commands, a robot of the RL range per trial.
    let rl = dmcm_actors::ppo::rl_walk_conditions();
    assert_eq!(rl.len(), walk.len());
    for (r, w) in rl.iter().zip(&walk) {
        assert_eq!(r.name, format!("rl_{}", w.name));
        assert_eq!((r.terrain_set, r.terrain, r.commands, r.payload_kg), (w.terrain_set, w.terrain, w.commands, None));
        assert_eq!(r.robots, PropertySet::Rl);
    }
}

/// An untrained DMCM dynamics model of the Go1's shapes: terrain and robot contexts of 2.
fn dynamics_model() -> ModelCheckpoint {
    let cfg: dmcm_actors::meta::MetaConfig = toml::from_str(
        r#"
        method = "dmcm"
        hidden = [16]
        inner_steps = 2
        inner_lr = 0.1
        meta_lr = 0.001
        tasks_per_step = 4
        warmup = 2
        eval_rounds = 2
        recombination = true
        seed = 3
        contexts = [
          { name = "terrain", dim = 2, layer = 0, factors = ["terrain"] },
          { name = "robot", dim = 2, layer = 0, factors = ["robot"] },
        ]
        "#,
    )
    .unwrap();
    let names = vec!["terrain".to_string(), "robot".to_string()];
    let learner = dmcm_actors::meta::Learner::new(cfg, &names, (45, 33), 1).unwrap();
    learner.checkpoint(&names).unwrap()
}

fn context_policy(width: usize) -> ModelCheckpoint {
    context_policy_of(width, Vec::new())
}

fn context_policy_of(width: usize, layout: Vec<(String, usize)>) -> ModelCheckpoint {
    let cfg: Go1EnvConfig = toml::from_str("terrains = [0]\nproperty_sets = 1\nenvs = 1").unwrap();
    let obs = dmcm_actors::ppo::go1_env::BASE_OBS + width;
    let ppo = Ppo::learner(PpoConfig { hidden: vec![16], seed: 2, ..PpoConfig::default() }, obs, 12).unwrap();
    saved_policy_with(&cfg, &ppo, obs, layout)
}

fn flat_world(payload_kg: f64) -> World {
    let terrain = dmcm_actors::go1::Terrain::generate(dmcm_actors::go1::TerrainSet::Rl, 0, 0).unwrap();
    let props = dmcm_actors::go1::RobotProperties { payload_kg, ..Default::default() };
    World::new(terrain, props).unwrap()
}

#[test]
fn a_context_policy_reads_the_contexts_its_own_world_gives() {
    let data = ContextData { steps: 300, points: 100, ..Default::default() };
    let mut adapter = ContextAdapter::from_checkpoint(&dynamics_model(), data).unwrap();
    assert_eq!(adapter.width(), 4);
    let light = adapter.contexts(&flat_world(0.0), 5).unwrap();
    assert_eq!(light.len(), 4);
    // The same world and seed give the same contexts; another robot's data others.
    assert_eq!(light, adapter.contexts(&flat_world(0.0), 5).unwrap());
    assert_ne!(light, adapter.contexts(&flat_world(6.0), 5).unwrap());
    assert!(light.iter().any(|v| *v != 0.0), "adaptation moved the contexts from zero: {light:?}");

    // The policy reads them: prepare sets exactly what the adapter gives for the world.
    let policy = TrainedPolicy::from_checkpoint_with_contexts(&context_policy(4)).unwrap();
    let mut ctl = AdaptedContextPolicy::new(policy, adapter).unwrap();
    ctl.prepare(&flat_world(0.0), 5).unwrap();
    assert_eq!(ctl.contexts(), light.as_slice());

    // Widths that do not match are refused, naming both.
    let wide = TrainedPolicy::from_checkpoint_with_contexts(&context_policy(40)).unwrap();
    let e = AdaptedContextPolicy::new(wide, ContextAdapter::from_checkpoint(&dynamics_model(), data).unwrap())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("40") && e.contains("adapts 4"), "{e}");
    // So are contexts of the same width under other names or in another order, where the
    // policy recorded what it was trained on.
    let named = |l: &[(&str, usize)]| l.iter().map(|(n, d)| (n.to_string(), *d)).collect::<Vec<_>>();
    let adapter = || ContextAdapter::from_checkpoint(&dynamics_model(), data).unwrap();
    let same =
        TrainedPolicy::from_checkpoint_with_contexts(&context_policy_of(4, named(&[("terrain", 2), ("robot", 2)])));
    AdaptedContextPolicy::new(same.unwrap(), adapter()).unwrap();
    let swapped = context_policy_of(4, named(&[("robot", 2), ("terrain", 2)]));
    let e = AdaptedContextPolicy::new(TrainedPolicy::from_checkpoint_with_contexts(&swapped).unwrap(), adapter())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains(r#"("robot", 2), ("terrain", 2)"#) && e.contains(r#"("terrain", 2), ("robot", 2)"#), "{e}");
    // So is a task too short for its points.
    let short = ContextData { steps: 150, points: 100, ..Default::default() };
    let e = ContextAdapter::from_checkpoint(&dynamics_model(), short).err().unwrap().to_string();
    assert!(e.contains("150") && e.contains("100"), "{e}");
}

#[test]
fn wrong_contexts_move_only_the_contexts_of_the_factor_they_name() {
    use dmcm_actors::go1::{PropertySet, TerrainSet};
    use dmcm_actors::ppo::ContextOrigin;
    let data = ContextData { steps: 300, points: 100, ..Default::default() };
    let mut adapter = ContextAdapter::from_checkpoint(&dynamics_model(), data).unwrap();
    // The model's order: terrain (2 values), then robot (2).
    let (own, heavy) = (adapter.contexts(&flat_world(0.0), 5).unwrap(), adapter.contexts(&flat_world(6.0), 5).unwrap());
    let payload = ContextOrigin { payload_kg: Some(6.0), ..Default::default() };
    let moved = adapter.contexts_from(&flat_world(0.0), &payload, 5).unwrap();
    assert_eq!((&moved[..2], &moved[2..]), (&own[..2], &heavy[2..]), "terrain own, robot the heavy robot's");
    assert_ne!(moved, own);
    // Nothing moved: the trial's own contexts.
    assert_eq!(adapter.contexts_from(&flat_world(0.0), &ContextOrigin::default(), 5).unwrap(), own);
    // The terrain from the waves: the robot's context stays the trial's own.
    let waves = ContextOrigin { terrain: Some((TerrainSet::Rl, 6)), ..Default::default() };
    let moved = adapter.contexts_from(&flat_world(0.0), &waves, 5).unwrap();
    assert_eq!(&moved[2..], &own[2..]);
    assert_ne!(&moved[..2], &own[..2]);
    // Both moved: the other world's contexts whole, a robot drawn per trial seed.
    let both = ContextOrigin { robot: Some(PropertySet::Rl), ..waves };
    let (a, b) = (
        adapter.contexts_from(&flat_world(0.0), &both, 5).unwrap(),
        adapter.contexts_from(&flat_world(0.0), &both, 6).unwrap(),
    );
    assert!(a[..2] != own[..2] && a[2..] != own[2..] && a != b, "{a:?} {b:?} {own:?}");
}

#[test]
fn a_context_policy_is_evaluated_with_its_contexts_and_refused_without() {
    let (policy, dynamics) = (context_policy(4), dynamics_model());
    let data = ContextData { steps: 300, points: 100, ..Default::default() };
    let make = move || -> Result<Box<dyn Controller>, PolicyEvalError> {
        let p = TrainedPolicy::from_checkpoint_with_contexts(&policy)?;
        Ok(Box::new(AdaptedContextPolicy::new(p, ContextAdapter::from_checkpoint(&dynamics, data)?)?))
    };
    let c = condition("payload_0kg");
    let one = evaluate(&c, &make, 3, 1.0, 1, 4, 0).unwrap();
    assert_eq!(one.trials, 3);
    assert_eq!(one, evaluate(&c, &make, 3, 1.0, 2, 4, 0).unwrap(), "threads must not change the trials");
    // Without a context source the trial does not run on made-up contexts.
    let bare = context_policy(4);
    let without = move || -> Result<Box<dyn Controller>, PolicyEvalError> {
        Ok(Box::new(TrainedPolicy::from_checkpoint_with_contexts(&bare)?))
    };
    let e = evaluate(&c, &without, 1, 1.0, 1, 4, 0).err().unwrap().to_string();
    assert!(e.contains("4 context values") && e.contains("--dynamics"), "{e}");
}

#[test]
fn a_robot_resting_on_its_knees_shows_in_the_leg_contact_share() {
    // Held at the home pose under PD (Kp 20) the trunk sags and the rear knees come down
    // on the ground (tests/go1_world.rs); the trot keeps its legs moving and its knees up
    // most of the time. Flat ground: the walk check's first condition.
    let flat = dmcm_actors::ppo::walk_conditions().into_iter().next().unwrap();
    let low = evaluate(&flat, &stand, 2, 2.0, 2, 0, 0).unwrap();
    let walking = evaluate(&flat, &trot, 2, 2.0, 2, 0, 0).unwrap();
    eprintln!("stand {} trot {}", low.leg_contact_share, walking.leg_contact_share);
    assert!(low.leg_contact_share > 0.5, "{low:?}");
    assert!(walking.leg_contact_share < 0.5 * low.leg_contact_share, "{walking:?}");
}

/// The walking check's flat ground with a payload of `kg` attached at `at_s`.
fn changing(at_s: f64, kg: f64) -> Condition {
    let flat = dmcm_actors::ppo::walk_conditions().swap_remove(0);
    let change = Some(dmcm_actors::ppo::policy_eval::Change { at_s, add_payload_kg: kg, add_kp: 0.0 });
    Condition { name: "changing".into(), change, ..flat }
}

#[test]
fn a_payload_attached_mid_episode_changes_the_robot_there_and_nowhere_else() {
    use dmcm_actors::ppo::policy_eval::Episode;
    let c = changing(0.5, 6.0);
    let mut ctl = Stand;
    let mut e = Episode::start(&c, &mut ctl, 0, 50, 0, false).unwrap();
    while e.steps_taken() < 25 {
        assert_eq!(e.world().props.payload_kg, 0.0);
        e.step(&mut ctl).unwrap();
    }
    let before = e.world().base_position();
    e.step(&mut ctl).unwrap();
    assert_eq!(e.world().props.payload_kg, 6.0, "the payload is on from step 25");
    // The world was rebuilt in the state it was in: one control step on, not a jump.
    let moved = (0..3).map(|i| (e.world().base_position()[i] - before[i]).abs()).fold(0.0, f64::max);
    assert!(moved < 0.01, "the trunk jumped {moved} m at the change");
    while e.step(&mut ctl).unwrap() {}
    let t = e.end();
    let (rmse, height, steps) = t.after_change().expect("readings after the change");
    assert_eq!(steps, 25);
    assert!(rmse > 0.3 && height > 0.1, "standing against a walking command: {rmse} {height}");

    // Over trials: the same trials as without a change up to it, then a heavier robot
    // that stands lower; the readings after the change count only its steps.
    let with = evaluate(&changing(1.0, 6.0), &stand, 3, 2.0, 1, 0, 0).unwrap();
    let without = evaluate(&changing(1.0, 0.0), &stand, 3, 2.0, 1, 0, 0).unwrap();
    let (a, b) = (with.after_change.unwrap(), without.after_change.unwrap());
    assert_eq!((a.reached, b.reached), (3, 3));
    assert!(a.mean_body_height < b.mean_body_height - 0.002, "{a:?} / {b:?}");
    assert!(with.online.is_none(), "no online counts for a controller that reads none");

    // A drop of the PD stiffness, the same way.
    let kp = dmcm_actors::ppo::policy_eval::Change { at_s: 0.1, add_payload_kg: 0.0, add_kp: -5.0 };
    let c = Condition { change: Some(kp), ..changing(0.1, 0.0) };
    let mut e = Episode::start(&c, &mut ctl, 0, 10, 0, false).unwrap();
    let kp_at = |e: &Episode| e.world().props.kp;
    let default_kp = dmcm_actors::go1::properties::DEFAULT_KP;
    while e.steps_taken() < 5 {
        assert_eq!(kp_at(&e), default_kp);
        e.step(&mut ctl).unwrap();
    }
    e.step(&mut ctl).unwrap();
    assert_eq!((kp_at(&e), e.world().props.payload_kg), (default_kp - 5.0, 0.0));
}

#[test]
fn online_contexts_adapt_on_the_trials_own_transitions_once_the_window_is_full() {
    use dmcm_actors::meta::online::OnlineSettings;
    use dmcm_actors::ppo::{OnlineContextPolicy, OnlineReading};
    let (policy, dynamics) = (context_policy(4), dynamics_model());
    let data = ContextData { steps: 300, points: 100, ..Default::default() };
    let reading = |window, max_age_s| OnlineReading {
        settings: OnlineSettings { window, every: 10, rounds: 1, adapt: vec!["robot".into()] },
        max_age_s,
    };
    let make_with = |r: OnlineReading| {
        let (policy, dynamics) = (policy.clone(), dynamics.clone());
        move || -> Result<Box<dyn Controller>, PolicyEvalError> {
            let p = TrainedPolicy::from_checkpoint_with_contexts(&policy)?;
            let (learner, _) = dmcm_actors::meta::Learner::from_checkpoint(&dynamics).unwrap();
            let start = ContextAdapter::from_checkpoint(&dynamics, data)?;
            Ok(Box::new(OnlineContextPolicy::new(p, start, learner, r.clone())?))
        }
    };
    let c = changing(0.5, 6.0);
    let r = evaluate(&c, &make_with(reading(30, 0.5)), 2, 1.2, 1, 0, 0).unwrap();
    let o = r.online.expect("online counts");
    // Per trial that lives its 60 steps: 59 transitions (the last step's ends the trial),
    // a window of 30 full at the 30th, then every 10: 30, 40, 50 -> 3 updates; the first
    // 30 steps act on the start contexts, none stale (the adaptation is in the step).
    let lived: u64 = (r.lifespan * 60.0 * 2.0).round() as u64;
    assert_eq!(o.fresh_reads + o.before_first + o.stale_reads, lived, "{o:?}");
    assert_eq!(r.successes, 2, "the untrained policy stands its 1.2 s: {r:?}");
    assert_eq!((o.updates, o.before_first, o.stale_reads, o.failed_updates), (6, 60, 0, 0), "{o:?}");
    // A context policy with the same start contexts but none adapted online acts
    // otherwise once the first online contexts come.
    let fixed = move || -> Result<Box<dyn Controller>, PolicyEvalError> {
        let p = TrainedPolicy::from_checkpoint_with_contexts(&context_policy(4))?;
        Ok(Box::new(AdaptedContextPolicy::new(p, ContextAdapter::from_checkpoint(&dynamics_model(), data)?)?))
    };
    let f = evaluate(&c, &fixed, 2, 1.2, 1, 0, 0).unwrap();
    assert_ne!(f.velocity_rmse, r.velocity_rmse, "online contexts changed nothing");
    // A context the model lacks is refused by name.
    let bad = OnlineReading {
        settings: OnlineSettings { window: 30, every: 10, rounds: 1, adapt: vec!["payload".into()] },
        max_age_s: 0.5,
    };
    let e = make_with(bad)().err().unwrap().to_string();
    assert!(e.contains("\"payload\"") && e.contains("robot"), "{e}");
}

#[test]
fn a_change_of_ground_puts_the_stairs_at_its_distance_and_reads_after_the_trunk_passes_it() {
    use dmcm_actors::ppo::policy_eval::{condition_named, Episode};
    let c = condition_named("change_ground_stairs_0.05_at_5m").unwrap();
    let mut ctl = Stand;
    let e = Episode::start(&c, &mut ctl, 0, 10, 0, false).unwrap();
    let ground = &e.world().terrain;
    assert_eq!(ground.height_at(4.9, 0.0), 0.0, "flat ground before 5 m");
    assert!((ground.height_at(5.1, 0.0) - 0.05).abs() < 1e-9, "the first 5 cm tread at 5 m");
    // A robot that stands never gets there; the shipped vanilla walker does, and climbs.
    let stood = evaluate(&c, &stand, 2, 4.0, 1, 0, 0).unwrap();
    assert_eq!(stood.after_change.unwrap().reached, 0);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/data/results/go1/policy-variants/from-walk/rl-vanilla-best.ckpt");
    let ck = ModelCheckpoint::read(std::path::Path::new(path)).unwrap();
    let walker =
        move || -> Result<Box<dyn Controller>, PolicyEvalError> { Ok(Box::new(TrainedPolicy::from_checkpoint(&ck)?)) };
    let walked = evaluate(&c, &walker, 2, 14.0, 1, 0, 0).unwrap();
    let after = walked.after_change.unwrap();
    assert_eq!(after.reached, 2, "{walked:?}");
    assert!(walked.ground_gain_m > 0.04, "{walked:?}");
    assert!(after.mean_body_height > 0.1, "{after:?}");
}

/// A scripted "climber": each control step it carries the trunk `step_m` further out of
/// the pit along +x, level, at the home height over the ground there, and holds the home
/// pose (a lift, not a gait: it tests the climbing rule, not a policy). With `tip_at_m`
/// it tips the trunk over once it has been carried that far.
struct Lift {
    step_m: f64,
    tip_at_m: Option<f64>,
}

impl Policy for Lift {
    fn reset(&mut self) {}
    fn act(&mut self, world: &mut World, _command: &Command) -> [f64; 12] {
        let x = world.base_position()[0] + self.step_m;
        let ground = world.terrain.height_at(x, 0.0).max(world.terrain.height_at(x + 0.25, 0.0));
        let tipped = self.tip_at_m.is_some_and(|at| x >= at);
        let qp = world.data.qpos_mut();
        qp[0] = x;
        qp[1] = 0.0;
        qp[2] = ground + 0.32;
        // Level, facing +x; tipped: rolled 90 degrees.
        let q = if tipped { [0.7071, 0.7071, 0.0, 0.0] } else { [1.0, 0.0, 0.0, 0.0] };
        qp[3..7].copy_from_slice(&q);
        world.data.qvel_mut().fill(0.0);
        world.data.forward();
        home_pose()
    }
}

impl Controller for Lift {
    fn action_scale(&self) -> f64 {
        0.25
    }
}

fn climb(name: &str) -> Condition {
    dmcm_actors::ppo::climb_conditions().into_iter().find(|c| c.name == name).unwrap()
}

#[test]
fn the_climbing_rule_counts_a_climb_to_the_rim_and_not_standing_at_the_first_riser_or_a_fall_on_the_way() {
    use dmcm_actors::ppo::policy_eval::climb_rule;
    assert!(climb_rule(2.16, 2.16, true));
    assert!(!climb_rule(2.16, 2.16, false), "climbed, then fell");
    assert!(!climb_rule(0.27, 2.16, true), "one riser of eight");

    let c = climb("climb_0.27");
    // Standing in the pit: every trial lives, none climbs.
    let still = evaluate(&c, &stand, 4, 3.0, 2, 0, 0).unwrap();
    assert_eq!((still.successes, still.no_falls), (0, 4), "{still:?}");
    assert_eq!(still.climb_rim_m, Some(8.0 * 0.27));
    assert!(still.max_ground_gain_m.abs() < 1e-9, "{still:?}");
    // Carried out of the pit at 0.5 m/s: 3.98 m to the rim in 8 s of the 10.
    let lift =
        || -> Result<Box<dyn Controller>, PolicyEvalError> { Ok(Box::new(Lift { step_m: 0.01, tip_at_m: None })) };
    let out = evaluate(&c, &lift, 3, 10.0, 1, 0, 0).unwrap();
    assert_eq!((out.successes, out.no_falls), (3, 3), "{out:?}");
    assert!((out.max_ground_gain_m - 2.16).abs() < 1e-9, "{out:?}");
    // Carried halfway up, then tipped over: it gained ground but fell, so no climb.
    let tip =
        || -> Result<Box<dyn Controller>, PolicyEvalError> { Ok(Box::new(Lift { step_m: 0.01, tip_at_m: Some(2.5) })) };
    let fell = evaluate(&c, &tip, 3, 10.0, 1, 0, 0).unwrap();
    assert_eq!((fell.successes, fell.no_falls), (0, 0), "{fell:?}");
    assert!(fell.max_ground_gain_m > 0.5 && fell.max_ground_gain_m < 2.16, "{fell:?}");
    // A straight-flight condition still counts trials without a fall.
    let flight = evaluate(&condition("stairs_0.27"), &stand, 2, 2.0, 1, 0, 0).unwrap();
    assert_eq!((flight.successes, flight.no_falls, flight.climb_rim_m), (2, 2, None));
}

#[test]
fn heading_commands_turn_the_trial_towards_its_heading_and_the_drift_reads_the_yaw_left_over() {
    // Standing still: the commanded yaw (up to 0.6 rad/s towards the heading) is all
    // error, and the trunk ends off the heading its commands integrate to.
    let still = evaluate(&climb("climb_0.27"), &stand, 4, 4.0, 2, 0, 0).unwrap();
    assert!(still.yaw_rate_rmse > 0.1, "{still:?}");
    assert!(still.heading_drift_deg > 10.0, "{still:?}");
    // The straight-ahead walking check asks for no yaw: standing has none to miss.
    let walk = dmcm_actors::ppo::walk_conditions().swap_remove(0);
    let r = evaluate(&walk, &stand, 2, 2.0, 1, 0, 0).unwrap();
    assert!(r.yaw_rate_rmse < 0.05 && r.heading_drift_deg < 3.0, "{r:?}");
}

#[test]
fn the_papers_climbing_counts_stand_beside_climbs_only_never_beside_trials_that_did_not_fall() {
    let only = ["stairs_0.27".to_string(), "climb_0.27".to_string()];
    let plan = Plan {
        suite: Suite::Climb,
        policy: "trot",
        trials: 2,
        episode_s: 0.5,
        threads: 1,
        seed: 0,
        only: &only,
        contexts: None,
        keep: 0,
    };
    let e = dmcm::go1_policy_eval::run(&plan).unwrap();
    let text = dmcm::go1_policy_eval::text(&e);
    let at = text.find("climb_0.27 (success: climbed").expect(&text);
    let (flight, climb) = text.split_at(at);
    assert!(flight.contains("stairs_0.27 (success: no fall)") && flight.contains("the paper counts climbs"), "{text}");
    assert!(!flight.contains("paper vanilla"), "a no-fall count beside the paper's climbs:\n{text}");
    assert!(climb.contains("paper vanilla") && climb.contains("2.16 m"), "{text}");
}

#[test]
fn the_joint_conditions_give_every_trials_robot_the_stiff_joints_or_the_weak_motor_and_leave_the_rest() {
    use dmcm_actors::ppo::policy_eval::{Episode, STIFF_JOINTS, WEAK_MOTOR};
    let all = dmcm_actors::ppo::joint_conditions();
    let names: Vec<&str> = all.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "walk_flat",
            "walk_flat_stiff_joints",
            "walk_flat_weak_motor",
            "climb_0.27",
            "climb_0.27_stiff_joints",
            "climb_0.27_weak_motor",
            "climb_pit_0.07",
            "climb_pit_0.07_stiff_joints",
            "climb_pit_0.07_weak_motor"
        ]
    );
    let robot = |name: &str, i: usize| {
        let c = all.iter().find(|c| c.name == name).unwrap();
        let mut ctl = Stand;
        Episode::start(c, &mut ctl, i, 10, 0, false).unwrap().world().props
    };
    for (i, at) in [(0, "climb_0.27"), (1, "climb_0.27"), (2, "climb_pit_0.07")] {
        let (nominal, stiff, weak) =
            (robot(at, i), robot(&format!("{at}_stiff_joints"), i), robot(&format!("{at}_weak_motor"), i));
        assert_eq!((stiff.joints, weak.joints), (STIFF_JOINTS, WEAK_MOTOR));
        assert_eq!(
            dmcm_actors::go1::RobotProperties { joints: nominal.joints, ..stiff },
            nominal,
            "the same robot otherwise"
        );
    }
    assert_eq!(robot("walk_flat", 0).joints, dmcm_actors::go1::properties::NOMINAL_JOINTS);
}

#[test]
fn the_climbing_ladder_runs_every_pit_of_the_stair_training_easiest_first() {
    let ladder = dmcm_actors::ppo::climb_ladder_conditions();
    let names: Vec<&str> = ladder.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names.len(), 10, "{names:?}");
    assert_eq!((names[0], names[9]), ("climb_pit_0.05", "climb_pit_0.27"));
    // Standing in the easiest pit climbs nothing; its rim is eight 5 cm risers up.
    let r = evaluate(&ladder[0], &stand, 2, 1.0, 1, 0, 0).unwrap();
    assert_eq!((r.successes, r.no_falls), (0, 2), "{r:?}");
    assert!((r.climb_rim_m.unwrap() - 0.4).abs() < 1e-9, "{r:?}");
}
