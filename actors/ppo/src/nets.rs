//! The actor-critic networks, shared by the learner (which trains them) and the rollout
//! workers (which act with a copy received from it).

use std::sync::Mutex;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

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

/// libtorch's generator seeds the initial weights: one set of networks at a time.
static INIT: Mutex<()> = Mutex::new(());

/// Actor and critic keep their own variables, so that each one's gradient is clipped on
/// its own (a large value loss must not shrink the policy's step).
pub struct Nets {
    pub(crate) actor_vs: nn::VarStore,
    pub(crate) critic_vs: nn::VarStore,
    pub(crate) actor: nn::Sequential,
    pub(crate) critic: nn::Sequential,
    pub(crate) log_std: Tensor,
    pub(crate) device: Device,
}

impl Nets {
    /// Fresh networks, their initial weights drawn from `seed`.
    pub fn new(device: Device, hidden: &[i64], obs: i64, act: i64, init_std: f64, seed: i64) -> Nets {
        let guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
        tch::manual_seed(seed);
        let (actor_vs, critic_vs) = (nn::VarStore::new(device), nn::VarStore::new(device));
        let actor = mlp(actor_vs.root() / "actor", obs, hidden, act);
        let critic = mlp(critic_vs.root() / "critic", obs, hidden, 1);
        let log_std = actor_vs.root().var("log_std", &[act], nn::Init::Const(init_std.ln()));
        drop(guard);
        Nets { actor_vs, critic_vs, actor, critic, log_std, device }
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

    /// The names `variables` gives, in its order.
    pub fn names(&self) -> Vec<String> {
        self.variables().into_iter().map(|(n, _)| n).collect()
    }

    /// Copies weights in by name; every variable must be given, with its shape (the
    /// error names what differs; callers say where the weights came from).
    pub fn load(&mut self, named: &[(String, Tensor)]) -> Result<(), String> {
        self.copy_in(named, false)
    }

    /// Copies a trained policy's weights in by name, for a network whose observation may
    /// be wider than the given one's (contexts appended at its end): a first layer's extra
    /// input columns start at zero, so the networks act and value exactly as the given
    /// ones until training moves them. Any other difference of shape is refused.
    pub fn load_widened(&mut self, named: &[(String, Tensor)]) -> Result<(), String> {
        self.copy_in(named, true)
    }

    /// `load` and, with `widen`, `load_widened`.
    fn copy_in(&mut self, named: &[(String, Tensor)], widen: bool) -> Result<(), String> {
        let mut vars = self.actor_vs.variables();
        vars.extend(self.critic_vs.variables());
        if vars.len() != named.len() {
            return Err(format!("{} weights given for {} variables", named.len(), vars.len()));
        }
        let device = self.device;
        tch::no_grad(|| {
            for (name, t) in named {
                let v = vars.get_mut(name).ok_or_else(|| format!("no variable {name}"))?;
                let (given, here) = (t.size(), v.size());
                let wider_input = widen
                    && name.ends_with(".l0.weight")
                    && given.len() == 2
                    && given[0] == here[0]
                    && given[1] < here[1];
                if given == here {
                    v.copy_(&t.to_device(device));
                } else if wider_input {
                    let _ = v.zero_();
                    v.narrow(1, 0, given[1]).copy_(&t.to_device(device));
                } else {
                    return Err(format!("{name}: shape {given:?} given, {here:?} here"));
                }
            }
            Ok(())
        })
    }

    pub(crate) fn log_prob(&self, mean: &Tensor, actions: &Tensor) -> Tensor {
        let std = self.log_std.exp();
        let z = (actions - mean) / &std;
        (z.square() * -0.5 - &self.log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(
            -1,
            false,
            Kind::Float,
        )
    }

    /// The critic's value of `[N, obs]` observations, `[N]`, on the CPU.
    pub fn value(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.critic.forward(&obs.to_device(self.device)).squeeze_dim(-1).to_device(Device::Cpu))
    }

    /// The policy's mean action for `[N, obs]` observations (deployment), on the CPU.
    pub fn act(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.actor.forward(&obs.to_device(self.device)).to_device(Device::Cpu))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_widened_network_acts_and_values_as_the_policy_it_started_from_whatever_the_contexts() {
        let narrow = Nets::new(Device::Cpu, &[16, 8], 5, 3, 0.5, 1);
        let mut wide = Nets::new(Device::Cpu, &[16, 8], 7, 3, 1.0, 2);
        wide.load_widened(&narrow.variables()).unwrap();
        let base = Tensor::randn([4, 5], (Kind::Float, Device::Cpu));
        let contexts = Tensor::randn([4, 2], (Kind::Float, Device::Cpu)) * 3.0;
        let with = Tensor::cat(&[&base, &contexts], 1);
        assert!(narrow.act(&base).allclose(&wide.act(&with), 1e-6, 1e-6, false));
        assert!(narrow.value(&base).allclose(&wide.value(&with), 1e-6, 1e-6, false));
        assert!(narrow.log_std.allclose(&wide.log_std, 0.0, 0.0, false));
        // Before the copy the two differ, so the check above can fail.
        let fresh = Nets::new(Device::Cpu, &[16, 8], 7, 3, 1.0, 2);
        assert!(!narrow.act(&base).allclose(&fresh.act(&with), 1e-3, 1e-3, false));
    }

    #[test]
    fn other_hidden_widths_or_a_narrower_observation_are_refused_by_name() {
        let mut wide = Nets::new(Device::Cpu, &[16, 8], 7, 3, 1.0, 2);
        let other = Nets::new(Device::Cpu, &[16, 4], 5, 3, 1.0, 1);
        let e = wide.load_widened(&other.variables()).unwrap_err();
        assert!(e.contains("shape") && (e.contains(".l1.") || e.contains(".out.weight")), "{e}");
        let mut narrow = Nets::new(Device::Cpu, &[16, 8], 5, 3, 1.0, 1);
        let e = narrow.load_widened(&wide.variables()).unwrap_err();
        assert!(e.contains("l0.weight") && e.contains("[16, 7]"), "{e}");
    }
}
