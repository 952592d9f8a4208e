//! Shared helpers for the end-to-end tests: the `dmcm` binary, loopback ports, child
//! processes that die with the test, topology files in temp folders.
#![allow(dead_code)]

pub mod netns;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs the topology `text` in one process on an in-process bus, failing with `what`
/// if it has not finished within `limit` (actors that wait on each other would hang).
pub async fn run_bounded(text: &str, limit: Duration, what: &str) -> dmcm::RunReport {
    let t = dmcm::Topology::parse(Path::new("topology.toml"), text).unwrap();
    let bus = std::sync::Arc::new(dmcm_common::bus::InProcessBus::new());
    tokio::time::timeout(limit, dmcm::run_in_process(&t, bus)).await.expect(what).unwrap()
}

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

/// A load actor sending `tasks` tasks of `samples` samples at `rate` a second (a
/// collector's pace) to a `task_stats` receiver: the fault tests' run.
pub fn paced_load_topology(run: &str, tasks: u64, samples: u32, rate: f64) -> String {
    format!(
        r#"
run = "{run}"
start_timeout_s = 60
[[actor]]
name = "load"
[actor.load_source]
tasks = {tasks}
samples = {samples}
rate_per_s = {rate:?}
[[actor]]
name = "stats"
inputs = ["load.task"]
[actor.task_stats]
"#
    )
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

/// A zenoh client session of the test itself, connected to `endpoint` (a router).
pub async fn zenoh_client(endpoint: &str) -> dmcm_common::bus::ZenohBus {
    use dmcm_common::bus::{Mode, ZenohArgs, ZenohBus};
    let args = ZenohArgs { mode: Some(Mode::Client), connect: vec![endpoint.to_string()], ..ZenohArgs::default() };
    ZenohBus::open(&args).await.unwrap()
}

/// Waits (bounded) until the liveliness token `key` is up: a process declares its token
/// once subscribed, so from then on it sees every put.
pub async fn wait_alive(bus: &dmcm_common::bus::ZenohBus, key: &str) {
    use dmcm_common::bus::Bus;
    let deadline = Instant::now() + Duration::from_secs(30);
    while bus.alive(key).await.unwrap().is_empty() {
        assert!(Instant::now() < deadline, "{key} did not come up in 30 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// `dmcm certs --out OUT --client C...`: an authority, a router and client certificates.
pub fn certs(out: &Path, clients: &[&str]) {
    let mut cmd = dmcm();
    cmd.args(["certs", "--out", out.to_str().unwrap()]);
    for c in clients {
        cmd.args(["--client", c]);
    }
    Proc::spawn(&mut cmd).finish(Duration::from_secs(30));
}

/// A `dmcm router` on `tls/127.0.0.1:port` with mutual TLS from the certificates in
/// `certs` (as `certs` above makes them), the users file and the roles file; it waits
/// until the router accepts connections.
pub fn secure_router(certs: &Path, port: u16, users: &Path, roles: &Path) -> Proc {
    let c = |f: &str| certs.join(f).display().to_string();
    let router = Proc::spawn(dmcm().args([
        "router",
        "--listen",
        &format!("tls/127.0.0.1:{port}"),
        "--tls-ca",
        &c("ca.pem"),
        "--tls-cert",
        &c("router.pem"),
        "--tls-key",
        &c("router-key.pem"),
        "--mtls",
        "--users",
        users.to_str().unwrap(),
        "--roles",
        roles.to_str().unwrap(),
    ]));
    wait_for_port(port, Duration::from_secs(20));
    router
}
