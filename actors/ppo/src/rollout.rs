//! Acting: `horizon` steps of every world with the policy's noisy actions, kept as the
//! tensors the update reads, and their form on the bus (`PpoRollout`), so that the same
//! rollout can come from the learner's own worlds or from a rollout worker elsewhere.

use crate::algo::PpoError;
use crate::env::{PartCounts, VecEnv};
use crate::nets::{ActingNets, Nets};
use crate::state::{NamedTensor, RngState};
use dmcm_schema::{F32Array, PpoRollout, RolloutCounters};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::{Device, Tensor};

/// What acting in one set of worlds carries from one rollout to the next: the current
/// observation, each world's episode so far (return, length), and the action noise.
pub struct Acting {
    pub(crate) obs: Tensor,
    pub(crate) running: Vec<(f64, u64)>,
    pub(crate) rng: ChaCha8Rng,
}

/// `Acting` as saved in a training state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActingState {
    pub obs: NamedTensor,
    pub running: Vec<(f64, u64)>,
    pub rng: RngState,
}

impl Acting {
    /// Starts acting on freshly reset worlds. The noise has its own stream of `seed`, so
    /// that a worker with the learner's seed acts exactly as the learner's own worlds.
    pub fn start(env: &mut dyn VecEnv, seed: u64, device: Device) -> Acting {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1);
        let obs = Tensor::from_slice(&env.reset()).view([env.envs() as i64, env.obs_dim() as i64]).to_device(device);
        Acting { obs, running: vec![(0.0, 0); env.envs()], rng }
    }

    pub fn save(&self) -> ActingState {
        ActingState {
            obs: NamedTensor::of("obs", &self.obs),
            running: self.running.clone(),
            rng: RngState::of(&self.rng),
        }
    }

    pub fn restore(&mut self, s: &ActingState, device: Device) -> Result<(), PpoError> {
        let obs = s.obs.tensor(device).map_err(PpoError::State)?;
        if obs.size() != self.obs.size() || s.running.len() != self.running.len() {
            return Err(PpoError::State(format!("a state of {:?} observations for {:?}", obs.size(), self.obs.size())));
        }
        self.obs = obs;
        self.running.clone_from(&s.running);
        self.rng = s.rng.rng();
        Ok(())
    }
}

/// `n` standard normal draws (Box-Muller).
fn normals(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let (u, v): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random_range(0.0..1.0));
            ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
        })
        .collect()
}

/// One rollout's tensors, `[T, N, ..]`, and what the worlds did meanwhile.
pub struct Rollout {
    pub(crate) obs: Tensor,
    pub(crate) actions: Tensor,
    pub(crate) logp: Tensor,
    pub(crate) values: Tensor,
    pub(crate) rewards: Tensor,
    pub(crate) dones: Tensor,
    pub(crate) last_value: Tensor,
    pub counters: RolloutCounters,
}

/// `horizon` steps of every world of `env`. An env that cuts into parts (`VecEnv::parts`)
/// runs each part on a thread of its own, its policy forwards included, so no core waits
/// for another between control steps; any other env steps as a whole on this thread.
pub fn collect(nets: &Nets, acting: &mut Acting, env: &mut dyn VecEnv, horizon: usize, gamma: f64) -> Rollout {
    let started = std::time::Instant::now();
    // The batched forward is small: on more threads, OpenMP spin-waits on the worlds' cores.
    let _threads = dmcm_meta::IntraOpThreads::set(1);
    let before = env.tally();
    let (n, dims) = (env.envs(), Dims { act: env.act_dim(), obs: env.obs_dim(), gamma });
    // Drawn up front in the order a step-by-step rollout draws them, so that the noise
    // does not depend on how the worlds are cut.
    let noise: Vec<Vec<f32>> = (0..horizon).map(|_| normals(&mut acting.rng, n * dims.act)).collect();
    let Acting { obs, running, .. } = acting;
    let parted = env.parts().map(|parts| {
        std::thread::scope(|scope| {
            let (mut at, mut rest) = (0, running.as_mut_slice());
            let handles: Vec<_> = parts
                .into_iter()
                .map(|mut part| {
                    let m = part.envs();
                    let cut = m.min(rest.len());
                    let (mine, others) = std::mem::take(&mut rest).split_at_mut(cut);
                    rest = others;
                    let (obs, rows, nets, noise) =
                        (obs.narrow(0, at as i64, m as i64), at..at + m, nets.acting(), &noise);
                    at += m;
                    scope.spawn(move || {
                        // OpenMP's and MKL's thread counts are per thread: one here too.
                        tch::set_num_threads(1);
                        let run = tch::no_grad(|| run_part(&nets, obs, mine, noise, rows, dims, &mut |a| part.step(a)));
                        (run, part.counts())
                    })
                })
                .collect();
            // A world that panicked takes the rollout down with it (the supervisor restarts the actor).
            handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).unzip()
        })
    });
    let (runs, counts): (Vec<PartRun>, Vec<PartCounts>) = match parted {
        Some(done) => done,
        None => {
            let whole = obs.shallow_clone();
            let run =
                tch::no_grad(|| run_part(&nets.acting(), whole, running, &noise, 0..n, dims, &mut |a| env.step(a)));
            (vec![run], Vec::new())
        }
    };
    env.absorb(&counts);
    let cat = |f: fn(&PartRun) -> &Tensor, dim: i64| Tensor::cat(&runs.iter().map(f).collect::<Vec<_>>(), dim);
    acting.obs = cat(|r| &r.last_obs, 0);
    let after = env.tally();
    let mut c = RolloutCounters::default();
    for r in &runs {
        c.reward_sum += r.reward_sum;
        c.episode_returns.extend(&r.episode_returns);
        c.episode_lengths.extend(&r.episode_lengths);
        c.env_s += r.env_s / runs.len() as f64;
    }
    c.falls = after.falls - before.falls;
    c.episodes = after.episodes - before.episodes;
    c.tracking_sq = after.tracking_sq - before.tracking_sq;
    c.tracking_n = after.tracking_n - before.tracking_n;
    c.terrain_level = after.terrain_level;
    let last_value = tch::no_grad(|| nets.critic.forward(&acting.obs).squeeze_dim(-1));
    c.rollout_s = started.elapsed().as_secs_f64();
    Rollout {
        obs: cat(|r| &r.obs, 1),
        actions: cat(|r| &r.actions, 1),
        logp: cat(|r| &r.logp, 1),
        values: cat(|r| &r.values, 1),
        rewards: cat(|r| &r.rewards, 1),
        dones: cat(|r| &r.dones, 1),
        last_value,
        counters: c,
    }
}

/// The widths a rollout's parts share, and the discount a timeout bootstraps with.
#[derive(Clone, Copy)]
struct Dims {
    act: usize,
    obs: usize,
    gamma: f64,
}

/// What one part of the worlds brings back from a rollout: its `[T, m, ..]` tensors, its
/// last observation and its counts.
struct PartRun {
    obs: Tensor,
    actions: Tensor,
    logp: Tensor,
    values: Tensor,
    rewards: Tensor,
    dones: Tensor,
    last_obs: Tensor,
    reward_sum: f64,
    episode_returns: Vec<f64>,
    episode_lengths: Vec<f64>,
    env_s: f64,
}

/// The steps of the worlds `rows` (of the whole env) from `obs`, `[m, obs]`, one per row
/// of `noise`; `running` is these worlds' episodes so far.
fn run_part(
    nets: &ActingNets,
    mut obs: Tensor,
    running: &mut [(f64, u64)],
    noise: &[Vec<f32>],
    rows: std::ops::Range<usize>,
    dims: Dims,
    step: &mut dyn FnMut(&[f32]) -> crate::env::StepOut,
) -> PartRun {
    let (m, device) = (rows.len() as i64, nets.device);
    let std = nets.log_std.exp();
    let (mut all_obs, mut means, mut actions, mut rewards, mut timeouts, mut dones) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let (mut reward_sum, mut episode_returns, mut episode_lengths, mut env_s) = (0.0, vec![], vec![], 0.0);
    for z in noise {
        let mean = nets.actor_mean(&obs);
        let z = Tensor::from_slice(&z[rows.start * dims.act..rows.end * dims.act]).view([m, dims.act as i64]);
        let action = &mean + z.to_device(device) * &std;
        let flat = Vec::<f32>::try_from(action.flatten(0, -1).to_device(Device::Cpu)).unwrap_or_default();
        let stepped = std::time::Instant::now();
        let out = step(&flat);
        env_s += stepped.elapsed().as_secs_f64();
        for (i, (&r, &d)) in out.reward.iter().zip(&out.done).enumerate() {
            reward_sum += r as f64;
            running[i].0 += r as f64;
            running[i].1 += 1;
            if d {
                episode_returns.push(running[i].0);
                episode_lengths.push(running[i].1 as f64);
                running[i] = (0.0, 0);
            }
        }
        let next = Tensor::from_slice(&out.obs).view([m, dims.obs as i64]).to_device(device);
        all_obs.push(std::mem::replace(&mut obs, next));
        means.push(mean);
        actions.push(action);
        rewards.push(out.reward);
        timeouts.push(out.timeout);
        let done: Vec<f32> = out.done.iter().map(|&d| d as u8 as f32).collect();
        dones.push(Tensor::from_slice(&done).to_device(device));
    }
    // The critic and the log-probabilities have all the horizon's rows in one batch each:
    // neither feeds the actions, and the weights do not change within the rollout.
    let all_obs = Tensor::stack(&all_obs, 0);
    let actions = Tensor::stack(&actions, 0);
    let values = nets.value(&all_obs.view([-1, dims.obs as i64])).view([-1, m]);
    let logp = nets.log_prob(&Tensor::stack(&means, 0), &actions);
    // A timeout is no terminal state: its return goes on past the cut, which the value of
    // the state the step started from stands in for (rsl_rl's bootstrap), since the next
    // observation is already the new episode's.
    if timeouts.iter().flatten().any(|&t| t) {
        // Values come off the device only when some step needs them.
        let v = Vec::<f32>::try_from(values.flatten(0, -1).to_device(Device::Cpu)).unwrap_or_default();
        for (t, (learn, ends)) in rewards.iter_mut().zip(&timeouts).enumerate() {
            for (i, _) in ends.iter().enumerate().filter(|(_, &end)| end) {
                learn[i] += (dims.gamma as f32) * v.get(t * m as usize + i).copied().unwrap_or(0.0);
            }
        }
    }
    let rewards: Vec<Tensor> = rewards.iter().map(|r| Tensor::from_slice(r).to_device(device)).collect();
    PartRun {
        obs: all_obs,
        actions,
        logp,
        values,
        rewards: Tensor::stack(&rewards, 0),
        dones: Tensor::stack(&dones, 0),
        last_obs: obs,
        reward_sum,
        episode_returns,
        episode_lengths,
        env_s,
    }
}

fn array(t: &Tensor) -> Result<F32Array, PpoError> {
    let cpu = t.to_device(Device::Cpu).contiguous();
    let shape = cpu.size().iter().map(|&d| d as u32).collect();
    let values = Vec::<f32>::try_from(cpu.flatten(0, -1))?;
    F32Array::new(shape, &values).map_err(|e| PpoError::State(e.to_string()))
}

impl Rollout {
    /// Steps (T) and worlds (N).
    pub fn shape(&self) -> (i64, i64) {
        let s = self.rewards.size();
        (s[0], s[1])
    }

    pub fn to_message(&self, worker: u32, policy_version: u64) -> Result<PpoRollout, PpoError> {
        Ok(PpoRollout {
            worker,
            policy_version,
            obs: array(&self.obs)?,
            actions: array(&self.actions)?,
            logp: array(&self.logp)?,
            values: array(&self.values)?,
            rewards: array(&self.rewards)?,
            dones: array(&self.dones)?,
            last_value: array(&self.last_value)?,
            counters: self.counters.clone(),
        })
    }

    /// A received rollout, checked against the learner's observation and action widths
    /// and its own step and world counts.
    pub fn from_message(m: &PpoRollout, obs_dim: usize, act_dim: usize, device: Device) -> Result<Rollout, PpoError> {
        let rewards = m.rewards.shape();
        let [t, n] = rewards[..] else {
            return Err(PpoError::Rollout(format!("rewards of shape {rewards:?}, not [steps, worlds]")));
        };
        let want = |name: &str, a: &F32Array, shape: &[u32]| -> Result<Tensor, PpoError> {
            if a.shape() != shape {
                return Err(PpoError::Rollout(format!("{name} of shape {:?}, expected {shape:?}", a.shape())));
            }
            let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
            Ok(Tensor::from_slice(&a.to_vec()).view(dims.as_slice()).to_device(device))
        };
        let (o, a) = (obs_dim as u32, act_dim as u32);
        Ok(Rollout {
            obs: want("obs", &m.obs, &[t, n, o])?,
            actions: want("actions", &m.actions, &[t, n, a])?,
            logp: want("logp", &m.logp, &[t, n])?,
            values: want("values", &m.values, &[t, n])?,
            rewards: want("rewards", &m.rewards, &[t, n])?,
            dones: want("dones", &m.dones, &[t, n])?,
            last_value: want("last_value", &m.last_value, &[n])?,
            counters: m.counters.clone(),
        })
    }

    /// Generalised advantage estimates and returns, `[T, N]` each.
    pub(crate) fn advantages(&self, gamma: f64, lambda: f64) -> (Tensor, Tensor) {
        let t = self.rewards.size()[0];
        let mut adv = Vec::with_capacity(t as usize);
        let mut next_value = self.last_value.shallow_clone();
        let mut gae = next_value.zeros_like();
        for i in (0..t).rev() {
            let not_done = 1.0 - self.dones.get(i);
            let delta = self.rewards.get(i) + &next_value * &not_done * gamma - self.values.get(i);
            gae = delta + gae * &not_done * (gamma * lambda);
            adv.push(gae.shallow_clone());
            next_value = self.values.get(i);
        }
        adv.reverse();
        let adv = Tensor::stack(&adv, 0);
        let returns = &adv + &self.values;
        (adv, returns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rollout() -> Rollout {
        let (t, n) = (3, 2);
        let seq = |len: i64| Tensor::arange(len, (tch::Kind::Float, Device::Cpu));
        Rollout {
            obs: seq(t * n * 5).view([t, n, 5]),
            actions: seq(t * n * 4).view([t, n, 4]),
            logp: seq(t * n).view([t, n]),
            values: seq(t * n).view([t, n]) * 2.0,
            rewards: seq(t * n).view([t, n]) * -1.0,
            dones: Tensor::zeros([t, n], (tch::Kind::Float, Device::Cpu)),
            last_value: seq(n),
            counters: RolloutCounters { reward_sum: 1.5, episode_returns: vec![2.0], ..Default::default() },
        }
    }

    #[test]
    fn a_rollout_comes_back_from_its_message_and_a_wrong_width_is_named() {
        let r = rollout();
        let m = r.to_message(1, 7).unwrap();
        assert_eq!((m.worker, m.policy_version, m.obs.shape()), (1, 7, &[3u32, 2, 5][..]));
        let back = Rollout::from_message(&m, 5, 4, Device::Cpu).unwrap();
        for (a, b) in [(&r.obs, &back.obs), (&r.values, &back.values), (&r.last_value, &back.last_value)] {
            assert!(a.equal(b));
        }
        assert_eq!(back.counters, r.counters);
        let e = Rollout::from_message(&m, 6, 4, Device::Cpu).err().unwrap().to_string();
        assert!(e.contains("obs of shape [3, 2, 5], expected [3, 2, 6]"), "{e}");
    }

    /// Records libtorch's intra-op thread count at each of its steps.
    struct ThreadsSeen(Vec<i32>);

    impl VecEnv for ThreadsSeen {
        fn envs(&self) -> usize {
            2
        }
        fn obs_dim(&self) -> usize {
            3
        }
        fn act_dim(&self) -> usize {
            1
        }
        fn reset(&mut self) -> Vec<f32> {
            vec![0.5; 6]
        }
        fn step(&mut self, _actions: &[f32]) -> crate::env::StepOut {
            self.0.push(tch::get_num_threads());
            crate::env::StepOut { obs: vec![0.5; 6], reward: vec![1.0; 2], done: vec![false; 2], timeout: vec![] }
        }
    }

    #[test]
    fn the_worlds_step_beside_one_intra_op_thread_and_the_count_comes_back_after() {
        tch::set_num_threads(2);
        let nets = Nets::new(Device::Cpu, &[8], 3, 1, 0.5, 0);
        let mut env = ThreadsSeen(vec![]);
        let mut acting = Acting::start(&mut env, 0, Device::Cpu);
        let r = collect(&nets, &mut acting, &mut env, 4, 0.99);
        assert_eq!(r.shape(), (4, 2));
        assert_eq!(env.0, vec![1; 4]);
        assert_eq!(tch::get_num_threads(), 2, "the update's threads are put back");
    }
}
