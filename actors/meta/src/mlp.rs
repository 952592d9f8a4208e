//! A task-batched ReLU MLP written functionally, with its gradient written out in tch ops.
//!
//! Shapes carry a leading run dimension R (independent training runs sharing one graph)
//! and a task dimension T: inputs are `[R, T, n, d]`, shared weights `[R, 1, d, h]`, and
//! weights adapted per task (MAML, ANIL) `[R, T, d, h]`; `matmul` broadcasts the two.
//! A context vector concatenated to the input of layer l is the same as an extra bias
//! `ctx @ Wc_l`, so each layer keeps its context rows `Wc_l` apart from `W_l`.
//!
//! Why the gradient is hand-written: libtorch's `grad(create_graph)` walks everything
//! reachable from the loss, so an inner step taken after a long history of carried
//! contexts costs more than the one before. The explicit backward below costs the same
//! at every step, and because it is made of differentiable ops the single outer
//! `backward()` still differentiates through it (second order). ReLU's mask is a
//! constant there, exactly as in autograd (its second derivative is zero).

use std::cell::Cell;
use tch::{Kind, Tensor};

thread_local! {
    static MATMUL_FLOPS: Cell<u64> = const { Cell::new(0) };
    static NO_GRAPH_FLOPS: Cell<u64> = const { Cell::new(0) };
}

/// FLOPs of the weight products (`a @ w`, 2 per multiply-add) this thread has built so
/// far, with those of their backward: one more product per operand that needs a
/// gradient (a graph's backward computes exactly those). What `dmcm bench meta`
/// divides by time.
pub fn matmul_flops() -> u64 {
    MATMUL_FLOPS.with(Cell::get)
}

/// The part of `matmul_flops` built without a graph (no-grad passes: no backward).
pub fn matmul_flops_no_graph() -> u64 {
    NO_GRAPH_FLOPS.with(Cell::get)
}

fn count(a: &Tensor, w: &Tensor, out: &Tensor, contracted: i64) {
    // Without a graph (`no_grad`) nothing is differentiated, whatever the operands say.
    let graph = out.requires_grad();
    let products = if graph { 1 + u64::from(a.requires_grad()) + u64::from(w.requires_grad()) } else { 1 };
    let flops = products * 2 * out.numel() as u64 * contracted.max(0) as u64;
    MATMUL_FLOPS.with(|c| c.set(c.get().wrapping_add(flops)));
    if !graph {
        NO_GRAPH_FLOPS.with(|c| c.set(c.get().wrapping_add(flops)));
    }
}

/// Where a context vector joins the network.
#[derive(Clone, Debug, PartialEq)]
pub struct ContextSlot {
    pub dim: usize,
    /// 0: concatenated with the input; l: with the output of hidden layer l.
    pub layer: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct MlpSpec {
    pub input: usize,
    pub hidden: Vec<usize>,
    pub output: usize,
    pub contexts: Vec<ContextSlot>,
}

impl MlpSpec {
    pub fn layers(&self) -> usize {
        self.hidden.len() + 1
    }

    /// (fan-in, fan-out) of layer l without its context rows.
    pub fn layer_dims(&self, l: usize) -> (usize, usize) {
        let fan_in = if l == 0 { self.input } else { self.hidden[l - 1] };
        let fan_out = if l == self.hidden.len() { self.output } else { self.hidden[l] };
        (fan_in, fan_out)
    }

    /// Total context dimensions joining layer l.
    pub fn context_rows(&self, l: usize) -> usize {
        self.contexts.iter().filter(|c| c.layer == l).map(|c| c.dim).sum()
    }

    pub fn check(&self) -> Result<(), String> {
        if self.input == 0 || self.output == 0 || self.hidden.contains(&0) {
            return Err(format!("network sizes must be positive: {self:?}"));
        }
        for (i, c) in self.contexts.iter().enumerate() {
            if c.layer > self.hidden.len() {
                return Err(format!(
                    "context {i} joins layer {} but the network has layers 0..={}",
                    c.layer,
                    self.hidden.len()
                ));
            }
            if c.dim == 0 {
                return Err(format!("context {i} has dimension 0"));
            }
        }
        Ok(())
    }
}

/// The network's weights. `ctx_w[l]` is `None` when no context joins layer l.
pub struct Weights {
    pub w: Vec<Tensor>,
    pub b: Vec<Tensor>,
    pub ctx_w: Vec<Option<Tensor>>,
}

impl Weights {
    pub fn shallow_clone(&self) -> Weights {
        Weights {
            w: self.w.iter().map(Tensor::shallow_clone).collect(),
            b: self.b.iter().map(Tensor::shallow_clone).collect(),
            ctx_w: self.ctx_w.iter().map(|c| c.as_ref().map(Tensor::shallow_clone)).collect(),
        }
    }

    /// Every tensor with its stable name, in a fixed order (optimizer state and
    /// checkpoints follow it).
    pub fn named(&self) -> Vec<(String, &Tensor)> {
        let mut out = Vec::new();
        for l in 0..self.w.len() {
            out.push((format!("layer{l}.weight"), &self.w[l]));
            out.push((format!("layer{l}.bias"), &self.b[l]));
            if let Some(c) = &self.ctx_w[l] {
                out.push((format!("layer{l}.context_weight"), c));
            }
        }
        out
    }

    pub fn all(&self) -> Vec<&Tensor> {
        self.named().into_iter().map(|(_, t)| t).collect()
    }
}

/// What one forward pass keeps for the backward.
pub struct Forward {
    /// Input of each layer: x, then each hidden activation.
    pub inputs: Vec<Tensor>,
    /// Hidden activations, detached: ReLU's mask is where they are positive (a constant,
    /// applied by `threshold_backward`, ReLU's own fused backward).
    pub active: Vec<Tensor>,
    pub out: Tensor,
}

/// Per-layer context tensors `[R, T, rows]` from the contexts in spec order.
pub fn layer_contexts(spec: &MlpSpec, contexts: &[Tensor]) -> Vec<Option<Tensor>> {
    (0..spec.layers())
        .map(|l| {
            let parts: Vec<&Tensor> =
                spec.contexts.iter().zip(contexts).filter(|(c, _)| c.layer == l).map(|(_, t)| t).collect();
            match parts.len() {
                0 => None,
                1 => Some(parts[0].shallow_clone()),
                _ => Some(Tensor::cat(&parts, -1)),
            }
        })
        .collect()
}

/// `a @ w` for `a` `[R|1, T, n, d]` and `w` `[R|1, 1|T, d, h]`. Shared weights fold the
/// task and point dimensions into one matrix product per run instead of broadcasting the
/// weights to every task (which copies them T times, forward and backward).
fn apply(a: &Tensor, w: &Tensor) -> Tensor {
    let (s, ws) = (a.size(), w.size());
    let out = if ws[1] == 1 && s[1] != 1 {
        a.reshape([s[0], s[1] * s[2], s[3]]).matmul(&w.squeeze_dim(1)).reshape([-1, s[1], s[2], ws[3]])
    } else {
        a.matmul(w)
    };
    count(a, w, &out, s[3]);
    out
}

/// The context term `ctx @ Wc` as a bias `[R, T, 1, h]` (ctx `[R, T, c]`, Wc `[R, 1, c, h]`).
fn context_bias(ctx: &Tensor, cw: &Tensor) -> Tensor {
    ctx.matmul(&cw.squeeze_dim(1)).unsqueeze(2)
}

#[allow(clippy::needless_range_loop)] // l indexes weights, biases and contexts alike
pub fn forward(weights: &Weights, x: &Tensor, layer_ctx: &[Option<Tensor>]) -> Forward {
    let layers = weights.w.len();
    let mut inputs = Vec::with_capacity(layers);
    let mut active = Vec::with_capacity(layers - 1);
    let mut a = x.shallow_clone();
    for l in 0..layers {
        let mut z = apply(&a, &weights.w[l]) + &weights.b[l];
        if let (Some(c), Some(cw)) = (&layer_ctx[l], &weights.ctx_w[l]) {
            z += context_bias(c, cw);
        }
        inputs.push(a);
        if l + 1 < layers {
            a = z.relu();
            active.push(a.detach());
        } else {
            a = z;
        }
    }
    Forward { inputs, active, out: a }
}

/// Mean squared error of each task: `[R, T]`.
pub fn task_mse(out: &Tensor, y: &Tensor) -> Tensor {
    (out - y).square().mean_dim([2i64, 3].as_slice(), false, None)
}

/// Which gradients a backward pass produces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Want {
    /// Context gradients only (CAVIA, DMCM).
    Contexts,
    /// The last layer's weight and bias (ANIL).
    Head,
    /// Every weight and bias (MAML).
    AllWeights,
}

/// Gradients of `sum over tasks of task_mse` (each task's gradient is its own).
pub struct Grads {
    pub w: Vec<Option<Tensor>>,
    pub b: Vec<Option<Tensor>>,
    /// Per layer, `[R, T, rows]`, where a context joins.
    pub ctx: Vec<Option<Tensor>>,
}

pub fn backward(weights: &Weights, fwd: &Forward, y: &Tensor, want: Want) -> Grads {
    backward_scaled(weights, fwd, y, want, 1.0)
}

/// `backward` with every gradient multiplied by `scale`. An inner step passes minus its
/// learning rate: the step is then one addition per tensor (a subtraction would cost a
/// negation per tensor in the outer backward), and the scale costs no extra op.
pub fn backward_scaled(weights: &Weights, fwd: &Forward, y: &Tensor, want: Want, scale: f64) -> Grads {
    let layers = weights.w.len();
    let size = fwd.out.size();
    let per_task = (size[2] * size[3]) as f64;
    let mut delta = (&fwd.out - y) * (2.0 * scale / per_task);
    let lowest = match want {
        Want::Head => layers - 1,
        Want::AllWeights => 0,
        Want::Contexts => (0..layers).find(|&l| weights.ctx_w[l].is_some()).unwrap_or(layers - 1),
    };
    let mut g = Grads { w: no_contexts(layers), b: no_contexts(layers), ctx: no_contexts(layers) };
    for l in (lowest..layers).rev() {
        if want != Want::Contexts {
            let gw = fwd.inputs[l].transpose(-1, -2).matmul(&delta);
            count(&fwd.inputs[l], &delta, &gw, delta.size()[2]);
            g.w[l] = Some(gw);
            g.b[l] = Some(delta.sum_dim_intlist([2i64].as_slice(), true, None));
        }
        if want == Want::Contexts {
            if let Some(cw) = &weights.ctx_w[l] {
                let d = delta.sum_dim_intlist([2i64].as_slice(), false, None);
                g.ctx[l] = Some(d.matmul(&cw.squeeze_dim(1).transpose(-1, -2)));
            }
        }
        if l > lowest {
            delta = fwd.active[l - 1].threshold_backward(&apply(&delta, &weights.w[l].transpose(-1, -2)), 0.0);
        }
    }
    g
}

/// Splits per-layer context gradients back into one gradient per context, spec order.
pub fn context_grads(spec: &MlpSpec, g: &Grads) -> Vec<Tensor> {
    let mut offset = vec![0i64; spec.layers()];
    spec.contexts
        .iter()
        .map(|c| {
            let layer = g.ctx[c.layer].as_ref().expect("backward(Want::Contexts) fills every context layer");
            let part = layer.narrow(-1, offset[c.layer], c.dim as i64);
            offset[c.layer] += c.dim as i64;
            part
        })
        .collect()
}

/// Zero contexts `[R, T, dim]` of the given kind, on the given device.
pub fn zero_contexts(spec: &MlpSpec, runs: i64, tasks: i64, at: (Kind, tch::Device)) -> Vec<Tensor> {
    spec.contexts.iter().map(|c| Tensor::zeros([runs, tasks, c.dim as i64], at)).collect()
}

/// `n` empty slots (no context at any layer).
pub fn no_contexts(n: usize) -> Vec<Option<Tensor>> {
    (0..n).map(|_| None).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::init_weights;

    #[test]
    fn the_flop_counter_counts_each_product_and_its_backward() {
        let spec = MlpSpec { input: 3, hidden: vec![8, 4], output: 2, contexts: vec![] };
        // Weights need a gradient, the input does not: layer 0's product has a backward
        // for its weight only (2 products), the later ones for both operands (3).
        let weights = init_weights(&spec, 1, 0, Kind::Float);
        let x = Tensor::ones([1, 5, 7, 3], (Kind::Float, tch::Device::Cpu));
        let before = (matmul_flops(), matmul_flops_no_graph());
        let _ = forward(&weights, &x, &no_contexts(3));
        let rows = 5 * 7;
        let want = 2 * rows * (2 * 3 * 8 + 3 * 8 * 4 + 3 * 4 * 2);
        assert_eq!(matmul_flops() - before.0, want as u64);
        assert_eq!(matmul_flops_no_graph(), before.1, "every product here had a graph");
        // Without a graph: each product once, all counted as no-graph.
        let before = (matmul_flops(), matmul_flops_no_graph());
        tch::no_grad(|| forward(&weights, &x, &no_contexts(3)));
        let plain = 2 * rows * (3 * 8 + 8 * 4 + 4 * 2);
        assert_eq!((matmul_flops() - before.0, matmul_flops_no_graph() - before.1), (plain as u64, plain as u64));
    }
}
