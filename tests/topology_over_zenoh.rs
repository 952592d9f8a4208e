//! One topology gives identical results in one process and as separate `dmcm actor`
//! processes over zenoh on loopback: once through a `dmcm router`, once peer to peer.

mod support;
use std::time::Duration;
use support::*;

const TOPOLOGY: &str = r#"
run = "RUN"
start_timeout_s = 30
[[actor]]
name = "source"
[actor.sine_source]
tasks = 300
points = 10
seed = 5
[[actor]]
name = "load"
[actor.load_source]
tasks = 20
samples = 200
[[actor]]
name = "stats"
inputs = ["source.task", "load.task"]
[actor.task_stats]
metrics_every = 50
"#;

fn topology(dir: &std::path::Path, run: &str) -> std::path::PathBuf {
    write(dir, &format!("{run}.toml"), &TOPOLOGY.replace("RUN", run))
}

fn in_process(dir: &std::path::Path, run: &str) -> serde_json::Value {
    let t = topology(dir, run);
    json(&Proc::spawn(dmcm().args(["run", t.to_str().unwrap(), "--json"])).finish(Duration::from_secs(60)))
}

/// Starts the three actors, each with its own zenoh flags, and returns stats' report.
fn as_processes(dir: &std::path::Path, run: &str, flags: [Vec<String>; 3]) -> serde_json::Value {
    let t = topology(dir, run);
    let [stats_flags, source_flags, load_flags] = flags;
    let start = |name: &str, flags: Vec<String>| {
        Proc::spawn(dmcm().args(["actor", name, "--topology", t.to_str().unwrap(), "--json"]).args(flags))
    };
    let stats = start("stats", stats_flags);
    let source = start("source", source_flags);
    let load = start("load", load_flags);
    let report = json(&stats.finish(Duration::from_secs(90)));
    assert_eq!(json(&source.finish(Duration::from_secs(30)))["actors"]["source"]["summary"]["published"], 300);
    assert_eq!(json(&load.finish(Duration::from_secs(30)))["actors"]["load"]["summary"]["published"], 20);
    report
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

#[test]
fn same_results_in_process_through_a_router_and_peer_to_peer() {
    let dir = tempfile::tempdir().unwrap();
    let expected = actor_outcome(&in_process(dir.path(), "eq-local"), "stats");
    assert_eq!(expected["received"], 320);
    assert_eq!(expected["summary"]["tasks"], 320);

    // Through a router: every actor is a client of it.
    let port = free_port();
    let router_ep = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &router_ep]));
    wait_for_port(port, Duration::from_secs(20));
    let client = args(&["--mode", "client", "--connect", &router_ep]);
    let routed = as_processes(dir.path(), "eq-routed", [client.clone(), client.clone(), client]);
    assert_eq!(actor_outcome(&routed, "stats"), expected, "through the router");

    // Peer to peer: stats listens, the sources connect to it explicitly.
    let stats_ep = format!("tcp/127.0.0.1:{}", free_port());
    let listen = args(&["--mode", "peer", "--listen", &stats_ep]);
    let connect = args(&["--mode", "peer", "--listen", "tcp/127.0.0.1:0", "--connect", &stats_ep]);
    let p2p = as_processes(dir.path(), "eq-p2p", [listen, connect.clone(), connect]);
    assert_eq!(actor_outcome(&p2p, "stats"), expected, "peer to peer");
}

const SINE_ROLES: &str = r#"
[[role]]
name = "sources"
publish_as = ["sine_source", "load_source"]
cert_common_names = ["source"]
[[role]]
name = "reducers"
publish_as = ["task_stats"]
users = ["stats"]
"#;

#[test]
fn same_results_through_a_router_with_tls_passwords_and_roles() {
    let dir = tempfile::tempdir().unwrap();
    let expected = actor_outcome(&in_process(dir.path(), "eq-local-tls"), "stats");
    let certs = dir.path().join("certs");
    support::certs(&certs, &["source", "stats"]);
    let c = |f: &str| certs.join(f).display().to_string();
    // With a users file on the router every client logs in; the roles then name the sources
    // by their certificate and the reducer by its user name.
    let users = write(dir.path(), "users.txt", "stats:s-secret\nsource:x-secret\n");
    write(dir.path(), "stats.pw", "s-secret\n");
    write(dir.path(), "source.pw", "x-secret\n");
    let roles = write(dir.path(), "roles.toml", SINE_ROLES);
    let port = free_port();
    let _router = secure_router(&certs, port, &users, &roles);
    let client_ep = format!("tls/localhost:{port}");
    let pw = |name: &str| dir.path().join(format!("{name}.pw")).display().to_string();
    let client = |name: &str| {
        args(&["--mode", "client", "--connect", &client_ep, "--tls-ca", &c("ca.pem")])
            .into_iter()
            .chain(args(&["--tls-cert", &c(&format!("{name}.pem")), "--tls-key", &c(&format!("{name}-key.pem"))]))
            .chain(args(&["--user", name, "--password-file", &pw(name)]))
            .collect::<Vec<_>>()
    };
    let report = as_processes(dir.path(), "eq-tls", [client("stats"), client("source"), client("source")]);
    assert_eq!(actor_outcome(&report, "stats"), expected, "through the secured router");
}
