//! The runtime loop and its supervisor.
//!
//! The supervisor owns everything that must outlive one incarnation of an actor: the
//! subscriptions (queued messages survive a restart), the publishers and their sequence
//! numbers (a restarted actor never reuses one), the sequence trackers, the last
//! snapshot and the message in hand (redelivered to the next incarnation).

use super::outputs::Outputs;
use super::sequence::{Arrival, SeqTracker};
use super::{Actor, ActorError, Ctx, Flow, Inbound, OutputSpec};
use crate::bus::{Bus, Publisher, Qos, Received, Subscription};
use crate::codec;
use crate::schema::{ActorResult, Control};
use crate::topics::{self, Pattern, Plane, Topic};
use futures::FutureExt;
use std::collections::{BTreeMap, BTreeSet};
use std::panic::AssertUnwindSafe;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tracing::{debug, error, info, warn};

/// A stream of another actor that this one reads.
#[derive(Clone, Debug, PartialEq)]
pub struct InputSpec {
    pub from_kind: String,
    pub from_id: String,
    pub stream: OutputSpec,
}

/// Restart policy.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Supervision {
    /// Restarts allowed before the actor is declared failed.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// First backoff; doubles with every restart, up to 10 s.
    #[serde(default = "default_backoff_ms")]
    pub backoff_ms: u64,
    /// Snapshot the actor's state every this many handled messages; the messages since
    /// the last snapshot are journaled and replayed after a restart.
    #[serde(default = "default_snapshot_every")]
    pub snapshot_every: u64,
}

fn default_max_restarts() -> u32 {
    3
}
fn default_backoff_ms() -> u64 {
    100
}
fn default_snapshot_every() -> u64 {
    64
}

impl Default for Supervision {
    fn default() -> Self {
        Self {
            max_restarts: default_max_restarts(),
            backoff_ms: default_backoff_ms(),
            snapshot_every: default_snapshot_every(),
        }
    }
}

/// Where one actor instance sits in a topology.
#[derive(Clone, Debug)]
pub struct Wiring {
    pub run: String,
    pub id: String,
    pub inputs: Vec<InputSpec>,
    /// Ids of the actors that read this one's outputs: it waits for their results
    /// (or for them to vanish) before it exits, so nothing it sent is left in flight.
    pub downstream: Vec<String>,
    /// Liveliness keys of every actor of the topology: nobody starts until all are up
    /// (so every subscription exists before the first message that matters).
    pub peers: Vec<String>,
    pub supervision: Supervision,
    pub start_timeout: Duration,
}

/// A data message tagged with the input it came through.
struct Tagged {
    input: usize,
    msg: Received,
}

/// Forwards a subscription into one channel (all inputs merge into one queue).
fn forward(mut sub: Subscription, input: usize, tx: mpsc::Sender<Tagged>) {
    tokio::spawn(async move {
        while let Some(msg) = sub.recv().await {
            if tx.send(Tagged { input, msg }).await.is_err() {
                break;
            }
        }
    });
}

/// What the supervisor keeps across incarnations.
struct Carried {
    trackers: Vec<SeqTracker>,
    received: u64,
    rejected: u64,
    /// Upstream id -> its end-of-stream announcement (last seq per stream).
    eos: BTreeMap<String, BTreeMap<String, u64>>,
    /// Downstream ids whose result has arrived.
    results_from: BTreeSet<String>,
    stopped: Option<String>,
    producing: bool,
    /// Every input has ended while the actor was still producing (it was told).
    inputs_ended: bool,
    snapshot: Option<serde_json::Value>,
    /// Whether the actor snapshots at all (known after its first handled message).
    snapshots: Option<bool>,
    /// Messages handled since the last snapshot, replayed after a restart.
    journal: Vec<Tagged>,
    in_hand: Option<Tagged>,
}

/// How one incarnation ended.
enum Ended {
    Finished(serde_json::Value),
    Failed(String),
}

/// Runs one actor under supervision until it finishes or exhausts its restarts; returns
/// its result (also published on its control `result` stream).
pub async fn run_supervised<A: Actor>(
    cfg: A::Config,
    wiring: Wiring,
    bus: &dyn Bus,
) -> Result<ActorResult, ActorError> {
    let out = Outputs::declare(bus, &wiring.run, A::KIND, &wiring.id, &A::outputs(&cfg)).await?;
    let control_pub = |stream: &str| Topic::new(&wiring.run, Plane::Control, A::KIND, &wiring.id, stream, 1);
    let eos_key = control_pub("eos").map_err(|e| ActorError::Config(e.to_string()))?.key();
    let result_key = control_pub("result").map_err(|e| ActorError::Config(e.to_string()))?.key();
    let eos_pub = bus.publisher(&eos_key, Qos::CONTROL).await?;
    let result_pub = bus.publisher(&result_key, Qos::CONTROL).await?;

    // Subscribe before announcing liveliness, so peers that see us up can send.
    let (data_tx, mut data_rx) = mpsc::channel::<Tagged>(4);
    for (i, input) in wiring.inputs.iter().enumerate() {
        let pattern = Pattern::run(&wiring.run)
            .plane(input.stream.plane)
            .actor(&input.from_kind)
            .id(&input.from_id)
            .stream(&input.stream.stream, input.stream.version);
        forward(bus.subscribe(&pattern.key_expr(), input.stream.qos).await?, i, data_tx.clone());
    }
    drop(data_tx);
    let (ctl_tx, mut ctl_rx) = mpsc::channel::<Tagged>(1024);
    forward(bus.subscribe(&Pattern::run(&wiring.run).plane(Plane::Control).key_expr(), Qos::CONTROL).await?, 0, ctl_tx);
    let _alive = bus.declare_alive(&topics::alive_key(&wiring.run, A::KIND, &wiring.id)).await?;
    wait_for_peers(bus, &wiring).await?;
    info!(actor = %wiring.id, kind = A::KIND, "started");

    let mut carried = Carried {
        trackers: wiring.inputs.iter().map(|_| SeqTracker::default()).collect(),
        received: 0,
        rejected: 0,
        eos: BTreeMap::new(),
        results_from: BTreeSet::new(),
        stopped: None,
        producing: true,
        inputs_ended: false,
        snapshot: None,
        snapshots: None,
        journal: Vec::new(),
        in_hand: None,
    };
    let mut restarts = 0u32;
    let summary = loop {
        let ctx = Ctx { run: wiring.run.clone(), kind: A::KIND, id: wiring.id.clone(), incarnation: restarts };
        let ended = match A::new(&cfg, &ctx) {
            Ok(mut actor) => match restore(&mut actor, &carried) {
                Ok(()) => incarnation(&mut actor, &wiring, &out, &mut carried, &mut data_rx, &mut ctl_rx).await,
                Err(e) => Ended::Failed(e.to_string()),
            },
            Err(e) => Ended::Failed(format!("building: {e}")),
        };
        match ended {
            Ended::Finished(summary) => break summary,
            Ended::Failed(why) if restarts < wiring.supervision.max_restarts => {
                let backoff =
                    Duration::from_millis(wiring.supervision.backoff_ms.saturating_mul(1 << restarts.min(16)))
                        .min(Duration::from_secs(10));
                restarts += 1;
                warn!(actor = %wiring.id, %why, restart = restarts, ?backoff, "actor failed; restarting from its config");
                tokio::time::sleep(backoff).await;
            }
            Ended::Failed(why) => {
                error!(actor = %wiring.id, %why, restarts, "actor failed for good");
                // Downstream actors finish with what arrived instead of waiting forever.
                announce_end(&eos_pub, &out, &wiring.id).await?;
                return Err(ActorError::Failed(format!(
                    "{} `{}` failed after {restarts} restarts: {why}",
                    A::KIND,
                    wiring.id
                )));
            }
        }
    };

    let gaps = carried.trackers.iter().map(|t| t.gaps).sum();
    let duplicates = carried.trackers.iter().map(|t| t.duplicates).sum();
    let result = ActorResult {
        actor: wiring.id.clone(),
        kind: A::KIND.to_string(),
        summary_json: summary.to_string(),
        received: carried.received,
        rejected: carried.rejected,
        gaps,
        duplicates,
        restarts,
    };
    result_pub.put(codec::encode(&result, &wiring.id, 0, crate::clock::now_ns())?).await?;
    announce_end(&eos_pub, &out, &wiring.id).await?;
    wait_for_downstream(bus, &wiring, &mut carried, &mut ctl_rx).await;
    info!(actor = %wiring.id, received = result.received, rejected = result.rejected, restarts, "finished");
    Ok(result)
}

/// Publishes this actor's end of stream: the last sequence number of each of its streams.
async fn announce_end(eos_pub: &Publisher, out: &Outputs, id: &str) -> Result<(), ActorError> {
    let eos = Control::EndOfStream { last_seq: out.last_seqs() };
    eos_pub.put(codec::encode(&eos, id, 0, crate::clock::now_ns())?).await?;
    Ok(())
}

fn restore<A: Actor>(actor: &mut A, carried: &Carried) -> Result<(), ActorError> {
    match &carried.snapshot {
        Some(s) => actor.restore(s.clone()),
        None => Ok(()),
    }
}

async fn wait_for_peers(bus: &dyn Bus, wiring: &Wiring) -> Result<(), ActorError> {
    let deadline = Instant::now() + wiring.start_timeout;
    let pattern = topics::alive_pattern(&wiring.run);
    loop {
        let up: BTreeSet<String> = bus.alive(&pattern).await?.into_iter().collect();
        let missing: Vec<&String> = wiring.peers.iter().filter(|p| !up.contains(*p)).collect();
        if missing.is_empty() {
            return Ok(());
        }
        if Instant::now() > deadline {
            return Err(ActorError::Failed(format!(
                "`{}` gave up after {:?} waiting for peers: {missing:?}",
                wiring.id, wiring.start_timeout
            )));
        }
        debug!(actor = %wiring.id, ?missing, "waiting for peers");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// After finishing: wait until each downstream actor reported its result or is gone.
async fn wait_for_downstream(bus: &dyn Bus, wiring: &Wiring, carried: &mut Carried, ctl: &mut mpsc::Receiver<Tagged>) {
    loop {
        let pending: Vec<&String> = wiring.downstream.iter().filter(|d| !carried.results_from.contains(*d)).collect();
        if pending.is_empty() {
            return;
        }
        let up = bus.alive(&topics::alive_pattern(&wiring.run)).await.unwrap_or_default();
        let still_up = pending.iter().any(|d| up.iter().any(|k| k.ends_with(&format!("/{d}"))));
        if !still_up {
            return;
        }
        if let Ok(Some(msg)) = tokio::time::timeout(Duration::from_millis(200), ctl.recv()).await {
            on_control(&msg.msg, wiring, carried);
        }
    }
}

fn on_control(msg: &Received, wiring: &Wiring, carried: &mut Carried) {
    let env = match codec::open(&msg.payload) {
        Ok(env) => env,
        Err(e) => {
            carried.rejected += 1;
            warn!(actor = %wiring.id, key = %msg.key, error = %e, "rejected control message");
            return;
        }
    };
    if env.is::<ActorResult>() {
        carried.results_from.insert(env.sender.clone());
        return;
    }
    match env.decode::<Control>() {
        Ok(Control::Stop { reason }) => {
            info!(actor = %wiring.id, %reason, "stop requested");
            carried.stopped = Some(reason);
        }
        Ok(Control::EndOfStream { last_seq }) => {
            carried.eos.insert(env.sender.clone(), last_seq);
        }
        Err(e) => {
            carried.rejected += 1;
            warn!(actor = %wiring.id, key = %msg.key, error = %e, "rejected control message");
        }
    }
}

/// True once every upstream announced its end and everything it announced has arrived.
fn inputs_done(wiring: &Wiring, carried: &Carried) -> bool {
    wiring.inputs.iter().enumerate().all(|(i, input)| match carried.eos.get(&input.from_id) {
        None => false,
        Some(last) => match last.get(&input.stream.stream) {
            None => true,
            Some(&seq) => input.stream.qos == Qos::Latest || carried.trackers[i].last(&input.from_id) >= Some(seq),
        },
    })
}

/// Runs one incarnation until it finishes or fails.
async fn incarnation<A: Actor>(
    actor: &mut A,
    wiring: &Wiring,
    out: &Outputs,
    carried: &mut Carried,
    data: &mut mpsc::Receiver<Tagged>,
    ctl: &mut mpsc::Receiver<Tagged>,
) -> Ended {
    // After a restart: replay what was handled since the snapshot (its outputs were
    // already sent), then the message that was in hand when the last incarnation failed.
    let journal = std::mem::take(&mut carried.journal);
    out.set_muted(true);
    for msg in journal {
        if let Some(ended) = deliver(actor, wiring, out, carried, msg, true).await {
            out.set_muted(false);
            return ended;
        }
    }
    out.set_muted(false);
    if let Some(msg) = carried.in_hand.take() {
        if let Some(ended) = deliver(actor, wiring, out, carried, msg, true).await {
            return ended;
        }
    }
    if carried.inputs_ended {
        actor.inputs_ended();
    }
    loop {
        // Control before data: drain everything pending.
        while let Ok(msg) = ctl.try_recv() {
            on_control(&msg.msg, wiring, carried);
        }
        if carried.stopped.is_some() {
            break;
        }
        if carried.producing {
            // A producer that also reads inputs (an online learner) gets what arrived
            // between two of its steps, so its upstream is not held back meanwhile.
            while let Ok(msg) = data.try_recv() {
                if let Some(ended) = deliver(actor, wiring, out, carried, msg, false).await {
                    return ended;
                }
            }
            match AssertUnwindSafe(actor.produce(out)).catch_unwind().await {
                Ok(Ok(Flow::More)) => {
                    carried.snapshot = actor.snapshot().or(carried.snapshot.take());
                    continue;
                }
                Ok(Ok(Flow::Done)) => carried.producing = false,
                // Told that nothing more will come and still waiting: it is done.
                Ok(Ok(Flow::Waiting)) if carried.inputs_ended => carried.producing = false,
                Ok(Ok(Flow::Waiting)) => {}
                Ok(Err(e)) => return Ended::Failed(e.to_string()),
                Err(panic) => return Ended::Failed(panic_message(&panic)),
            }
        }
        if inputs_done(wiring, carried) {
            if carried.producing && !carried.inputs_ended {
                carried.inputs_ended = true;
                actor.inputs_ended();
                continue;
            }
            break;
        }
        tokio::select! {
            biased;
            msg = ctl.recv() => match msg {
                Some(msg) => on_control(&msg.msg, wiring, carried),
                None => break,
            },
            msg = data.recv() => match msg {
                Some(msg) => {
                    if let Some(ended) = deliver(actor, wiring, out, carried, msg, false).await {
                        return ended;
                    }
                }
                None => break,
            },
        }
    }
    match AssertUnwindSafe(actor.finish(out)).catch_unwind().await {
        Ok(Ok(summary)) => Ended::Finished(summary),
        Ok(Err(e)) => Ended::Failed(format!("finishing: {e}")),
        Err(panic) => Ended::Failed(panic_message(&panic)),
    }
}

/// Checks sequence and envelope, then hands the message to the actor. `Some` means the
/// incarnation failed (the message stays in hand for the next one).
async fn deliver<A: Actor>(
    actor: &mut A,
    wiring: &Wiring,
    out: &Outputs,
    carried: &mut Carried,
    tagged: Tagged,
    redelivered: bool,
) -> Option<Ended> {
    let env = match codec::open(&tagged.msg.payload) {
        Ok(env) => env,
        Err(e) => {
            carried.rejected += 1;
            warn!(actor = %wiring.id, key = %tagged.msg.key, error = %e, "rejected message");
            return None;
        }
    };
    // A redelivered message was already counted.
    if !redelivered {
        carried.received += 1;
        let latest = wiring.inputs[tagged.input].stream.qos == Qos::Latest;
        match carried.trackers[tagged.input].observe(&env.sender, env.seq) {
            Arrival::Duplicate => return None,
            Arrival::AfterGap { missing } if !latest => {
                warn!(actor = %wiring.id, sender = %env.sender, missing, "gap in sequence")
            }
            _ => {}
        }
    }
    let inbound = Inbound { input: tagged.input, key: &tagged.msg.key, envelope: env };
    let outcome = AssertUnwindSafe(actor.handle(inbound, out)).catch_unwind().await;
    match outcome {
        Ok(Ok(())) => {
            keep(actor, wiring, carried, tagged);
            None
        }
        Ok(Err(ActorError::Rejected(e))) => {
            carried.rejected += 1;
            warn!(actor = %wiring.id, key = %tagged.msg.key, error = %e, "rejected message");
            None
        }
        Ok(Err(e)) => {
            carried.in_hand = Some(tagged);
            Some(Ended::Failed(e.to_string()))
        }
        Err(panic) => {
            carried.in_hand = Some(tagged);
            Some(Ended::Failed(panic_message(&panic)))
        }
    }
}

/// After a handled message: snapshot every `snapshot_every` messages, journal the rest.
fn keep<A: Actor>(actor: &A, wiring: &Wiring, carried: &mut Carried, tagged: Tagged) {
    let due = carried.journal.len() as u64 + 1 >= wiring.supervision.snapshot_every;
    if carried.snapshots.is_none() || due {
        let snapshot = actor.snapshot();
        carried.snapshots = Some(snapshot.is_some());
        if snapshot.is_some() {
            carried.snapshot = snapshot;
            carried.journal.clear();
            return;
        }
    }
    if carried.snapshots == Some(true) {
        carried.journal.push(tagged);
    }
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    let text = panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    format!("panicked: {text}")
}
