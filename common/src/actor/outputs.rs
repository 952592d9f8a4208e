//! An actor's publishers, with the per-stream sequence numbers that survive restarts.

use super::{ActorError, Output, OutputSpec, Schema};
use crate::bus::{Bus, Publisher, Qos};
use crate::codec;
use crate::schema::{Message, Metrics};
use crate::topics::{Plane, Topic};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

struct Stream {
    publisher: Publisher,
    schema: Schema,
    /// Next sequence number (the count of messages sent so far).
    next_seq: AtomicU64,
}

/// The publishers of one actor instance, by stream name.
pub struct Outputs {
    sender: String,
    streams: BTreeMap<String, Stream>,
    /// Set while a restarted actor replays its journal: what it sends was sent before.
    muted: AtomicBool,
}

pub(crate) const METRICS: Output<Metrics> = Output::new("metrics", Plane::Metrics, Qos::CONTROL);

impl Outputs {
    pub(crate) async fn declare(
        bus: &dyn Bus,
        run: &str,
        kind: &str,
        id: &str,
        specs: &[OutputSpec],
    ) -> Result<Self, ActorError> {
        let mut streams = BTreeMap::new();
        let metrics = METRICS.spec();
        for spec in specs.iter().chain(std::iter::once(&metrics)) {
            let topic = Topic::new(run, spec.plane, kind, id, &spec.stream, spec.schema.version)
                .map_err(|e| ActorError::Config(e.to_string()))?;
            let publisher = bus.publisher(&topic.key(), spec.qos).await?;
            streams.insert(spec.stream.clone(), Stream { publisher, schema: spec.schema, next_seq: AtomicU64::new(0) });
        }
        Ok(Self { sender: id.to_string(), streams, muted: AtomicBool::new(false) })
    }

    /// Encodes and publishes `msg` on the actor's output `port`.
    pub async fn send<M: Message>(&self, port: &Output<M>, msg: &M) -> Result<(), ActorError> {
        let stream = port.stream;
        let out = self
            .streams
            .get(stream)
            .ok_or_else(|| ActorError::Failed(format!("stream `{stream}` is not among this actor's outputs")))?;
        if out.schema != Schema::of::<M>() {
            return Err(ActorError::Failed(format!(
                "stream `{stream}` carries {}, not {}",
                out.schema,
                Schema::of::<M>()
            )));
        }
        if self.muted.load(Ordering::SeqCst) {
            return Ok(());
        }
        let seq = out.next_seq.fetch_add(1, Ordering::SeqCst);
        // Our own message failing to encode is a bug here, not bad input.
        let bytes = codec::encode(msg, &self.sender, seq, crate::clock::now_ns())
            .map_err(|e| ActorError::Failed(e.to_string()))?;
        out.publisher.put(bytes).await?;
        Ok(())
    }

    /// Publishes a metrics sample.
    pub async fn metrics(&self, step: u64, values: &[(&str, f64)]) -> Result<(), ActorError> {
        let values = values.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        self.send(&METRICS, &Metrics { step, values }).await
    }

    pub(crate) fn set_muted(&self, muted: bool) {
        self.muted.store(muted, Ordering::SeqCst);
    }

    /// Continues each stream after the last sequence number an earlier process used.
    pub(crate) fn resume_seqs(&self, last: &BTreeMap<String, u64>) {
        for (name, &seq) in last {
            if let Some(stream) = self.streams.get(name) {
                stream.next_seq.store(seq + 1, Ordering::SeqCst);
            }
        }
    }

    /// The last sequence number used on each stream that sent anything.
    pub fn last_seqs(&self) -> BTreeMap<String, u64> {
        self.streams
            .iter()
            .filter_map(|(name, o)| o.next_seq.load(Ordering::SeqCst).checked_sub(1).map(|s| (name.clone(), s)))
            .collect()
    }
}
