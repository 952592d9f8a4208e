//! A training's saved state, so that a stopped training resumes exactly where it was:
//! tensors by name and shape, random generators by seed, stream and position.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<i64>,
    pub data: Vec<f32>,
}

impl NamedTensor {
    pub fn of(name: &str, t: &Tensor) -> NamedTensor {
        let cpu = t.detach().to_device(tch::Device::Cpu).to_kind(tch::Kind::Float);
        NamedTensor {
            name: name.into(),
            shape: cpu.size(),
            data: Vec::<f32>::try_from(cpu.flatten(0, -1)).unwrap_or_default(),
        }
    }

    pub fn tensor(&self, device: tch::Device) -> Result<Tensor, String> {
        let n: i64 = self.shape.iter().product();
        if n as usize != self.data.len() {
            return Err(format!("{}: {} values for shape {:?}", self.name, self.data.len(), self.shape));
        }
        Ok(Tensor::from_slice(&self.data).view(self.shape.as_slice()).to_device(device))
    }
}

/// A ChaCha8 generator's position: restored, it draws what the saved one would have.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// The word position, a u128, as high and low halves.
    pub word_pos: (u64, u64),
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        let pos = rng.get_word_pos();
        RngState { seed: rng.get_seed(), stream: rng.get_stream(), word_pos: ((pos >> 64) as u64, pos as u64) }
    }

    pub fn rng(&self) -> ChaCha8Rng {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(((self.word_pos.0 as u128) << 64) | self.word_pos.1 as u128);
        rng
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn a_restored_generator_draws_what_the_saved_one_would_have() {
        let mut a = ChaCha8Rng::seed_from_u64(9);
        let _: Vec<u32> = (0..37).map(|_| a.random()).collect();
        let mut b = RngState::of(&a).rng();
        let (next_a, next_b): (Vec<f64>, Vec<f64>) =
            ((0..5).map(|_| a.random()).collect(), (0..5).map(|_| b.random()).collect());
        assert_eq!(next_a, next_b);
    }

    #[test]
    fn a_tensor_comes_back_with_its_shape_and_a_wrong_length_is_named() {
        let t = Tensor::from_slice(&[1f32, 2.0, 3.0, 4.0, 5.0, 6.0]).view([2, 3]);
        let n = NamedTensor::of("w", &t);
        assert_eq!(n.tensor(tch::Device::Cpu).unwrap().size(), [2, 3]);
        let bad = NamedTensor { data: vec![1.0], ..n };
        assert!(bad.tensor(tch::Device::Cpu).unwrap_err().contains("w: 1 values"));
    }
}
