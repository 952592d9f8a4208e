//! Durable actor state (`[actor.restart] state_dir`): what an in-process restart keeps in
//! memory, kept on disk so that a process killed outright (SIGKILL, a lost machine) and
//! started again resumes where its last snapshot left off, with every input it had.
//!
//! - `retained.log`: the retained inputs, appended and flushed message by message (a
//!   torn last entry from a kill mid-write is cut off when the log is opened again);
//! - `snapshot.msgpack`: the actor's last snapshot and the sequence numbers its outputs
//!   had used, replaced atomically (written beside, then renamed);
//! - `eos.json`: the ends of stream its upstreams announced.
//!
//! Only actors whose data inputs are all retained can be durable: a message on another
//! input after the last snapshot would be lost with the process.

use super::retained::{Entry, RetainedLog};
use super::ActorError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Upstream id -> its end-of-stream announcement (last seq per stream).
pub(crate) type EosMap = BTreeMap<String, BTreeMap<String, u64>>;

#[derive(Default, Serialize, Deserialize)]
pub(crate) struct DurableSnapshot {
    /// The actor's snapshot (msgpack of its state), if it keeps one.
    pub actor: Option<Vec<u8>>,
    /// The last sequence number each output stream had used at the snapshot.
    pub out_seqs: BTreeMap<String, u64>,
}

/// What a started process finds in its state folder.
pub(crate) struct Resumed {
    pub snapshot: DurableSnapshot,
    pub eos: EosMap,
}

pub(crate) struct Durable {
    dir: PathBuf,
}

fn io(what: &str, path: &Path, e: std::io::Error) -> ActorError {
    ActorError::Failed(format!("{what} {}: {e}", path.display()))
}

/// A state file decoded, or the default when an earlier process never wrote it.
fn read_or_default<T: Default>(path: &Path, decode: impl Fn(&[u8]) -> Result<T, String>) -> Result<T, ActorError> {
    match std::fs::read(path) {
        Ok(bytes) => decode(&bytes).map_err(|e| ActorError::Failed(format!("reading {}: {e}", path.display()))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(T::default()),
        Err(e) => Err(io("reading", path, e)),
    }
}

impl Durable {
    pub fn new(dir: &Path) -> Result<Self, ActorError> {
        std::fs::create_dir_all(dir).map_err(|e| io("creating the state folder", dir, e))?;
        Ok(Self { dir: dir.to_path_buf() })
    }

    /// Opens the retained log (creating it; each entry an earlier process left is shown to
    /// `each`) and reads the rest of what it left.
    pub fn open(&self, each: impl FnMut(&Entry)) -> Result<(RetainedLog, Option<Resumed>), ActorError> {
        let log_path = self.dir.join("retained.log");
        let log = RetainedLog::open(&log_path, each).map_err(|e| io("opening", &log_path, e))?;
        let snap_path = self.dir.join("snapshot.msgpack");
        let eos_path = self.dir.join("eos.json");
        let found = log.entries > 0 || snap_path.exists() || eos_path.exists();
        if !found {
            return Ok((log, None));
        }
        let snapshot = read_or_default(&snap_path, |b| rmp_serde::from_slice(b).map_err(|e| e.to_string()))?;
        let eos = read_or_default(&eos_path, |b| serde_json::from_slice(b).map_err(|e| e.to_string()))?;
        Ok((log, Some(Resumed { snapshot, eos })))
    }

    /// Writes `bytes` to `name` so that a kill leaves either the old file or the new one.
    fn replace(&self, name: &str, bytes: &[u8]) -> Result<(), ActorError> {
        let path = self.dir.join(name);
        dmcm_schema::replace_file(&path, bytes).map_err(|e| io("replacing", &path, e))
    }

    pub fn save_snapshot(&self, snapshot: &DurableSnapshot) -> Result<(), ActorError> {
        let bytes = rmp_serde::to_vec_named(snapshot).map_err(|e| ActorError::Failed(e.to_string()))?;
        self.replace("snapshot.msgpack", &bytes)
    }

    pub fn save_eos(&self, eos: &EosMap) -> Result<(), ActorError> {
        let bytes = serde_json::to_vec(eos).map_err(|e| ActorError::Failed(e.to_string()))?;
        self.replace("eos.json", &bytes)
    }
}
