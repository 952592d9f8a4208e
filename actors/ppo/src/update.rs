//! The PPO update's minibatch steps. The actor and the critic share no weights and
//! have optimisers of their own, so their forwards, backwards and steps need not wait
//! for each other: on a CPU with two or more libtorch threads the critic's steps run on
//! a thread of its own, kept for the whole update, each network on one libtorch thread. Their
//! products are too small for two libtorch threads to speed one network much (the update
//! ran 1.2-1.65 times as fast on two threads as on one); two networks side by side use
//! both cores. The result is the same either way.

use crate::adam::Adam;
use crate::algo::PpoConfig;
use crate::nets::{Mlp, Nets, Precision};
use serde::{Deserialize, Serialize};
use std::sync::mpsc::{channel, Receiver, Sender};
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

impl UpdateThreads {
    /// Whether the networks step apart, on `device` with the calling thread's libtorch
    /// thread count. The caller then runs the whole update on one libtorch thread
    /// (`IntraOpThreads`): after an op on two, OpenMP's second thread spin-waits for a
    /// while on the very core the critic's thread needs (twice the step's time, measured).
    pub(crate) fn apart_on(self, device: Device) -> bool {
        self == UpdateThreads::Apart && device == Device::Cpu && tch::get_num_threads() >= 2
    }
}

/// One minibatch's rows.
pub(crate) struct Minibatch {
    pub obs: Tensor,
    /// The actor's input where it is fixed through the update (`UpdateReads::Acted`);
    /// otherwise the actor re-estimates from `obs`.
    pub actor_input: Option<Tensor>,
    pub actions: Tensor,
    pub old_logp: Tensor,
    pub returns: Tensor,
    pub adv: Tensor,
}

/// The critic's side of each minibatch step: `begin` its forward and backward, `step` at
/// the learning rate the actor's KL set, and `end` when the step is done.
pub(crate) trait CriticSide {
    fn begin(&mut self, mb: &Minibatch);
    fn step(&mut self, lr: f64);
    fn end(&mut self) {}
}

/// The critic stepped on the calling thread.
struct Inline<'a> {
    critic: &'a Mlp,
    opt: &'a mut Adam,
    cfg: &'a PpoConfig,
    precision: Precision,
}

impl CriticSide for Inline<'_> {
    fn begin(&mut self, mb: &Minibatch) {
        critic_backward(self.critic, self.opt, &mb.obs, &mb.returns, self.cfg, self.precision);
    }
    fn step(&mut self, lr: f64) {
        self.opt.step(lr, self.cfg.max_grad_norm);
    }
}

/// The critic stepped on a thread of its own, kept for the whole update: a thread
/// started per minibatch would reset libtorch's thread count each time, and with it
/// oneDNN's cache of compiled bf16 products.
struct Threaded {
    jobs: Sender<(Tensor, Tensor)>,
    rates: Sender<f64>,
    done: Receiver<()>,
}

impl CriticSide for Threaded {
    fn begin(&mut self, mb: &Minibatch) {
        // A send fails only when the critic's thread has panicked; the scope rethrows it.
        let _ = self.jobs.send((mb.obs.shallow_clone(), mb.returns.shallow_clone()));
    }
    fn step(&mut self, lr: f64) {
        let _ = self.rates.send(lr);
    }
    fn end(&mut self) {
        if self.done.recv().is_err() {
            panic!("the critic's update thread ended early");
        }
    }
}

/// Runs `body` with the critic's side of the update: on a thread of its own where
/// `apart`, else inline.
pub(crate) fn with_critic<R>(
    nets: &Nets,
    opt: &mut Adam,
    cfg: &PpoConfig,
    precision: Precision,
    apart: bool,
    body: impl FnOnce(&mut dyn CriticSide) -> R,
) -> R {
    if !apart {
        return body(&mut Inline { critic: &nets.critic, opt, cfg, precision });
    }
    let critic = nets.critic.shallow();
    let (jobs, job_rx) = channel::<(Tensor, Tensor)>();
    let (rates, rate_rx) = channel::<f64>();
    let (done_tx, done) = channel::<()>();
    std::thread::scope(|scope| {
        scope.spawn(move || {
            // OpenMP's and MKL's thread counts are per thread: one here too.
            tch::set_num_threads(1);
            for (obs, returns) in job_rx {
                critic_backward(&critic, opt, &obs, &returns, cfg, precision);
                let Ok(lr) = rate_rx.recv() else { return };
                opt.step(lr, cfg.max_grad_norm);
                if done_tx.send(()).is_err() {
                    return;
                }
            }
        });
        // Dropping the senders at the end of `body` ends the critic's loop.
        body(&mut Threaded { jobs, rates, done })
    })
}

/// The clipped surrogate and the entropy bonus: the KL estimate, the learning rate
/// adapted to it and handed to `rate` (for the critic's step), then the actor's backward
/// and step at that rate. Returns the KL estimate (taken before the step, as rsl_rl does).
pub(crate) fn actor_step(
    nets: &Nets,
    opt: &mut Adam,
    lr: &mut f64,
    cfg: &PpoConfig,
    precision: Precision,
    mb: &Minibatch,
    rate: impl FnOnce(f64),
) -> f64 {
    let mean = match &mb.actor_input {
        Some(input) => nets.actor.forward_in(input, precision),
        None => nets.actor_mean_in(&mb.obs, precision),
    };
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
    rate(*lr);
    opt.zero_grad();
    loss.backward();
    opt.step(*lr, cfg.max_grad_norm);
    kl
}

/// The value loss's gradient into the critic (its step waits for the learning rate).
fn critic_backward(
    critic: &Mlp,
    opt: &mut Adam,
    obs: &Tensor,
    returns: &Tensor,
    cfg: &PpoConfig,
    precision: Precision,
) {
    opt.zero_grad();
    let value = critic.forward_in(obs, precision).squeeze_dim(-1);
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
