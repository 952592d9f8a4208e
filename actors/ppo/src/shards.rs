//! One PPO minibatch step's gradients, with the minibatch split into shards that run on
//! threads of their own, each on one libtorch thread: the minibatch's matrices are small
//! (1536 rows, layers of 256 and less), and libtorch's own intra-op threads spent a third
//! of the second thread's time waiting at their barriers (perf profile of `dmcm bench ppo
//! --threads 2`). The shards' losses are the minibatch's means split into sums over the
//! shard's rows, so their gradients add up to the whole minibatch's; they are added in
//! shard order, so a run repeats exactly for the same number of shards.

use crate::algo::PpoError;
use crate::nets::{Nets, Replica};
use std::sync::mpsc;
use tch::nn::Module;
use tch::{Kind, Tensor};

/// Fewer rows than this per shard and a thread's start costs more than it saves.
pub(crate) const MIN_SHARD_ROWS: i64 = 256;

/// One minibatch of the update's flattened rollouts.
pub(crate) struct Minibatch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub old_logp: Tensor,
    pub returns: Tensor,
    pub adv: Tensor,
}

/// The surrogate's settings.
#[derive(Clone, Copy)]
pub(crate) struct Coefs {
    pub clip: f64,
    pub value_coef: f64,
    pub entropy: f64,
}

/// A minibatch step's gradients and readings.
pub(crate) struct StepGrads {
    /// One per parameter of `policy_params`, in its order (undefined where unused).
    pub policy: Vec<Tensor>,
    /// One per parameter of `estimator_params`.
    pub estimator: Vec<Tensor>,
    /// KL(old || new) estimated on the minibatch.
    pub kl: f64,
    pub estimator_loss: Option<f64>,
}

struct ShardOut {
    grads: Vec<Tensor>,
    kl_sum: f64,
    estimator_loss: Option<f64>,
}

/// How many shards a minibatch of `rows` gets on `threads` threads.
pub(crate) fn shard_count(rows: i64, threads: usize) -> usize {
    (threads as i64).min(rows / MIN_SHARD_ROWS).max(1) as usize
}

/// Threads that each run one shard of every minibatch step (the step's first shard runs
/// on the caller's thread), kept for the learner's life: a fresh thread per step paid
/// libtorch's and the allocator's per-thread set-up at every step, which made the update
/// slower on two threads than without shards (measured: update share 0.43 against 0.33).
pub(crate) struct ShardPool {
    workers: Vec<Worker>,
}

struct Worker {
    jobs: Option<mpsc::Sender<Job>>,
    results: mpsc::Receiver<Result<ShardOut, PpoError>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

struct Job {
    rep: Replica,
    mb: Minibatch,
    span: (i64, i64),
    n: i64,
    c: Coefs,
    params: Vec<Tensor>,
}

impl ShardPool {
    /// A pool for `shards` shards per step (`shards - 1` threads).
    pub(crate) fn new(shards: usize) -> ShardPool {
        let workers = (1..shards.max(1))
            .map(|_| {
                let (jobs, inbox) = mpsc::channel::<Job>();
                let (outbox, results) = mpsc::channel();
                let thread = std::thread::spawn(move || {
                    while let Ok(j) = inbox.recv() {
                        if outbox.send(shard(&j.rep, &j.mb, j.span.0, j.span.1, j.n, j.c, &j.params)).is_err() {
                            break;
                        }
                    }
                });
                Worker { jobs: Some(jobs), results, thread: Some(thread) }
            })
            .collect();
        ShardPool { workers }
    }

    pub(crate) fn shards(&self) -> usize {
        self.workers.len() + 1
    }

    /// The gradients of the PPO loss (clipped surrogate, value loss, entropy bonus) on
    /// `mb` with respect to `policy_params` (actor and critic), and of the estimator's loss
    /// with respect to `estimator_params`, from the pool's shards of the minibatch at once.
    /// The caller runs the update on one libtorch thread when there are several shards.
    pub(crate) fn grads(
        &mut self,
        nets: &Nets,
        policy_params: &[Tensor],
        estimator_params: &[Tensor],
        mb: &Minibatch,
        c: Coefs,
    ) -> Result<StepGrads, PpoError> {
        let n = mb.obs.size()[0];
        let params: Vec<Tensor> = policy_params.iter().chain(estimator_params).map(Tensor::shallow_clone).collect();
        let per = (n + self.shards() as i64 - 1) / self.shards() as i64;
        let spans: Vec<(i64, i64)> =
            (0..self.shards() as i64).map(|i| (i * per, per.min(n - i * per))).filter(|&(_, len)| len > 0).collect();
        let busy = &self.workers[..spans.len().saturating_sub(1)];
        for (w, &span) in busy.iter().zip(&spans[1..]) {
            let job = Job { rep: nets.replica(), mb: mb.replica(), span, n, c, params: shallow(&params) };
            w.jobs
                .as_ref()
                .and_then(|tx| tx.send(job).ok())
                .ok_or_else(|| PpoError::Rollout("an update shard's thread has stopped".into()))?;
        }
        let (start, len) = spans.first().copied().unwrap_or((0, 0));
        let mut outs = vec![shard(&nets.replica(), mb, start, len, n, c, &params)];
        for w in busy {
            outs.push(w.results.recv().map_err(|_| PpoError::Rollout("an update shard's thread has stopped".into()))?);
        }
        let outs = outs.into_iter().collect::<Result<Vec<_>, _>>()?;
        let mut sum: Vec<Tensor> = Vec::new();
        let (mut kl_sum, mut est) = (0.0, None::<f64>);
        for o in outs {
            kl_sum += o.kl_sum;
            if let Some(l) = o.estimator_loss {
                est = Some(est.unwrap_or(0.0) + l);
            }
            sum = if sum.is_empty() { o.grads } else { sum.iter().zip(&o.grads).map(|(a, b)| add(a, b)).collect() };
        }
        let estimator = sum.split_off(policy_params.len());
        Ok(StepGrads { policy: sum, estimator, kl: kl_sum / n.max(1) as f64, estimator_loss: est })
    }
}

impl Drop for ShardPool {
    fn drop(&mut self) {
        for w in &mut self.workers {
            // Closing the job channel ends the thread's loop.
            w.jobs.take();
            if let Some(t) = w.thread.take() {
                let _ = t.join();
            }
        }
    }
}

/// `a + b` where an undefined gradient is zero.
fn add(a: &Tensor, b: &Tensor) -> Tensor {
    match (a.defined(), b.defined()) {
        (true, true) => a + b,
        (true, false) => a.shallow_clone(),
        _ => b.shallow_clone(),
    }
}

fn shallow(ts: &[Tensor]) -> Vec<Tensor> {
    ts.iter().map(Tensor::shallow_clone).collect()
}

impl Minibatch {
    fn replica(&self) -> Minibatch {
        Minibatch {
            obs: self.obs.shallow_clone(),
            actions: self.actions.shallow_clone(),
            old_logp: self.old_logp.shallow_clone(),
            returns: self.returns.shallow_clone(),
            adv: self.adv.shallow_clone(),
        }
    }
}

/// Rows `start..start + len` of a minibatch of `n`: their part of the minibatch's loss
/// (sums over the rows divided by `n`; the first shard carries the entropy term) and its
/// gradients with respect to `params`.
fn shard(
    rep: &Replica,
    mb: &Minibatch,
    start: i64,
    len: i64,
    n: i64,
    c: Coefs,
    params: &[Tensor],
) -> Result<ShardOut, PpoError> {
    let rows = |t: &Tensor| t.narrow(0, start, len);
    let (ob, ad, olp) = (rows(&mb.obs), rows(&mb.adv), rows(&mb.old_logp));
    let lp = rep.log_prob(&rep.actor_mean(&ob), &rows(&mb.actions));
    let ratio = (&lp - &olp).exp();
    let surr = (&ratio * &ad).minimum(&(ratio.clamp(1.0 - c.clip, 1.0 + c.clip) * &ad));
    let value = rep.critic.forward(&ob).squeeze_dim(-1);
    let value_sq = (rows(&mb.returns) - value).square();
    let nf = n as f64;
    let mut loss = surr.sum(Kind::Float) * (-1.0 / nf) + value_sq.sum(Kind::Float) * (c.value_coef / nf);
    if start == 0 {
        let entropy = (&rep.log_std + 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln()).sum(Kind::Float);
        loss = loss - entropy * c.entropy;
    }
    let kl_sum = tch::no_grad(|| {
        let log_ratio = &lp - &olp;
        (log_ratio.exp() - 1.0 - &log_ratio).sum(Kind::Double).double_value(&[])
    });
    // The estimator's mean over the minibatch, this shard's share of it; its graph is apart
    // from the policy's, so one backward serves both.
    let est = rep.estimator_loss(&ob).map(|l| l * (len as f64 / nf));
    let estimator_loss = est.as_ref().map(|l| l.double_value(&[]));
    if let Some(e) = est {
        loss = loss + e;
    }
    let grads = Tensor::f_run_backward(&[&loss], params, false, false)?;
    Ok(ShardOut { grads, kl_sum, estimator_loss })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::EstimatorConfig;
    use tch::Device;

    fn minibatch(n: i64, obs: i64, act: i64) -> Minibatch {
        tch::manual_seed(7);
        let opts = (Kind::Float, Device::Cpu);
        Minibatch {
            obs: Tensor::randn([n, obs], opts),
            actions: Tensor::randn([n, act], opts),
            old_logp: Tensor::randn([n], opts) - 4.0,
            returns: Tensor::randn([n], opts),
            adv: Tensor::randn([n], opts),
        }
    }

    #[test]
    fn the_shards_gradients_add_up_to_the_whole_minibatchs() {
        let est = EstimatorConfig { hidden: vec![16], lr: 1e-3, columns: vec![0, 3] };
        let nets = Nets::with_estimator(Device::Cpu, &[32, 16], 6, 3, 0.8, 1, Some(&est));
        let policy: Vec<Tensor> =
            nets.actor_vs.trainable_variables().into_iter().chain(nets.critic_vs.trainable_variables()).collect();
        let estimator = nets.estimator.as_ref().map(|(vs, _)| vs.trainable_variables()).unwrap_or_default();
        let mb = minibatch(1000, 6, 3);
        let c = Coefs { clip: 0.2, value_coef: 1.0, entropy: 0.01 };
        let one = ShardPool::new(1).grads(&nets, &policy, &estimator, &mb, c).unwrap();
        // The same loss written as means over the whole minibatch, as before shards.
        let lp = nets.log_prob(&nets.actor_mean(&mb.obs), &mb.actions);
        let ratio = (&lp - &mb.old_logp).exp();
        let surr = (&ratio * &mb.adv).minimum(&(ratio.clamp(0.8, 1.2) * &mb.adv));
        let v = nets.critic.forward(&mb.obs).squeeze_dim(-1);
        let ent = (&nets.log_std + 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln()).sum(Kind::Float);
        let loss = -surr.mean(Kind::Float) + (&mb.returns - v).square().mean(Kind::Float) - ent * 0.01;
        let direct = Tensor::run_backward(&[&loss], &policy, false, false);
        for shards in [1, 2, 3] {
            let g = ShardPool::new(shards).grads(&nets, &policy, &estimator, &mb, c).unwrap();
            for (a, b) in g.policy.iter().zip(&direct) {
                assert!(a.allclose(b, 1e-4, 1e-6, false), "{shards} shards: {a} against {b}");
            }
            for (a, b) in g.estimator.iter().zip(&one.estimator) {
                assert!(a.allclose(b, 1e-4, 1e-6, false), "{shards} shards, estimator");
            }
            assert!((g.kl - one.kl).abs() < 1e-9 * one.kl.abs().max(1.0), "{} against {}", g.kl, one.kl);
            let (l, l1) = (g.estimator_loss.unwrap(), one.estimator_loss.unwrap());
            assert!((l - l1).abs() < 1e-5 * l1, "{l} against {l1}");
        }
        // The estimator's gradient is its loss's, apart from the policy's.
        let e_loss = nets.estimator.as_ref().map(|(_, e)| e.loss(&mb.obs)).unwrap();
        let e_direct = Tensor::run_backward(&[&e_loss], &estimator, false, false);
        for (a, b) in one.estimator.iter().zip(&e_direct) {
            assert!(a.allclose(b, 1e-4, 1e-6, false));
        }
        assert!(one.policy.iter().any(|g| g.abs().max().double_value(&[]) > 1e-3), "gradients are not all zero");
    }

    #[test]
    fn two_shards_repeat_exactly_and_small_minibatches_are_not_split() {
        let nets = Nets::new(Device::Cpu, &[32], 5, 2, 1.0, 3);
        let policy: Vec<Tensor> =
            nets.actor_vs.trainable_variables().into_iter().chain(nets.critic_vs.trainable_variables()).collect();
        let mb = minibatch(600, 5, 2);
        let c = Coefs { clip: 0.2, value_coef: 1.0, entropy: 0.0 };
        let mut pool = ShardPool::new(2);
        let a = pool.grads(&nets, &policy, &[], &mb, c).unwrap();
        let b = pool.grads(&nets, &policy, &[], &mb, c).unwrap();
        for (x, y) in a.policy.iter().zip(&b.policy) {
            assert!(x.equal(y));
        }
        assert!(a.estimator.is_empty() && a.estimator_loss.is_none());
        assert_eq!(shard_count(1536, 2), 2);
        assert_eq!(shard_count(300, 2), 1);
        assert_eq!(shard_count(1536, 16), 6);
        assert_eq!(shard_count(10, 0), 1);
    }
}
