//! `dmcm bench faults`: the fault matrix of docs/cluster.md as one bench, every party a
//! real `dmcm` process. A load actor (the collector's place) publishes tasks at a
//! collector's pace to a `task_stats` receiver (the learner's place) through a router;
//! beside the receiver run two recorders of the task stream, one with recovery (what a
//! receiver gets) and one without (`--no-recovery`: what zenoh alone delivers). Per case:
//! tasks sent, received, recovered, duplicated and lost, the seconds from the fault's end
//! until every task sent before it had arrived, and whether the receiver's digest (the
//! order-sensitive checksum of `task_stats`) equals the clean run's. The link cases run
//! on separate hosts (network namespaces, `crate::netns`) and need root; elsewhere they
//! are skipped, saying why. Ends with the cost of recovery in throughput (`bench bus`'s
//! path with recovery on against off, side by side).

use crate::bench::{BenchError, Throughput};
use crate::netns::Hosts;
use dmcm_common::codec;
use serde::Serialize;
use std::collections::BTreeSet;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// What goes wrong in a case, a third of the way into the run.
#[derive(Clone, Copy, Debug)]
enum Fault {
    None,
    /// The router SIGKILLed and started again after this long.
    RouterRestart(Duration),
    /// The router down this long with 20-message caches: past what they hold.
    PastTheCache(Duration),
    /// The host's link cut at the switch for this long.
    LinkCut(&'static str, Duration),
    /// What the host sends held to this many Mbit/s for this long.
    Throttle(&'static str, u32, Duration),
    /// The publishing process SIGKILLed and started again (it sends its tasks again).
    PublisherRestart(Duration),
    /// The recovering recorder SIGKILLed and started again with `--resume`.
    RecorderRestart(Duration),
}

impl Fault {
    fn needs_hosts(self) -> bool {
        matches!(self, Fault::LinkCut(..) | Fault::Throttle(..))
    }

    fn describe(self) -> String {
        let s = |d: Duration| d.as_secs_f64();
        match self {
            Fault::None => "none".into(),
            Fault::RouterRestart(d) => format!("router SIGKILLed, restarted {:.1} s later", s(d)),
            Fault::PastTheCache(d) => {
                format!("router SIGKILLed for {:.1} s with 20-message caches (past the bound)", s(d))
            }
            Fault::LinkCut(h, d) => format!("the {h}'s link cut for {:.1} s", s(d)),
            Fault::Throttle(h, m, d) => format!("the {h}'s link throttled to {m} Mbit/s for {:.1} s", s(d)),
            Fault::PublisherRestart(d) => format!("publisher SIGKILLed, restarted {:.1} s later", s(d)),
            Fault::RecorderRestart(d) => format!("recorder SIGKILLed, restarted with --resume {:.1} s later", s(d)),
        }
    }
}

const CASES: [(&str, Fault); 8] = [
    ("clean", Fault::None),
    ("router_restart", Fault::RouterRestart(Duration::from_millis(500))),
    ("collector_link_cut", Fault::LinkCut("collector", Duration::from_secs(5))),
    ("learner_link_cut", Fault::LinkCut("learner", Duration::from_secs(5))),
    ("collector_link_throttled", Fault::Throttle("collector", 10, Duration::from_secs(4))),
    ("publisher_restart", Fault::PublisherRestart(Duration::from_millis(500))),
    ("recorder_restart_resume", Fault::RecorderRestart(Duration::from_secs(1))),
    ("fault_past_the_cache", Fault::PastTheCache(Duration::from_secs(2))),
];

#[derive(Clone, Debug, Serialize)]
pub struct FaultCase {
    pub name: String,
    pub fault: String,
    /// `loopback` (one network namespace) or `hosts` (router, collector and learner in
    /// namespaces of their own).
    pub place: String,
    /// Distinct tasks the publisher sent, and every send (a restarted publisher sends
    /// its tasks again).
    pub sent: u64,
    pub publishes: u64,
    /// Tasks in the receiver's result (each counted once by its sequence number).
    pub received: u64,
    /// Tasks that the plain recorder beside the receiver missed and the recovering one
    /// has (what zenoh alone lost); for the recorder's restart, the tasks sent while it
    /// was down that its resumed file holds.
    pub recovered: u64,
    /// Copies that reached the receiver and were dropped by sequence number.
    pub duplicates_dropped: u64,
    /// Tasks the receiver counted more than once, and tasks it never got.
    pub duplicated: u64,
    pub lost: u64,
    /// From the fault's end until every task sent before it had reached the recovering
    /// recorder.
    pub seconds_to_recover: f64,
    pub digest_matches_clean: bool,
    /// The receiver's error, where it failed.
    pub receiver_error: Option<String>,
    /// What the case must end with: the clean run's tasks, or (past the cache) the
    /// receiver failing with the error that names the bound.
    pub as_expected: bool,
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct FaultsBench {
    pub tasks: u64,
    pub rate_per_s: f64,
    pub cases: Vec<FaultCase>,
    /// Cases not run here, and why.
    pub skipped: Vec<String>,
    /// `bench bus`'s zenoh path with recovery on and with `--no-recovery`, alternating.
    pub throughput_recovery_on: Throughput,
    pub throughput_recovery_off: Throughput,
    /// `throughput_recovery_on / throughput_recovery_off` (MB/s).
    pub recovery_vs_plain: f64,
}

fn err(e: impl std::fmt::Display) -> BenchError {
    BenchError::Sink(e.to_string())
}

/// Where a case's processes run.
enum Place {
    Loopback(u16),
    Hosts(Hosts),
}

impl Place {
    fn endpoint(&self) -> Result<String, BenchError> {
        match self {
            Place::Loopback(port) => Ok(format!("tcp/127.0.0.1:{port}")),
            Place::Hosts(h) => Ok(format!("tcp/{}:7447", h.addr("router").map_err(err)?)),
        }
    }

    fn command(&self, host: &str, exe: &Path) -> Command {
        match self {
            Place::Loopback(_) => Command::new(exe),
            Place::Hosts(h) => h.command(host, exe),
        }
    }

    fn name(&self) -> &'static str {
        match self {
            Place::Loopback(_) => "loopback",
            Place::Hosts(_) => "hosts",
        }
    }
}

/// A child whose stdout and stderr are collected by threads of their own.
struct Proc {
    child: Child,
    out: Option<std::thread::JoinHandle<(String, String)>>,
}

/// A finished process: success, stdout, stderr.
type Finished = (bool, String, String);

impl Proc {
    fn spawn(cmd: &mut Command) -> Result<Proc, BenchError> {
        let mut child = cmd
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| err(format!("spawning {cmd:?}: {e}")))?;
        let (mut so, mut se) = (child.stdout.take(), child.stderr.take());
        let out = std::thread::spawn(move || {
            let (mut a, mut b) = (String::new(), String::new());
            let e = std::thread::spawn(move || {
                if let Some(se) = se.as_mut() {
                    let _ = se.read_to_string(&mut b);
                }
                b
            });
            if let Some(so) = so.as_mut() {
                let _ = so.read_to_string(&mut a);
            }
            (a, e.join().unwrap_or_default())
        });
        Ok(Proc { child, out: Some(out) })
    }

    fn signal(&self, sig: i32) {
        // SAFETY: a signal to our own child (`ip netns exec` execs the program).
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// Waits at most `limit`, then interrupts (SIGINT) and, 10 s later, kills.
    fn finish(mut self, limit: Duration) -> Result<Finished, BenchError> {
        let deadline = Instant::now() + limit;
        let mut interrupted = false;
        let status = loop {
            if let Some(s) = self.child.try_wait().map_err(err)? {
                break s;
            }
            if Instant::now() > deadline && !interrupted {
                self.signal(libc::SIGINT);
                interrupted = true;
            }
            if Instant::now() > deadline + Duration::from_secs(10) {
                self.child.kill().ok();
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let (out, errs) = self.out.take().map(|t| t.join().unwrap_or_default()).unwrap_or_default();
        Ok((status.success(), out, errs))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            self.child.kill().ok();
            self.child.wait().ok();
        }
    }
}

/// Tasks of 50 samples (15.6 KB): the default cache's bound of 4096 messages then covers
/// 13.6 s at 300 a second, a 5 s cut and the reconnection after it (at 500 samples the
/// 256 MB bound binds at 1,720 tasks, 5.7 s, and a cut plus reconnection outlasts it).
fn topology(run: &str, tasks: u64, rate: f64) -> String {
    format!(
        "run = \"{run}\"\nstart_timeout_s = 60\n[[actor]]\nname = \"load\"\n[actor.load_source]\ntasks = {tasks}\n\
         samples = 50\nrate_per_s = {rate}\n[[actor]]\nname = \"stats\"\ninputs = [\"load.task\"]\n[actor.task_stats]\n"
    )
}

/// A recording's tasks: (sender, seq) -> (sent, arrived), in ns.
fn tasks_in(path: &Path) -> Result<std::collections::BTreeMap<(String, u64), (u64, u64)>, BenchError> {
    let mut tasks = std::collections::BTreeMap::new();
    if !path.exists() {
        return Ok(tasks);
    }
    dmcm_common::bus::read_messages(path, |_, log_time, payload| {
        if let Ok(env) = codec::open(payload) {
            tasks.entry((env.sender, env.seq)).or_insert((env.stamp_ns, log_time));
        }
        true
    })
    .map_err(err)?;
    Ok(tasks)
}

fn last_json(text: &str) -> Option<serde_json::Value> {
    serde_json::from_str(text.trim()).ok()
}

/// A failed process's error: from the `Error:` line on (its causes too), on one line.
fn error_of(stderr: &str) -> String {
    let from = stderr.rfind("\nError: ").map_or(0, |i| i + 1);
    stderr[from..].split_whitespace().collect::<Vec<_>>().join(" ")
}

struct Run<'a> {
    exe: &'a Path,
    dir: &'a Path,
    tasks: u64,
    rate: f64,
}

impl Run<'_> {
    fn case(
        &self,
        name: &str,
        fault: Fault,
        place: &Place,
        clean: Option<&serde_json::Value>,
    ) -> Result<(FaultCase, serde_json::Value), BenchError> {
        let started = Instant::now();
        let run = format!("faults-{name}");
        let topo = self.dir.join(format!("{run}.toml"));
        std::fs::write(&topo, topology(&run, self.tasks, self.rate)).map_err(err)?;
        let topo = topo.display().to_string();
        let endpoint = place.endpoint()?;
        let key = format!("dmcm/{run}/data/load_source/load/task/v1");
        let (recovering, plain) = (self.dir.join(format!("{run}.mcap")), self.dir.join(format!("{run}-plain.mcap")));
        let client = ["--mode", "client", "--connect", endpoint.as_str()];
        let router = || Proc::spawn(place.command("router", self.exe).args(["router", "--listen", &endpoint]));
        let mut router_proc = Some(router()?);
        std::thread::sleep(Duration::from_secs(1));
        let recorder = |out: &Path, extra: &[&str]| {
            let out = out.display().to_string();
            let max = self.tasks.to_string();
            let args = ["record", "--out", &out, "--key", &key, "--max-messages", &max, "--json"];
            Proc::spawn(place.command("learner", self.exe).args(args).args(client).args(extra))
        };
        let mut rec = Some(recorder(&recovering, &[])?);
        let plain_rec = recorder(&plain, &["--no-recovery"])?;
        let actor = |name: &str, extra: &[&str]| {
            let host = if name == "load" { "collector" } else { "learner" };
            let args = ["actor", name, "--topology", &topo, "--json"];
            Proc::spawn(place.command(host, self.exe).args(args).args(client).args(extra))
        };
        let stats = actor("stats", &[])?;
        std::thread::sleep(Duration::from_secs(1));
        let small_cache: &[&str] =
            if matches!(fault, Fault::PastTheCache(_)) { &["--recovery-cache-messages", "20"] } else { &[] };
        let mut load = actor("load", small_cache)?;
        // A third of the way in: the fault meets a run in full flow.
        std::thread::sleep(Duration::from_secs_f64(self.tasks as f64 / self.rate / 3.0));
        let hosts = match place {
            Place::Hosts(h) => Some(h),
            Place::Loopback(_) => None,
        };
        let fault_start = dmcm_common::clock::now_ns();
        match fault {
            Fault::None => {}
            Fault::RouterRestart(down) | Fault::PastTheCache(down) => {
                drop(router_proc.take()); // SIGKILL
                std::thread::sleep(down);
                router_proc = Some(router()?);
            }
            Fault::LinkCut(host, down) => {
                let h = hosts.ok_or_else(|| err("a link cut needs hosts"))?;
                h.cut(host).map_err(err)?;
                std::thread::sleep(down);
                h.restore(host).map_err(err)?;
            }
            Fault::Throttle(host, mbit, down) => {
                let h = hosts.ok_or_else(|| err("a throttle needs hosts"))?;
                h.throttle(host, Some(mbit)).map_err(err)?;
                std::thread::sleep(down);
                h.throttle(host, None).map_err(err)?;
            }
            Fault::PublisherRestart(down) => {
                drop(load);
                std::thread::sleep(down);
                load = actor("load", &[])?;
            }
            Fault::RecorderRestart(down) => {
                drop(rec.take());
                std::thread::sleep(down);
                rec = Some(recorder(&recovering, &["--resume"])?);
            }
        }
        let fault_end = dmcm_common::clock::now_ns();
        let (ok, out, errs) = stats.finish(Duration::from_secs(180))?;
        let (_, load_out, _) = load.finish(Duration::from_secs(60))?;
        let limit = Duration::from_secs(15);
        let rec_out = rec.map(|r| r.finish(limit)).transpose()?.map(|r| r.1).unwrap_or_default();
        plain_rec.finish(limit)?;
        drop(router_proc);

        let report = last_json(&out);
        let outcome = report.as_ref().map(|r| r["actors"]["stats"].clone()).unwrap_or(serde_json::Value::Null);
        let publishes = last_json(&load_out).map(|v| v["actors"]["load"]["summary"]["published"].as_u64().unwrap_or(0));
        let (got, witness) = (tasks_in(&recovering)?, tasks_in(&plain)?);
        let seqs: BTreeSet<u64> = got.keys().map(|(_, s)| *s).collect();
        let recovered = match fault {
            Fault::RecorderRestart(_) => {
                got.values().filter(|(sent, _)| (fault_start..fault_end).contains(sent)).count() as u64
            }
            _ => {
                // Only what was sent after the plain recorder's first task can it have missed.
                let since = witness.values().map(|(sent, _)| *sent).min().unwrap_or(u64::MAX);
                got.iter().filter(|(k, (sent, _))| *sent >= since && !witness.contains_key(*k)).count() as u64
            }
        };
        let caught_up = got.values().filter(|(sent, _)| *sent <= fault_end).map(|(_, at)| *at).max();
        let seconds_to_recover = match (fault, caught_up) {
            (Fault::None, _) | (_, None) => 0.0,
            (_, Some(at)) => at.saturating_sub(fault_end) as f64 / 1e9,
        };
        let received = outcome["summary"]["tasks"].as_u64().unwrap_or(0);
        let digest_matches_clean = match clean {
            Some(c) => ok && outcome["summary"] == c["summary"],
            None => ok,
        };
        let receiver_error = (!ok).then(|| error_of(&errs));
        // Past the cache the receiver fails: what reached the recorder says what was lost.
        let reached = if ok { received } else { seqs.len() as u64 };
        let case = FaultCase {
            name: name.to_string(),
            fault: fault.describe(),
            place: place.name().to_string(),
            sent: self.tasks,
            publishes: publishes.unwrap_or(0),
            received,
            recovered,
            duplicates_dropped: outcome["duplicates"].as_u64().unwrap_or(0),
            duplicated: received.saturating_sub(self.tasks),
            lost: self.tasks.saturating_sub(reached),
            seconds_to_recover,
            digest_matches_clean,
            as_expected: match fault {
                Fault::PastTheCache(_) => {
                    !ok && receiver_error.as_deref().is_some_and(|e| e.contains("a recovery cache of at least"))
                }
                _ => digest_matches_clean && received == self.tasks && outcome["gaps"] == 0,
            },
            receiver_error,
            seconds: started.elapsed().as_secs_f64(),
        };
        tracing::debug!("recorder: {}", rec_out.trim());
        Ok((case, outcome))
    }
}

/// Runs the matrix with `tasks` tasks at `rate` a second per case, then `reps` of the
/// throughput pair with `messages` messages each.
pub async fn bench_faults(
    tasks: u64,
    rate: f64,
    messages: u64,
    reps: usize,
    progress: &indicatif::ProgressBar,
) -> Result<FaultsBench, BenchError> {
    let exe = std::env::current_exe().map_err(err)?;
    let dir = tempfile::tempdir().map_err(err)?;
    let (cases, skipped) = {
        let (exe, dir, p) = (exe.clone(), dir.path().to_path_buf(), progress.clone());
        tokio::task::spawn_blocking(move || matrix(&exe, &dir, tasks, rate, &p)).await.map_err(err)??
    };
    let (on, off, ratio) = crate::bench::recovery_cost(messages, reps, progress).await?;
    Ok(FaultsBench {
        tasks,
        rate_per_s: rate,
        cases,
        skipped,
        throughput_recovery_on: on,
        throughput_recovery_off: off,
        recovery_vs_plain: ratio,
    })
}

fn matrix(
    exe: &Path,
    dir: &PathBuf,
    tasks: u64,
    rate: f64,
    progress: &indicatif::ProgressBar,
) -> Result<(Vec<FaultCase>, Vec<String>), BenchError> {
    let run = Run { exe, dir, tasks, rate };
    let (mut cases, mut skipped) = (Vec::new(), Vec::new());
    let mut clean = None;
    for (name, fault) in CASES {
        progress.set_message(format!("faults: {name}"));
        let place = if fault.needs_hosts() {
            match Hosts::new(&["router", "collector", "learner"]) {
                Ok(h) => Place::Hosts(h),
                Err(e) => {
                    skipped.push(format!("{name}: network namespaces cannot be made here ({e}); run as root"));
                    continue;
                }
            }
        } else {
            Place::Loopback(crate::bench::free_port()?)
        };
        let (case, outcome) = run.case(name, fault, &place, clean.as_ref())?;
        if matches!(fault, Fault::None) {
            clean = Some(outcome);
        }
        cases.push(case);
    }
    Ok((cases, skipped))
}
