//! The PPO update: rollouts of `horizon` steps from every environment, generalised
//! advantage estimates, then `epochs` passes of `minibatches` clipped-surrogate steps,
//! with the learning rate adapted to keep the policy's KL step near `kl_target` (as in
//! rsl_rl, which the paper's "KL threshold 0.008" refers to).

use super::env::VecEnv;
use crate::adam::Adam;
use crate::nets::{EstimatorConfig, Nets, Precision, UpdatePrecision, UpdateReads};
use crate::rollout::{collect, Acting, ActingState, Rollout};
use crate::state::{NamedTensor, RngState};
use crate::update::{actor_step, with_critic, Minibatch, UpdateThreads};
use dmcm_meta::device::DeviceSetting;
use dmcm_meta::IntraOpThreads;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Kind, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum PpoError {
    #[error("{0}")]
    Device(String),
    #[error(transparent)]
    Torch(#[from] tch::TchError),
    #[error("saved training state: {0}")]
    State(String),
    #[error("rollout: {0}")]
    Rollout(String),
    #[error("policy weights: {0}")]
    Weights(String),
}

/// A PPO learner's saved state (`Ppo::save_state`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoState {
    pub iteration: u64,
    pub lr: f64,
    /// The minibatch order's generator.
    pub rng: RngState,
    /// The acting state of the learner's own worlds (none when workers act).
    pub acting: Option<ActingState>,
    pub actor: Vec<NamedTensor>,
    pub critic: Vec<NamedTensor>,
    /// Adam's first and second moments (in the variables' name order) and its step count.
    pub actor_moments: (Vec<NamedTensor>, Vec<NamedTensor>, u64),
    pub critic_moments: (Vec<NamedTensor>, Vec<NamedTensor>, u64),
    /// The state estimator's weights and moments (none without one).
    #[serde(default)]
    pub estimator: Vec<NamedTensor>,
    #[serde(default)]
    pub estimator_moments: Option<(Vec<NamedTensor>, Vec<NamedTensor>, u64)>,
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
    /// A concurrent state estimator (`[ppo.estimator]`): the actor reads estimates of the
    /// trunk's velocity and height, not the simulator's values. None: off.
    pub estimator: Option<EstimatorConfig>,
    /// The update's weight products: `auto` (default: bf16 on a CPU with bf16 dot
    /// products, else f32), `f32` or `bf16` (mixed precision: weights, optimiser and
    /// losses stay f32; `nets::Precision`, `nets::UpdatePrecision`).
    pub update_precision: UpdatePrecision,
    /// Actor and critic side by side on threads of their own in each minibatch step
    /// (`apart`, default) or one after the other (`together`): `update::UpdateThreads`.
    pub update_threads: UpdateThreads,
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
            estimator: None,
            update_precision: UpdatePrecision::Auto,
            update_threads: UpdateThreads::Apart,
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
    /// The KL estimate of the update's first minibatch, before any step: what the
    /// rollout's log-probabilities and the update's disagree by (0 when they agree).
    #[serde(default)]
    pub kl_first: f64,
    pub action_std: f64,
    /// Falls, squared velocity error and its steps during the rollout, and the worlds'
    /// mean terrain level at its end.
    #[serde(default)]
    pub falls: u64,
    #[serde(default)]
    pub tracking_sq: f64,
    #[serde(default)]
    pub tracking_n: u64,
    #[serde(default)]
    pub terrain_level: f64,
    /// The state estimator's loss (MSE on the true values) in the update's last minibatch.
    #[serde(default)]
    pub estimator_loss: Option<f64>,
    /// Wall time of the rollout (simulation and inference; summed over workers' rollouts),
    /// of its env steps alone, and of the update (s).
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
    /// The contexts the observation ends with, in order: name and width (none for a
    /// vanilla policy, and in checkpoints written before the names were kept).
    #[serde(default)]
    pub contexts: Vec<(String, usize)>,
}

impl PolicySettings {
    /// How many context values the observation ends with (0: vanilla); `obs_dim` is at
    /// least the observation's own width (`policy_eval::policy_settings` checks it).
    pub fn context_width(&self) -> usize {
        self.obs_dim - self.env.observation.width()
    }

    /// `base` with the command ranges this policy was trained under (its worlds' vx, vy
    /// and yaw rate): what it walks for context data.
    pub fn trained_commands(&self, base: dmcm_go1::CommandSchedule) -> dmcm_go1::CommandSchedule {
        let e = &self.env;
        dmcm_go1::CommandSchedule {
            vx: [e.vx.0, e.vx.1],
            vy: [e.vy.0, e.vy.1],
            yaw_rate: [e.yaw_rate.0, e.yaw_rate.1],
            ..base
        }
    }
}

/// PPO: the networks it trains, their optimisers, the adaptive learning rate, and (when
/// it steps worlds of its own) the acting state of those worlds. A learner fed by rollout
/// workers has no worlds: `update` takes the rollouts they sent.
pub struct Ppo {
    pub cfg: PpoConfig,
    nets: Nets,
    actor_opt: Adam,
    critic_opt: Adam,
    estimator_opt: Option<Adam>,
    /// `cfg.update_precision` on the networks' device.
    precision: Precision,
    lr: f64,
    acting: Option<Acting>,
    /// Minibatch order comes from here (and the action noise from `Acting`'s), not
    /// libtorch's global generator, so that two learners in one process do not draw
    /// from each other's sequence.
    rng: ChaCha8Rng,
    pub iteration: u64,
    obs_dim: i64,
    act_dim: i64,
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

/// The rollouts' counters summed into one iteration's statistics.
fn tally(rollouts: &[Rollout], stats: &mut IterationStats) {
    let (mut steps, mut worlds, mut level) = (0i64, 0i64, 0.0);
    let (mut returns, mut lengths) = (Vec::new(), Vec::new());
    for r in rollouts {
        let c = &r.counters;
        let (t, n) = r.shape();
        steps += t * n;
        worlds += n;
        level += c.terrain_level * n as f64;
        stats.mean_reward += c.reward_sum;
        returns.extend_from_slice(&c.episode_returns);
        lengths.extend_from_slice(&c.episode_lengths);
        stats.falls += c.falls;
        stats.tracking_sq += c.tracking_sq;
        stats.tracking_n += c.tracking_n;
        stats.rollout_s += c.rollout_s;
        stats.env_s += c.env_s;
    }
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    stats.mean_reward /= steps.max(1) as f64;
    stats.episodes = returns.len() as u64;
    stats.episode_return = mean(&returns);
    stats.episode_length = mean(&lengths);
    stats.terrain_level = level / worlds.max(1) as f64;
}

impl Ppo {
    /// A learner that steps `env`'s worlds itself.
    pub fn new(cfg: PpoConfig, env: &mut dyn VecEnv) -> Result<Ppo, PpoError> {
        let mut ppo = Ppo::learner(cfg, env.obs_dim(), env.act_dim())?;
        ppo.acting = Some(Acting::start(env, ppo.cfg.seed as u64, ppo.nets.device));
        Ok(ppo)
    }

    /// A learner without worlds, for rollouts from workers (`update`).
    pub fn learner(cfg: PpoConfig, obs_dim: usize, act_dim: usize) -> Result<Ppo, PpoError> {
        let device = cfg.device.device().map_err(|e| PpoError::Device(e.to_string()))?;
        let (o, a) = (obs_dim as i64, act_dim as i64);
        if let Some(e) = &cfg.estimator {
            e.check(o).map_err(PpoError::Weights)?;
        }
        let nets = Nets::with_estimator(device, &cfg.hidden, o, a, cfg.init_std, cfg.seed, cfg.estimator.as_ref());
        let (actor_opt, critic_opt) = (adam(&nets.actor_vs), adam(&nets.critic_vs));
        let estimator_opt = nets.estimator.as_ref().map(|(vs, _)| adam(vs));
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed as u64);
        let (lr, precision) = (cfg.lr, cfg.update_precision.on(device));
        Ok(Ppo {
            cfg,
            nets,
            actor_opt,
            critic_opt,
            estimator_opt,
            precision,
            lr,
            acting: None,
            rng,
            iteration: 0,
            obs_dim: o,
            act_dim: a,
        })
    }

    /// The precision the update's products take (`update_precision` on this device).
    pub fn update_precision(&self) -> Precision {
        self.precision
    }

    /// Every weight of actor and critic, by name (`actor.l0.weight`, …, `log_std`), on
    /// the CPU.
    pub fn variables(&self) -> Vec<(String, Tensor)> {
        self.nets.variables()
    }

    /// Everything the next iterations depend on (weights, optimiser moments, learning
    /// rate, iteration, random generator, and the acting state of its own worlds).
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
            acting: self.acting.as_ref().map(Acting::save),
            actor: named(&self.nets.actor_vs),
            critic: named(&self.nets.critic_vs),
            actor_moments: moments(&self.actor_opt),
            critic_moments: moments(&self.critic_opt),
            estimator: self.nets.estimator.as_ref().map(|(vs, _)| named(vs)).unwrap_or_default(),
            estimator_moments: self.estimator_opt.as_ref().map(moments),
        }
    }

    /// Puts a saved state back into a learner built with the same settings.
    pub fn restore_state(&mut self, s: &PpoState) -> Result<(), PpoError> {
        let bad = PpoError::State;
        let device = self.nets.device;
        let named = s
            .actor
            .iter()
            .chain(&s.critic)
            .chain(&s.estimator)
            .map(|n| n.tensor(device).map(|t| (n.name.clone(), t)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(bad)?;
        self.nets.load(&named).map_err(bad)?;
        let tensors = |ts: &[NamedTensor]| ts.iter().map(|t| t.tensor(device)).collect::<Result<Vec<_>, _>>();
        for (opt, (m, v, t)) in [(&mut self.actor_opt, &s.actor_moments), (&mut self.critic_opt, &s.critic_moments)] {
            opt.restore(&tensors(m).map_err(bad)?, &tensors(v).map_err(bad)?, *t).map_err(bad)?;
        }
        match (&mut self.estimator_opt, &s.estimator_moments) {
            (Some(opt), Some((m, v, t))) => {
                opt.restore(&tensors(m).map_err(bad)?, &tensors(v).map_err(bad)?, *t).map_err(bad)?
            }
            (None, None) => {}
            _ => return Err(bad("a state with and a learner without a state estimator, or the reverse".into())),
        }
        match (&mut self.acting, &s.acting) {
            (Some(acting), Some(saved)) => acting.restore(saved, device)?,
            (None, None) => {}
            (Some(_), None) => return Err(bad("a state without worlds for a learner with worlds".into())),
            (None, Some(_)) => return Err(bad("a state with worlds for a learner without worlds".into())),
        }
        self.rng = s.rng.rng();
        self.lr = s.lr;
        self.iteration = s.iteration;
        Ok(())
    }

    /// Starts from a trained policy's weights (`Nets::load_widened`: the observation may
    /// have gained contexts at its end); optimiser, iteration and generator stay fresh.
    pub fn start_from(&mut self, named: &[(String, Tensor)]) -> Result<(), PpoError> {
        self.nets.load_widened(named).map_err(PpoError::State)
    }

    /// The critic's value of `[N, obs]` observations, `[N]`, on the CPU.
    pub fn value(&self, obs: &Tensor) -> Tensor {
        self.nets.value(obs)
    }

    /// The policy's mean action for `[N, obs]` observations (deployment), on the CPU.
    pub fn act(&self, obs: &Tensor) -> Tensor {
        self.nets.act(obs)
    }

    /// One PPO iteration on its own worlds: a rollout, then the update.
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> IterationStats {
        let (seed, device) = (self.cfg.seed as u64, self.nets.device);
        let acting = self.acting.get_or_insert_with(|| Acting::start(env, seed, device));
        let r = collect(&self.nets, acting, env, self.cfg.horizon, self.cfg.gamma);
        self.update(&[r])
    }

    /// The update on rollouts of the current policy (or, from workers, of a recent one:
    /// the clipped ratio is taken against the log-probabilities of the policy that
    /// acted, which the rollouts carry).
    pub fn update(&mut self, rollouts: &[Rollout]) -> IterationStats {
        let mut stats = IterationStats { iteration: self.iteration, ..Default::default() };
        tally(rollouts, &mut stats);
        let started = std::time::Instant::now();
        let apart = self.cfg.update_threads.apart_on(self.nets.device);
        let _threads = apart.then(|| IntraOpThreads::set(1));
        let (o, a) = (self.obs_dim, self.act_dim);
        let flat = |t: &Tensor, d: i64| if d == 0 { t.flatten(0, 1) } else { t.flatten(0, 1).view([-1, d]) };
        let (mut obs, mut actions, mut old_logp, mut returns, mut adv) = (vec![], vec![], vec![], vec![], vec![]);
        for r in rollouts {
            let (ad, ret) = r.advantages(self.cfg.gamma, self.cfg.lambda);
            obs.push(flat(&r.obs, o));
            actions.push(flat(&r.actions, a));
            old_logp.push(flat(&r.logp, 0));
            returns.push(flat(&ret, 0));
            adv.push(flat(&ad, 0));
        }
        let (obs, actions, old_logp) = (Tensor::cat(&obs, 0), Tensor::cat(&actions, 0), Tensor::cat(&old_logp, 0));
        let (returns, adv) = (Tensor::cat(&returns, 0), Tensor::cat(&adv, 0));
        let adv = (&adv - adv.mean(Kind::Float)) / (adv.std(true) + 1e-8);
        // The estimates the actor acted on, before the estimator's steps move them.
        let actor_input = match &self.cfg.estimator {
            Some(e) if e.update_reads == UpdateReads::Acted => Some(self.nets.actor_input(&obs)),
            _ => None,
        };
        let total = obs.size()[0];
        let batch = (total / self.cfg.minibatches.max(1) as i64).max(1);
        let (mut kl_last, mut kl_first) = (0.0, None);
        let (nets, cfg, precision) = (&self.nets, &self.cfg, self.precision);
        let (actor_opt, lr, rng) = (&mut self.actor_opt, &mut self.lr, &mut self.rng);
        let estimator_opt = &mut self.estimator_opt;
        with_critic(nets, &mut self.critic_opt, cfg, precision, apart, |critic| {
            for _ in 0..cfg.epochs {
                let mut order: Vec<i64> = (0..total).collect();
                for i in (1..order.len()).rev() {
                    order.swap(i, rng.random_range(0..=i));
                }
                let perm = Tensor::from_slice(&order).to_device(nets.device);
                for start in (0..total).step_by(batch as usize) {
                    let idx = perm.narrow(0, start, batch.min(total - start));
                    let mb = Minibatch {
                        obs: obs.index_select(0, &idx),
                        actor_input: actor_input.as_ref().map(|t| t.index_select(0, &idx)),
                        actions: actions.index_select(0, &idx),
                        old_logp: old_logp.index_select(0, &idx),
                        returns: returns.index_select(0, &idx),
                        adv: adv.index_select(0, &idx),
                    };
                    critic.begin(&mb);
                    kl_last = actor_step(nets, actor_opt, lr, cfg, precision, &mb, |lr| critic.step(lr));
                    kl_first.get_or_insert(kl_last);
                    // The estimator learns from the true values of the same minibatch.
                    if let (Some((_, e)), Some(opt), Some(ecfg)) =
                        (&nets.estimator, &mut *estimator_opt, &cfg.estimator)
                    {
                        opt.zero_grad();
                        let l = e.loss(&mb.obs);
                        l.backward();
                        opt.step(ecfg.lr, cfg.max_grad_norm);
                        stats.estimator_loss = Some(l.double_value(&[]));
                    }
                    critic.end();
                }
            }
        });
        stats.lr = self.lr;
        stats.kl = kl_last;
        stats.kl_first = kl_first.unwrap_or(0.0);
        stats.update_s = started.elapsed().as_secs_f64();
        stats.action_std = self.nets.log_std.exp().mean(Kind::Float).double_value(&[]);
        self.iteration += 1;
        stats
    }
}
