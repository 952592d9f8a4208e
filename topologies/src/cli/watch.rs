//! `dmcm watch`: a live table of a run in the terminal: who is up, messages and bytes per
//! stream and per second, and each actor's last metrics.

use super::output::print;
use super::zenoh_flags::ZenohFlags;
use anyhow::Result;
use clap::Args;
use dmcm_common::bus::{Bus, Qos, ZenohBus};
use dmcm_common::codec;
use dmcm_common::schema::{Message, Metrics};
use dmcm_common::topics::{self, Plane};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct WatchArgs {
    #[arg(long)]
    run: String,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// Seconds between two tables.
    #[arg(long, default_value_t = 2.0)]
    every: f64,
    /// Leave the data plane out: every task is then not sent to this watcher too.
    #[arg(long)]
    no_data: bool,
    /// This watcher's name in `dmcm who`.
    #[arg(long, default_value = "watch")]
    name: String,
    #[command(flatten)]
    zenoh: ZenohFlags,
    /// Print one JSON object at the end instead of tables.
    #[arg(long)]
    json: bool,
}

/// One stream's traffic since the watcher started.
#[derive(Clone, Debug, Default, Serialize)]
pub struct StreamTraffic {
    pub messages: u64,
    pub bytes: u64,
    pub per_s: f64,
    pub mb_per_s: f64,
}

/// An actor's newest metrics.
#[derive(Clone, Debug, Serialize)]
pub struct LastMetrics {
    pub step: u64,
    pub values: BTreeMap<String, f64>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RunView {
    pub run: String,
    pub seconds: f64,
    /// `kind/id` of every actor whose liveliness token is up.
    pub up: Vec<String>,
    /// By `plane/kind/id/stream`.
    pub streams: BTreeMap<String, StreamTraffic>,
    /// By actor id.
    pub metrics: BTreeMap<String, LastMetrics>,
    /// Messages that did not decode.
    pub undecodable: u64,
}

impl RunView {
    fn table(&self) -> String {
        let mut s = format!(
            "run {} · {:.0} s · up ({}): {}\n{:<60} {:>9} {:>9} {:>9}\n",
            self.run,
            self.seconds,
            self.up.len(),
            self.up.join(" "),
            "stream",
            "messages",
            "per s",
            "MB/s"
        );
        for (name, t) in &self.streams {
            s += &format!("{name:<60} {:>9} {:>9.1} {:>9.2}\n", t.messages, t.per_s, t.mb_per_s);
        }
        for (actor, m) in &self.metrics {
            let values: Vec<String> = m.values.iter().map(|(k, v)| format!("{k}={v:.4}")).collect();
            s += &format!("{actor} step {}: {}\n", m.step, values.join(" "));
        }
        if self.undecodable > 0 {
            s += &format!("{} undecodable messages\n", self.undecodable);
        }
        s
    }

    /// Counts one message and keeps it if it is metrics.
    pub fn observe(&mut self, key: &str, payload: &[u8]) {
        let Some(topic) = topics::parse(key) else { return };
        let name = format!("{}/{}/{}/{}", topic.plane.as_str(), topic.actor, topic.id, topic.stream);
        let t = self.streams.entry(name).or_default();
        t.messages += 1;
        t.bytes += payload.len() as u64;
        if topic.plane != Plane::Metrics {
            return;
        }
        match codec::open(payload) {
            Ok(env) if env.schema == Metrics::SCHEMA => {
                if let Ok(m) = env.decode::<Metrics>() {
                    self.metrics.insert(topic.id, LastMetrics { step: m.step, values: m.values });
                }
            }
            Ok(_) => {}
            Err(_) => self.undecodable += 1,
        }
    }

    fn rates(&mut self, seconds: f64) {
        self.seconds = seconds;
        for t in self.streams.values_mut() {
            t.per_s = t.messages as f64 / seconds.max(1e-9);
            t.mb_per_s = t.bytes as f64 / 1e6 / seconds.max(1e-9);
        }
    }
}

pub async fn watch(a: WatchArgs) -> Result<()> {
    let bus = ZenohBus::open(&a.zenoh.args()?).await?;
    let mut subs = Vec::new();
    for plane in [Plane::Control, Plane::Metrics, Plane::Model, Plane::Data] {
        if plane == Plane::Data && a.no_data {
            continue;
        }
        let key = topics::Pattern::run(&a.run).plane(plane).key_expr();
        subs.push(bus.subscribe(&key, Qos::Reliable { depth: 1024 }).await?);
    }
    // Up once subscribed: whoever waits for this token misses nothing after it.
    let own = topics::alive_key(&a.run, "watch", &a.name);
    let _alive = bus.declare_alive(&own).await?;
    let (tx, mut rx) = tokio::sync::mpsc::channel(1024);
    for mut sub in subs {
        let tx = tx.clone();
        tokio::spawn(async move {
            while let Some(msg) = sub.recv().await {
                if tx.send(msg).await.is_err() {
                    break;
                }
            }
        });
    }
    drop(tx);
    let started = Instant::now();
    let deadline = a.seconds.map(|s| started + Duration::from_secs_f64(s));
    let mut next_table = started + Duration::from_secs_f64(a.every);
    let mut view = RunView { run: a.run.clone(), ..RunView::default() };
    let prefix = format!("dmcm/{}/alive/", a.run);
    // One listener for the whole loop: a Ctrl-C (SIGINT) that arrives while a message is
    // being handled is kept for the next turn instead of being missed.
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    loop {
        let until = deadline.map_or(next_table, |d| d.min(next_table));
        tokio::select! {
            _ = &mut ctrl_c => break,
            msg = rx.recv() => match msg {
                Some(msg) => view.observe(&msg.key, &msg.payload),
                None => break,
            },
            _ = tokio::time::sleep_until(until.into()) => {
                if deadline.is_some_and(|d| Instant::now() >= d) {
                    break;
                }
                next_table += Duration::from_secs_f64(a.every);
                if !a.json {
                    refresh(&bus, &mut view, &own, &prefix, started).await?;
                    eprintln!("{}", view.table());
                }
            }
        }
    }
    refresh(&bus, &mut view, &own, &prefix, started).await?;
    bus.close().await?;
    print(a.json, &view, || view.table())
}

async fn refresh(bus: &ZenohBus, view: &mut RunView, own: &str, prefix: &str, started: Instant) -> Result<()> {
    let up = bus.alive(&topics::alive_pattern(&view.run)).await?;
    view.up = up.iter().filter(|k| k.as_str() != own).map(|k| k.trim_start_matches(prefix).to_string()).collect();
    view.rates(started.elapsed().as_secs_f64());
    Ok(())
}
