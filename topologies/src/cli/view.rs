//! `dmcm view`: a live bridge for Foxglove (and any client of the Foxglove WebSocket
//! protocol, `foxglove.websocket.v1`). It subscribes to a run's metrics and control
//! planes over zenoh and serves their JSON copies (the same as a recording's `KEY/json`
//! channels, with their JSON Schemas): a person opens Foxglove, connects to
//! `ws://HOST:8765`, and plots the losses as they are published.

use super::zenoh_flags::ZenohFlags;
use anyhow::{Context, Result};
use clap::Args;
use dmcm_common::bus::{json_copy, Bus, Qos, ZenohBus, JSON_SUFFIX};
use dmcm_common::codec;
use dmcm_common::topics::{self, Plane};
use futures::{SinkExt, StreamExt};
use serde_json::json;
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::broadcast;
use tokio_tungstenite::tungstenite::handshake::server::{Request, Response};
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::Message as WsMessage;

/// The WebSocket subprotocol Foxglove speaks.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

#[derive(Args)]
pub struct ViewArgs {
    #[arg(long)]
    run: String,
    /// Where viewers connect (loopback by default; an address beyond it serves anyone
    /// who reaches it, without authentication).
    #[arg(long, default_value = "127.0.0.1:8765")]
    serve: String,
    /// This bridge's name in `dmcm who`.
    #[arg(long, default_value = "view")]
    name: String,
    #[command(flatten)]
    zenoh: ZenohFlags,
}

/// One advertised channel: a bus key's JSON copies.
#[derive(Clone)]
struct Channel {
    id: u32,
    topic: String,
    schema_name: &'static str,
    schema: &'static str,
}

impl Channel {
    fn advertisement(&self) -> serde_json::Value {
        json!({
            "id": self.id, "topic": self.topic, "encoding": "json",
            "schemaName": self.schema_name, "schema": self.schema, "schemaEncoding": "jsonschema",
        })
    }
}

/// What every connected viewer hears about.
#[derive(Clone)]
enum Event {
    Advertise(Channel),
    Message { channel: u32, stamp_ns: u64, data: Arc<Vec<u8>> },
}

#[derive(Default)]
struct Channels {
    by_key: HashMap<String, Channel>,
}

pub async fn view(a: ViewArgs) -> Result<()> {
    let bus = ZenohBus::open(&a.zenoh.args()?).await?;
    let listener = TcpListener::bind(&a.serve).await.with_context(|| format!("listening on {}", a.serve))?;
    if !dmcm_common::bus::exposed_endpoints(&[format!("tcp/{}", a.serve)]).is_empty() {
        tracing::warn!(serve = %a.serve, "serving a run's metrics beyond loopback to anyone who connects");
    }
    let (events, _) = broadcast::channel::<Event>(4096);
    let channels = Arc::new(Mutex::new(Channels::default()));
    let mut subs = Vec::new();
    for plane in [Plane::Metrics, Plane::Control] {
        subs.push(
            bus.subscribe(&topics::Pattern::run(&a.run).plane(plane).key_expr(), Qos::Reliable { depth: 1024 }).await?,
        );
    }
    let _alive = bus.declare_alive(&topics::alive_key(&a.run, "view", &a.name)).await?;
    tracing::info!(serve = %a.serve, run = %a.run, "Foxglove bridge up: connect to ws://{}", a.serve);
    for mut sub in subs {
        let (events, channels) = (events.clone(), channels.clone());
        tokio::spawn(async move {
            while let Some(msg) = sub.recv().await {
                let Ok(env) = codec::open(&msg.payload) else { continue };
                let Some(copy) = json_copy(&env) else { continue };
                let (channel, new) = {
                    let mut c = channels.lock().unwrap_or_else(|p| p.into_inner());
                    let next = c.by_key.len() as u32 + 1;
                    let mut new = false;
                    let ch = c
                        .by_key
                        .entry(msg.key.clone())
                        .or_insert_with(|| {
                            new = true;
                            Channel {
                                id: next,
                                topic: format!("{}{JSON_SUFFIX}", msg.key),
                                schema_name: copy.schema_name,
                                schema: copy.schema,
                            }
                        })
                        .clone();
                    (ch, new)
                };
                if new {
                    let _ = events.send(Event::Advertise(channel.clone()));
                }
                let _ = events.send(Event::Message {
                    channel: channel.id,
                    stamp_ns: env.stamp_ns,
                    data: Arc::new(copy.data),
                });
            }
        });
    }
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    loop {
        tokio::select! {
            _ = &mut ctrl_c => break,
            conn = listener.accept() => {
                let (stream, peer) = conn?;
                let (rx, channels) = (events.subscribe(), channels.clone());
                tokio::spawn(async move {
                    if let Err(e) = serve(stream, rx, channels).await {
                        tracing::info!(%peer, error = %e, "viewer left");
                    }
                });
            }
        }
    }
    bus.close().await?;
    Ok(())
}

/// One viewer: the handshake with Foxglove's subprotocol, the server's info and every
/// channel so far, then the messages of the channels it subscribes to.
async fn serve(
    stream: TcpStream,
    mut events: broadcast::Receiver<Event>,
    channels: Arc<Mutex<Channels>>,
) -> Result<()> {
    let callback = |req: &Request, mut resp: Response| {
        let asks = req.headers().get("Sec-WebSocket-Protocol").and_then(|v| v.to_str().ok()).unwrap_or("");
        if asks.split(',').any(|p| p.trim() == SUBPROTOCOL) {
            resp.headers_mut().insert("Sec-WebSocket-Protocol", HeaderValue::from_static(SUBPROTOCOL));
        }
        Ok(resp)
    };
    let ws = tokio_tungstenite::accept_hdr_async(stream, callback).await?;
    let (mut tx, mut rx) = ws.split();
    let info =
        json!({ "op": "serverInfo", "name": "dmcm", "capabilities": [], "supportedEncodings": [], "metadata": {} });
    tx.send(WsMessage::text(info.to_string())).await?;
    let known: Vec<serde_json::Value> = {
        let c = channels.lock().unwrap_or_else(|p| p.into_inner());
        let mut all: Vec<&Channel> = c.by_key.values().collect();
        all.sort_by_key(|ch| ch.id);
        all.iter().map(|ch| ch.advertisement()).collect()
    };
    if !known.is_empty() {
        tx.send(WsMessage::text(json!({ "op": "advertise", "channels": known }).to_string())).await?;
    }
    // Subscription id -> channel id, as the viewer asked.
    let mut subscribed: BTreeMap<u32, u32> = BTreeMap::new();
    loop {
        tokio::select! {
            msg = rx.next() => match msg {
                Some(Ok(WsMessage::Text(text))) => on_request(&text, &mut subscribed),
                Some(Ok(WsMessage::Close(_))) | None => return Ok(()),
                Some(Ok(_)) => {}
                Some(Err(e)) => return Err(e.into()),
            },
            event = events.recv() => match event {
                Ok(Event::Advertise(ch)) => {
                    tx.send(WsMessage::text(json!({ "op": "advertise", "channels": [ch.advertisement()] }).to_string())).await?;
                }
                Ok(Event::Message { channel, stamp_ns, data }) => {
                    for (&sub, _) in subscribed.iter().filter(|(_, &c)| c == channel) {
                        // Opcode 1 (message data), subscription id, timestamp, payload.
                        let mut frame = Vec::with_capacity(13 + data.len());
                        frame.push(1u8);
                        frame.extend_from_slice(&sub.to_le_bytes());
                        frame.extend_from_slice(&stamp_ns.to_le_bytes());
                        frame.extend_from_slice(&data);
                        tx.send(WsMessage::binary(frame)).await?;
                    }
                }
                // A viewer too slow for the stream skips what it missed.
                Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => return Ok(()),
            },
        }
    }
}

/// `subscribe` and `unsubscribe` from a viewer; anything else is ignored.
fn on_request(text: &str, subscribed: &mut BTreeMap<u32, u32>) {
    let Ok(req) = serde_json::from_str::<serde_json::Value>(text) else { return };
    match req["op"].as_str() {
        Some("subscribe") => {
            for s in req["subscriptions"].as_array().into_iter().flatten() {
                if let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64()) {
                    subscribed.insert(id as u32, ch as u32);
                }
            }
        }
        Some("unsubscribe") => {
            for id in req["subscriptionIds"].as_array().into_iter().flatten().filter_map(|v| v.as_u64()) {
                subscribed.remove(&(id as u32));
            }
        }
        _ => {}
    }
}
