//! MCAP recording: a writer thread fed through a bounded channel (recording applies
//! backpressure rather than dropping), one channel per key, `message_encoding`
//! "msgpack", the schema named `name@version` from each envelope.

use super::{
    json_copy, AliveToken, Bus, BusError, Publisher, Qos, SharedBus, Sink, Subscription, JSON_SUFFIX, MSGPACK,
};
use crate::codec;
use futures::future::BoxFuture;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

#[derive(Debug, thiserror::Error)]
pub enum McapError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("{path}: the recorder thread died")]
    WriterDied { path: PathBuf },
    #[error("{path}: replaying onto {key}: {source}")]
    Publish { path: PathBuf, key: String, source: BusError },
}

struct Record {
    key: String,
    log_time: u64,
    payload: Vec<u8>,
}

/// `None` tells the writer to finish, whoever still holds a tap.
type Item = Option<Record>;

/// Sends published messages to a [`Recorder`]. Cheap to clone.
#[derive(Clone)]
pub struct Tap(SyncSender<Item>);

impl Tap {
    /// Records one message; waits while the writer is behind. `false` once the writer has
    /// stopped (a write failed, e.g. a full disk): [`Recorder::finish`] says why.
    pub fn record(&self, key: &str, payload: &[u8]) -> bool {
        self.record_at(key, payload, crate::clock::now_ns())
    }

    /// Records one message with the time it was first recorded (a resumed recording
    /// keeps its messages' times).
    pub fn record_at(&self, key: &str, payload: &[u8], log_time: u64) -> bool {
        let rec = Record { key: key.to_string(), log_time, payload: payload.to_vec() };
        self.0.send(Some(rec)).is_ok()
    }
}

/// What a finished recording holds.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecorderStats {
    /// Messages recorded as they travelled (msgpack), and their bytes.
    pub messages: u64,
    pub bytes: u64,
    /// Channels of those messages.
    pub channels: usize,
    /// JSON copies of metrics, control and result messages (on `KEY/json` channels).
    pub json_copies: u64,
}

/// A recording mapped into memory, for reading: larger than memory streams through the
/// page cache instead of being read whole.
pub(crate) fn map_recording(path: &Path) -> Result<memmap2::Mmap, McapError> {
    let io = |source| McapError::Io { path: path.to_path_buf(), source };
    let file = File::open(path).map_err(io)?;
    // SAFETY: a recording is written once and then only read; a file truncated by
    // another process while mapped would fault the reader (a recording is not
    // rewritten in place by dmcm).
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
    // Every reader goes front to back once: read ahead, and let pages behind go early.
    map.advise(memmap2::Advice::Sequential).map_err(io)?;
    Ok(map)
}

/// Owns the MCAP writer thread.
pub struct Recorder {
    path: PathBuf,
    tap: Tap,
    thread: Option<JoinHandle<Result<RecorderStats, McapError>>>,
}

impl Recorder {
    pub fn create(path: &Path) -> Result<Self, McapError> {
        let io = |source| McapError::Io { path: path.to_path_buf(), source };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(path).map_err(io)?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile("dmcm")
            // Each chunk is built in memory and written whole, so a recording cut short (a
            // full disk, a kill) loses at most the chunk in progress: the ones before read.
            .disable_seeking(true)
            .create(BufWriter::new(file))
            .map_err(|source| McapError::Mcap { path: path.to_path_buf(), source })?;
        let (tx, rx) = sync_channel(64);
        let p = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("mcap-recorder".into())
            .spawn(move || write_all(&p, writer, rx))
            .map_err(io)?;
        Ok(Self { path: path.to_path_buf(), tap: Tap(tx), thread: Some(thread) })
    }

    pub fn tap(&self) -> Tap {
        self.tap.clone()
    }

    /// Writes what was sent so far and the summary, and closes the file; taps used
    /// afterwards record nothing.
    pub fn finish(mut self) -> Result<RecorderStats, McapError> {
        // A writer that already stopped reports why through `join`.
        let _ = self.tap.0.send(None);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(result)) => result,
            _ => Err(McapError::WriterDied { path: self.path.clone() }),
        }
    }
}

/// The id of `topic`'s channel in `channels`, adding the channel on first use, and its
/// schema (`name`, `encoding`, `data`) once per schema name for all channels.
fn channel_id(
    writer: &mut mcap::Writer<BufWriter<File>>,
    schemas: &mut HashMap<String, u16>,
    channels: &mut HashMap<String, u16>,
    topic: &str,
    message_encoding: &str,
    (name, encoding, data): (&str, &str, &[u8]),
) -> Result<u16, mcap::McapError> {
    if let Some(&id) = channels.get(topic) {
        return Ok(id);
    }
    let schema_id = match schemas.get(name) {
        Some(&id) => id,
        None => {
            let id = writer.add_schema(name, encoding, data)?;
            schemas.insert(name.to_string(), id);
            id
        }
    };
    let id = writer.add_channel(schema_id, topic, message_encoding, &BTreeMap::new())?;
    channels.insert(topic.to_string(), id);
    Ok(id)
}

fn write_all(
    path: &Path,
    mut writer: mcap::Writer<BufWriter<File>>,
    rx: Receiver<Item>,
) -> Result<RecorderStats, McapError> {
    let merr = |source| McapError::Mcap { path: path.to_path_buf(), source };
    let mut schemas: HashMap<String, u16> = HashMap::new();
    let mut channels: HashMap<String, u16> = HashMap::new();
    let mut json_channels: HashMap<String, u16> = HashMap::new();
    let mut stats = RecorderStats::default();
    while let Ok(Some(rec)) = rx.recv() {
        // Undecodable payloads are recorded too, under schema "unknown": a recording
        // is evidence, including of bad input.
        let envelope = codec::open(&rec.payload).ok();
        let (schema, seq) = match &envelope {
            Some(env) => (format!("{}@{}", env.schema, env.version), env.seq),
            None => ("unknown@0".to_string(), 0),
        };
        let copy = envelope.as_ref().and_then(json_copy);
        let channel = channel_id(&mut writer, &mut schemas, &mut channels, &rec.key, MSGPACK, (&schema, "", &[]))
            .map_err(merr)?;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: seq as u32,
            log_time: rec.log_time,
            publish_time: rec.log_time,
        };
        writer.write_to_known_channel(&header, &rec.payload).map_err(merr)?;
        stats.messages += 1;
        stats.bytes += rec.payload.len() as u64;
        if let Some(copy) = copy {
            let topic = format!("{}{JSON_SUFFIX}", rec.key);
            let schema = (copy.schema_name, "jsonschema", copy.schema.as_bytes());
            let channel =
                channel_id(&mut writer, &mut schemas, &mut json_channels, &topic, "json", schema).map_err(merr)?;
            writer
                .write_to_known_channel(&mcap::records::MessageHeader { channel_id: channel, ..header }, &copy.data)
                .map_err(merr)?;
            stats.json_copies += 1;
        }
    }
    writer.finish().map_err(merr)?;
    stats.channels = channels.len();
    Ok(stats)
}

/// A bus whose publishers also write every message to a recorder.
pub struct Recorded {
    inner: SharedBus,
    tap: Tap,
}

impl Recorded {
    pub fn new(inner: SharedBus, tap: Tap) -> Self {
        Self { inner, tap }
    }
}

struct RecordedSink {
    inner: Publisher,
    tap: Tap,
}

impl Sink for RecordedSink {
    fn put(&self, payload: Vec<u8>) -> BoxFuture<'_, Result<(), BusError>> {
        Box::pin(async move {
            // A stopped writer does not stop the run: `Recorder::finish` reports its error.
            let _ = self.tap.record(self.inner.key(), &payload);
            self.inner.put(payload).await
        })
    }
}

impl Bus for Recorded {
    fn publisher<'a>(&'a self, key: &'a str, qos: Qos) -> BoxFuture<'a, Result<Publisher, BusError>> {
        Box::pin(async move {
            let inner = self.inner.publisher(key, qos).await?;
            Ok(Publisher::new(key.to_string(), Box::new(RecordedSink { inner, tap: self.tap.clone() })))
        })
    }
    fn subscribe<'a>(&'a self, key: &'a str, qos: Qos) -> BoxFuture<'a, Result<Subscription, BusError>> {
        self.inner.subscribe(key, qos)
    }
    fn declare_alive<'a>(&'a self, key: &'a str) -> BoxFuture<'a, Result<AliveToken, BusError>> {
        self.inner.declare_alive(key)
    }
    fn alive<'a>(&'a self, key: &'a str) -> BoxFuture<'a, Result<Vec<String>, BusError>> {
        self.inner.alive(key)
    }
    fn name(&self) -> &'static str {
        "recorded"
    }
}

/// Per-channel figures of an MCAP file, for `dmcm inspect`.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ChannelStats {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub bytes: u64,
    pub first_ns: u64,
    pub last_ns: u64,
}

/// What `dmcm inspect` reads from a file.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Inspection {
    /// Per channel, in topic order.
    pub channels: Vec<ChannelStats>,
    /// Set when the file stops inside a record (a recording cut short by a full disk or a
    /// kill): everything before that point is counted, and this says where reading stopped.
    pub truncated: Option<String>,
}

/// Calls `each(key, log_time, payload)` for every message of a recording as it travelled
/// (msgpack; not the JSON copies), in file order, until `each` returns `false`. A file
/// cut short (a killed recorder) is read up to the cut: the returned text says where.
pub fn read_messages(path: &Path, mut each: impl FnMut(&str, u64, &[u8]) -> bool) -> Result<Option<String>, McapError> {
    let bytes = map_recording(path)?;
    let merr = |source| McapError::Mcap { path: path.to_path_buf(), source };
    for (index, msg) in mcap::MessageStream::new(&bytes).map_err(merr)?.enumerate() {
        let msg = match msg {
            Ok(msg) => msg,
            Err(e) => return Ok(Some(format!("after {index} messages: {e}"))),
        };
        if msg.channel.message_encoding == MSGPACK && !each(&msg.channel.topic, msg.log_time, &msg.data) {
            break;
        }
    }
    Ok(None)
}

/// Reads every message of a file and sums it up per channel, in topic order. A file cut
/// short is read up to the cut.
pub fn inspect(path: &Path) -> Result<Inspection, McapError> {
    let bytes = map_recording(path)?;
    let merr = |source| McapError::Mcap { path: path.to_path_buf(), source };
    let mut by_topic: BTreeMap<String, ChannelStats> = BTreeMap::new();
    let mut truncated = None;
    for (index, msg) in mcap::MessageStream::new(&bytes).map_err(merr)?.enumerate() {
        let msg = match msg {
            Ok(msg) => msg,
            Err(e) => {
                truncated = Some(format!("after {index} messages: {e}"));
                break;
            }
        };
        let schema = msg.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        let entry = by_topic.entry(msg.channel.topic.clone()).or_insert_with(|| ChannelStats {
            topic: msg.channel.topic.clone(),
            schema,
            messages: 0,
            bytes: 0,
            first_ns: msg.log_time,
            last_ns: msg.log_time,
        });
        entry.messages += 1;
        entry.bytes += msg.data.len() as u64;
        entry.first_ns = entry.first_ns.min(msg.log_time);
        entry.last_ns = entry.last_ns.max(msg.log_time);
    }
    Ok(Inspection { channels: by_topic.into_values().collect(), truncated })
}
