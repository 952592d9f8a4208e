//! `dmcm record`, `dmcm replay` and `dmcm inspect`: MCAP recordings of live streams.

use super::output::{print, spinner};
use super::zenoh_flags::ZenohFlags;
use anyhow::{bail, Context, Result};
use clap::Args;
use dmcm_common::actor::{Arrival, SeqTracker};
use dmcm_common::bus::{self, Bus, Pace, Recorder, ZenohBus};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct RecordArgs {
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = "dmcm/**")]
    key: String,
    /// Stop after this many messages (a resumed file's own included).
    #[arg(long)]
    max_messages: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    seconds: Option<f64>,
    /// This recorder's name in `dmcm who` (its liveliness token, declared once subscribed,
    /// under the run its --key names).
    #[arg(long, default_value = "record")]
    name: String,
    /// Keep messages a restarted publisher sends again (by default a message whose
    /// sequence number its sender already used on that key is dropped and counted).
    #[arg(long)]
    keep_duplicates: bool,
    /// Continue the recording at --out (a recorder killed mid-run and started again): its
    /// messages go first into a new file, then what arrives, each message once, with the
    /// history the publishers' caches still hold filling the time it was down. The new
    /// file replaces the old one when it is finished; until then the old one stays as it
    /// was. Without a file at --out, a new recording.
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    zenoh: ZenohFlags,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct ReplayArgs {
    file: PathBuf,
    /// As fast as possible instead of at the recorded pace.
    #[arg(long)]
    fast: bool,
    /// Speed factor at the recorded pace.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    #[command(flatten)]
    zenoh: ZenohFlags,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct InspectArgs {
    file: PathBuf,
    #[arg(long)]
    json: bool,
}

/// Where a resumed recording is written until it is finished.
fn resuming_path(out: &std::path::Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".resuming");
    out.with_file_name(name)
}

/// What a resumed recording took over from the file it continues.
#[derive(Default)]
struct Resumed {
    messages: u64,
    /// Where the old file stopped inside a record (a kill), if it did.
    truncated: Option<String>,
}

/// Copies the recording at `from` into `tap` with its times, and marks its messages as
/// seen, so that the caches' history repeats none of them.
fn take_over(from: &std::path::Path, tap: &bus::Tap, dedup: &mut Dedup) -> Result<Resumed> {
    let mut r = Resumed::default();
    let mut writer_stopped = false;
    r.truncated = bus::read_messages(from, |key, log_time, payload| {
        dedup.seen_before(key, payload);
        writer_stopped = !tap.record_at(key, payload, log_time);
        r.messages += 1;
        !writer_stopped
    })
    .with_context(|| format!("reading {} to resume it", from.display()))?;
    if writer_stopped {
        bail!(
            "copying {} into the resumed recording stopped (a full disk?); the old file is untouched",
            from.display()
        );
    }
    Ok(r)
}

pub async fn record(a: RecordArgs) -> Result<()> {
    let resuming = a.resume && a.out.exists();
    if a.out.exists() && !a.resume {
        bail!(
            "{} exists: a recording is never overwritten (choose another --out, or --resume to continue it)",
            a.out.display()
        );
    }
    let write_to = if resuming { resuming_path(&a.out) } else { a.out.clone() };
    if resuming && write_to.exists() {
        bail!(
            "{} exists: an earlier --resume of {} did not finish. {} is as it was before that resume; \
             remove {} to resume from it again",
            write_to.display(),
            a.out.display(),
            a.out.display(),
            write_to.display()
        );
    }
    let bus = ZenohBus::open(&a.zenoh.args()?).await?;
    let recorder = Recorder::create(&write_to)?;
    let tap = recorder.tap();
    let mut dedup = Dedup::default();
    let resumed = if resuming { take_over(&a.out, &tap, &mut dedup)? } else { Resumed::default() };
    // History first (what the publishers' caches still hold), then live: a recorder
    // started late, or resumed after a kill, gets what it missed while the caches hold it.
    let mut sub = bus.subscribe_with_history(&a.key, 256).await?;
    // Up once subscribed: whoever waits for this token misses nothing after it.
    let _alive = match run_of(&a.key) {
        Some(run) => Some(bus.declare_alive(&dmcm_common::topics::alive_key(run, "recorder", &a.name)).await?),
        None => None,
    };
    let deadline = a.seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
    let pb = spinner(&format!("recording {} to {}", a.key, a.out.display()));
    let mut n = resumed.messages;
    // One listener for the whole loop: a Ctrl-C (SIGINT) that arrives while a message is
    // being handled is kept for the next turn instead of being missed.
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    loop {
        if a.max_messages.is_some_and(|m| n >= m) {
            break;
        }
        let left = deadline.map(|d| d.saturating_duration_since(Instant::now())).unwrap_or(Duration::from_secs(3600));
        tokio::select! {
            _ = &mut ctrl_c => break,
            msg = tokio::time::timeout(left, sub.recv()) => match msg {
                Ok(Some(msg)) => {
                    if !a.keep_duplicates && dedup.seen_before(&msg.key, &msg.payload) { continue; }
                    // The writer stopped (a write failed): `finish` below says why.
                    if !tap.record(&msg.key, &msg.payload) { break; }
                    n += 1;
                    pb.set_message(format!("{n} messages"));
                }
                Ok(None) => break,
                Err(_) if deadline.is_some() => break,
                Err(_) => {}
            }
        }
    }
    pb.finish_and_clear();
    drop(tap);
    let stats = recorder.finish().with_context(|| {
        format!(
            "recording to {} stopped (a full disk or a file that cannot grow?); the messages written \
             before stay readable: dmcm inspect {}",
            write_to.display(),
            write_to.display()
        )
    })?;
    if resuming {
        std::fs::rename(&write_to, &a.out).with_context(|| {
            format!("replacing {} by its resumed recording {}", a.out.display(), write_to.display())
        })?;
    }
    bus.close().await?;
    let value = serde_json::json!({
        "messages": stats.messages, "bytes": stats.bytes, "channels": stats.channels,
        "json_copies": stats.json_copies, "duplicates_dropped": dedup.dropped(),
        "missed_before_history": dedup.missed_before_first(), "gaps": dedup.gaps(),
        "resumed_messages": resumed.messages, "resumed_truncated": resumed.truncated,
    });
    print(a.json, &value, || {
        let resumed = match (&resumed.truncated, resuming) {
            (_, false) => String::new(),
            (None, true) => format!(" (resumed: {} of them from the earlier file)", resumed.messages),
            (Some(cut), true) => {
                format!(" (resumed: {} of them from the earlier file, which a kill cut {cut})", resumed.messages)
            }
        };
        format!(
            "{}: {} messages{resumed}, {} bytes, {} channels; {} duplicates dropped; {} messages sent before \
             the first one recorded (a late start: older than what the publishers' caches still \
             held), {} missing after it",
            a.out.display(),
            stats.messages,
            stats.bytes,
            stats.channels,
            dedup.dropped(),
            dedup.missed_before_first(),
            dedup.gaps() - dedup.missed_before_first()
        )
    })
}

/// The run a key expression names literally (`dmcm/RUN/...`), if any.
fn run_of(key: &str) -> Option<&str> {
    let run = key.strip_prefix("dmcm/")?.split('/').next()?;
    (!run.is_empty() && !run.contains('*') && !run.contains('$')).then_some(run)
}

/// Drops what a restarted publisher sends again, by the same per-sender sequence
/// tracking every actor's input does (one tracker per key): a sequence number at or below
/// the highest one recorded is a duplicate.
#[derive(Default)]
struct Dedup {
    by_key: std::collections::HashMap<String, SeqTracker>,
}

impl Dedup {
    fn seen_before(&mut self, key: &str, payload: &[u8]) -> bool {
        // Undecodable payloads are recorded as they are: a recording is evidence.
        let Ok(env) = dmcm_common::codec::open(payload) else { return false };
        let tracker = self.by_key.entry(key.to_string()).or_default();
        tracker.observe(&env.sender, env.seq) == Arrival::Duplicate
    }

    fn dropped(&self) -> u64 {
        self.by_key.values().map(|t| t.duplicates).sum()
    }

    fn missed_before_first(&self) -> u64 {
        self.by_key.values().map(|t| t.missed_before_first).sum()
    }

    fn gaps(&self) -> u64 {
        self.by_key.values().map(|t| t.gaps).sum()
    }
}

pub async fn replay(a: ReplayArgs) -> Result<()> {
    let bus = ZenohBus::open(&a.zenoh.args()?).await?;
    let pace = if a.fast { Pace::AsFastAsPossible } else { Pace::Recorded { speed: a.speed } };
    let pb = spinner(&format!("replaying {}", a.file.display()));
    let stats = bus::replay(&a.file, &bus as &dyn Bus, pace).await?;
    pb.finish_and_clear();
    bus.close().await?;
    print(a.json, &stats, || format!("replayed {} messages, {} bytes", stats.messages, stats.bytes))
}

pub fn inspect(a: InspectArgs) -> Result<()> {
    let file = &a.file;
    let inspection = bus::inspect(file).with_context(|| format!("inspecting {}", file.display()))?;
    let channels = &inspection.channels;
    // One task at a time: a recording may be larger than memory.
    let (mut tasks, mut per_factor) = (0usize, bus::FactorCounts::new());
    let read = bus::each_task(file, |_, t| {
        bus::count_factors(&mut per_factor, &t);
        tasks += 1;
        true
    });
    // A file cut short has its tasks counted up to the cut (inspection.truncated says where).
    if inspection.truncated.is_none() {
        read.with_context(|| format!("reading tasks of {}", file.display()))?;
    }
    let value = serde_json::json!({
        "file": file, "channels": channels, "tasks": tasks, "tasks_per_factor": per_factor,
        "truncated": inspection.truncated,
    });
    print(a.json, &value, || {
        let mut s = format!("{:<56} {:<22} {:>9} {:>14} {:>10}\n", "channel", "schema", "messages", "bytes", "seconds");
        for c in channels {
            let secs = (c.last_ns.saturating_sub(c.first_ns)) as f64 / 1e9;
            s += &format!("{:<56} {:<22} {:>9} {:>14} {:>10.3}\n", c.topic, c.schema, c.messages, c.bytes, secs);
        }
        for (factor, values) in &per_factor {
            s += &format!(
                "tasks per {factor}: {} values, {} to {} tasks each\n",
                values.len(),
                values.values().min().unwrap_or(&0),
                values.values().max().unwrap_or(&0)
            );
            // Every value when they fit on a screen (the terrains do; 350 robots do not).
            if values.len() <= 60 {
                for (v, n) in values {
                    s += &format!("  {v:<40} {n}\n");
                }
            }
        }
        if let Some(cut) = &inspection.truncated {
            s += &format!("the file is cut short ({cut}): the counts above are of what comes before\n");
        }
        s
    })
}
