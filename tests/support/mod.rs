//! Shared helpers for the end-to-end tests: the `dmcm` binary, loopback ports, child
//! processes that die with the test, topology files in temp folders.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub fn dmcm() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dmcm"));
    c.env("RUST_LOG", "warn");
    c
}

/// A loopback port free right now (tests never listen anywhere but 127.0.0.1).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Waits until something accepts TCP connections on 127.0.0.1:`port`.
pub fn wait_for_port(port: u16, limit: Duration) {
    let deadline = Instant::now() + limit;
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "nothing listens on 127.0.0.1:{port} after {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A child process killed when dropped, so a failing test leaves nothing running.
pub struct Proc(pub Option<Child>);

impl Proc {
    pub fn spawn(cmd: &mut Command) -> Self {
        Proc(Some(cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()))
    }

    /// Waits (bounded) and returns its output; panics with its stderr if it failed.
    pub fn finish(mut self, limit: Duration) -> Output {
        let mut child = self.0.take().unwrap();
        let deadline = Instant::now() + limit;
        while child.try_wait().unwrap().is_none() {
            if Instant::now() > deadline {
                child.kill().ok();
                let out = child.wait_with_output().unwrap();
                panic!("timed out after {limit:?}; stderr:\n{}", String::from_utf8_lossy(&out.stderr));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "failed: {}\nstderr:\n{}", out.status, String::from_utf8_lossy(&out.stderr));
        out
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            c.kill().ok();
            c.wait().ok();
        }
    }
}

/// Parses the one JSON object a `--json` command prints.
pub fn json(out: &Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text}"))
}

pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The per-actor part of a run report that must not depend on the transport.
pub fn actor_outcome(report: &serde_json::Value, actor: &str) -> serde_json::Value {
    let a = &report["actors"][actor];
    assert!(!a.is_null(), "no actor {actor} in {report}");
    serde_json::json!({
        "summary": a["summary"], "received": a["received"], "rejected": a["rejected"],
        "gaps": a["gaps"], "duplicates": a["duplicates"],
    })
}
