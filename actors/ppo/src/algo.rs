//! The PPO update: rollouts of `horizon` steps from every environment, generalised
//! advantage estimates, then `epochs` passes of `minibatches` clipped-surrogate steps,
//! with the learning rate adapted to keep the policy's KL step near `kl_target` (as in
//! rsl_rl, which the paper's "KL threshold 0.008" refers to).

use super::env::VecEnv;
use crate::adam::Adam;
use crate::state::{NamedTensor, RngState};
use dmcm_meta::device::DeviceSetting;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Mutex;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum PpoError {
    #[error("{0}")]
    Device(String),
    #[error(transparent)]
    Torch(#[from] tch::TchError),
    #[error("saved training state: {0}")]
    State(String),
}

/// A PPO learner's saved state (`Ppo::save_state`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoState {
    pub iteration: u64,
    pub lr: f64,
    pub rng: RngState,
    pub running: Vec<(f64, u64)>,
    pub obs: NamedTensor,
    pub actor: Vec<NamedTensor>,
    pub critic: Vec<NamedTensor>,
    /// Adam's first and second moments (in the variables' name order) and its step count.
    pub actor_moments: (Vec<NamedTensor>, Vec<NamedTensor>, u64),
    pub critic_moments: (Vec<NamedTensor>, Vec<NamedTensor>, u64),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    pub hidden: Vec<i64>,
    pub horizon: usize,
    pub lr: f64,
    pub kl_target: f64,
    pub gamma: f64,
    pub lambda: f64,
    pub clip: f64,
    pub entropy: f64,
    pub value_coef: f64,
    pub epochs: usize,
    pub minibatches: usize,
    pub max_grad_norm: f64,
    pub init_std: f64,
    pub seed: i64,
    /// Where the networks and the update run: `cpu` (default), `cuda`, `cuda:N` (the
    /// meta-learner's setting); the worlds step on the CPU either way.
    pub device: DeviceSetting,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            hidden: vec![256, 128, 64],
            horizon: 25,
            lr: 3e-4,
            kl_target: 0.008,
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            entropy: 0.001,
            value_coef: 1.0,
            epochs: 5,
            minibatches: 4,
            max_grad_norm: 1.0,
            init_std: 1.0,
            seed: 0,
            device: DeviceSetting::Cpu,
        }
    }
}

/// What one iteration did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationStats {
    pub iteration: u64,
    /// Mean reward per environment step of the rollout.
    pub mean_reward: f64,
    /// Episodes that ended during the rollout, and their mean return and length.
    pub episodes: u64,
    pub episode_return: Option<f64>,
    pub episode_length: Option<f64>,
    pub lr: f64,
    pub kl: f64,
    pub action_std: f64,
    /// Wall time of the rollout (simulation and inference), of its env steps alone, and
    /// of the update (s).
    pub rollout_s: f64,
    pub env_s: f64,
    pub update_s: f64,
}

/// What a saved policy's checkpoint carries besides its weights: the settings that
/// built it and the width of the observation it reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicySettings {
    pub ppo: PpoConfig,
    pub env: crate::go1_env::Go1EnvConfig,
    pub obs_dim: usize,
}

/// PyTorch's default `nn.Linear` initialisation (weights and biases uniform in
/// +-1/sqrt(fan_in)), which rsl_rl's networks use. tch's default (Kaiming for ReLU, with
/// no bias spread) is sqrt(6) times wider per layer: through four layers the untrained
/// policy's actions came out large enough to throw the robot over in under a second.
fn linear(p: nn::Path, input: i64, output: i64) -> nn::Linear {
    let bound = 1.0 / (input as f64).sqrt();
    let init = nn::Init::Uniform { lo: -bound, up: bound };
    nn::linear(p, input, output, nn::LinearConfig { ws_init: init, bs_init: Some(init), bias: true })
}

pub(crate) fn mlp(p: nn::Path, input: i64, hidden: &[i64], output: i64) -> nn::Sequential {
    let mut seq = nn::seq();
    let mut d = input;
    for (i, &h) in hidden.iter().enumerate() {
        seq = seq.add(linear(&p / format!("l{i}"), d, h)).add_fn(|x| x.elu());
        d = h;
    }
    seq.add(linear(&p / "out", d, output))
}

/// Actor and critic keep their own variables and optimiser, so that each one's gradient
/// is clipped on its own (a large value loss must not shrink the policy's step).
pub struct Ppo {
    pub cfg: PpoConfig,
    actor_vs: nn::VarStore,
    critic_vs: nn::VarStore,
    actor: nn::Sequential,
    critic: nn::Sequential,
    log_std: Tensor,
    actor_opt: Adam,
    critic_opt: Adam,
    lr: f64,
    obs: Tensor,
    /// Per environment: return and length of the episode in progress.
    running: Vec<(f64, u64)>,
    /// Action noise and minibatch order come from here, not libtorch's global generator,
    /// so that two learners in one process do not draw from each other's sequence.
    rng: ChaCha8Rng,
    pub iteration: u64,
    device: Device,
}

/// A var store's variables in the order of their names (the optimiser's and the saved
/// state's order).
fn by_name(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named
}

fn adam(vs: &nn::VarStore) -> Adam {
    Adam::new(by_name(vs).into_iter().map(|(_, t)| t).collect())
}

/// libtorch's generator seeds the initial weights: one learner at a time.
static INIT: Mutex<()> = Mutex::new(());

/// `n` standard normal draws (Box-Muller).
fn normals(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let (u, v): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random_range(0.0..1.0));
            ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
        })
        .collect()
}

/// One rollout's tensors, `[T, N, ..]`.
struct Rollout {
    obs: Tensor,
    actions: Tensor,
    logp: Tensor,
    values: Tensor,
    rewards: Tensor,
    dones: Tensor,
    last_value: Tensor,
}

impl Ppo {
    pub fn new(cfg: PpoConfig, env: &mut dyn VecEnv) -> Result<Ppo, PpoError> {
        let device = cfg.device.device().map_err(|e| PpoError::Device(e.to_string()))?;
        let guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
        tch::manual_seed(cfg.seed);
        let (actor_vs, critic_vs) = (nn::VarStore::new(device), nn::VarStore::new(device));
        let (o, a) = (env.obs_dim() as i64, env.act_dim() as i64);
        let actor = mlp(actor_vs.root() / "actor", o, &cfg.hidden, a);
        let critic = mlp(critic_vs.root() / "critic", o, &cfg.hidden, 1);
        let log_std = actor_vs.root().var("log_std", &[a], nn::Init::Const(cfg.init_std.ln()));
        let (actor_opt, critic_opt) = (adam(&actor_vs), adam(&critic_vs));
        drop(guard);
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed as u64);
        let obs = Tensor::from_slice(&env.reset()).view([env.envs() as i64, o]).to_device(device);
        let lr = cfg.lr;
        let running = vec![(0.0, 0); env.envs()];
        Ok(Ppo {
            cfg,
            actor_vs,
            critic_vs,
            actor,
            critic,
            log_std,
            actor_opt,
            critic_opt,
            lr,
            obs,
            running,
            rng,
            iteration: 0,
            device,
        })
    }

    /// Every weight of actor and critic, by name (`actor.l0.weight`, …, `log_std`), on
    /// the CPU.
    pub fn variables(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> = self
            .actor_vs
            .variables()
            .into_iter()
            .chain(self.critic_vs.variables())
            .map(|(n, t)| (n, t.to_device(Device::Cpu)))
            .collect();
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    fn log_prob(&self, mean: &Tensor, actions: &Tensor) -> Tensor {
        let std = self.log_std.exp();
        let z = (actions - mean) / &std;
        (z.square() * -0.5 - &self.log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(
            -1,
            false,
            Kind::Float,
        )
    }

    /// Everything the next iterations depend on (weights, optimiser moments, learning
    /// rate, iteration, random generator, the episodes in progress, the observation).
    pub fn save_state(&self) -> PpoState {
        let named = |vs: &nn::VarStore| -> Vec<NamedTensor> {
            by_name(vs).iter().map(|(n, t)| NamedTensor::of(n, t)).collect()
        };
        let moments = |opt: &Adam| {
            let (m, v) = opt.moments();
            let each = |ts: &[Tensor]| ts.iter().map(|t| NamedTensor::of("", t)).collect();
            (each(m), each(v), opt.t)
        };
        PpoState {
            iteration: self.iteration,
            lr: self.lr,
            rng: RngState::of(&self.rng),
            running: self.running.clone(),
            obs: NamedTensor::of("obs", &self.obs),
            actor: named(&self.actor_vs),
            critic: named(&self.critic_vs),
            actor_moments: moments(&self.actor_opt),
            critic_moments: moments(&self.critic_opt),
        }
    }

    /// Puts a saved state back into a learner built with the same settings.
    pub fn restore_state(&mut self, s: &PpoState) -> Result<(), PpoError> {
        let bad = PpoError::State;
        let device = self.device;
        let load = |vs: &mut nn::VarStore, saved: &[NamedTensor]| -> Result<(), PpoError> {
            let mut vars = vs.variables();
            if vars.len() != saved.len() {
                return Err(bad(format!("{} saved variables for {}", saved.len(), vars.len())));
            }
            tch::no_grad(|| {
                for n in saved {
                    let v = vars.get_mut(&n.name).ok_or_else(|| bad(format!("no variable {}", n.name)))?;
                    let t = n.tensor(device).map_err(bad)?;
                    if v.size() != t.size() {
                        return Err(bad(format!("{}: shape {:?} saved, {:?} here", n.name, t.size(), v.size())));
                    }
                    v.copy_(&t);
                }
                Ok(())
            })
        };
        load(&mut self.actor_vs, &s.actor)?;
        load(&mut self.critic_vs, &s.critic)?;
        let tensors = |ts: &[NamedTensor]| ts.iter().map(|t| t.tensor(device)).collect::<Result<Vec<_>, _>>();
        for (opt, (m, v, t)) in [(&mut self.actor_opt, &s.actor_moments), (&mut self.critic_opt, &s.critic_moments)] {
            opt.restore(&tensors(m).map_err(bad)?, &tensors(v).map_err(bad)?, *t).map_err(bad)?;
        }
        let obs = s.obs.tensor(device).map_err(bad)?;
        if obs.size() != self.obs.size() || s.running.len() != self.running.len() {
            return Err(bad(format!("a state of {:?} observations for {:?}", obs.size(), self.obs.size())));
        }
        self.obs = obs;
        self.running.clone_from(&s.running);
        self.rng = s.rng.rng();
        self.lr = s.lr;
        self.iteration = s.iteration;
        Ok(())
    }

    /// The critic's value of `[N, obs]` observations, `[N]`, on the CPU.
    pub fn value(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.critic.forward(&obs.to_device(self.device)).squeeze_dim(-1).to_device(Device::Cpu))
    }

    /// The policy's mean action for `[N, obs]` observations (deployment), on the CPU.
    pub fn act(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.actor.forward(&obs.to_device(self.device)).to_device(Device::Cpu))
    }

    fn collect(&mut self, env: &mut dyn VecEnv, stats: &mut IterationStats) -> Rollout {
        let (n, a) = (env.envs() as i64, env.act_dim() as i64);
        let (mut obs, mut actions, mut logp, mut values, mut rewards, mut dones) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        let (mut reward_sum, mut ep_returns, mut ep_lengths) = (0.0, vec![], vec![]);
        tch::no_grad(|| {
            for _ in 0..self.cfg.horizon {
                let mean = self.actor.forward(&self.obs);
                let noise =
                    Tensor::from_slice(&normals(&mut self.rng, (n * a) as usize)).view([n, a]).to_device(self.device);
                let action = &mean + noise * self.log_std.exp();
                let lp = self.log_prob(&mean, &action);
                let v = self.critic.forward(&self.obs).squeeze_dim(-1);
                let flat = Vec::<f32>::try_from(action.flatten(0, -1).to_device(Device::Cpu)).unwrap_or_default();
                let stepped = std::time::Instant::now();
                let out = env.step(&flat);
                stats.env_s += stepped.elapsed().as_secs_f64();
                for (i, (&r, &d)) in out.reward.iter().zip(&out.done).enumerate() {
                    reward_sum += r as f64;
                    self.running[i].0 += r as f64;
                    self.running[i].1 += 1;
                    if d {
                        ep_returns.push(self.running[i].0);
                        ep_lengths.push(self.running[i].1 as f64);
                        self.running[i] = (0.0, 0);
                    }
                }
                // A timeout is no terminal state: its return goes on past the cut, which
                // the value of the state the step started from stands in for (rsl_rl's
                // bootstrap), since the next observation is already the new episode's.
                let mut learn = out.reward.clone();
                if out.timeout.contains(&true) {
                    // Values come off the device only on the steps that need them.
                    let v_now = Vec::<f32>::try_from(v.to_device(Device::Cpu)).unwrap_or_default();
                    for (i, _) in out.timeout.iter().enumerate().filter(|(_, &t)| t) {
                        learn[i] += (self.cfg.gamma as f32) * v_now.get(i).copied().unwrap_or(0.0);
                    }
                }
                obs.push(self.obs.shallow_clone());
                actions.push(action);
                logp.push(lp);
                values.push(v);
                rewards.push(Tensor::from_slice(&learn).to_device(self.device));
                let done: Vec<f32> = out.done.iter().map(|&d| d as u8 as f32).collect();
                dones.push(Tensor::from_slice(&done).to_device(self.device));
                self.obs = Tensor::from_slice(&out.obs).view([n, env.obs_dim() as i64]).to_device(self.device);
            }
        });
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        stats.mean_reward = reward_sum / (self.cfg.horizon as f64 * n as f64);
        stats.episodes = ep_returns.len() as u64;
        stats.episode_return = mean(&ep_returns);
        stats.episode_length = mean(&ep_lengths);
        let last_value = tch::no_grad(|| self.critic.forward(&self.obs).squeeze_dim(-1));
        Rollout {
            obs: Tensor::stack(&obs, 0),
            actions: Tensor::stack(&actions, 0),
            logp: Tensor::stack(&logp, 0),
            values: Tensor::stack(&values, 0),
            rewards: Tensor::stack(&rewards, 0),
            dones: Tensor::stack(&dones, 0),
            last_value,
        }
    }

    /// Generalised advantage estimates and returns, `[T, N]` each.
    fn advantages(&self, r: &Rollout) -> (Tensor, Tensor) {
        let t = r.rewards.size()[0];
        let mut adv = Vec::with_capacity(t as usize);
        let mut next_value = r.last_value.shallow_clone();
        let mut gae = next_value.zeros_like();
        for i in (0..t).rev() {
            let not_done = 1.0 - r.dones.get(i);
            let delta = r.rewards.get(i) + &next_value * &not_done * self.cfg.gamma - r.values.get(i);
            gae = delta + gae * &not_done * (self.cfg.gamma * self.cfg.lambda);
            adv.push(gae.shallow_clone());
            next_value = r.values.get(i);
        }
        adv.reverse();
        let adv = Tensor::stack(&adv, 0);
        let returns = &adv + &r.values;
        (adv, returns)
    }

    /// One PPO iteration: a rollout, then the update.
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> IterationStats {
        let mut stats = IterationStats { iteration: self.iteration, ..Default::default() };
        let started = std::time::Instant::now();
        let r = self.collect(env, &mut stats);
        stats.rollout_s = started.elapsed().as_secs_f64();
        let started = std::time::Instant::now();
        let (adv, returns) = self.advantages(&r);
        let flat = |t: &Tensor, d: i64| if d == 0 { t.flatten(0, 1) } else { t.flatten(0, 1).view([-1, d]) };
        let (o, a) = (env.obs_dim() as i64, env.act_dim() as i64);
        let obs = flat(&r.obs, o);
        let actions = flat(&r.actions, a);
        let old_logp = flat(&r.logp, 0);
        let returns = flat(&returns, 0);
        let adv = flat(&adv, 0);
        let adv = (&adv - adv.mean(Kind::Float)) / (adv.std(true) + 1e-8);
        let total = obs.size()[0];
        let batch = (total / self.cfg.minibatches.max(1) as i64).max(1);
        let mut kl_last = 0.0;
        for _ in 0..self.cfg.epochs {
            let mut order: Vec<i64> = (0..total).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, self.rng.random_range(0..=i));
            }
            let perm = Tensor::from_slice(&order).to_device(self.device);
            for start in (0..total).step_by(batch as usize) {
                let idx = perm.narrow(0, start, batch.min(total - start));
                let (ob, ac, olp, ret, ad) = (
                    obs.index_select(0, &idx),
                    actions.index_select(0, &idx),
                    old_logp.index_select(0, &idx),
                    returns.index_select(0, &idx),
                    adv.index_select(0, &idx),
                );
                let mean = self.actor.forward(&ob);
                let lp = self.log_prob(&mean, &ac);
                let ratio = (&lp - &olp).exp();
                let surr = (&ratio * &ad).minimum(&(ratio.clamp(1.0 - self.cfg.clip, 1.0 + self.cfg.clip) * &ad));
                let value = self.critic.forward(&ob).squeeze_dim(-1);
                let value_loss = (&ret - value).square().mean(Kind::Float);
                let entropy =
                    (&self.log_std + 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln()).sum(Kind::Float);
                let loss = -surr.mean(Kind::Float) + value_loss * self.cfg.value_coef - entropy * self.cfg.entropy;
                // KL(old || new) estimate; adapt the step size before the update.
                let kl = tch::no_grad(|| {
                    let log_ratio = &lp - &olp;
                    (log_ratio.exp() - 1.0 - &log_ratio).mean(Kind::Float).double_value(&[])
                });
                kl_last = kl;
                if self.cfg.kl_target > 0.0 {
                    if kl > 2.0 * self.cfg.kl_target {
                        self.lr = (self.lr / 1.5).max(1e-5);
                    } else if kl < self.cfg.kl_target / 2.0 {
                        self.lr = (self.lr * 1.5).min(1e-2);
                    }
                }
                self.actor_opt.zero_grad();
                self.critic_opt.zero_grad();
                loss.backward();
                self.actor_opt.step(self.lr, self.cfg.max_grad_norm);
                self.critic_opt.step(self.lr, self.cfg.max_grad_norm);
            }
        }
        stats.lr = self.lr;
        stats.kl = kl_last;
        stats.update_s = started.elapsed().as_secs_f64();
        stats.action_std = self.log_std.exp().mean(Kind::Float).double_value(&[]);
        self.iteration += 1;
        stats
    }
}
