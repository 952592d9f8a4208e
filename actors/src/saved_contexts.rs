//! A context extractor's contexts kept on disk (`saved`): an hour's extraction on the
//! policy table's 3,712 tasks is done once, and every resumed leg of the policy that
//! reads them publishes the same contexts again. The file says what made it (the model
//! and a checksum of its weights, the extraction's settings, the tasks); a run whose
//! model, settings or tasks differ extracts anew and replaces it.

use dmcm_common::schema::{replace_file, ModelCheckpoint, TaskContexts};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What the contexts were extracted from and how: equal keys, equal contexts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedKey {
    pub model: String,
    pub model_step: u64,
    /// CRC-32 of the checkpoint's weights (a retrained model of the same step differs).
    pub weights_crc: u32,
    pub points: usize,
    pub sets: usize,
    pub extraction: String,
    pub rounds: usize,
    pub reset_each_round: bool,
    /// The chain's length where set (otherwise the model's, which its weights fix).
    pub chain: Option<usize>,
    pub seed: u64,
    /// The arrived tasks' ids, sorted.
    pub tasks: Vec<String>,
}

impl SavedKey {
    pub fn weights_crc(ck: &ModelCheckpoint) -> u32 {
        crc32fast::hash(&ck.safetensors)
    }
}

#[derive(Serialize, Deserialize)]
struct SavedFile {
    key: SavedKey,
    /// The extraction's summary (shares, loss).
    summary: serde_json::Value,
    messages: Vec<TaskContexts>,
}

/// Why a saved file was not used (logged; the run then extracts).
#[derive(Debug, PartialEq)]
pub enum NotUsed {
    Missing,
    Unreadable(String),
    /// The file was made from another model, other settings or other tasks.
    Other,
}

/// The contexts and summary `path` holds if it was made under `key`.
pub fn read(path: &Path, key: &SavedKey) -> Result<(Vec<TaskContexts>, serde_json::Value), NotUsed> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(NotUsed::Missing),
        Err(e) => return Err(NotUsed::Unreadable(e.to_string())),
    };
    let file: SavedFile = rmp_serde::from_slice(&bytes).map_err(|e| NotUsed::Unreadable(e.to_string()))?;
    if &file.key != key {
        return Err(NotUsed::Other);
    }
    Ok((file.messages, file.summary))
}

/// Writes the contexts under `key` (whole or not at all: a cut write leaves the old file).
pub fn write(
    path: &Path,
    key: &SavedKey,
    messages: &[TaskContexts],
    summary: &serde_json::Value,
) -> std::io::Result<()> {
    let file = SavedFile { key: key.clone(), summary: summary.clone(), messages: messages.to_vec() };
    let bytes = rmp_serde::to_vec_named(&file).map_err(std::io::Error::other)?;
    replace_file(path, &bytes)
}
