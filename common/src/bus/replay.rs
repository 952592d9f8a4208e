//! Replay: feeds an MCAP recording back through any bus, byte for byte, at the
//! recorded pace or as fast as the bus takes it.

use super::{record::McapError, Bus, Publisher, Qos};
use std::collections::HashMap;
use std::path::Path;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// Sleep so that messages leave with the gaps they were recorded with, scaled by `speed`.
    Recorded {
        speed: f64,
    },
    AsFastAsPossible,
}

#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ReplayStats {
    pub messages: u64,
    pub bytes: u64,
}

/// Publishes every message of `path` on its recorded key.
pub async fn replay(path: &Path, bus: &dyn Bus, pace: Pace) -> Result<ReplayStats, McapError> {
    let bytes = super::record::map_recording(path)?;
    let merr = |source| McapError::Mcap { path: path.to_path_buf(), source };
    let mut publishers: HashMap<String, Publisher> = HashMap::new();
    let mut stats = ReplayStats::default();
    let started = Instant::now();
    let mut first_log: Option<u64> = None;
    for msg in mcap::MessageStream::new(&bytes).map_err(merr)? {
        let msg = msg.map_err(merr)?;
        // Only what travelled is published again, not the recording's JSON copies.
        if msg.channel.message_encoding != super::MSGPACK {
            continue;
        }
        if let Pace::Recorded { speed } = pace {
            let t0 = *first_log.get_or_insert(msg.log_time);
            let due = Duration::from_nanos(((msg.log_time.saturating_sub(t0)) as f64 / speed.max(1e-9)) as u64);
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                tokio::time::sleep(wait).await;
            }
        }
        let topic = msg.channel.topic.clone();
        if !publishers.contains_key(&topic) {
            let p = bus.publisher(&topic, Qos::TASKS).await.map_err(|source| McapError::Publish {
                path: path.to_path_buf(),
                key: topic.clone(),
                source,
            })?;
            publishers.insert(topic.clone(), p);
        }
        let data = msg.data.into_owned();
        stats.messages += 1;
        stats.bytes += data.len() as u64;
        if let Some(p) = publishers.get(&topic) {
            p.put(data).await.map_err(|source| McapError::Publish {
                path: path.to_path_buf(),
                key: topic.clone(),
                source,
            })?;
        }
    }
    Ok(stats)
}
