//! Control-plane messages: handled before data by every actor.

use super::Message;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Control {
    /// Stop the run: every actor finishes, flushes and exits.
    Stop { reason: String },
    /// The sender will publish no more data; `last_seq` is the last sequence number it
    /// used on each of its streams (keyed by stream name), so a receiver knows when it
    /// has everything even if control overtakes data.
    EndOfStream { last_seq: BTreeMap<String, u64> },
}

impl Message for Control {
    const SCHEMA: &'static str = "dmcm.Control";
    const VERSION: u16 = 1;
}

/// What an actor reports when it finishes: its own result plus the runtime's counters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActorResult {
    pub actor: String,
    pub kind: String,
    /// The actor's own summary (actors differ in what they report); it travels as
    /// msgpack maps and numbers, like every other field.
    pub summary: serde_json::Value,
    pub received: u64,
    pub rejected: u64,
    pub gaps: u64,
    pub duplicates: u64,
    pub restarts: u32,
    #[serde(default)]
    pub snapshots: SnapshotStats,
}

/// What keeping the actor restartable cost: its snapshots and its retained-input log.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SnapshotStats {
    pub taken: u64,
    /// Size of the last snapshot (msgpack).
    pub last_bytes: u64,
    pub largest_bytes: u64,
    /// Time spent taking them, in total and for the largest.
    pub total_ms: f64,
    pub largest_ms: f64,
    /// Messages and bytes in the retained log.
    pub retained_messages: u64,
    pub retained_bytes: u64,
}

impl Message for ActorResult {
    const SCHEMA: &'static str = "dmcm.ActorResult";
    const VERSION: u16 = 2;
}
