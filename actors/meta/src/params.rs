//! Parameter initialisation, the Adam meta-optimiser, and (de)serialisation of named
//! tensors in the safetensors format (so a checkpoint opens in Python too).

use super::mlp::{MlpSpec, Weights};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, View};
use std::borrow::Cow;
use tch::{Kind, Tensor};

/// PyTorch's `nn.Linear` default: U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weight and bias,
/// where fan_in counts the context rows. Drawn in Rust from `seed` so that a run does not
/// depend on libtorch's generator; run r of R uses `seed + r`.
pub fn init_weights(spec: &MlpSpec, runs: usize, seed: u64, kind: Kind) -> Weights {
    let mut w = Vec::new();
    let mut b = Vec::new();
    let mut ctx_w = Vec::new();
    let rngs: Vec<ChaCha8Rng> = (0..runs).map(|r| ChaCha8Rng::seed_from_u64(seed.wrapping_add(r as u64))).collect();
    let mut rngs = rngs;
    for l in 0..spec.layers() {
        let (fan_in, fan_out) = spec.layer_dims(l);
        let rows = spec.context_rows(l);
        let bound = 1.0 / ((fan_in + rows) as f64).sqrt();
        let mut draw = |n: usize| -> Vec<f64> {
            let mut v = Vec::with_capacity(n * runs);
            for rng in rngs.iter_mut() {
                v.extend((0..n).map(|_| rng.random_range(-bound..bound)));
            }
            v
        };
        let r = runs as i64;
        let make =
            |v: Vec<f64>, shape: [i64; 4]| Tensor::from_slice(&v).view(shape).to_kind(kind).set_requires_grad(true);
        w.push(make(draw(fan_in * fan_out), [r, 1, fan_in as i64, fan_out as i64]));
        ctx_w.push((rows > 0).then(|| make(draw(rows * fan_out), [r, 1, rows as i64, fan_out as i64])));
        b.push(make(draw(fan_out), [r, 1, 1, fan_out as i64]));
    }
    Weights { w, b, ctx_w }
}

/// Adam with PyTorch's defaults (beta 0.9 / 0.999, eps 1e-8), state kept as tensors so
/// that a checkpoint restores it exactly.
pub struct Adam {
    pub lr: f64,
    pub step: u64,
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
}

impl Adam {
    pub fn new(lr: f64, params: &[&Tensor]) -> Adam {
        Adam {
            lr,
            step: 0,
            m: params.iter().map(|p| p.zeros_like()).collect(),
            v: params.iter().map(|p| p.zeros_like()).collect(),
        }
    }

    /// One update from the gradients left by `backward()`; clears them.
    pub fn step(&mut self, params: &[&Tensor]) {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        self.step += 1;
        let c1 = 1.0 - b1.powi(self.step as i32);
        let c2 = 1.0 - b2.powi(self.step as i32);
        tch::no_grad(|| {
            for (i, p) in params.iter().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let m = &self.m[i] * b1 + &g * (1.0 - b1);
                let v = &self.v[i] * b2 + g.square() * (1.0 - b2);
                let update = (&m / c1) / ((&v / c2).sqrt() + eps) * self.lr;
                let mut p = p.shallow_clone();
                let _ = p.f_sub_(&update);
                self.m[i] = m;
                self.v[i] = v;
                let mut g = g;
                let _ = g.zero_();
            }
        });
    }
}

/// One tensor's bytes for safetensors.
struct Blob {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl View for &Blob {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TensorsError {
    #[error("tensor {name}: {reason}")]
    Tensor { name: String, reason: String },
    #[error("safetensors: {0}")]
    Format(String),
}

/// Named tensors (f32 or f64) to safetensors bytes.
pub fn to_safetensors(named: &[(String, &Tensor)]) -> Result<Vec<u8>, TensorsError> {
    let mut blobs = Vec::with_capacity(named.len());
    for (name, t) in named {
        let t = t.detach().contiguous();
        let dtype = match t.kind() {
            Kind::Float => Dtype::F32,
            Kind::Double => Dtype::F64,
            k => return Err(TensorsError::Tensor { name: name.clone(), reason: format!("unsupported kind {k:?}") }),
        };
        let numel = t.numel();
        let mut bytes = vec![0u8; numel * t.kind().elt_size_in_bytes()];
        t.f_copy_data_u8(&mut bytes, numel)
            .map_err(|e| TensorsError::Tensor { name: name.clone(), reason: e.to_string() })?;
        let shape = t.size().iter().map(|&d| d as usize).collect();
        blobs.push((name.clone(), Blob { dtype, shape, bytes }));
    }
    let views: Vec<(&str, &Blob)> = blobs.iter().map(|(n, b)| (n.as_str(), b)).collect();
    safetensors::tensor::serialize(views, &None).map_err(|e| TensorsError::Format(e.to_string()))
}

/// Safetensors bytes to named tensors, in the order of `names`; every name must exist.
pub fn from_safetensors(bytes: &[u8], names: &[String]) -> Result<Vec<Tensor>, TensorsError> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| TensorsError::Format(e.to_string()))?;
    names
        .iter()
        .map(|name| {
            let view =
                st.tensor(name).map_err(|e| TensorsError::Tensor { name: name.clone(), reason: e.to_string() })?;
            let kind = match view.dtype() {
                Dtype::F32 => Kind::Float,
                Dtype::F64 => Kind::Double,
                d => {
                    return Err(TensorsError::Tensor { name: name.clone(), reason: format!("unsupported dtype {d:?}") })
                }
            };
            let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
            Tensor::f_from_data_size(view.data(), &shape, kind)
                .map_err(|e| TensorsError::Tensor { name: name.clone(), reason: e.to_string() })
        })
        .collect()
}
