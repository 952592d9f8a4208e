//! The zenoh bus: one session per process, publishers with blocking congestion control
//! for reliable streams, FIFO subscribers that push back when full, ring-of-one
//! subscribers for latest-value streams, and liveliness tokens. Reliable streams go
//! through zenoh-ext's advanced publishers and subscribers (`Recovery`): a publisher
//! keeps a bounded cache of what it sent and a subscriber fetches from it what a
//! restarted router or a cut link dropped, in order.

use super::refill::Refilling;
use super::{
    key_expr, AliveToken, Bus, BusError, Publisher, Qos, Received, Recovery, Sink, Source, Subscription, ZenohArgs,
};
use futures::future::BoxFuture;
use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};
use tokio::sync::OnceCell;
use zenoh::handlers::{FifoChannel, FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::key_expr::OwnedKeyExpr;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh_ext::{
    AdvancedPublisher, AdvancedPublisherBuilderExt, AdvancedSubscriber, AdvancedSubscriberBuilderExt, CacheConfig,
    HistoryConfig, MissDetectionConfig, RecoveryConfig,
};

fn zerr(e: zenoh::Error) -> BusError {
    BusError::Zenoh(e.to_string())
}

/// A bus over a zenoh session. Clones share the session.
#[derive(Clone)]
pub struct ZenohBus {
    session: zenoh::Session,
    /// Live liveliness tokens under `dmcm/**`, kept current by one subscriber declared at
    /// open (with history, so tokens declared earlier are included).
    alive: Arc<Mutex<BTreeSet<String>>>,
    _alive_sub: Arc<zenoh::pubsub::Subscriber<()>>,
    recovery: Recovery,
}

impl ZenohBus {
    pub async fn open(args: &ZenohArgs) -> Result<Self, BusError> {
        let config = args.to_config()?;
        let session = zenoh::open(config).await.map_err(|e| {
            let text = e.to_string();
            if text.contains("Unable to connect") {
                // zenoh reports a refused login or certificate as a connect timeout.
                BusError::Zenoh(format!(
                    "{text} (nothing answered, or the other side refused this process: check the \
                     address, --tls-ca, the client certificate and the user / password)"
                ))
            } else {
                BusError::Zenoh(text)
            }
        })?;
        let alive = Arc::new(Mutex::new(BTreeSet::new()));
        let set = alive.clone();
        let sub = session
            .liveliness()
            .declare_subscriber("dmcm/**")
            .history(true)
            .callback(move |sample| {
                let mut set = set.lock().unwrap_or_else(|p| p.into_inner());
                match sample.kind() {
                    SampleKind::Put => set.insert(sample.key_expr().to_string()),
                    SampleKind::Delete => set.remove(sample.key_expr().as_str()),
                };
            })
            .await
            .map_err(zerr)?;
        Ok(Self { session, alive, _alive_sub: Arc::new(sub), recovery: args.recovery })
    }

    /// The recovery settings of this process's reliable streams.
    pub fn recovery(&self) -> Recovery {
        self.recovery
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Closes the session after queued messages had a chance to leave.
    pub async fn close(&self) -> Result<(), BusError> {
        self.session.close().await.map_err(zerr)
    }
}

struct ZenohSink(zenoh::pubsub::Publisher<'static>);

impl Sink for ZenohSink {
    fn put(&self, payload: Vec<u8>) -> BoxFuture<'_, Result<(), BusError>> {
        Box::pin(async move { self.0.put(payload).await.map_err(zerr) })
    }
}

/// A reliable stream's advanced publisher, declared at the first message: its cache is
/// sized in messages from that message's length (`Recovery::cache_for`).
struct RecoveringSink {
    session: zenoh::Session,
    key: OwnedKeyExpr,
    recovery: Recovery,
    publisher: OnceCell<AdvancedPublisher<'static>>,
}

impl RecoveringSink {
    async fn declare(&self, first_len: usize) -> Result<AdvancedPublisher<'static>, BusError> {
        let cache = self.recovery.cache_for(first_len);
        tracing::debug!(key = %self.key, cache, "recovery cache");
        self.session
            .declare_publisher(self.key.clone())
            .congestion_control(CongestionControl::Block)
            .cache(CacheConfig::default().max_samples(cache))
            .sample_miss_detection(MissDetectionConfig::default().heartbeat(self.recovery.heartbeat))
            .publisher_detection()
            .await
            .map_err(zerr)
    }
}

impl Sink for RecoveringSink {
    fn put(&self, payload: Vec<u8>) -> BoxFuture<'_, Result<(), BusError>> {
        Box::pin(async move {
            let publisher = self.publisher.get_or_try_init(|| self.declare(payload.len())).await?;
            publisher.put(payload).await.map_err(zerr)
        })
    }
}

pub(super) fn received(sample: &Sample) -> Received {
    Received { key: sample.key_expr().to_string(), payload: sample.payload().to_bytes().into_owned() }
}

struct FifoSource(zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>);

impl Source for FifoSource {
    fn recv(&mut self) -> BoxFuture<'_, Option<Received>> {
        Box::pin(async move {
            loop {
                let r = received(&self.0.recv_async().await.ok()?);
                // Without recovery a message damaged on the way is dropped: the gap it
                // leaves fails the receiver, as any loss does there.
                if let Err(e @ crate::codec::CodecError::Damaged { .. }) = crate::codec::open_checked(&r.payload) {
                    tracing::warn!(key = %r.key, error = %e, "dropped");
                    continue;
                }
                return Some(r);
            }
        })
    }
}

/// A recovering subscription: our second chance (`refill.rs`, which owns zenoh-ext's
/// queue) in front of zenoh-ext's subscriber. The fields drop in this order: zenoh-ext
/// delivers while holding its recovery state's lock, so a callback blocked on a full
/// queue would keep the subscriber's undeclaration (which takes that lock) waiting
/// forever; dropping the queue first turns that blocked send into an error.
struct RefillingSource {
    refill: Refilling,
    _subscriber: AdvancedSubscriber<()>,
}

impl Source for RefillingSource {
    fn recv(&mut self) -> BoxFuture<'_, Option<Received>> {
        Box::pin(self.refill.recv())
    }
}

impl ZenohBus {
    /// A reliable subscription for a late joiner (`dmcm record`): what the publishers'
    /// recovery caches hold of `key` first, then every message from its declaration on,
    /// with zenoh-ext's recovery after faults. The history is this process's own query,
    /// made once the subscriber is declared and finished before anything is handed on:
    /// zenoh-ext's own history at declaration can lose it when a heartbeat's recovery
    /// query is still out as the history query ends (the live message that arrives then
    /// is delivered first and the older history dropped). The live queue is unbounded
    /// (it holds what arrives while the history does; a bounded one would stall the
    /// session that brings the replies). Without recovery: a plain subscription.
    pub async fn subscribe_with_history(&self, key: &str, depth: usize) -> Result<Subscription, BusError> {
        if !self.recovery.enabled {
            return self.subscribe(key, Qos::Reliable { depth }).await;
        }
        let ke = key_expr(key)?;
        let (tx, queue) = flume::unbounded();
        let sub = self
            .session
            .declare_subscriber(ke.clone())
            .recovery(RecoveryConfig::default().heartbeat())
            .callback(move |sample| {
                let _ = tx.send(sample);
            })
            .await
            .map_err(zerr)?;
        let misses = self.miss_listener(&sub, key).await?;
        let replies = self
            .session
            .get(format!("{ke}/@adv/**"))
            .consolidation(zenoh::query::ConsolidationMode::None)
            .accept_replies(zenoh::query::ReplyKeyExpr::Any)
            .target(zenoh::query::QueryTarget::All)
            .timeout(std::time::Duration::from_secs(30))
            .await
            .map_err(zerr)?;
        let mut history = std::collections::VecDeque::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.into_result() {
                if ke.intersects(sample.key_expr()) {
                    history.push_back(sample);
                }
            }
        }
        tracing::debug!(key, history = history.len(), "history from the recovery caches");
        // The history goes through the same checks as what follows it.
        let refill = Refilling::new(queue, misses, self.session.clone(), ke, self.recovery.patience).after(history);
        Ok(Subscription::new(key.to_string(), Box::new(RefillingSource { refill, _subscriber: sub })))
    }

    /// zenoh-ext's reports of messages it gave up, for `Refilling` to ask for again.
    async fn miss_listener(
        &self,
        sub: &AdvancedSubscriber<()>,
        key: &str,
    ) -> Result<flume::Receiver<zenoh::session::EntityGlobalId>, BusError> {
        let stream = key.to_string();
        let (missed, misses) = flume::unbounded();
        sub.sample_miss_listener()
            .callback(move |miss| {
                tracing::warn!(%stream, missed = miss.nb(), "zenoh-ext gave up messages; asking again");
                let _ = missed.send(miss.source());
            })
            .background()
            .await
            .map_err(zerr)?;
        Ok(misses)
    }
}

struct RingSource(zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>);

impl Source for RingSource {
    fn recv(&mut self) -> BoxFuture<'_, Option<Received>> {
        Box::pin(async move { self.0.recv_async().await.ok().as_ref().map(received) })
    }
}

impl Bus for ZenohBus {
    fn publisher<'a>(&'a self, key: &'a str, qos: Qos) -> BoxFuture<'a, Result<Publisher, BusError>> {
        Box::pin(async move {
            let ke = key_expr(key)?;
            if matches!(qos, Qos::Reliable { .. }) && self.recovery.enabled {
                let sink = RecoveringSink {
                    session: self.session.clone(),
                    key: ke,
                    recovery: self.recovery,
                    publisher: OnceCell::new(),
                };
                return Ok(Publisher::new(key.to_string(), Box::new(sink)));
            }
            // Reliability is zenoh's default (reliable); the congestion control decides
            // whether a full queue drops (latest-value streams) or makes us wait (data).
            let cc = match qos {
                Qos::Reliable { .. } => CongestionControl::Block,
                Qos::Latest => CongestionControl::Drop,
            };
            let publisher = self.session.declare_publisher(ke).congestion_control(cc).await.map_err(zerr)?;
            Ok(Publisher::new(key.to_string(), Box::new(ZenohSink(publisher))))
        })
    }

    fn subscribe<'a>(&'a self, key: &'a str, qos: Qos) -> BoxFuture<'a, Result<Subscription, BusError>> {
        Box::pin(async move {
            let ke = key_expr(key)?;
            let source: Box<dyn Source> = match qos {
                Qos::Reliable { depth } if self.recovery.enabled => {
                    // History: a late joiner gets what the publishers' caches still hold, once,
                    // at its start. Not `detect_late_publishers`: it queries again whenever a
                    // publisher's token reappears (every router restart), and a gap seen while
                    // that query is out is then given up as missed instead of recovered.
                    let (tx, queue) = flume::bounded(depth.max(1));
                    let sub = self
                        .session
                        .declare_subscriber(ke.clone())
                        .history(HistoryConfig::default())
                        .recovery(RecoveryConfig::default().heartbeat())
                        // Blocks while the queue is full: the sender waits, nothing is dropped.
                        .callback(move |sample| {
                            let _ = tx.send(sample);
                        })
                        .await
                        .map_err(zerr)?;
                    let misses = self.miss_listener(&sub, key).await?;
                    let refill = Refilling::new(queue, misses, self.session.clone(), ke, self.recovery.patience);
                    Box::new(RefillingSource { refill, _subscriber: sub })
                }
                Qos::Reliable { depth } => {
                    let sub =
                        self.session.declare_subscriber(ke).with(FifoChannel::new(depth.max(1))).await.map_err(zerr)?;
                    Box::new(FifoSource(sub))
                }
                Qos::Latest => {
                    let sub = self.session.declare_subscriber(ke).with(RingChannel::new(1)).await.map_err(zerr)?;
                    Box::new(RingSource(sub))
                }
            };
            Ok(Subscription::new(key.to_string(), source))
        })
    }

    fn declare_alive<'a>(&'a self, key: &'a str) -> BoxFuture<'a, Result<AliveToken, BusError>> {
        Box::pin(async move {
            let token = self.session.liveliness().declare_token(key_expr(key)?).await.map_err(zerr)?;
            Ok(AliveToken::new(Box::new(token)))
        })
    }

    fn alive<'a>(&'a self, key: &'a str) -> BoxFuture<'a, Result<Vec<String>, BusError>> {
        Box::pin(async move {
            let pattern = key_expr(key)?;
            let set = self.alive.lock().unwrap_or_else(|p| p.into_inner());
            Ok(set.iter().filter(|k| key_expr(k).map(|k| pattern.intersects(&k)).unwrap_or(false)).cloned().collect())
        })
    }

    fn name(&self) -> &'static str {
        "zenoh"
    }
}
