//! The recorder's side of the fault matrix. A recorder SIGKILLed mid-run and started again
//! with `--resume` of its file ends with every task of the run exactly once: what the old
//! file held, then what the publishers' recovery caches still held of the time it was
//! down. A recorder started late gets the history those caches hold and says how much it
//! missed before that.

mod support;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;
use support::*;

const TASKS: u64 = 2000;

/// 2000 tasks at 250 a second: an 8 s run.
fn topology(run: &str) -> String {
    paced_load_topology(run, TASKS, 200, 250.0)
}

/// seq -> how many times the recording holds it.
fn seqs_in(path: &Path) -> BTreeMap<u64, u32> {
    let mut seqs = BTreeMap::new();
    dmcm_common::bus::read_messages(path, |_, _, payload| {
        *seqs.entry(dmcm_common::codec::open(payload).unwrap().seq).or_insert(0) += 1;
        true
    })
    .unwrap();
    seqs
}

struct Run {
    _router: Proc,
    endpoint: String,
    topology: std::path::PathBuf,
    key: String,
}

fn start(dir: &Path, run: &str) -> Run {
    let topology = write(dir, &format!("{run}.toml"), &topology(run));
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    wait_for_port(port, Duration::from_secs(20));
    Run { _router: router, endpoint, topology, key: format!("dmcm/{run}/data/load_source/load/task/v1") }
}

impl Run {
    fn recorder(&self, out: &Path, extra: &[&str]) -> Proc {
        let max = TASKS.to_string();
        Proc::spawn(
            dmcm()
                .args(["record", "--out", out.to_str().unwrap(), "--key", &self.key, "--max-messages", &max, "--json"])
                .args(["--mode", "client", "--connect", &self.endpoint])
                .args(extra),
        )
    }

    fn actor(&self, name: &str, extra: &[&str]) -> Proc {
        Proc::spawn(
            dmcm()
                .args(["actor", name, "--topology", self.topology.to_str().unwrap(), "--json"])
                .args(["--mode", "client", "--connect", &self.endpoint])
                .args(extra),
        )
    }
}

#[test]
fn a_recorder_killed_and_resumed_holds_every_task_once() {
    let dir = tempfile::tempdir().unwrap();
    let run = start(dir.path(), "rec-resume");
    let out = dir.path().join("live.mcap");
    let mut first = run.recorder(&out, &[]);
    let stats = run.actor("stats", &[]);
    std::thread::sleep(Duration::from_millis(500));
    let load = run.actor("load", &[]);
    std::thread::sleep(Duration::from_secs(3)); // about 750 tasks in
    first.0.as_mut().unwrap().kill().unwrap(); // SIGKILL: the file has no footer
    first.0.as_mut().unwrap().wait().unwrap();
    let before = seqs_in(&out);
    assert!(
        before.len() > 100 && (before.len() as u64) < TASKS,
        "the killed file holds part of the run: {}",
        before.len()
    );

    // Without --resume an existing file is refused, naming the way on.
    let refused = run.recorder(&out, &[]).0.take().unwrap().wait_with_output().unwrap();
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("--resume"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );

    std::thread::sleep(Duration::from_secs(1)); // down 1 s: about 250 tasks it never saw live
    let resumed = json(&run.recorder(&out, &["--resume", "--seconds", "90"]).finish(Duration::from_secs(120)));
    json(&stats.finish(Duration::from_secs(120)));
    load.finish(Duration::from_secs(60));

    let after = seqs_in(&out);
    assert_eq!(after.len() as u64, TASKS, "every task of the run: {resumed}");
    assert!(after.values().all(|&n| n == 1), "each once: {resumed}");
    assert_eq!(after.keys().copied().collect::<Vec<_>>(), (0..TASKS).collect::<Vec<_>>());
    assert_eq!(resumed["resumed_messages"].as_u64().unwrap(), before.len() as u64, "{resumed}");
    assert_eq!(resumed["gaps"], 0, "{resumed}");
    assert!(resumed["duplicates_dropped"].as_u64().unwrap() > 0, "the history repeated what the file had: {resumed}");
    assert!(!dir.path().join("live.mcap.resuming").exists());
    eprintln!("killed at {} tasks; resumed: {resumed}", before.len());
}

#[test]
fn an_unfinished_resume_is_refused_and_the_original_kept() {
    let dir = tempfile::tempdir().unwrap();
    let run = start(dir.path(), "rec-refuse");
    let out = write(dir.path(), "live.mcap", "");
    write(dir.path(), "live.mcap.resuming", "");
    let refused = run.recorder(&out, &["--resume"]).0.take().unwrap().wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(stderr.contains("did not finish") && stderr.contains("live.mcap.resuming"), "{stderr}");
    assert!(out.exists());
}

#[test]
fn a_late_recorder_gets_the_caches_history_and_says_what_it_missed_before_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = start(dir.path(), "rec-late");
    let stats = run.actor("stats", &[]);
    // 500-message caches (2 s of tasks): a recorder 3 s late (750 tasks and more) misses
    // the oldest, and gets the 2 s before its query.
    let load = run.actor("load", &["--recovery-cache-messages", "500"]);
    std::thread::sleep(Duration::from_secs(3));
    let out = dir.path().join("late.mcap");
    let joined_ns = dmcm_common::clock::now_ns();
    let rec = run.recorder(&out, &["--seconds", "30"]);
    json(&stats.finish(Duration::from_secs(120)));
    load.finish(Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(500));
    support_sigint(&rec);
    let report = json(&rec.finish(Duration::from_secs(30)));
    let seqs = seqs_in(&out);
    let first = *seqs.keys().next().unwrap();
    assert!(first > 0, "the oldest tasks were past the cache");
    assert_eq!(report["missed_before_history"].as_u64().unwrap(), first, "{report}");
    assert_eq!(report["gaps"].as_u64().unwrap(), first, "nothing missing after the history: {report}");
    assert_eq!(seqs.keys().copied().collect::<Vec<_>>(), (first..TASKS).collect::<Vec<_>>(), "all after it, once");
    // Its first tasks were sent before it was started: they came from the caches' history.
    let mut first_sent = u64::MAX;
    dmcm_common::bus::read_messages(&out, |_, _, payload| {
        first_sent = first_sent.min(dmcm_common::codec::open(payload).unwrap().stamp_ns);
        true
    })
    .unwrap();
    assert!(first_sent < joined_ns, "the history reached back before the recorder started");
    eprintln!("late by 3 s: history from seq {first}; {report}");
}

fn support_sigint(p: &Proc) {
    let pid = p.0.as_ref().unwrap().id() as i32;
    // SAFETY: a plain signal to our own child.
    unsafe { libc::kill(pid, libc::SIGINT) };
}
