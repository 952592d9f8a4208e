//! Dense f32 arrays travel as little-endian bytes, not as msgpack arrays of numbers:
//! a 2000×78 task is one 624 kB byte string, encoded and decoded at memcpy speed.

use serde::{Deserialize, Serialize};

/// A row-major f32 array with its shape. Decoding checks the bytes against the shape,
/// so no road (bus, recording, checkpoint) can hand out an array shorter than it says.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Unchecked")]
pub struct F32Array {
    shape: Vec<u32>,
    #[serde(with = "serde_bytes")]
    bytes: Vec<u8>,
}

/// The wire form before its shape is checked.
#[derive(Deserialize)]
struct Unchecked {
    shape: Vec<u32>,
    #[serde(with = "serde_bytes")]
    bytes: Vec<u8>,
}

impl TryFrom<Unchecked> for F32Array {
    type Error = ShapeError;

    fn try_from(raw: Unchecked) -> Result<Self, ShapeError> {
        let array = F32Array { shape: raw.shape, bytes: raw.bytes };
        array.validate()?;
        Ok(array)
    }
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

    /// Builds an array from little-endian bytes, checking them against `shape`.
    pub fn from_le_bytes(shape: Vec<u32>, bytes: Vec<u8>) -> Result<Self, ShapeError> {
        F32Array::try_from(Unchecked { shape, bytes })
    }

    pub fn shape(&self) -> &[u32] {
        &self.shape
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.bytes.len() / 4
    }

    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// Bytes an array of this shape takes, if that fits a `usize`.
    fn checked_len(shape: &[u32]) -> Option<usize> {
        shape.iter().try_fold(4usize, |n, &d| n.checked_mul(d as usize))
    }

    /// Checks that the byte length matches the shape (decoding already does).
    pub fn validate(&self) -> Result<(), ShapeError> {
        let expected = F32Array::checked_len(&self.shape);
        if expected != Some(self.bytes.len()) {
            let expected = expected.unwrap_or(usize::MAX);
            return Err(ShapeError { shape: self.shape.clone(), expected, found: self.bytes.len() });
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

/// An `F32Array` read in place from a received message: its bytes are borrowed, not
/// copied, and checked against the shape like the owned form's.
#[derive(Clone, Copy, Debug)]
pub struct F32View<'a> {
    rows: usize,
    cols: usize,
    bytes: &'a [u8],
}

#[derive(Deserialize)]
struct UncheckedView<'a> {
    shape: Vec<u32>,
    #[serde(borrow, with = "serde_bytes")]
    bytes: &'a [u8],
}

impl<'de: 'a, 'a> Deserialize<'de> for F32View<'a> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = UncheckedView::deserialize(d)?;
        let expected = F32Array::checked_len(&raw.shape);
        if raw.shape.len() != 2 || expected != Some(raw.bytes.len()) {
            let e = ShapeError { shape: raw.shape, expected: expected.unwrap_or(usize::MAX), found: raw.bytes.len() };
            return Err(serde::de::Error::custom(format!("{e} (a view needs two dimensions)")));
        }
        Ok(F32View { rows: raw.shape[0] as usize, cols: raw.shape[1] as usize, bytes: raw.bytes })
    }
}

impl<'a> F32View<'a> {
    /// A view of an owned two-dimensional array; `None` for another number of dimensions.
    pub fn of(a: &'a F32Array) -> Option<F32View<'a>> {
        match a.shape[..] {
            [rows, cols] => Some(F32View { rows: rows as usize, cols: cols as usize, bytes: &a.bytes }),
            _ => None,
        }
    }

    /// The little-endian bytes, `rows * cols * 4` of them.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Appends the values to `out`, decoded from little-endian bytes.
    pub fn extend_into(&self, out: &mut Vec<f32>) {
        out.extend(self.bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Forged {
        shape: Vec<u32>,
        #[serde(with = "serde_bytes")]
        bytes: Vec<u8>,
    }

    #[test]
    fn decoding_refuses_bytes_that_do_not_fit_the_shape() {
        let short = rmp_serde::to_vec_named(&Forged { shape: vec![2, 3], bytes: vec![0; 20] }).unwrap();
        let e = rmp_serde::from_slice::<F32Array>(&short).unwrap_err().to_string();
        assert!(e.contains("needs 24 bytes, has 20"), "{e}");
        let overflow = rmp_serde::to_vec_named(&Forged { shape: vec![u32::MAX; 4], bytes: vec![0; 4] }).unwrap();
        assert!(rmp_serde::from_slice::<F32Array>(&overflow).is_err());
        let good = rmp_serde::to_vec_named(&F32Array::new(vec![2, 1], &[1.0, -2.0]).unwrap()).unwrap();
        assert_eq!(rmp_serde::from_slice::<F32Array>(&good).unwrap().to_vec(), vec![1.0, -2.0]);
    }
}
