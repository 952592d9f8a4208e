//! The `Bus` trait and its implementations.
//!
//! A bus moves encoded envelopes between keys. The in-process bus and the zenoh bus
//! share zenoh's key-expression matching, so a wildcard subscription means the same on
//! both; [`Recorded`] wraps any bus and writes every published message to MCAP;
//! [`replay`] feeds an MCAP file back through any bus.

mod dataset;
mod in_process;
mod json_mirror;
mod record;
mod recovery;
mod refill;
mod replay;
mod security;
mod zenoh_bus;
mod zenoh_config;

pub use dataset::{count_factors, each_task, read_tasks, stream_tasks, DatasetError, FactorCounts};
pub use in_process::InProcessBus;
pub use json_mirror::{json_copy, JsonCopy, JSON_SUFFIX, MSGPACK};
pub use record::{inspect, read_messages, ChannelStats, Inspection, McapError, Recorded, Recorder, RecorderStats, Tap};
pub use recovery::{Recovery, DEFAULT_CACHE_BYTES, DEFAULT_CACHE_MESSAGES};
pub use replay::{replay, Pace, ReplayStats};
pub use security::{exposed_endpoints, split_publisher, Login, Role, Roles, Security, Tls, OPERATOR_KIND};
pub use zenoh_bus::ZenohBus;
pub use zenoh_config::{Mode, ZenohArgs};

use futures::future::BoxFuture;
use std::any::Any;
use std::sync::Arc;

/// How a stream is delivered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Qos {
    /// Reliable, in order, and a full receiver makes the sender wait: nothing is dropped.
    /// `depth` is how many messages a subscriber buffers before the sender waits.
    Reliable { depth: usize },
    /// Only the newest value matters (weights): a slow reader skips to the latest.
    Latest,
}

impl Qos {
    pub const TASKS: Qos = Qos::Reliable { depth: 16 };
    pub const CONTROL: Qos = Qos::Reliable { depth: 256 };
}

/// One message as it arrived: its key and the encoded envelope.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Received {
    pub key: String,
    pub payload: Vec<u8>,
}

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("invalid key expression `{key}`: {reason}")]
    BadKey { key: String, reason: String },
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("zenoh config: {0}")]
    Config(String),
    #[error("the bus is closed")]
    Closed,
}

pub(crate) trait Sink: Send + Sync {
    fn put(&self, payload: Vec<u8>) -> BoxFuture<'_, Result<(), BusError>>;
}

pub(crate) trait Source: Send {
    fn recv(&mut self) -> BoxFuture<'_, Option<Received>>;
}

/// Writes to one key.
pub struct Publisher {
    key: String,
    sink: Box<dyn Sink>,
}

impl Publisher {
    pub(crate) fn new(key: String, sink: Box<dyn Sink>) -> Self {
        Self { key, sink }
    }
    pub fn key(&self) -> &str {
        &self.key
    }
    /// Sends one encoded envelope; with reliable QoS it waits while receivers are full.
    pub async fn put(&self, payload: Vec<u8>) -> Result<(), BusError> {
        self.sink.put(payload).await
    }
}

/// Receives everything published on keys matching one key expression.
pub struct Subscription {
    key_expr: String,
    source: Box<dyn Source>,
}

impl Subscription {
    pub(crate) fn new(key_expr: String, source: Box<dyn Source>) -> Self {
        Self { key_expr, source }
    }
    pub fn key_expr(&self) -> &str {
        &self.key_expr
    }
    /// The next message, or `None` once the bus is closed.
    pub async fn recv(&mut self) -> Option<Received> {
        self.source.recv().await
    }
}

/// Held while an actor is up; dropping it tells peers the actor is gone.
pub struct AliveToken {
    _inner: Box<dyn Any + Send + Sync>,
}

impl AliveToken {
    pub(crate) fn new(inner: Box<dyn Any + Send + Sync>) -> Self {
        Self { _inner: inner }
    }
}

/// A message transport. Implementations: [`InProcessBus`], [`ZenohBus`], [`Recorded`].
pub trait Bus: Send + Sync + 'static {
    /// Declares a publisher on a concrete key.
    fn publisher<'a>(&'a self, key: &'a str, qos: Qos) -> BoxFuture<'a, Result<Publisher, BusError>>;
    /// Subscribes to a key expression (wildcards `*` and `**` as in zenoh).
    fn subscribe<'a>(&'a self, key_expr: &'a str, qos: Qos) -> BoxFuture<'a, Result<Subscription, BusError>>;
    /// Declares that the holder of the token is up, under `key`.
    fn declare_alive<'a>(&'a self, key: &'a str) -> BoxFuture<'a, Result<AliveToken, BusError>>;
    /// Keys of the live tokens matching `key_expr`.
    fn alive<'a>(&'a self, key_expr: &'a str) -> BoxFuture<'a, Result<Vec<String>, BusError>>;
    /// Short name for logs: `in-process`, `zenoh`, …
    fn name(&self) -> &'static str;
}

pub type SharedBus = Arc<dyn Bus>;

/// Validates a key expression the way zenoh does, on every bus.
pub(crate) fn key_expr(key: &str) -> Result<zenoh::key_expr::OwnedKeyExpr, BusError> {
    zenoh::key_expr::OwnedKeyExpr::try_from(key.to_string())
        .map_err(|e| BusError::BadKey { key: key.to_string(), reason: e.to_string() })
}
