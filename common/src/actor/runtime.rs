//! The runtime loop and its supervisor.
//!
//! The supervisor owns everything that must outlive one incarnation of an actor: the
//! subscriptions (queued messages survive a restart), the publishers and their sequence
//! numbers (a restarted actor never reuses one), the sequence trackers, the last
//! snapshot (msgpack of the actor's `State`), the journal of messages handled since, the
//! log of retained inputs and the message in hand (redelivered to the next incarnation).
//!
//! Snapshots cost time in proportion to the state, so they are amortised: one is taken
//! only once the journal holds at least as many bytes as the last snapshot had (and at
//! least `snapshot_every` messages). A stream of n messages then costs O(n) in snapshots
//! however the state grows, and a restart replays at most about one snapshot's worth.

use super::durable::{Durable, DurableSnapshot};
use super::outputs::Outputs;
use super::retained::RetainedLog;
use super::sequence::{Arrival, SeqTracker};
use super::{Actor, ActorError, Ctx, Flow, Inbound, OutputSpec, Schema};
use crate::bus::{Bus, Publisher, Qos, Received, Subscription};
use crate::codec;
use crate::schema::{ActorResult, Control, SnapshotStats};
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
    /// Messages of this input go to the retained log (see `InputPort::retained`).
    pub retained: bool,
}

/// Failures to inject into an actor's first incarnation: set by tests on the wiring,
/// never by a topology file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaultPlan {
    /// Panic when handed the n-th data message (0-based, over all inputs).
    pub fail_at_message: Option<u64>,
    /// Panic at the n-th `produce` step (0-based), before running it.
    pub fail_at_produce: Option<u64>,
    /// For a learner (it reads this from `Ctx::faults`): the targets of this training
    /// step's tasks become NaN, for its non-finite-loss path.
    pub nan_targets_at_step: Option<u64>,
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
    /// At least this many handled messages between two snapshots (and at least as many
    /// journal bytes as the last snapshot took); the messages since the last snapshot
    /// are journaled and replayed after a restart.
    #[serde(default = "default_snapshot_every")]
    pub snapshot_every: u64,
    /// Keep the state a restart needs (snapshot, retained inputs, ends of stream) in this
    /// folder, so that a process killed outright and started again resumes from it.
    #[serde(default)]
    pub state_dir: Option<std::path::PathBuf>,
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
            state_dir: None,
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
    pub faults: FaultPlan,
}

impl Wiring {
    /// Why this actor cannot keep a state folder, if it has one and cannot: only retained
    /// inputs are kept there, so a message on another reliable input would be lost.
    pub fn state_dir_problem(&self) -> Option<String> {
        self.supervision.state_dir.as_ref()?;
        let input = self.inputs.iter().find(|i| !i.retained && i.stream.qos != Qos::Latest)?;
        Some(format!("state_dir needs every data input retained; `{}.{}` is not", input.from_id, input.stream.stream))
    }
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

/// An actor that ended for good reads no more: closing its queue ends the forwarding
/// tasks, which undeclare their subscriptions. Otherwise a full subscriber would hold
/// zenoh's receiving thread (and the recovery state's lock) while the end-of-stream
/// announcement waits on it.
fn stop_inputs(data: &mut mpsc::Receiver<Tagged>) {
    data.close();
    while data.try_recv().is_ok() {}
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
    /// The actor's input ports, and whether it was told each one ended (`input_ended`).
    ports: Vec<(Schema, bool)>,
    snapshot: Option<Vec<u8>>,
    /// Whether the actor snapshots at all (known after its first handled message).
    snapshots: Option<bool>,
    /// Messages handled since the last snapshot, replayed after a restart, and their bytes.
    journal: Vec<Tagged>,
    journal_bytes: usize,
    /// Every message handled on a retained input.
    retained: RetainedLog,
    in_hand: Option<Tagged>,
    /// Data messages handed to the actor and `produce` steps begun (for the fault plan).
    delivered: u64,
    produced: u64,
    incarnation: u32,
    stats: SnapshotStats,
    /// Where the state is kept on disk (`state_dir`), if anywhere.
    durable: Option<Durable>,
}

/// How one incarnation ended.
enum Ended {
    Finished(serde_json::Value),
    Failed(String),
    /// An `ActorError::Config`: the actor would be rebuilt from the same config and fail
    /// the same way (and a restart can leave it waiting for a message that is not sent
    /// again), so the run fails at once, naming the problem.
    Misconfigured(String),
    /// Messages of a reliable input never arrived (a link or router dropped them):
    /// restarting cannot bring them back, so the run fails at once.
    Lost(String),
}

/// How an actor's error ends its incarnation: a config error for good, anything else
/// with a restart.
fn ended_by(e: ActorError, during: &str) -> Ended {
    match e {
        ActorError::Config(why) => Ended::Misconfigured(format!("{during}{why}")),
        other => Ended::Failed(format!("{during}{other}")),
    }
}

/// After every upstream has announced its end, how long to wait for what it announced
/// before calling the rest lost: longer than a recovering subscriber keeps asking the
/// caches (`Recovery::patience`), which holds later messages back meanwhile.
const TAIL_WAIT: Duration = Duration::from_secs(30);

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
            .stream(&input.stream.stream, input.stream.schema.version);
        forward(bus.subscribe(&pattern.key_expr(), input.stream.qos).await?, i, data_tx.clone());
    }
    drop(data_tx);
    let (ctl_tx, mut ctl_rx) = mpsc::channel::<Tagged>(1024);
    forward(bus.subscribe(&Pattern::run(&wiring.run).plane(Plane::Control).key_expr(), Qos::CONTROL).await?, 0, ctl_tx);
    let mut carried = Carried {
        trackers: wiring.inputs.iter().map(|_| SeqTracker::default()).collect(),
        received: 0,
        rejected: 0,
        eos: BTreeMap::new(),
        results_from: BTreeSet::new(),
        stopped: None,
        producing: true,
        inputs_ended: false,
        ports: A::inputs(&cfg).into_iter().map(|p| (p.schema, false)).collect(),
        snapshot: None,
        snapshots: None,
        journal: Vec::new(),
        journal_bytes: 0,
        retained: RetainedLog::new(),
        in_hand: None,
        delivered: 0,
        produced: 0,
        incarnation: 0,
        stats: SnapshotStats::default(),
        durable: None,
    };
    let resumed = match &wiring.supervision.state_dir {
        Some(dir) => resume_from_disk(dir, &wiring, &out, &mut carried)?,
        None => false,
    };
    let _alive = bus.declare_alive(&topics::alive_key(&wiring.run, A::KIND, &wiring.id)).await?;
    // A resumed actor whose inputs had all ended before it was killed needs nobody.
    if !(resumed && inputs_done(&wiring, &carried)) {
        wait_for_peers(bus, &wiring).await?;
    }
    info!(actor = %wiring.id, kind = A::KIND, resumed, "started");
    let mut restarts = 0u32;
    let summary = loop {
        let ctx = Ctx {
            run: wiring.run.clone(),
            kind: A::KIND,
            id: wiring.id.clone(),
            incarnation: restarts,
            faults: wiring.faults.clone(),
        };
        carried.incarnation = restarts;
        let ended = match A::new(&cfg, &ctx) {
            Ok(mut actor) => match restore(&mut actor, &mut carried) {
                Ok(()) => incarnation(&mut actor, &wiring, &out, &mut carried, &mut data_rx, &mut ctl_rx).await,
                Err(e) => Ended::Failed(e.to_string()),
            },
            Err(e) => ended_by(e, "building: "),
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
            Ended::Misconfigured(why) => {
                error!(actor = %wiring.id, %why, restarts, "actor misconfigured; not restarted");
                stop_inputs(&mut data_rx);
                announce_end(&eos_pub, &out, &wiring.id).await?;
                return Err(ActorError::Config(format!(
                    "{} `{}`: {why} (a config error: not restarted, it would fail again)",
                    A::KIND,
                    wiring.id
                )));
            }
            Ended::Lost(why) => {
                error!(actor = %wiring.id, %why, "messages lost in transport");
                stop_inputs(&mut data_rx);
                announce_end(&eos_pub, &out, &wiring.id).await?;
                return Err(ActorError::Failed(format!(
                    "{} `{}`: {why}; the fault (a restarted router or a broken link) outlasted \
                     what the publishers' recovery caches hold, or recovery is off: rerun, with a \
                     larger --recovery-cache-messages / --recovery-cache-mb if the fault was short",
                    A::KIND,
                    wiring.id
                )));
            }
            Ended::Failed(why) => {
                error!(actor = %wiring.id, %why, restarts, "actor failed for good");
                stop_inputs(&mut data_rx);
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
        summary,
        received: carried.received,
        rejected: carried.rejected,
        gaps,
        duplicates,
        restarts,
        snapshots: SnapshotStats {
            retained_messages: carried.retained.entries,
            retained_bytes: carried.retained.bytes,
            ..carried.stats.clone()
        },
    };
    result_pub.put(codec::encode(&result, &wiring.id, 0, crate::clock::now_ns())?).await?;
    announce_end(&eos_pub, &out, &wiring.id).await?;
    wait_for_downstream(bus, &wiring, &mut carried, &mut ctl_rx).await;
    info!(
        actor = %wiring.id, received = result.received, rejected = result.rejected, restarts,
        snapshots = ?result.snapshots, "finished"
    );
    Ok(result)
}

/// Publishes this actor's end of stream: the last sequence number of each of its streams.
async fn announce_end(eos_pub: &Publisher, out: &Outputs, id: &str) -> Result<(), ActorError> {
    let eos = Control::EndOfStream { last_seq: out.last_seqs() };
    eos_pub.put(codec::encode(&eos, id, 0, crate::clock::now_ns())?).await?;
    Ok(())
}

fn restore<A: Actor>(actor: &mut A, carried: &mut Carried) -> Result<(), ActorError> {
    if let Some(bytes) = &carried.snapshot {
        let state = rmp_serde::from_slice(bytes).map_err(|e| ActorError::Failed(format!("bad snapshot: {e}")))?;
        actor.restore(state)?;
    }
    Ok(())
}

/// Opens the state folder: what an earlier process of this actor left there becomes this
/// one's restart state (snapshot, retained inputs, sequence numbers, ends of stream).
/// Returns whether there was any.
fn resume_from_disk(
    dir: &std::path::Path,
    wiring: &Wiring,
    out: &Outputs,
    carried: &mut Carried,
) -> Result<bool, ActorError> {
    if let Some(problem) = wiring.state_dir_problem() {
        return Err(ActorError::Config(format!("`{}`: {problem}", wiring.id)));
    }
    let durable = Durable::new(dir)?;
    // The sequence numbers and counts of what was received come back in the same pass
    // that checks the log; the entries themselves are replayed into the actor later.
    let (trackers, received) = (&mut carried.trackers, &mut carried.received);
    let (log, found) = durable.open(|e| {
        if let Ok(env) = codec::open(&e.msg.payload) {
            if let Some(tracker) = trackers.get_mut(e.input) {
                tracker.observe(&env.sender, env.seq);
            }
        }
        *received += 1;
    })?;
    carried.retained = log;
    carried.durable = Some(durable);
    let Some(resumed) = found else { return Ok(false) };
    carried.snapshot = resumed.snapshot.actor;
    carried.eos = resumed.eos;
    out.resume_seqs(&resumed.snapshot.out_seqs);
    info!(actor = %wiring.id, dir = %dir.display(), retained = carried.retained.entries, snapshot = carried.snapshot.is_some(), "resuming from its state folder");
    Ok(true)
}

/// Takes a snapshot if the actor keeps one; the journal then starts afresh. Returns
/// whether the actor snapshots at all.
fn take_snapshot<A: Actor>(actor: &mut A, out: &Outputs, carried: &mut Carried) -> Result<bool, ActorError> {
    let started = Instant::now();
    let Some(state) = actor.snapshot() else { return Ok(false) };
    let bytes = rmp_serde::to_vec_named(&state).map_err(|e| ActorError::Failed(format!("encoding snapshot: {e}")))?;
    if let Some(durable) = &carried.durable {
        durable.save_snapshot(&DurableSnapshot { actor: Some(bytes.clone()), out_seqs: out.last_seqs() })?;
    }
    let (size, ms) = (bytes.len() as u64, started.elapsed().as_secs_f64() * 1e3);
    carried.snapshot = Some(bytes);
    carried.journal.clear();
    carried.journal_bytes = 0;
    let stats = &mut carried.stats;
    stats.taken += 1;
    stats.last_bytes = size;
    stats.total_ms += ms;
    if size >= stats.largest_bytes {
        (stats.largest_bytes, stats.largest_ms) = (size, ms);
    }
    Ok(true)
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
            if let Some(durable) = &carried.durable {
                if let Err(e) = durable.save_eos(&carried.eos) {
                    warn!(actor = %wiring.id, error = %e, "could not keep the end of stream on disk");
                }
            }
        }
        Err(e) => {
            carried.rejected += 1;
            warn!(actor = %wiring.id, key = %msg.key, error = %e, "rejected control message");
        }
    }
}

/// Whether every upstream has announced its end.
fn all_announced(wiring: &Wiring, carried: &Carried) -> bool {
    wiring.inputs.iter().all(|input| carried.eos.contains_key(&input.from_id))
}

/// An input's shortfall, if its upstream announced a last message on a reliable stream
/// that has not arrived: that seq, and the last one that has.
fn shortfall(input: &InputSpec, tracker: &SeqTracker, carried: &Carried) -> Option<(u64, Option<u64>)> {
    let seq = *carried.eos.get(&input.from_id)?.get(&input.stream.stream)?;
    let have = tracker.last(&input.from_id);
    (input.stream.qos != Qos::Latest && have < Some(seq)).then_some((seq, have))
}

/// True once the input's upstream announced its end and everything it announced arrived.
fn input_done(input: &InputSpec, tracker: &SeqTracker, carried: &Carried) -> bool {
    carried.eos.contains_key(&input.from_id) && shortfall(input, tracker, carried).is_none()
}

/// True once every input is done.
fn inputs_done(wiring: &Wiring, carried: &Carried) -> bool {
    wiring.inputs.iter().zip(&carried.trackers).all(|(input, t)| input_done(input, t, carried))
}

/// Tells the actor of each input port whose inputs have all ended since it last heard;
/// whether it told of any.
fn tell_ended_ports<A: Actor>(actor: &mut A, wiring: &Wiring, carried: &mut Carried) -> bool {
    let mut told_any = false;
    for i in 0..carried.ports.len() {
        let (schema, told) = carried.ports[i];
        if told {
            continue;
        }
        let ended = wiring
            .inputs
            .iter()
            .zip(&carried.trackers)
            .filter(|(input, _)| input.stream.schema == schema)
            .all(|(input, t)| input_done(input, t, carried));
        if ended {
            carried.ports[i].1 = true;
            actor.input_ended(schema);
            told_any = true;
        }
    }
    told_any
}

/// Once every upstream has announced its end: the first input whose announced last
/// message has not arrived, said as an error.
fn tail_lost(wiring: &Wiring, carried: &Carried) -> Option<String> {
    if !all_announced(wiring, carried) {
        return None;
    }
    wiring.inputs.iter().zip(&carried.trackers).find_map(|(input, t)| {
        let (seq, have) = shortfall(input, t, carried)?;
        let have = have.map(|h| h.to_string()).unwrap_or_else(|| "none".into());
        Some(format!(
            "`{}` announced its last message on `{}` as seq {seq}, but only up to {have} arrived in {} s",
            input.from_id,
            input.stream.stream,
            TAIL_WAIT.as_secs()
        ))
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
    // After a restart: replay the retained inputs and what was handled since the snapshot
    // (their outputs were already sent), then the message that was in hand when the last
    // incarnation failed.
    let retained = match carried.retained.replay() {
        Ok(entries) => entries,
        Err(e) => return Ended::Failed(format!("reading the retained log: {e}")),
    };
    let journal = std::mem::take(&mut carried.journal);
    carried.journal_bytes = 0;
    out.set_muted(true);
    let replay = retained.into_iter().map(|e| (Tagged { input: e.input, msg: e.msg }, Replay::Retained));
    for (msg, how) in replay.chain(journal.into_iter().map(|m| (m, Replay::Again))) {
        if let Some(ended) = deliver(actor, wiring, out, carried, msg, how).await {
            out.set_muted(false);
            return ended;
        }
    }
    out.set_muted(false);
    if let Some(msg) = carried.in_hand.take() {
        if let Some(ended) = deliver(actor, wiring, out, carried, msg, Replay::Again).await {
            return ended;
        }
    }
    // A new incarnation hears again of the ports that had ended.
    for (schema, told) in &carried.ports {
        if *told {
            actor.input_ended(*schema);
        }
    }
    if carried.inputs_ended {
        actor.inputs_ended();
    }
    let mut last_data = Instant::now();
    // One timer for the loop, not one per message: it checks for a lost tail once a second.
    let mut tail_check = tokio::time::interval(Duration::from_secs(1));
    tail_check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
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
                if let Some(ended) = deliver(actor, wiring, out, carried, msg, Replay::No).await {
                    return ended;
                }
            }
            let step = carried.produced;
            carried.produced += 1;
            let inject = carried.incarnation == 0 && wiring.faults.fail_at_produce == Some(step);
            let produced = AssertUnwindSafe(async {
                if inject {
                    panic!("injected fault at produce step {step}");
                }
                actor.produce(out).await
            });
            match produced.catch_unwind().await {
                Ok(Ok(Flow::More)) => {
                    if actor.snapshot_due() {
                        if let Err(e) = take_snapshot(actor, out, carried) {
                            return Ended::Failed(e.to_string());
                        }
                    }
                    continue;
                }
                Ok(Ok(Flow::Done)) => carried.producing = false,
                Ok(Ok(Flow::Finish)) => {
                    carried.producing = false;
                    break;
                }
                // Told that nothing more will come and still waiting: it is done.
                Ok(Ok(Flow::Waiting)) if carried.inputs_ended => carried.producing = false,
                Ok(Ok(Flow::Waiting)) => {}
                Ok(Err(e)) => return ended_by(e, ""),
                Err(panic) => return Ended::Failed(panic_message(&panic)),
            }
        }
        if tell_ended_ports(actor, wiring, carried) && carried.producing {
            // It may go on now: let it produce before waiting for messages.
            continue;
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
                    last_data = Instant::now();
                    if let Some(ended) = deliver(actor, wiring, out, carried, msg, Replay::No).await {
                        return ended;
                    }
                }
                None => break,
            },
            _ = tail_check.tick() => {
                if let Some(short) = tail_lost(wiring, carried) {
                    if last_data.elapsed() > TAIL_WAIT {
                        return Ended::Lost(short);
                    }
                }
            }
        }
    }
    match AssertUnwindSafe(actor.finish(out)).catch_unwind().await {
        Ok(Ok(summary)) => Ended::Finished(summary),
        Ok(Err(e)) => ended_by(e, "finishing: "),
        Err(panic) => Ended::Failed(panic_message(&panic)),
    }
}

/// Whether a message is handed over for the first time or again after a restart.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Replay {
    No,
    /// From the retained log: it is in the log already.
    Retained,
    /// From the journal, or the message in hand: counted already.
    Again,
}

/// Checks sequence and envelope, then hands the message to the actor. `Some` means the
/// incarnation failed (the message stays in hand for the next one).
async fn deliver<A: Actor>(
    actor: &mut A,
    wiring: &Wiring,
    out: &Outputs,
    carried: &mut Carried,
    tagged: Tagged,
    replay: Replay,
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
    let mut inject = None;
    if replay == Replay::No {
        carried.received += 1;
        let latest = wiring.inputs[tagged.input].stream.qos == Qos::Latest;
        match carried.trackers[tagged.input].observe(&env.sender, env.seq) {
            Arrival::Duplicate => return None,
            Arrival::AfterGap { missing } if !latest => {
                let stream = &wiring.inputs[tagged.input].stream.stream;
                return Some(Ended::Lost(format!(
                    "{missing} messages of `{}` on `{stream}` were lost before seq {} arrived \
                     (a recovery cache of at least {missing} messages would have covered it)",
                    env.sender, env.seq
                )));
            }
            _ => {}
        }
        let n = carried.delivered;
        carried.delivered += 1;
        if carried.incarnation == 0 && wiring.faults.fail_at_message == Some(n) {
            inject = Some(n);
        }
    }
    let inbound = Inbound { input: tagged.input, key: &tagged.msg.key, envelope: env };
    let outcome = AssertUnwindSafe(async {
        if let Some(n) = inject {
            panic!("injected fault at message {n}");
        }
        actor.handle(inbound, out).await
    })
    .catch_unwind()
    .await;
    match outcome {
        Ok(Ok(())) => match keep(actor, wiring, out, carried, tagged, replay) {
            Ok(()) => None,
            Err(e) => Some(Ended::Failed(e.to_string())),
        },
        Ok(Err(ActorError::Rejected(e))) => {
            carried.rejected += 1;
            warn!(actor = %wiring.id, key = %tagged.msg.key, error = %e, "rejected message");
            None
        }
        Ok(Err(e)) => {
            carried.in_hand = Some(tagged);
            Some(ended_by(e, ""))
        }
        Err(panic) => {
            carried.in_hand = Some(tagged);
            Some(Ended::Failed(panic_message(&panic)))
        }
    }
}

/// After a handled message: a retained input goes to the log; otherwise snapshot when
/// due (see the module comment), journal the message when not.
fn keep<A: Actor>(
    actor: &mut A,
    wiring: &Wiring,
    out: &Outputs,
    carried: &mut Carried,
    tagged: Tagged,
    replay: Replay,
) -> Result<(), ActorError> {
    if wiring.inputs[tagged.input].retained {
        if replay != Replay::Retained {
            carried
                .retained
                .append(tagged.input, &tagged.msg)
                .map_err(|e| ActorError::Failed(format!("writing the retained log: {e}")))?;
        }
        return Ok(());
    }
    let size = tagged.msg.payload.len();
    let due = carried.journal.len() as u64 + 1 >= wiring.supervision.snapshot_every
        && carried.journal_bytes + size >= carried.snapshot.as_ref().map_or(0, Vec::len);
    if carried.snapshots.is_none() || (due && carried.snapshots == Some(true)) {
        let snapshots = take_snapshot(actor, out, carried)?;
        carried.snapshots = Some(snapshots);
        if snapshots {
            return Ok(());
        }
    }
    if carried.snapshots == Some(true) {
        carried.journal_bytes += size;
        carried.journal.push(tagged);
    }
    Ok(())
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    let text = panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    format!("panicked: {text}")
}
