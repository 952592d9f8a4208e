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
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken.
    pub t: u64,
}

impl Adam {
    pub fn new(params: Vec<Tensor>) -> Adam {
        let zeros = |p: &Tensor| tch::no_grad(|| p.zeros_like());
        let m = params.iter().map(zeros).collect();
        let v = params.iter().map(zeros).collect();
        Adam { params, m, v, t: 0 }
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
            let defined: Vec<&Tensor> = grads.iter().filter(|g| g.defined()).collect();
            if defined.is_empty() {
                return;
            }
            let norm = defined.iter().map(|g| g.square().sum(tch::Kind::Float)).fold(Tensor::from(0f32), |a, b| a + b);
            let norm = norm.sqrt().double_value(&[]);
            let clip = (max_norm / (norm + 1e-6)).min(1.0);
            self.t += 1;
            let step_size = lr / (1.0 - BETA1.powi(self.t as i32));
            let correction2 = (1.0 - BETA2.powi(self.t as i32)).sqrt();
            for ((p, g), (m, v)) in self.params.iter_mut().zip(&grads).zip(self.m.iter_mut().zip(self.v.iter_mut())) {
                if !g.defined() {
                    continue;
                }
                let g = if clip < 1.0 { g * clip } else { g.shallow_clone() };
                let _ = m.g_mul_scalar_(BETA1).g_add_(&(&g * (1.0 - BETA1)));
                let _ = v.g_mul_scalar_(BETA2).g_add_(&(g.square() * (1.0 - BETA2)));
                let denom = v.sqrt() / correction2 + EPS;
                let _ = p.g_sub_(&((&*m / denom) * step_size));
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
