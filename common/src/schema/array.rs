//! Dense f32 arrays travel as little-endian bytes, not as msgpack arrays of numbers:
//! a 2000×78 task is one 624 kB byte string, encoded and decoded at memcpy speed.

use serde::{Deserialize, Serialize};

/// A row-major f32 array with its shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct F32Array {
    pub shape: Vec<u32>,
    #[serde(with = "serde_bytes")]
    bytes: Vec<u8>,
}

/// The array's bytes do not match its shape.
#[derive(Debug, thiserror::Error)]
#[error("f32 array of shape {shape:?} needs {expected} bytes, has {found}")]
pub struct ShapeError {
    pub shape: Vec<u32>,
    pub expected: usize,
    pub found: usize,
}

impl F32Array {
    /// Builds an array; `values.len()` must equal the product of `shape`.
    pub fn new(shape: Vec<u32>, values: &[f32]) -> Result<Self, ShapeError> {
        let n: usize = shape.iter().map(|&d| d as usize).product();
        if n != values.len() {
            return Err(ShapeError { shape, expected: n * 4, found: values.len() * 4 });
        }
        let mut bytes = Vec::with_capacity(n * 4);
        for v in values {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        Ok(Self { shape, bytes })
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.bytes.len() / 4
    }

    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// Checks that the byte length matches the shape (call after decoding untrusted input).
    pub fn validate(&self) -> Result<(), ShapeError> {
        let n: usize = self.shape.iter().map(|&d| d as usize).product();
        if n * 4 != self.bytes.len() {
            return Err(ShapeError { shape: self.shape.clone(), expected: n * 4, found: self.bytes.len() });
        }
        Ok(())
    }

    /// The values, decoded from little-endian bytes.
    pub fn to_vec(&self) -> Vec<f32> {
        self.bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    }

    /// The raw little-endian bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes
    }
}
