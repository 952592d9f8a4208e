//! A trained model's state as it travels on the bus and lies on disk: its weights (and
//! optimiser state) as safetensors bytes, with the settings that built it.

use super::Message;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelCheckpoint {
    /// What kind of model, e.g. `meta/DMCM`.
    pub model: String,
    /// Training steps taken when this was written.
    pub step: u64,
    /// The trainer's settings and bookkeeping, JSON.
    pub config_json: String,
    /// Named tensors in the safetensors format.
    #[serde(with = "serde_bytes")]
    pub safetensors: Vec<u8>,
}

impl Message for ModelCheckpoint {
    const SCHEMA: &'static str = "dmcm.ModelCheckpoint";
    const VERSION: u16 = 1;

    fn size_hint(&self) -> usize {
        self.safetensors.len() + self.config_json.len() + 256
    }
}
