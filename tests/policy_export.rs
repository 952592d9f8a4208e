//! `dmcm go1 export`: the TorchScript and ONNX files compute the policy's actions (and
//! the estimator's estimates) to 1e-5 on observations recorded from the policy walking,
//! read back by libtorch (tch) and by a pure-Rust ONNX runtime (tract); `policy.json`
//! says what each observation column holds.

use dmcm_actors::go1::world::{home_pose, JOINT_NAMES};
use dmcm_actors::go1::{Command, Policy, Terrain, TerrainSet, World};
use dmcm_actors::meta::params::to_safetensors;
use dmcm_actors::ppo::export::{export, interface::PolicyInterface};
use dmcm_actors::ppo::observation::{columns, observe, ObsHistory, ObservationKind};
use dmcm_actors::ppo::{ContextBank, Go1Env, Go1EnvConfig, PolicySettings, Ppo, PpoConfig, TrainedPolicy};
use dmcm_common::schema::ModelCheckpoint;
use tch::Tensor;
use tract_onnx::prelude::*;

/// `steps` observations of `policy` walking on the climb set's first terrain (pits:
/// feet leave the ground, the history lags differ from the present).
fn recorded(policy: &mut TrainedPolicy, kind: ObservationKind, contexts: &[f32], steps: usize) -> Tensor {
    let terrain = Terrain::generate(TerrainSet::Climb, 0, 0).unwrap();
    let mut world = World::new(terrain, Default::default()).unwrap();
    world.reset().unwrap();
    let command = Command { vx: 0.5, vy: 0.0, yaw_rate: 0.2 };
    policy.reset();
    let (mut history, mut rows) = (ObsHistory::default(), Vec::new());
    for _ in 0..steps {
        let mut obs = Vec::new();
        observe(kind, &mut world, &command, &policy.last_action(), &mut history, contexts, &mut obs);
        rows.extend(obs);
        let q = policy.act(&mut world, &command);
        world.step(&q);
    }
    Tensor::from_slice(&rows).view([steps as i64, -1])
}

fn onnx_run(path: &std::path::Path, obs: &Tensor) -> Vec<f32> {
    let (n, w) = (obs.size()[0] as usize, obs.size()[1] as usize);
    let model = tract_onnx::onnx()
        .model_for_path(path)
        .unwrap()
        .with_input_fact(0, f32::fact([n, w]).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let data = Vec::<f32>::try_from(obs.flatten(0, -1)).unwrap();
    let input = tract_ndarray::Array2::from_shape_vec((n, w), data).unwrap().into_tensor();
    let out = model.run(tvec!(input.into())).unwrap();
    out[0].to_plain_array_view::<f32>().unwrap().iter().copied().collect()
}

fn torchscript_run(path: &std::path::Path, obs: &Tensor) -> Vec<f32> {
    let m = tch::CModule::load(path).unwrap();
    Vec::<f32>::try_from(m.forward_ts(&[obs]).unwrap().flatten(0, -1)).unwrap()
}

fn max_gap(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Both files of `name` in `dir` against `want` on `obs`.
fn files_reproduce(dir: &std::path::Path, name: &str, obs: &Tensor, want: &Tensor) {
    let want = Vec::<f32>::try_from(want.flatten(0, -1)).unwrap();
    let biggest = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(biggest > 0.1, "{name}: outputs this small ({biggest}) would make the comparison empty");
    let onnx = max_gap(&onnx_run(&dir.join(format!("{name}.onnx")), obs), &want);
    let ts = max_gap(&torchscript_run(&dir.join(format!("{name}.pt")), obs), &want);
    assert!(onnx <= 1e-5 && ts <= 1e-5, "{name}: ONNX off by {onnx}, TorchScript by {ts}");
    eprintln!("{name}: {} outputs up to {biggest}; ONNX (tract) off by at most {onnx}, TorchScript {ts}", want.len());
}

#[test]
fn the_trained_climbers_exported_files_act_as_it_does_on_its_own_walk() {
    // The third climb recipe's iteration 3900: the paper's observation and estimator.
    let ck = ModelCheckpoint::read(std::path::Path::new("data/results/go1/climb/trot-s0/climb-3900.ckpt")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let done = export(&ck, dir.path()).unwrap();
    let mut policy = TrainedPolicy::from_checkpoint(&ck).unwrap();
    let obs = recorded(&mut policy, ObservationKind::Paper, &[], 80);
    files_reproduce(dir.path(), "policy", &obs, &policy.mean_actions(&obs));
    files_reproduce(dir.path(), "estimator", &obs, &policy.estimates(&obs).unwrap());

    let read: PolicyInterface =
        serde_json::from_slice(&std::fs::read(dir.path().join("policy.json")).unwrap()).unwrap();
    assert_eq!(read, done.interface);
    let i = &done.interface;
    assert_eq!((i.observation.width, i.observation.columns.len()), (129, 129));
    assert_eq!(i.observation.estimated, vec![0, 1, 2, 48, 49, 50, 51, 52, 53, 54, 55, 56]);
    assert_eq!((i.action.scale, i.control.rate_hz, i.iteration), (0.25, 50.0, 3900));
    assert_eq!(i.action.joints, JOINT_NAMES.to_vec());
    assert_eq!(i.control.trained_property_set, "rl_joints");
    assert!(i.observation.contexts.is_empty());
}

#[test]
fn a_policy_with_contexts_and_no_estimator_exports_its_context_columns() {
    let kind = ObservationKind::Base;
    let cfg =
        Go1EnvConfig { observation: kind, ..toml::from_str("terrains = [0]\nproperty_sets = 1\nenvs = 2").unwrap() };
    let mut env = Go1Env::new(cfg.clone(), ContextBank::default()).unwrap();
    // Wide initial noise on the last layer is not what makes actions large: a std of 1
    // and these widths give actions of order 0.1-1, enough to compare.
    let ppo = Ppo::new(PpoConfig { hidden: vec![64, 32], seed: 9, ..PpoConfig::default() }, &mut env).unwrap();
    let contexts = vec![("terrain".to_string(), 2), ("robot".to_string(), 3)];
    let width = kind.width() + 5;
    // A policy trained on contexts reads them after the observation: widen its first layer.
    let vars = ppo.variables();
    let widened: Vec<(String, Tensor)> = vars
        .iter()
        .map(|(n, v)| match n.as_str() {
            "actor.l0.weight" | "critic.l0.weight" => (n.clone(), Tensor::cat(&[v, &(v.narrow(1, 0, 5) * 0.5)], 1)),
            _ => (n.clone(), v.shallow_clone()),
        })
        .collect();
    let named: Vec<(String, &Tensor)> = widened.iter().map(|(n, v)| (n.clone(), v)).collect();
    let settings = PolicySettings { ppo: ppo.cfg.clone(), env: cfg, obs_dim: width, contexts };
    let ck = ModelCheckpoint::with_settings("ppo/go1".into(), 7, &settings, to_safetensors(&named).unwrap()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let done = export(&ck, dir.path()).unwrap();
    let mut policy = TrainedPolicy::from_checkpoint_with_contexts(&ck).unwrap();
    let ctx = [0.3f32, -0.7, 1.1, 0.2, -0.4];
    policy.set_contexts(ctx.to_vec()).unwrap();
    let obs = recorded(&mut policy, kind, &ctx, 40);
    files_reproduce(dir.path(), "policy", &obs, &policy.mean_actions(&obs));
    let i = &done.interface;
    let spans: Vec<(&str, usize, usize)> =
        i.observation.contexts.iter().map(|c| (c.name.as_str(), c.first, c.width)).collect();
    assert_eq!(spans, vec![("terrain", 49, 2), ("robot", 51, 3)]);
    assert!(i.observation.estimated.is_empty() && i.files.estimator_onnx.is_none());
    assert!(!dir.path().join("estimator.onnx").exists());
}

/// The quantity a column's name says, before its scale (lag-0 columns only).
fn quantity(name: &str, world: &mut World, command: &Command, last: &[f64; 12]) -> f64 {
    let s = world.state();
    let axis = |n: &str| ["x", "y", "z"].iter().position(|a| name.ends_with(&format!(".{a}")) && name.starts_with(n));
    let joint = || JOINT_NAMES.iter().position(|j| name.ends_with(&format!("[{j}]"))).unwrap();
    let foot = || ["FR", "FL", "RR", "RL"].iter().position(|f| name.ends_with(&format!("[{f}]"))).unwrap();
    match name.split(['.', '[']).next().unwrap() {
        "base_lin_vel" => s.lin_vel[axis("base_lin_vel").unwrap()],
        "base_ang_vel" => s.ang_vel[axis("base_ang_vel").unwrap()],
        "projected_gravity" => s.gravity[axis("projected_gravity").unwrap()],
        "command" => match name {
            "command.vx" => command.vx,
            "command.vy" => command.vy,
            _ => command.yaw_rate,
        },
        "joint_pos" => s.q[joint()] - home_pose()[joint()],
        "joint_vel" => s.qd[joint()],
        "last_action" => last[joint()],
        "base_height" => world.clearance(),
        "foot_height" => world.foot_heights()[foot()],
        "foot_contact" => (world.foot_heights()[foot()] < dmcm_actors::go1::world::CONTACT_HEIGHT) as u8 as f64,
        other => panic!("a column of unknown quantity {other}: {name}"),
    }
}

#[test]
fn every_column_of_the_interface_is_the_quantity_it_names_at_its_scale_and_lag() {
    let kind = ObservationKind::Paper;
    let cols = columns(kind);
    assert_eq!(cols.len(), kind.width());
    let terrain = Terrain::generate(TerrainSet::Climb, 0, 0).unwrap();
    let mut world = World::new(terrain, Default::default()).unwrap();
    world.reset().unwrap();
    let command = Command { vx: 0.4, vy: -0.2, yaw_rate: 0.3 };
    let mut history = ObsHistory::default();
    let mut past: Vec<Vec<f32>> = Vec::new();
    for step in 0..8usize {
        // A changing action, so that every frame differs from the one before.
        let last: [f64; 12] = std::array::from_fn(|j| ((step * 12 + j) as f64 * 0.37).sin());
        let mut obs = Vec::new();
        observe(kind, &mut world, &command, &last, &mut history, &[], &mut obs);
        for c in cols.iter().filter(|c| c.lag == 0) {
            let want = c.scale * quantity(&c.name, &mut world, &command, &last);
            assert!((obs[c.index] as f64 - want).abs() < 1e-5, "{} reads {}, is {want}", c.name, obs[c.index]);
        }
        // A lagged column repeats its lag-0 twin of `lag` steps ago (the oldest early on).
        for c in cols.iter().filter(|c| c.lag > 0) {
            let twin = cols.iter().find(|t| t.lag == 0 && t.name == c.name).unwrap();
            let source = if step == 0 { &obs } else { &past[step.saturating_sub(c.lag)] };
            assert_eq!(obs[c.index], source[twin.index], "{} (lag {}) at step {step}", c.name, c.lag);
        }
        past.push(obs);
        world.step(&home_pose());
    }
}

#[test]
fn a_checkpoint_that_is_not_a_go1_policy_or_a_folder_that_is_a_file_is_refused_by_name() {
    let ck = ModelCheckpoint::with_settings("meta/DMCM".into(), 1, &0u8, Vec::new()).unwrap();
    let e = export(&ck, std::path::Path::new("/tmp")).unwrap_err().to_string();
    assert!(e.contains("`meta/DMCM` is not a Go1 PPO policy"), "{e}");
    let good = ModelCheckpoint::read(std::path::Path::new("data/results/go1/climb/trot-s0/climb-3900.ckpt")).unwrap();
    let file = tempfile::NamedTempFile::new().unwrap();
    let e = export(&good, file.path()).unwrap_err().to_string();
    assert!(e.contains(&file.path().display().to_string()), "{e}");
}
