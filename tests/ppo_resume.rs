//! Resuming a PPO training: the saved state (weights, Adam moments, generators, every
//! world's MuJoCo state, cells and curriculum levels) brings a training back to where it
//! stopped, in the library and through the PPO learner actor's `state_path`/`resume`.

use dmcm_actors::ppo::{EnvState, Go1Env, Go1EnvConfig, IterationStats, Ppo, PpoConfig, PpoState};
use dmcm_common::schema::ModelCheckpoint;

fn env_cfg() -> Go1EnvConfig {
    // Short episodes on two terrain families with the curriculum: worlds fall, time out,
    // change cells and levels within the few iterations of the test.
    toml::from_str(
        "terrain_set = \"rl\"\nterrains = [0, 8, 9]\nproperty_sets = 2\nenvs = 6\nepisode_s = 0.4\ncurriculum = true\ncurriculum_up_m = 0.05",
    )
    .unwrap()
}

fn ppo_cfg() -> PpoConfig {
    PpoConfig { hidden: vec![16], horizon: 8, seed: 3, ..PpoConfig::default() }
}

fn untimed(s: IterationStats) -> IterationStats {
    IterationStats { rollout_s: 0.0, env_s: 0.0, update_s: 0.0, ..s }
}

fn weights(ppo: &Ppo) -> Vec<(String, Vec<f32>)> {
    ppo.variables().into_iter().map(|(n, t)| (n, Vec::<f32>::try_from(t.flatten(0, -1)).unwrap())).collect()
}

#[test]
fn a_resumed_training_repeats_the_iterations_of_an_uninterrupted_one() {
    resumed_repeats_uninterrupted(ppo_cfg());
}

#[test]
fn a_resumed_training_with_a_state_estimator_repeats_itself_estimator_included() {
    let estimator = Some(dmcm_actors::ppo::nets::EstimatorConfig { hidden: vec![8], ..Default::default() });
    resumed_repeats_uninterrupted(PpoConfig { estimator, ..ppo_cfg() });
}

#[test]
fn a_resumed_training_on_the_papers_observation_repeats_itself_past_frames_included() {
    let paper = Go1EnvConfig { observation: dmcm_actors::ppo::observation::ObservationKind::Paper, ..env_cfg() };
    resumed_repeats_uninterrupted_on(ppo_cfg(), paper);
}

fn resumed_repeats_uninterrupted(cfg: PpoConfig) {
    resumed_repeats_uninterrupted_on(cfg, env_cfg());
}

fn resumed_repeats_uninterrupted_on(cfg: PpoConfig, env: Go1EnvConfig) {
    let ppo_cfg = || cfg.clone();
    let env_cfg = || env.clone();
    // One libtorch thread: with the default (every core), the resumed iterations differed
    // from the uninterrupted ones in the ninth digit while this file's other tests ran.
    tch::set_num_threads(1);
    let mut env = Go1Env::new(env_cfg(), Default::default()).unwrap();
    let mut ppo = Ppo::new(ppo_cfg(), &mut env).unwrap();
    let straight: Vec<IterationStats> = (0..5).map(|_| untimed(ppo.iterate(&mut env))).collect();
    let straight_weights = weights(&ppo);

    let mut env = Go1Env::new(env_cfg(), Default::default()).unwrap();
    let mut ppo = Ppo::new(ppo_cfg(), &mut env).unwrap();
    for _ in 0..2 {
        ppo.iterate(&mut env);
    }
    // Through the bytes a state file holds.
    let bytes = rmp_serde::to_vec_named(&(ppo.save_state(), env.save_state())).unwrap();
    drop((ppo, env));
    let (ps, es): (PpoState, EnvState) = rmp_serde::from_slice(&bytes).unwrap();

    let mut env = Go1Env::new(env_cfg(), Default::default()).unwrap();
    let mut ppo = Ppo::new(ppo_cfg(), &mut env).unwrap();
    let fresh = untimed(ppo.iterate(&mut env));
    ppo.restore_state(&ps).unwrap();
    env.restore_state(&es).unwrap();
    let resumed: Vec<IterationStats> = (0..3).map(|_| untimed(ppo.iterate(&mut env))).collect();
    assert_eq!(resumed, straight[2..], "the resumed iterations differ from the uninterrupted ones");
    assert_eq!(weights(&ppo), straight_weights);
    assert!(straight.iter().map(|s| s.episodes).sum::<u64>() > 6, "episodes ended and began within the test");
    assert_ne!(fresh, straight[2], "a learner that was not restored runs other iterations");
}

#[test]
fn a_state_for_other_settings_is_refused_naming_what_differs() {
    let mut env = Go1Env::new(env_cfg(), Default::default()).unwrap();
    let ppo = Ppo::new(ppo_cfg(), &mut env).unwrap();
    let (ps, es) = (ppo.save_state(), env.save_state());
    let mut wide_env = Go1Env::new(Go1EnvConfig { envs: 8, ..env_cfg() }, Default::default()).unwrap();
    let e = wide_env.restore_state(&es).unwrap_err().to_string();
    assert!(e.contains("6 worlds saved, 8 here"), "{e}");
    let mut env = Go1Env::new(env_cfg(), Default::default()).unwrap();
    let mut wide = Ppo::new(PpoConfig { hidden: vec![32], ..ppo_cfg() }, &mut env).unwrap();
    let e = wide.restore_state(&ps).unwrap_err().to_string();
    assert!(e.contains("shape"), "{e}");
}

const WALKER: &str = r#"
run = "resume"
[[actor]]
name = "walker"
[actor.ppo_learner]
iterations = ITERATIONS
contexts = "none"
metrics_every = 2
resume = RESUME
policy_path = "DIR/final.ckpt"
state_path = "DIR/state.msgpack"
curve_path = "DIR/curve.csv"
[actor.ppo_learner.env]
terrain_set = "rl"
terrains = [0, 8]
property_sets = 2
envs = 4
episode_s = 0.4
[actor.ppo_learner.ppo]
hidden = [16]
horizon = 8
"#;

async fn run(dir: &std::path::Path, iterations: u64, resume: bool) -> serde_json::Value {
    let text = WALKER
        .replace("ITERATIONS", &iterations.to_string())
        .replace("RESUME", &resume.to_string())
        .replace("DIR", dir.to_str().unwrap());
    let t = dmcm::Topology::parse(std::path::Path::new("resume.toml"), &text).unwrap();
    let bus = std::sync::Arc::new(dmcm_common::bus::InProcessBus::new());
    dmcm::run_in_process(&t, bus).await.unwrap().actors["walker"].summary.clone()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ppo_learner_resumes_from_its_state_file_and_its_curve_goes_on() {
    let (straight, stopped) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    run(straight.path(), 6, false).await;
    run(stopped.path(), 4, true).await;
    let summary = run(stopped.path(), 6, true).await;
    assert_eq!(summary["iterations"], 6, "{summary}");
    let read = |d: &tempfile::TempDir| ModelCheckpoint::read(&d.path().join("final.ckpt")).unwrap();
    let (a, b) = (read(&straight), read(&stopped));
    assert_eq!((a.step, b.step), (6, 6));
    assert!(a.safetensors == b.safetensors, "the resumed policy's weights differ from the uninterrupted one's");
    let rows = |d: &tempfile::TempDir| {
        dmcm_actors::ppo_curve::read(&d.path().join("curve.csv"))
            .unwrap()
            .into_iter()
            .map(|r| (r.iteration, r.env_steps, r.mean_reward, r.episodes))
            .collect::<Vec<_>>()
    };
    assert_eq!(rows(&stopped), rows(&straight));
    assert_eq!(rows(&stopped).iter().map(|r| r.0).collect::<Vec<_>>(), [1, 3, 5]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resuming_a_training_that_already_ran_its_iterations_ends_at_once() {
    let dir = tempfile::tempdir().unwrap();
    run(dir.path(), 4, true).await;
    let weights = || ModelCheckpoint::read(&dir.path().join("final.ckpt")).unwrap().safetensors;
    let before = weights();
    for iterations in [4, 2] {
        let summary = run(dir.path(), iterations, true).await;
        assert_eq!(summary["iterations"], 4, "{summary}");
        assert!(weights() == before, "no iteration ran, the policy stays");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupt_state_file_is_named_and_left_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state.msgpack");
    std::fs::write(&state, b"not a state").unwrap();
    let text = WALKER.replace("ITERATIONS", "2").replace("RESUME", "true").replace("DIR", dir.path().to_str().unwrap());
    let t = dmcm::Topology::parse(std::path::Path::new("resume.toml"), &text).unwrap();
    let bus = std::sync::Arc::new(dmcm_common::bus::InProcessBus::new());
    let e = format!("{:#}", dmcm::run_in_process(&t, bus).await.unwrap_err());
    assert!(e.contains("state.msgpack") && e.contains("not a PPO training state"), "{e}");
    assert_eq!(std::fs::read(&state).unwrap(), b"not a state");
}
