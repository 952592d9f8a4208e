//! The in-process bus: bounded tokio channels routed with zenoh's key-expression
//! matching, so a topology behaves the same in one process as across machines.

use super::{key_expr, AliveToken, Bus, BusError, Publisher, Qos, Received, Sink, Source, Subscription};
use futures::future::BoxFuture;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::sync::{mpsc, watch};
use zenoh::key_expr::OwnedKeyExpr;

#[derive(Clone)]
enum Route {
    Fifo(mpsc::Sender<Received>),
    Latest(watch::Sender<Option<Received>>),
}

struct RouteEntry {
    key_expr: OwnedKeyExpr,
    route: Route,
}

#[derive(Default)]
struct Inner {
    routes: Mutex<Vec<RouteEntry>>,
    alive: Mutex<BTreeMap<u64, String>>,
    next_token: Mutex<u64>,
}

/// Lock that survives a panicked holder (a panicking actor must not wedge the bus).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A bus inside one process. Clones share the same routes.
#[derive(Clone, Default)]
pub struct InProcessBus {
    inner: Arc<Inner>,
}

impl InProcessBus {
    pub fn new() -> Self {
        Self::default()
    }

    fn routes_for(&self, key: &OwnedKeyExpr) -> Vec<Route> {
        let mut routes = lock(&self.inner.routes);
        routes.retain(|r| match &r.route {
            Route::Fifo(tx) => !tx.is_closed(),
            Route::Latest(tx) => tx.receiver_count() > 0,
        });
        routes.iter().filter(|r| r.key_expr.intersects(key)).map(|r| r.route.clone()).collect()
    }
}

struct InProcessSink {
    bus: InProcessBus,
    key: OwnedKeyExpr,
}

impl Sink for InProcessSink {
    fn put(&self, payload: Vec<u8>) -> BoxFuture<'_, Result<(), BusError>> {
        Box::pin(async move {
            let mut routes = self.bus.routes_for(&self.key);
            let last = routes.pop();
            for route in routes {
                deliver(route, Received { key: self.key.to_string(), payload: payload.clone() }).await;
            }
            if let Some(route) = last {
                deliver(route, Received { key: self.key.to_string(), payload }).await;
            }
            Ok(())
        })
    }
}

async fn deliver(route: Route, msg: Received) {
    match route {
        // A closed receiver only means that subscriber is gone.
        Route::Fifo(tx) => {
            let _ = tx.send(msg).await;
        }
        Route::Latest(tx) => {
            tx.send_replace(Some(msg));
        }
    }
}

struct FifoSource(mpsc::Receiver<Received>);

impl Source for FifoSource {
    fn recv(&mut self) -> BoxFuture<'_, Option<Received>> {
        Box::pin(self.0.recv())
    }
}

struct LatestSource(watch::Receiver<Option<Received>>);

impl Source for LatestSource {
    fn recv(&mut self) -> BoxFuture<'_, Option<Received>> {
        Box::pin(async move {
            loop {
                self.0.changed().await.ok()?;
                if let Some(msg) = self.0.borrow_and_update().clone() {
                    return Some(msg);
                }
            }
        })
    }
}

struct InProcessToken {
    bus: InProcessBus,
    id: u64,
}

impl Drop for InProcessToken {
    fn drop(&mut self) {
        lock(&self.bus.inner.alive).remove(&self.id);
    }
}

impl Bus for InProcessBus {
    fn publisher<'a>(&'a self, key: &'a str, _qos: Qos) -> BoxFuture<'a, Result<Publisher, BusError>> {
        Box::pin(async move {
            let ke = key_expr(key)?;
            if ke.is_wild() {
                return Err(BusError::BadKey {
                    key: key.to_string(),
                    reason: "a publisher needs a key without wildcards".into(),
                });
            }
            Ok(Publisher::new(key.to_string(), Box::new(InProcessSink { bus: self.clone(), key: ke })))
        })
    }

    fn subscribe<'a>(&'a self, key: &'a str, qos: Qos) -> BoxFuture<'a, Result<Subscription, BusError>> {
        Box::pin(async move {
            let ke = key_expr(key)?;
            let (route, source): (Route, Box<dyn Source>) = match qos {
                Qos::Reliable { depth } => {
                    let (tx, rx) = mpsc::channel(depth.max(1));
                    (Route::Fifo(tx), Box::new(FifoSource(rx)))
                }
                Qos::Latest => {
                    let (tx, rx) = watch::channel(None);
                    (Route::Latest(tx), Box::new(LatestSource(rx)))
                }
            };
            lock(&self.inner.routes).push(RouteEntry { key_expr: ke, route });
            Ok(Subscription::new(key.to_string(), source))
        })
    }

    fn declare_alive<'a>(&'a self, key: &'a str) -> BoxFuture<'a, Result<AliveToken, BusError>> {
        Box::pin(async move {
            key_expr(key)?;
            let id = {
                let mut next = lock(&self.inner.next_token);
                *next += 1;
                *next
            };
            lock(&self.inner.alive).insert(id, key.to_string());
            Ok(AliveToken::new(Box::new(InProcessToken { bus: self.clone(), id })))
        })
    }

    fn alive<'a>(&'a self, key: &'a str) -> BoxFuture<'a, Result<Vec<String>, BusError>> {
        Box::pin(async move {
            let ke = key_expr(key)?;
            let alive = lock(&self.inner.alive);
            let mut keys: Vec<String> =
                alive.values().filter(|k| key_expr(k).map(|k| ke.intersects(&k)).unwrap_or(false)).cloned().collect();
            keys.sort();
            Ok(keys)
        })
    }

    fn name(&self) -> &'static str {
        "in-process"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn wildcards_route_like_zenoh() {
        let bus = InProcessBus::new();
        let mut tasks = bus.subscribe("dmcm/r1/data/*/*/task/v1", Qos::TASKS).await.unwrap();
        let mut all = bus.subscribe("dmcm/r1/**", Qos::TASKS).await.unwrap();
        let p = bus.publisher("dmcm/r1/data/collector/c1/task/v1", Qos::TASKS).await.unwrap();
        let m = bus.publisher("dmcm/r1/metrics/collector/c1/metrics/v1", Qos::TASKS).await.unwrap();
        p.put(vec![1]).await.unwrap();
        m.put(vec![2]).await.unwrap();
        assert_eq!(tasks.recv().await.unwrap().payload, vec![1]);
        assert_eq!(all.recv().await.unwrap().payload, vec![1]);
        assert_eq!(all.recv().await.unwrap().payload, vec![2]);
        drop(p);
        drop(m);
        assert!(tokio::time::timeout(std::time::Duration::from_millis(20), tasks.recv()).await.is_err());
    }

    #[tokio::test]
    async fn latest_keeps_only_the_newest() {
        let bus = InProcessBus::new();
        let mut w = bus.subscribe("dmcm/r1/model/**", Qos::Latest).await.unwrap();
        let p = bus.publisher("dmcm/r1/model/meta/m/weights/v1", Qos::Latest).await.unwrap();
        for i in 0..5u8 {
            p.put(vec![i]).await.unwrap();
        }
        assert_eq!(w.recv().await.unwrap().payload, vec![4]);
    }

    #[tokio::test]
    async fn liveliness_follows_tokens() {
        let bus = InProcessBus::new();
        let t = bus.declare_alive("dmcm/r1/alive/a/x").await.unwrap();
        assert_eq!(bus.alive("dmcm/r1/alive/**").await.unwrap(), vec!["dmcm/r1/alive/a/x"]);
        drop(t);
        assert!(bus.alive("dmcm/r1/alive/**").await.unwrap().is_empty());
    }
}
