//! The zenoh bus: one session per process, publishers with blocking congestion control
//! for reliable streams, FIFO subscribers that push back when full, ring-of-one
//! subscribers for latest-value streams, and liveliness tokens.

use super::{key_expr, AliveToken, Bus, BusError, Publisher, Qos, Received, Sink, Source, Subscription, ZenohArgs};
use futures::future::BoxFuture;
use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};
use zenoh::handlers::{FifoChannel, FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};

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
        Ok(Self { session, alive, _alive_sub: Arc::new(sub) })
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

fn received(sample: Sample) -> Received {
    Received { key: sample.key_expr().to_string(), payload: sample.payload().to_bytes().into_owned() }
}

struct FifoSource(zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>);

impl Source for FifoSource {
    fn recv(&mut self) -> BoxFuture<'_, Option<Received>> {
        Box::pin(async move { self.0.recv_async().await.ok().map(received) })
    }
}

struct RingSource(zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>);

impl Source for RingSource {
    fn recv(&mut self) -> BoxFuture<'_, Option<Received>> {
        Box::pin(async move { self.0.recv_async().await.ok().map(received) })
    }
}

impl Bus for ZenohBus {
    fn publisher<'a>(&'a self, key: &'a str, qos: Qos) -> BoxFuture<'a, Result<Publisher, BusError>> {
        Box::pin(async move {
            let ke = key_expr(key)?;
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
