//! Adam with its moments in reach (PyTorch's `torch.optim.Adam` update, no weight decay),
//! so that a training's optimiser state can be saved and resumed exactly: libtorch's own
//! optimisers keep their state where tch cannot read it. The gradient is clipped to a
//! global norm first (`clip_grad_norm_`).

use tch::Tensor;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

pub struct Adam {
    params: Vec<Tensor>,
    /// The moments of all parameters end to end, one flat tensor each, so that a step is
    /// a dozen ops on it instead of a dozen per parameter (the update's networks have
    /// nine small ones, and at their size each op costs more to start than to run).
    m_flat: Tensor,
    v_flat: Tensor,
    /// Each parameter's moments: views into the flat tensors.
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken.
    pub t: u64,
}

impl Adam {
    pub fn new(params: Vec<Tensor>) -> Adam {
        let numel: i64 = params.iter().map(|p| p.numel() as i64).sum();
        let (kind, device) = params.first().map_or((tch::Kind::Float, tch::Device::Cpu), |p| (p.kind(), p.device()));
        let zeros = || Tensor::zeros([numel], (kind, device));
        let (m_flat, v_flat) = (zeros(), zeros());
        let (m, v) = (pieces(&m_flat, &params), pieces(&v_flat, &params));
        Adam { params, m_flat, v_flat, m, v, t: 0 }
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    /// One step at `lr` after scaling the gradients to a global norm of at most `max_norm`.
    pub fn step(&mut self, lr: f64, max_norm: f64) {
        tch::no_grad(|| {
            let grads: Vec<Tensor> = self.params.iter().map(|p| p.grad()).collect();
            if grads.iter().all(|g| !g.defined()) {
                return;
            }
            // A parameter the loss did not reach has no gradient and is left as it is, as
            // PyTorch's Adam leaves it: zeros stand in for its gradient in the flat step,
            // and its moments are put back after.
            let untouched: Vec<(usize, Tensor, Tensor)> = grads
                .iter()
                .enumerate()
                .filter(|(_, g)| !g.defined())
                .map(|(i, _)| (i, self.m[i].copy(), self.v[i].copy()))
                .collect();
            let flat: Vec<Tensor> = grads
                .iter()
                .zip(&self.params)
                .map(|(g, p)| if g.defined() { g.reshape([-1]) } else { p.zeros_like().reshape([-1]) })
                .collect();
            let g = Tensor::cat(&flat, 0);
            // Summed parameter by parameter, in their order, as `clip_grad_norm_` sums:
            // the same norm to the bit as before the moments were flat.
            let norm = pieces(&g, &self.params)
                .iter()
                .map(|g| g.square().sum(tch::Kind::Float))
                .fold(Tensor::from(0f32), |a, b| a + b);
            let norm = norm.sqrt().double_value(&[]);
            let clip = (max_norm / (norm + 1e-6)).min(1.0);
            self.t += 1;
            let step_size = lr / (1.0 - BETA1.powi(self.t as i32));
            let correction2 = (1.0 - BETA2.powi(self.t as i32)).sqrt();
            let g = if clip < 1.0 { g * clip } else { g };
            let _ = self.m_flat.g_mul_scalar_(BETA1).g_add_(&(&g * (1.0 - BETA1)));
            let _ = self.v_flat.g_mul_scalar_(BETA2).g_add_(&(g.square() * (1.0 - BETA2)));
            let denom = self.v_flat.sqrt() / correction2 + EPS;
            let change = (&self.m_flat / denom) * step_size;
            let change = pieces(&change, &self.params);
            for ((p, g), change) in self.params.iter_mut().zip(&grads).zip(&change) {
                if g.defined() {
                    let _ = p.g_sub_(change);
                }
            }
            for (i, m, v) in untouched {
                self.m[i].copy_(&m);
                self.v[i].copy_(&v);
            }
        });
    }

    /// The first and second moments, in the parameters' order.
    pub fn moments(&self) -> (&[Tensor], &[Tensor]) {
        (&self.m, &self.v)
    }

    /// Puts saved moments back (same order and shapes as `moments`).
    pub fn restore(&mut self, m: &[Tensor], v: &[Tensor], t: u64) -> Result<(), String> {
        if m.len() != self.m.len() || v.len() != self.v.len() {
            return Err(format!("{} + {} saved moments for {} parameters", m.len(), v.len(), self.params.len()));
        }
        tch::no_grad(|| {
            for (dst, src) in self.m.iter_mut().chain(self.v.iter_mut()).zip(m.iter().chain(v)) {
                if dst.size() != src.size() {
                    return Err(format!("a moment of shape {:?} for a parameter of {:?}", src.size(), dst.size()));
                }
                dst.copy_(src);
            }
            Ok(())
        })?;
        self.t = t;
        Ok(())
    }
}

/// `flat`, all parameters end to end, cut into views of each one's shape, in their order.
fn pieces(flat: &Tensor, params: &[Tensor]) -> Vec<Tensor> {
    let sizes: Vec<i64> = params.iter().map(|p| p.numel() as i64).collect();
    flat.split_with_sizes(sizes.as_slice(), 0).iter().zip(params).map(|(t, p)| t.view(p.size().as_slice())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn matches_libtorch_adam_step_for_step() {
        tch::manual_seed(3);
        let x = Tensor::randn([64, 5], (Kind::Float, tch::Device::Cpu));
        let y = Tensor::randn([64, 1], (Kind::Float, tch::Device::Cpu));
        let w0 = Tensor::randn([5, 1], (Kind::Float, tch::Device::Cpu));
        let ours = w0.copy().set_requires_grad(true);
        let mut adam = Adam::new(vec![ours.shallow_clone()]);
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let theirs = vs.root().var_copy("w", &w0);
        let mut opt = tch::nn::OptimizerConfig::build(tch::nn::Adam::default(), &vs, 0.01).unwrap();
        for _ in 0..20 {
            adam.zero_grad();
            (x.matmul(&ours) - &y).square().mean(Kind::Float).backward();
            adam.step(0.01, f64::INFINITY);
            opt.zero_grad();
            (x.matmul(&theirs) - &y).square().mean(Kind::Float).backward();
            opt.step();
        }
        let diff = (&ours - &theirs).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "{diff}");
        assert!((&ours - &w0).abs().max().double_value(&[]) > 0.05, "the weights moved");
    }

    /// The update parameter by parameter, as this optimiser ran before its moments were
    /// flat: the reference for `flat_moments_step_as_the_per_parameter_update_to_the_bit`.
    fn per_parameter_step(params: &mut [Tensor], m: &mut [Tensor], v: &mut [Tensor], t: u64, lr: f64, max_norm: f64) {
        tch::no_grad(|| {
            let grads: Vec<Tensor> = params.iter().map(|p| p.grad()).collect();
            let norm = grads.iter().map(|g| g.square().sum(Kind::Float)).fold(Tensor::from(0f32), |a, b| a + b);
            let clip = (max_norm / (norm.sqrt().double_value(&[]) + 1e-6)).min(1.0);
            let step_size = lr / (1.0 - BETA1.powi(t as i32));
            let correction2 = (1.0 - BETA2.powi(t as i32)).sqrt();
            for ((p, g), (m, v)) in params.iter_mut().zip(&grads).zip(m.iter_mut().zip(v.iter_mut())) {
                let g = if clip < 1.0 { g * clip } else { g.shallow_clone() };
                let _ = m.g_mul_scalar_(BETA1).g_add_(&(&g * (1.0 - BETA1)));
                let _ = v.g_mul_scalar_(BETA2).g_add_(&(g.square() * (1.0 - BETA2)));
                let denom = v.sqrt() / correction2 + EPS;
                let _ = p.g_sub_(&((&*m / denom) * step_size));
            }
        });
    }

    #[test]
    fn flat_moments_step_as_the_per_parameter_update_to_the_bit() {
        tch::manual_seed(5);
        let shapes: [&[i64]; 4] = [&[33, 7], &[33], &[5, 33], &[12]];
        let start: Vec<Tensor> = shapes.iter().map(|s| Tensor::randn(*s, (Kind::Float, tch::Device::Cpu))).collect();
        let x = Tensor::randn([64, 7], (Kind::Float, tch::Device::Cpu));
        let loss = |p: &[Tensor]| {
            let h = x.linear(&p[0], Some(&p[1])).elu().linear(&p[2], None::<&Tensor>);
            h.square().mean(Kind::Float) + p[3].exp().sum(Kind::Float)
        };
        let fresh = || start.iter().map(|t| t.copy().set_requires_grad(true)).collect::<Vec<_>>();
        let (flat_params, mut reference) = (fresh(), fresh());
        let mut adam = Adam::new(flat_params.iter().map(Tensor::shallow_clone).collect());
        let (mut m, mut v): (Vec<Tensor>, Vec<Tensor>) =
            reference.iter().map(|p| (p.zeros_like(), p.zeros_like())).unzip();
        // A norm bound of 1 clips the first steps and not the later ones.
        for t in 1..=30 {
            adam.zero_grad();
            loss(&flat_params).backward();
            adam.step(0.05, 1.0);
            reference.iter_mut().for_each(|p| p.zero_grad());
            loss(&reference).backward();
            per_parameter_step(&mut reference, &mut m, &mut v, t, 0.05, 1.0);
        }
        for (i, (a, b)) in flat_params.iter().zip(&reference).enumerate() {
            assert!(a.equal(b), "parameter {i} differs by {}", (a - b).abs().max().double_value(&[]));
            assert!(adam.moments().1[i].equal(&v[i]), "second moment {i}");
        }
        assert!(!flat_params[0].equal(&start[0]), "the weights moved");
    }

    #[test]
    fn a_parameter_the_loss_does_not_reach_keeps_its_value_and_moments_while_the_others_step() {
        let used = Tensor::zeros([3], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let idle = Tensor::ones([2, 2], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let mut adam = Adam::new(vec![idle.shallow_clone(), used.shallow_clone()]);
        for _ in 0..3 {
            adam.zero_grad();
            (&used - 1.0).square().sum(Kind::Float).backward();
            adam.step(0.1, f64::INFINITY);
        }
        assert!(!idle.grad().defined());
        assert!(idle.equal(&Tensor::ones([2, 2], (Kind::Float, tch::Device::Cpu))));
        assert_eq!(adam.moments().0[0].abs().sum(Kind::Float).double_value(&[]), 0.0);
        // Adam's first steps move each coordinate by about lr, here towards 1.
        let moved = Vec::<f32>::try_from(&used).unwrap();
        assert!(moved.iter().all(|&x| (x - 0.3).abs() < 0.02), "{moved:?}");
        assert_eq!(adam.moments().1[1].size(), vec![3]);
    }

    #[test]
    fn a_large_gradient_is_clipped_to_the_global_norm() {
        let p = Tensor::zeros([2], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let mut adam = Adam::new(vec![p.shallow_clone()]);
        (&p * Tensor::from_slice(&[300f32, 400.0])).sum(Kind::Float).backward();
        adam.step(0.1, 1.0);
        // First Adam step moves each coordinate by lr whatever the scale: clipping shows
        // in the second moment, (1 - beta2) g^2 with g scaled to norm 1.
        let v = Vec::<f32>::try_from(&adam.moments().1[0]).unwrap();
        assert!((v[0] - 0.001 * 0.36).abs() < 1e-7 && (v[1] - 0.001 * 0.64).abs() < 1e-7, "{v:?}");
    }
}
