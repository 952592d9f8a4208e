//! A recorded dataset read back: the tasks of an MCAP file (what `dmcm collect` wrote),
//! for the meta-learner's pool and for `dmcm inspect`.

use super::record::McapError;
use crate::codec::{self, CodecError};
use crate::schema::Task;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Mcap(#[from] McapError),
    #[error("{path}: message {index} on {topic}: {source}")]
    Decode { path: PathBuf, index: u64, topic: String, source: Box<CodecError> },
}

/// Every task message of the file, in recorded order, with its topic.
pub fn read_tasks(path: &Path) -> Result<Vec<(String, Task)>, DatasetError> {
    let bytes = std::fs::read(path).map_err(|source| McapError::Io { path: path.to_path_buf(), source })?;
    let merr = |source| McapError::Mcap { path: path.to_path_buf(), source };
    let mut out = Vec::new();
    for (index, msg) in mcap::MessageStream::new(&bytes).map_err(merr)?.enumerate() {
        let msg = msg.map_err(merr)?;
        let decode_err = |source| DatasetError::Decode {
            path: path.into(),
            index: index as u64,
            topic: msg.channel.topic.clone(),
            source: Box::new(source),
        };
        let env = codec::open(&msg.data).map_err(decode_err)?;
        if env.is::<Task>() {
            let task: Task = env.decode().map_err(decode_err)?;
            let h = env.header();
            let invalid = |reason: String| CodecError::Invalid {
                schema: h.schema.clone(),
                sender: h.sender.clone(),
                seq: h.seq,
                reason,
            };
            task.inputs.validate().map_err(|e| decode_err(invalid(format!("inputs: {e}"))))?;
            task.targets.validate().map_err(|e| decode_err(invalid(format!("targets: {e}"))))?;
            out.push((msg.channel.topic.clone(), task));
        }
    }
    Ok(out)
}

/// Tasks per factor value: factor name -> value id -> count.
pub fn tasks_per_factor<'a>(tasks: impl IntoIterator<Item = &'a Task>) -> BTreeMap<String, BTreeMap<String, u64>> {
    let mut out: BTreeMap<String, BTreeMap<String, u64>> = BTreeMap::new();
    for t in tasks {
        for f in &t.factors.factors {
            *out.entry(f.name.clone()).or_default().entry(f.value_id.clone()).or_default() += 1;
        }
    }
    out
}
