//! Where an update's KL comes from: trains a few iterations of a topology's PPO learner
//! (its env and PPO settings, fewer worlds) from a policy, printing the KL of the first
//! minibatch (the rollout against the update, before any step) and of the last: with the
//! actor reading the estimator as it learns, with the estimator held still, and with the
//! actor reading the estimates it acted on (`update_reads = "acted"`).
//!   cargo run --release -p dmcm-ppo --example kl_probe -- <topology.toml> <policy.ckpt> [worlds] [iterations]
use dmcm_ppo::nets::UpdateReads;
use dmcm_ppo::{ContextBank, Go1Env, Go1EnvConfig, Ppo, PpoConfig};
use dmcm_schema::ModelCheckpoint;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (topology, policy) = (&args[1], &args[2]);
    let worlds: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(128);
    let iterations: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(4);
    let t: toml::Value = toml::from_str(&std::fs::read_to_string(topology)?)?;
    let learner = &t["actor"][0]["ppo_learner"];
    let mut env_cfg: Go1EnvConfig = learner["env"].clone().try_into()?;
    env_cfg.envs = worlds;
    let base: PpoConfig = learner["ppo"].clone().try_into()?;
    let ck = ModelCheckpoint::read(std::path::Path::new(policy))?;
    let variants = [
        ("learning", UpdateReads::Learning, None),
        ("held still", UpdateReads::Learning, Some(0.0)),
        ("acted", UpdateReads::Acted, None),
    ];
    for (variant, reads, estimator_lr) in variants {
        let mut cfg = base.clone();
        if let Some(e) = cfg.estimator.as_mut() {
            e.update_reads = reads;
            e.lr = estimator_lr.unwrap_or(e.lr);
        }
        let mut env = Go1Env::new(env_cfg.clone(), ContextBank::default())?;
        let mut ppo = Ppo::new(cfg, &mut env)?;
        let names: Vec<String> = ppo.variables().into_iter().map(|(n, _)| n).collect();
        let tensors = dmcm_meta::params::from_safetensors(&ck.safetensors, &names)?;
        ppo.start_from(&names.into_iter().zip(tensors).collect::<Vec<_>>())?;
        if variant == "learning" {
            print_obs_scale(&mut env, &ppo, 100)?;
        }
        for _ in 0..iterations {
            let s = ppo.iterate(&mut env);
            println!(
                "estimator {variant}: iteration {} lr {:.3e} kl_first {:.3e} kl_last {:.3e} std {:.4}",
                s.iteration, s.lr, s.kl_first, s.kl, s.action_std
            );
        }
    }
    Ok(())
}

/// Each observation column's mean |value| and max |value| over `steps` steps of the
/// policy's mean actions: the inputs' scale the first layer sees.
fn print_obs_scale(env: &mut Go1Env, ppo: &Ppo, steps: usize) -> Result<(), Box<dyn std::error::Error>> {
    use dmcm_ppo::VecEnv;
    let (n, d) = (env.envs(), env.obs_dim());
    let mut obs = env.reset();
    let (mut mean, mut max) = (vec![0f64; d], vec![0f64; d]);
    for _ in 0..steps {
        let a = ppo.act(&tch::Tensor::from_slice(&obs).view([n as i64, d as i64]));
        let flat = Vec::<f32>::try_from(a.flatten(0, -1))?;
        obs = env.step(&flat).obs;
        for (i, v) in obs.iter().enumerate() {
            let c = i % d;
            mean[c] += v.abs() as f64 / (n * steps) as f64;
            max[c] = max[c].max(v.abs() as f64);
        }
    }
    for c in 0..d {
        println!("obs {c:3}: mean |x| {:8.3}  max |x| {:8.3}", mean[c], max[c]);
    }
    Ok(())
}
