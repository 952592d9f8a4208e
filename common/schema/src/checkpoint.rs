//! A trained model's state as it travels on the bus and lies on disk: its weights (and
//! optimiser state) as safetensors bytes, with the settings that built it.

use super::Message;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelCheckpoint {
    /// What kind of model, e.g. `meta/DMCM`.
    pub model: String,
    /// Training steps taken when this was written.
    pub step: u64,
    /// The trainer's settings and bookkeeping: its own serde type, as msgpack (see
    /// `with_settings` / `settings`).
    #[serde(with = "serde_bytes")]
    pub settings: Vec<u8>,
    /// Named tensors in the safetensors format.
    #[serde(with = "serde_bytes")]
    pub safetensors: Vec<u8>,
}

impl Message for ModelCheckpoint {
    const SCHEMA: &'static str = "dmcm.ModelCheckpoint";
    const VERSION: u16 = 2;

    fn size_hint(&self) -> usize {
        self.safetensors.len() + self.settings.len() + 256
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointFileError {
    #[error("reading checkpoint {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("checkpoint {path} does not decode: {source}")]
    Decode { path: PathBuf, source: rmp_serde::decode::Error },
    #[error("encoding checkpoint: {0}")]
    Encode(#[from] rmp_serde::encode::Error),
    #[error("writing checkpoint {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
}

impl ModelCheckpoint {
    /// A checkpoint whose settings are the trainer's typed `settings`.
    pub fn with_settings<T: Serialize>(
        model: String,
        step: u64,
        settings: &T,
        safetensors: Vec<u8>,
    ) -> Result<ModelCheckpoint, rmp_serde::encode::Error> {
        Ok(ModelCheckpoint { model, step, settings: rmp_serde::to_vec_named(settings)?, safetensors })
    }

    /// The trainer's settings, decoded as the type that wrote them.
    pub fn settings<T: DeserializeOwned>(&self) -> Result<T, rmp_serde::decode::Error> {
        rmp_serde::from_slice(&self.settings)
    }

    /// Reads a checkpoint file (msgpack, as `write` makes it).
    pub fn read(path: &Path) -> Result<ModelCheckpoint, CheckpointFileError> {
        let bytes = std::fs::read(path).map_err(|source| CheckpointFileError::Read { path: path.into(), source })?;
        rmp_serde::from_slice(&bytes).map_err(|source| CheckpointFileError::Decode { path: path.into(), source })
    }

    /// Writes next to the target and renames, so a crash never leaves half a checkpoint.
    pub fn write(&self, path: &Path) -> Result<(), CheckpointFileError> {
        let bytes = rmp_serde::to_vec_named(self)?;
        crate::replace_file(path, &bytes).map_err(|source| CheckpointFileError::Write { path: path.into(), source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_checkpoint_reads_back_and_a_truncated_one_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/m.ckpt");
        let settings: (String, Vec<f32>) = ("DMCM".into(), vec![0.5, 2.0]);
        let ck = ModelCheckpoint::with_settings("meta/DMCM".into(), 7, &settings, vec![1, 2, 3]).unwrap();
        ck.write(&path).unwrap();
        let back = ModelCheckpoint::read(&path).unwrap();
        assert_eq!(back, ck);
        assert_eq!(back.settings::<(String, Vec<f32>)>().unwrap(), settings);
        assert!(back.settings::<Vec<String>>().is_err(), "settings of another type are refused");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 2]).unwrap();
        let e = ModelCheckpoint::read(&path).unwrap_err().to_string();
        assert!(e.starts_with(&format!("checkpoint {} does not decode", path.display())), "{e}");
    }
}
