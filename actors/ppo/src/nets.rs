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

/// The precision of the update's weight products. `bf16`: inputs, weights and biases of
/// each linear layer are cast to bfloat16 for its product (and the activations between
/// stay in it), the network's output is cast back to f32; weights, gradients, the
/// optimiser and the losses stay f32 (autocast's split). On CPUs with bf16 dot products
/// (AVX512-BF16) the products run about twice as fast; the rollout acts in f32 either way.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    F32,
    Bf16,
}

/// The update's precision as a topology sets it (`update_precision`). `auto`, the
/// default, is bf16 where the networks are on a CPU that multiplies bf16 natively
/// (AVX512-BF16), where the update runs 1.2-1.7 times as fast and the walk trains as
/// well (RESULTS); f32 anywhere else. A CPU without those instructions has no fast bf16
/// products to gain from, and CUDA keeps f32 as before (neither is measured here).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpdatePrecision {
    #[default]
    Auto,
    F32,
    Bf16,
}

impl UpdatePrecision {
    /// The precision the update takes with its networks on `device`.
    pub fn on(self, device: Device) -> Precision {
        match self {
            UpdatePrecision::F32 => Precision::F32,
            UpdatePrecision::Bf16 => Precision::Bf16,
            UpdatePrecision::Auto if device == Device::Cpu && cpu_multiplies_bf16() => Precision::Bf16,
            UpdatePrecision::Auto => Precision::F32,
        }
    }
}

/// Whether this CPU has bf16 dot-product instructions: x86-64's AVX512-BF16, which the
/// CPUs with AMX have too (Rust cannot ask for AMX itself yet).
pub fn cpu_multiplies_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

impl std::str::FromStr for UpdatePrecision {
    type Err = String;
    fn from_str(s: &str) -> Result<UpdatePrecision, String> {
        match s {
            "auto" => Ok(UpdatePrecision::Auto),
            "f32" => Ok(UpdatePrecision::F32),
            "bf16" => Ok(UpdatePrecision::Bf16),
            _ => Err(format!("unknown update precision `{s}` (auto, f32 or bf16)")),
        }
    }
}

/// Linear layers with an ELU between each two (rsl_rl's activation).
#[derive(Debug)]
pub(crate) struct Mlp {
    layers: Vec<nn::Linear>,
}

pub(crate) fn mlp(p: nn::Path, input: i64, hidden: &[i64], output: i64) -> Mlp {
    let mut layers = Vec::with_capacity(hidden.len() + 1);
    let mut d = input;
    for (i, &h) in hidden.iter().enumerate() {
        layers.push(linear(&p / format!("l{i}"), d, h));
        d = h;
    }
    layers.push(linear(&p / "out", d, output));
    Mlp { layers }
}

impl Mlp {
    /// `forward` with its products in `precision`; the output is f32 either way.
    pub(crate) fn forward_in(&self, xs: &Tensor, precision: Precision) -> Tensor {
        match precision {
            Precision::F32 => self.forward(xs),
            Precision::Bf16 => {
                let bf = |t: &Tensor| t.to_kind(Kind::BFloat16);
                let layer = |x: &Tensor, l: &nn::Linear| x.linear(&bf(&l.ws), l.bs.as_ref().map(bf));
                self.fold(bf(xs), layer).to_kind(Kind::Float)
            }
        }
    }

    /// A second handle on the same weights, for a forward on another thread (a tch tensor
    /// may move between threads but not be shared by them).
    pub(crate) fn shallow(&self) -> Mlp {
        let layers = self
            .layers
            .iter()
            .map(|l| nn::Linear { ws: l.ws.shallow_clone(), bs: l.bs.as_ref().map(Tensor::shallow_clone) })
            .collect();
        Mlp { layers }
    }

    /// The linear layers, input first (an ELU between each two).
    pub(crate) fn layers(&self) -> &[nn::Linear] {
        &self.layers
    }

    /// The layers applied in turn with an ELU between each two.
    fn fold(&self, xs: Tensor, layer: impl Fn(&Tensor, &nn::Linear) -> Tensor) -> Tensor {
        // `mlp` always makes the output layer, so there is a first one.
        let Some((first, rest)) = self.layers.split_first() else { return xs };
        rest.iter().fold(layer(&xs, first), |x, l| layer(&x.elu(), l))
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> Tensor {
        self.fold(xs.shallow_clone(), |x, l| l.forward(x))
    }
}

/// The concurrent state estimator's settings (the paper's, after Ji et al. 2022): an MLP
/// that estimates the observation's `columns` (by default the Go1's: the trunk's linear
/// velocity and its height over the ground, which a real robot does not measure) from the
/// other columns, trained on the simulator's true values beside the PPO update; the actor
/// reads the estimates in their place, the critic the true values.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    pub hidden: Vec<i64>,
    /// Adam's step size for its supervised loss.
    pub lr: f64,
    /// The observation columns it estimates.
    pub columns: Vec<i64>,
    /// What the actor reads in the PPO update: the estimator as it learns through the
    /// update, or the estimates the actor acted on (then the KL that sets the learning
    /// rate measures the actor's steps alone).
    pub update_reads: UpdateReads,
}

/// The estimates the actor reads in each minibatch of the PPO update.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UpdateReads {
    /// Re-estimated by the estimator as it learns, minibatch by minibatch (its steps move
    /// the actor's input, and so the policy's KL).
    #[default]
    Learning,
    /// Estimated once at the update's start by the estimator that acted (the rollout's
    /// estimates), fixed through the update.
    Acted,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        // go1_env::observation: lin_vel is columns 0-2, the clearance column 48.
        EstimatorConfig {
            hidden: vec![256, 128],
            lr: 1e-3,
            columns: vec![0, 1, 2, 48],
            update_reads: UpdateReads::Learning,
        }
    }
}

impl EstimatorConfig {
    /// Refuses columns outside an observation of `obs` values, repeated ones, or all.
    pub fn check(&self, obs: i64) -> Result<(), String> {
        let mut seen = std::collections::BTreeSet::new();
        for &c in &self.columns {
            if c < 0 || c >= obs || !seen.insert(c) {
                return Err(format!(
                    "estimator columns {:?}: {c} is repeated or outside the observation's 0..{obs}",
                    self.columns
                ));
            }
        }
        if self.columns.is_empty() || seen.len() as i64 == obs {
            return Err(format!("estimator columns {:?}: none, or every column of {obs}", self.columns));
        }
        Ok(())
    }
}

/// The estimator's network and the column indices it reads and writes.
pub(crate) struct Estimator {
    net: Mlp,
    keep: Tensor,
    est: Tensor,
}

impl Estimator {
    /// Its layers under `p` (`estimator.l0.weight`, …); `cfg` checked against `obs`.
    pub(crate) fn new(p: nn::Path, obs: i64, cfg: &EstimatorConfig) -> Estimator {
        let device = p.device();
        let keep: Vec<i64> = (0..obs).filter(|c| !cfg.columns.contains(c)).collect();
        let net = mlp(p, keep.len() as i64, &cfg.hidden, cfg.columns.len() as i64);
        let est = Tensor::from_slice(&cfg.columns).to_device(device);
        Estimator { net, keep: Tensor::from_slice(&keep).to_device(device), est }
    }

    /// Its network, which reads the `kept` columns.
    pub(crate) fn net(&self) -> &Mlp {
        &self.net
    }

    /// The columns it reads (every one it does not estimate), in order.
    pub(crate) fn kept(&self) -> Vec<i64> {
        Vec::<i64>::try_from(&self.keep).unwrap_or_default()
    }

    /// The columns it estimates, in the order of its outputs.
    pub(crate) fn estimated(&self) -> Vec<i64> {
        Vec::<i64>::try_from(&self.est).unwrap_or_default()
    }

    fn shallow(&self) -> Estimator {
        Estimator { net: self.net.shallow(), keep: self.keep.shallow_clone(), est: self.est.shallow_clone() }
    }

    /// `[N, estimated]` estimates for `[N, obs]` observations.
    pub(crate) fn estimates(&self, obs: &Tensor) -> Tensor {
        self.net.forward(&obs.index_select(1, &self.keep))
    }

    /// `[N, obs]` with the estimated columns replaced by the estimates (no gradient into
    /// the estimator: it learns from its own loss only).
    pub(crate) fn actor_input(&self, obs: &Tensor) -> Tensor {
        obs.index_copy(1, &self.est, &self.estimates(obs).detach())
    }

    /// Mean squared error of the estimates against the true columns.
    pub(crate) fn loss(&self, obs: &Tensor) -> Tensor {
        (self.estimates(obs) - obs.index_select(1, &self.est)).square().mean(Kind::Float)
    }
}

/// Log-probability of `[N, A]` actions under independent normals around `mean` with
/// standard deviations `exp(log_std)`, summed over the action, `[N]`.
fn gaussian_log_prob(log_std: &Tensor, mean: &Tensor, actions: &Tensor) -> Tensor {
    let z = (actions - mean) / log_std.exp();
    (z.square() * -0.5 - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(-1, false, Kind::Float)
}

/// libtorch's generator seeds the initial weights: one set of networks at a time.
static INIT: Mutex<()> = Mutex::new(());

/// Actor and critic keep their own variables, so that each one's gradient is clipped on
/// its own (a large value loss must not shrink the policy's step).
pub struct Nets {
    pub(crate) actor_vs: nn::VarStore,
    pub(crate) critic_vs: nn::VarStore,
    pub(crate) actor: Mlp,
    pub(crate) critic: Mlp,
    pub(crate) log_std: Tensor,
    pub(crate) device: Device,
    /// The concurrent state estimator, when the settings ask for one.
    pub(crate) estimator: Option<(nn::VarStore, Estimator)>,
}

impl Nets {
    /// Fresh networks, their initial weights drawn from `seed`.
    pub fn new(device: Device, hidden: &[i64], obs: i64, act: i64, init_std: f64, seed: i64) -> Nets {
        Nets::with_estimator(device, hidden, obs, act, init_std, seed, None)
    }

    /// With a concurrent state estimator where `estimator` is set (its config checked
    /// against `obs` by the caller: `EstimatorConfig::check`).
    pub fn with_estimator(
        device: Device,
        hidden: &[i64],
        obs: i64,
        act: i64,
        init_std: f64,
        seed: i64,
        estimator: Option<&EstimatorConfig>,
    ) -> Nets {
        let guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
        tch::manual_seed(seed);
        let (actor_vs, critic_vs) = (nn::VarStore::new(device), nn::VarStore::new(device));
        let actor = mlp(actor_vs.root() / "actor", obs, hidden, act);
        let critic = mlp(critic_vs.root() / "critic", obs, hidden, 1);
        let log_std = actor_vs.root().var("log_std", &[act], nn::Init::Const(init_std.ln()));
        // Drawn after the others, so actor and critic start as without an estimator.
        let estimator = estimator.map(|cfg| {
            let vs = nn::VarStore::new(device);
            let e = Estimator::new(vs.root() / "estimator", obs, cfg);
            (vs, e)
        });
        drop(guard);
        Nets { actor_vs, critic_vs, actor, critic, log_std, device, estimator }
    }

    /// The actor's mean action for `[N, obs]` observations (estimates in place of the
    /// estimated columns where there is an estimator).
    pub(crate) fn actor_mean(&self, obs: &Tensor) -> Tensor {
        self.actor_mean_in(obs, Precision::F32)
    }

    /// `actor_mean` with the actor's products in `precision` (the estimator's stay f32).
    pub(crate) fn actor_mean_in(&self, obs: &Tensor, precision: Precision) -> Tensor {
        self.actor.forward_in(&self.actor_input(obs), precision)
    }

    /// The actor's input for `[N, obs]` observations: the estimates in place of the
    /// estimated columns (the observations themselves without an estimator).
    pub(crate) fn actor_input(&self, obs: &Tensor) -> Tensor {
        match &self.estimator {
            Some((_, e)) => tch::no_grad(|| e.actor_input(obs)),
            None => obs.shallow_clone(),
        }
    }

    fn all_vars(&self) -> std::collections::HashMap<String, Tensor> {
        let mut vars = self.actor_vs.variables();
        vars.extend(self.critic_vs.variables());
        if let Some((vs, _)) = &self.estimator {
            vars.extend(vs.variables());
        }
        vars
    }

    /// Every weight of actor and critic, by name (`actor.l0.weight`, …, `log_std`), on
    /// the CPU.
    pub fn variables(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> =
            self.all_vars().into_iter().map(|(n, t)| (n, t.to_device(Device::Cpu))).collect();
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
    /// ones until training moves them; an estimator the given policy lacks starts fresh.
    /// Any other difference of shape is refused.
    pub fn load_widened(&mut self, named: &[(String, Tensor)]) -> Result<(), String> {
        self.copy_in(named, true)
    }

    /// `load` and, with `widen`, `load_widened`.
    fn copy_in(&mut self, named: &[(String, Tensor)], widen: bool) -> Result<(), String> {
        let mut vars = self.all_vars();
        let fresh_estimator = widen && !named.iter().any(|(n, _)| n.starts_with("estimator."));
        let needed =
            if fresh_estimator { vars.keys().filter(|n| !n.starts_with("estimator.")).count() } else { vars.len() };
        if needed != named.len() {
            return Err(format!("{} weights given for {needed} variables", named.len()));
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
        gaussian_log_prob(&self.log_std, mean, actions)
    }

    /// What acting needs of the networks, on handles of their own: a rollout's part
    /// steps on its own thread with them.
    pub(crate) fn acting(&self) -> ActingNets {
        ActingNets {
            actor: self.actor.shallow(),
            critic: self.critic.shallow(),
            log_std: self.log_std.shallow_clone(),
            estimator: self.estimator.as_ref().map(|(_, e)| e.shallow()),
            device: self.device,
        }
    }

    /// The critic's value of `[N, obs]` observations, `[N]`, on the CPU.
    pub fn value(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.critic.forward(&obs.to_device(self.device)).squeeze_dim(-1).to_device(Device::Cpu))
    }

    /// The policy's mean action for `[N, obs]` observations (deployment), on the CPU.
    pub fn act(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.actor_mean(&obs.to_device(self.device)).to_device(Device::Cpu))
    }
}

/// The rollout's forward passes (`Nets::acting`): the same weights, on handles that can
/// move to a part's thread.
pub(crate) struct ActingNets {
    actor: Mlp,
    critic: Mlp,
    pub(crate) log_std: Tensor,
    estimator: Option<Estimator>,
    pub(crate) device: Device,
}

impl ActingNets {
    /// The actor's mean action, as `Nets::actor_mean`.
    pub(crate) fn actor_mean(&self, obs: &Tensor) -> Tensor {
        match &self.estimator {
            Some(e) => self.actor.forward(&e.actor_input(obs)),
            None => self.actor.forward(obs),
        }
    }

    pub(crate) fn value(&self, obs: &Tensor) -> Tensor {
        self.critic.forward(obs).squeeze_dim(-1)
    }

    /// Log-probability of `actions` under the Gaussian around `mean`, as `Nets::log_prob`.
    pub(crate) fn log_prob(&self, mean: &Tensor, actions: &Tensor) -> Tensor {
        gaussian_log_prob(&self.log_std, mean, actions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimating(cols: Vec<i64>) -> EstimatorConfig {
        EstimatorConfig { hidden: vec![8], lr: 1e-3, columns: cols, ..Default::default() }
    }

    #[test]
    fn with_an_estimator_the_actor_never_reads_the_estimated_columns_and_the_critic_does() {
        let e = estimating(vec![0, 4]);
        let nets = Nets::with_estimator(Device::Cpu, &[16], 6, 2, 1.0, 1, Some(&e));
        let obs = Tensor::randn([3, 6], (Kind::Float, Device::Cpu));
        // Other true values in the estimated columns: the same actions, another value.
        let moved = obs.copy();
        let _ = moved.narrow(1, 0, 1).fill_(5.0);
        let _ = moved.narrow(1, 4, 1).fill_(-5.0);
        assert!(nets.act(&obs).allclose(&nets.act(&moved), 0.0, 0.0, false));
        assert!(!nets.value(&obs).allclose(&nets.value(&moved), 1e-3, 1e-3, false));
        // A column it reads moves the action.
        let other = obs.copy();
        let _ = other.narrow(1, 2, 1).fill_(5.0);
        assert!(!nets.act(&obs).allclose(&nets.act(&other), 1e-4, 1e-4, false));
        // Without one, the actor reads every column.
        let plain = Nets::new(Device::Cpu, &[16], 6, 2, 1.0, 1);
        assert!(!plain.act(&obs).allclose(&plain.act(&moved), 1e-4, 1e-4, false));
        // Actor and critic start as they would without the estimator; its weights are saved.
        assert!(plain.act(&moved).allclose(&nets.actor.forward(&moved), 0.0, 0.0, false));
        assert!(nets.names().iter().any(|n| n == "estimator.out.weight"), "{:?}", nets.names());
    }

    #[test]
    fn bf16_products_come_close_to_f32_and_leave_f32_gradients_on_f32_weights() {
        let nets = Nets::new(Device::Cpu, &[64, 32], 6, 3, 1.0, 1);
        let obs = Tensor::randn([256, 6], (Kind::Float, Device::Cpu));
        let grads = |p: Precision| {
            nets.actor_vs.variables().values().for_each(|v| {
                let mut g = v.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            });
            let out = nets.actor_mean_in(&obs, p);
            out.square().mean(Kind::Float).backward();
            let w = &nets.actor_vs.variables()["actor.l0.weight"];
            (out.detach(), w.grad().copy())
        };
        let (exact, g_exact) = grads(Precision::F32);
        let (mixed, g_mixed) = grads(Precision::Bf16);
        assert_eq!((mixed.kind(), g_mixed.kind()), (Kind::Float, Kind::Float));
        let rel = |a: &Tensor, b: &Tensor| ((a - b).norm() / b.norm()).double_value(&[]);
        // bf16 keeps 8 bits of mantissa: within a few per cent, but not the same numbers.
        assert!(rel(&mixed, &exact) < 0.03, "output off by {}", rel(&mixed, &exact));
        assert!(rel(&mixed, &exact) > 1e-5, "the bf16 path gave f32's numbers");
        assert!(rel(&g_mixed, &g_exact) < 0.05, "gradient off by {}", rel(&g_mixed, &g_exact));
    }

    #[test]
    fn the_update_precision_is_read_by_name_and_an_unknown_one_is_refused() {
        assert_eq!("auto".parse::<UpdatePrecision>(), Ok(UpdatePrecision::Auto));
        assert_eq!("bf16".parse::<UpdatePrecision>(), Ok(UpdatePrecision::Bf16));
        assert_eq!("f32".parse::<UpdatePrecision>(), Ok(UpdatePrecision::F32));
        let e = "f16".parse::<UpdatePrecision>().unwrap_err();
        assert!(e.contains("`f16`") && e.contains("auto, f32 or bf16"), "{e}");
    }

    #[test]
    fn auto_precision_is_bf16_only_on_a_cpu_that_multiplies_bf16() {
        let cpu = if cpu_multiplies_bf16() { Precision::Bf16 } else { Precision::F32 };
        assert_eq!(UpdatePrecision::Auto.on(Device::Cpu), cpu);
        assert_eq!(UpdatePrecision::Auto.on(Device::Cuda(0)), Precision::F32);
        for d in [Device::Cpu, Device::Cuda(0)] {
            assert_eq!(UpdatePrecision::F32.on(d), Precision::F32);
            assert_eq!(UpdatePrecision::Bf16.on(d), Precision::Bf16);
        }
    }

    #[test]
    fn estimator_columns_outside_the_observation_or_repeated_are_refused() {
        assert!(estimating(vec![0, 48]).check(49).is_ok());
        for bad in [vec![49], vec![-1], vec![1, 1], vec![], (0..4).collect()] {
            let e = estimating(bad.clone()).check(4).err().unwrap_or_else(|| panic!("{bad:?} accepted"));
            assert!(e.contains("estimator columns"), "{e}");
        }
    }

    #[test]
    fn a_policy_without_an_estimator_starts_one_with_an_estimator_fresh() {
        let plain = Nets::new(Device::Cpu, &[16], 6, 2, 1.0, 1);
        let mut with = Nets::with_estimator(Device::Cpu, &[16], 6, 2, 1.0, 2, Some(&estimating(vec![0])));
        with.load_widened(&plain.variables()).unwrap();
        assert!(with.critic.forward(&Tensor::ones([1, 6], (Kind::Float, Device::Cpu))).allclose(
            &plain.critic.forward(&Tensor::ones([1, 6], (Kind::Float, Device::Cpu))),
            0.0,
            0.0,
            false
        ));
        // An exact load needs every variable, the estimator's too.
        let e = with.load(&plain.variables()).err().unwrap();
        assert!(e.contains("weights given for"), "{e}");
    }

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
