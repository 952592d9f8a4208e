//! A recorded dataset read back: the tasks of an MCAP file (what `dmcm collect` wrote),
//! for the meta-learner's pool and for `dmcm inspect`.

use super::record::McapError;
use crate::codec::{self, CodecError};
use crate::schema::Task;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tokio::sync::mpsc;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Mcap(#[from] McapError),
    #[error("{path}: message {index} on {topic}: {source}")]
    Decode { path: PathBuf, index: u64, topic: String, source: Box<CodecError> },
}

/// The task in one recorded message, if it holds one (checked like any arriving task).
fn task_of(path: &Path, index: usize, msg: &mcap::Message<'_>) -> Result<Option<Task>, DatasetError> {
    let decode_err = |source| DatasetError::Decode {
        path: path.into(),
        index: index as u64,
        topic: msg.channel.topic.clone(),
        source: Box::new(source),
    };
    // A recording's JSON copies of metrics and control messages hold no task.
    if msg.channel.message_encoding != super::MSGPACK {
        return Ok(None);
    }
    let env = codec::open_checked(&msg.data).map_err(decode_err)?;
    if !env.is::<Task>() {
        return Ok(None);
    }
    // Decoding checks every array against its shape.
    env.decode().map(Some).map_err(decode_err)
}

/// Hands every task of the file, in recorded order, with its topic to `take`, until it
/// returns false. The file is mapped, not read: a recording larger than memory streams
/// through the page cache, and a caller that keeps only what it needs of each task (a
/// summary) holds one task at a time.
pub fn each_task(path: &Path, mut take: impl FnMut(&str, Task) -> bool) -> Result<(), DatasetError> {
    let bytes = super::record::map_recording(path)?;
    let merr = |source| McapError::Mcap { path: path.to_path_buf(), source };
    for (index, msg) in mcap::MessageStream::new(&bytes).map_err(merr)?.enumerate() {
        let msg = msg.map_err(merr)?;
        if let Some(task) = task_of(path, index, &msg)? {
            if !take(&msg.channel.topic, task) {
                break;
            }
        }
    }
    Ok(())
}

/// Every task message of the file, in recorded order, with its topic.
pub fn read_tasks(path: &Path) -> Result<Vec<(String, Task)>, DatasetError> {
    let mut out = Vec::new();
    each_task(path, |topic, task| {
        out.push((topic.to_string(), task));
        true
    })?;
    Ok(out)
}

/// The file's tasks from the `skip`-th on, in recorded order, through a channel of
/// `depth` filled by a thread of its own (the reader waits while the channel is full).
/// A bad message ends the stream with its error.
pub fn stream_tasks(
    path: &Path,
    skip: u64,
    depth: usize,
) -> Result<mpsc::Receiver<Result<Task, DatasetError>>, DatasetError> {
    let (tx, rx) = mpsc::channel(depth.max(1));
    let path = path.to_path_buf();
    let reader = std::thread::Builder::new().name("dataset-reader".into());
    let thread_path = path.clone();
    let spawned = reader.spawn(move || {
        let mut seen = 0u64;
        // Stops early once the receiver is gone: nobody wants the rest.
        let read = each_task(&thread_path, |_, task| {
            seen += 1;
            seen <= skip || tx.blocking_send(Ok(task)).is_ok()
        });
        if let Err(e) = read {
            let _ = tx.blocking_send(Err(e));
        }
    });
    spawned.map_err(|source| McapError::Io { path, source })?;
    Ok(rx)
}

/// Tasks per factor value: factor name -> value id -> count.
pub type FactorCounts = BTreeMap<String, BTreeMap<String, u64>>;

/// Counts one task in `counts`.
pub fn count_factors(counts: &mut FactorCounts, task: &Task) {
    for f in &task.factors.factors {
        *counts.entry(f.name.clone()).or_default().entry(f.value_id.clone()).or_default() += 1;
    }
}
