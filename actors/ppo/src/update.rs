//! One minibatch step of the PPO update. The actor and the critic share no weights and
//! have optimisers of their own, so their forwards, backwards and steps need not wait
//! for each other: on a CPU with two or more libtorch threads each runs on a thread of
//! its own with one libtorch thread. Their products are too small for two libtorch
//! threads to speed one network much (the update ran 1.2-1.4 times as fast on two threads
//! as on one); two networks side by side use both cores. The result is the same either way.

use crate::adam::Adam;
use crate::algo::PpoConfig;
use crate::nets::{Mlp, Nets};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// How the update's minibatch steps run the two networks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpdateThreads {
    /// Actor and critic each on a thread of its own, one libtorch thread each, where the
    /// networks are on the CPU and libtorch has two or more threads; else together.
    #[default]
    Apart,
    /// One network after the other on the calling thread's libtorch threads.
    Together,
}

impl std::str::FromStr for UpdateThreads {
    type Err = String;
    fn from_str(s: &str) -> Result<UpdateThreads, String> {
        match s {
            "apart" => Ok(UpdateThreads::Apart),
            "together" => Ok(UpdateThreads::Together),
            _ => Err(format!("unknown update threads `{s}` (apart or together)")),
        }
    }
}

/// One minibatch's rows.
pub(crate) struct Minibatch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub old_logp: Tensor,
    pub returns: Tensor,
    pub adv: Tensor,
}

/// The optimisers and the adaptive learning rate a minibatch step moves.
pub(crate) struct Stepping<'a> {
    pub actor_opt: &'a mut Adam,
    pub critic_opt: &'a mut Adam,
    pub lr: &'a mut f64,
}

impl UpdateThreads {
    /// Whether the networks step apart, on `device` with the calling thread's libtorch
    /// thread count. The caller then runs the whole update on one libtorch thread
    /// (`IntraOpThreads`): after an op on two, OpenMP's second thread spin-waits for a
    /// while on the very core the critic's thread needs (twice the step's time, measured).
    pub(crate) fn apart_on(self, device: Device) -> bool {
        self == UpdateThreads::Apart && device == Device::Cpu && tch::get_num_threads() >= 2
    }
}

/// Steps actor and critic on `mb`, on threads of their own where `apart`; returns the KL
/// estimate the learning rate was adapted to (before the step, as rsl_rl does).
pub(crate) fn minibatch_step(nets: &Nets, cfg: &PpoConfig, s: Stepping<'_>, mb: &Minibatch, apart: bool) -> f64 {
    let Stepping { actor_opt, critic_opt, lr } = s;
    let kl = if apart {
        let (critic, obs, returns) = (nets.critic.shallow(), mb.obs.shallow_clone(), mb.returns.shallow_clone());
        let critic_opt = &mut *critic_opt;
        std::thread::scope(|scope| {
            let critic = scope.spawn(move || {
                // OpenMP's and MKL's thread counts are per thread: one here too.
                tch::set_num_threads(1);
                critic_backward(&critic, critic_opt, &obs, &returns, cfg);
            });
            let kl = actor_step(nets, actor_opt, lr, cfg, mb);
            critic.join().unwrap_or_else(|e| std::panic::resume_unwind(e));
            kl
        })
    } else {
        let kl = actor_step(nets, actor_opt, lr, cfg, mb);
        critic_backward(&nets.critic, critic_opt, &mb.obs, &mb.returns, cfg);
        kl
    };
    critic_opt.step(*lr, cfg.max_grad_norm);
    kl
}

/// The clipped surrogate and the entropy bonus: the KL estimate, the learning rate
/// adapted to it, then the actor's backward and step at that rate.
fn actor_step(nets: &Nets, opt: &mut Adam, lr: &mut f64, cfg: &PpoConfig, mb: &Minibatch) -> f64 {
    let mean = nets.actor_mean_in(&mb.obs, cfg.update_precision);
    let lp = nets.log_prob(&mean, &mb.actions);
    let log_ratio = &lp - &mb.old_logp;
    let ratio = log_ratio.exp();
    let clipped = ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * &mb.adv;
    let surr = (&ratio * &mb.adv).minimum(&clipped);
    let entropy = (&nets.log_std + 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln()).sum(Kind::Float);
    let loss = -surr.mean(Kind::Float) - entropy * cfg.entropy;
    // KL(old || new) estimate; adapt the step size before the update.
    let kl = tch::no_grad(|| (log_ratio.exp() - 1.0 - &log_ratio).mean(Kind::Float).double_value(&[]));
    if cfg.kl_target > 0.0 {
        if kl > 2.0 * cfg.kl_target {
            *lr = (*lr / 1.5).max(1e-5);
        } else if kl < cfg.kl_target / 2.0 {
            *lr = (*lr * 1.5).min(1e-2);
        }
    }
    opt.zero_grad();
    loss.backward();
    opt.step(*lr, cfg.max_grad_norm);
    kl
}

/// The value loss's gradient into the critic (its step waits for the learning rate).
fn critic_backward(critic: &Mlp, opt: &mut Adam, obs: &Tensor, returns: &Tensor, cfg: &PpoConfig) {
    opt.zero_grad();
    let value = critic.forward_in(obs, cfg.update_precision).squeeze_dim(-1);
    ((returns - value).square().mean(Kind::Float) * cfg.value_coef).backward();
}

#[cfg(test)]
mod tests {
    use super::UpdateThreads;

    #[test]
    fn the_update_threads_are_read_by_name_and_an_unknown_one_is_refused() {
        assert_eq!("apart".parse::<UpdateThreads>(), Ok(UpdateThreads::Apart));
        assert_eq!("together".parse::<UpdateThreads>(), Ok(UpdateThreads::Together));
        let e = "both".parse::<UpdateThreads>().unwrap_err();
        assert!(e.contains("`both`") && e.contains("apart or together"), "{e}");
    }
}
