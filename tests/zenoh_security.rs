//! A secured router on loopback (mutual TLS, user / password, the shipped access-control
//! roles): the right identity joins; a wrong password, an untrusted certificate or no
//! certificate is refused; a role puts only on the keys of its actor kinds or instance.

mod support;
use dmcm_common::bus::{Bus, Login, Mode, Qos, Security, Tls, ZenohArgs, ZenohBus};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Duration;
use support::*;

const USERS: &str = "collector:c-secret\nlearner:l-secret\noperator:o-secret\nviewer:v-secret\n";

struct SecureRouter {
    dir: tempfile::TempDir,
    endpoint: String,
    _router: Proc,
}

fn secure_router() -> SecureRouter {
    let dir = tempfile::tempdir().unwrap();
    certs(&dir.path().join("certs"), &["collector0", "viewer", "operator"]);
    // A second authority nobody trusts, with a client certificate of the same name.
    certs(&dir.path().join("other"), &["collector0"]);
    let users = write(dir.path(), "users.txt", USERS);
    let port = free_port();
    let roles = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/zenoh/roles.toml");
    let router = support::secure_router(&dir.path().join("certs"), port, &users, &roles);
    SecureRouter { dir, endpoint: format!("tls/localhost:{port}"), _router: router }
}

impl SecureRouter {
    fn file(&self, authority: &str, name: &str) -> PathBuf {
        self.dir.path().join(authority).join(name)
    }

    /// A client whose certificate `cert` (or none) comes from `authority`, which it also trusts.
    fn client(&self, authority: &str, cert: Option<&str>, user: &str, password: &str) -> ZenohArgs {
        ZenohArgs {
            mode: Some(Mode::Client),
            connect: vec![self.endpoint.clone()],
            connect_timeout_ms: Some(2_000),
            security: Security {
                tls: Some(Tls {
                    ca: self.file(authority, "ca.pem"),
                    cert: cert.map(|c| self.file(authority, &format!("{c}.pem"))),
                    key: cert.map(|c| self.file(authority, &format!("{c}-key.pem"))),
                    mutual: false,
                }),
                login: Some(Login { user: user.into(), password: password.into() }),
                ..Security::default()
            },
            ..ZenohArgs::default()
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_password_or_an_untrusted_certificate_is_refused() {
    let r = secure_router();
    let ok = ZenohBus::open(&r.client("certs", Some("collector0"), "collector", "c-secret")).await;
    ok.expect("the right certificate and password join").close().await.unwrap();

    let refused = [
        ("a wrong password", r.client("certs", Some("collector0"), "collector", "wrong")),
        ("an unknown user", r.client("certs", Some("collector0"), "intruder", "c-secret")),
        ("no client certificate under mutual TLS", r.client("certs", None, "collector", "c-secret")),
        // Trusts the other authority, so the router's certificate is untrusted, and its own is
        // signed by an authority the router does not trust.
        ("an untrusted certificate", r.client("other", Some("collector0"), "collector", "c-secret")),
    ];
    for (what, args) in refused {
        let result = ZenohBus::open(&args).await;
        assert!(result.is_err(), "{what} was let in");
    }
    // The router still serves the right identity after refusing the others.
    ZenohBus::open(&r.client("certs", Some("viewer"), "viewer", "v-secret")).await.unwrap().close().await.unwrap();
}

/// The puts of the role test: who puts on which key, and whether the role allows it.
const PUTS: [(&str, &str, bool); 9] = [
    ("collector", "dmcm/r/model/meta_learner/learner/weights/v1", false),
    ("collector", "dmcm/r/control/cli/c/stop/v1", false),
    ("collector", "dmcm/r/data/collector/collector1/task/v1", false), // another instance
    ("viewer", "dmcm/r/data/collector/collector0/task/v1", false),
    ("operator", "dmcm/r/data/collector/collector0/task/v1", false),
    ("collector", "dmcm/r/data/collector/collector0/task/v1", true),
    ("collector", "dmcm/r/metrics/collector/collector0/metrics/v1", true),
    ("operator", "dmcm/r/control/cli/op/stop/v1", true),
    ("viewer", "dmcm/r/data/zz/after/task/v1", false),
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_role_puts_only_on_the_keys_of_its_actor_kinds_or_instance() {
    let r = secure_router();
    let viewer = ZenohBus::open(&r.client("certs", Some("viewer"), "viewer", "v-secret")).await.unwrap();
    let collector = ZenohBus::open(&r.client("certs", Some("collector0"), "collector", "c-secret")).await.unwrap();
    let operator = ZenohBus::open(&r.client("certs", Some("operator"), "operator", "o-secret")).await.unwrap();
    // A session of its own: zenoh delivers a session's puts to its own subscribers directly.
    let watcher = ZenohBus::open(&r.client("certs", Some("viewer"), "viewer", "v-secret")).await.unwrap();
    let mut seen = watcher.subscribe("dmcm/**", Qos::Reliable { depth: 64 }).await.unwrap();
    // One publisher per put, kept for the whole test as an actor keeps its own: a zenoh
    // client drops a put for which it knows no subscriber yet, and a publisher dropped
    // right after its put takes its recovery cache (which would bring that put back)
    // with it. Fresh publishers per put lost allowed puts on a loaded machine.
    let mut publishers = Vec::new();
    for (who, key, _) in PUTS {
        let bus = match who {
            "collector" => &collector,
            "operator" => &operator,
            _ => &viewer,
        };
        publishers.push((bus.publisher(key, Qos::TASKS).await.unwrap(), format!("{who} {key}")));
    }
    // The payload names who put it: the viewer's and the operator's refused puts share
    // a key with the collector's allowed one.
    let allowed: BTreeSet<String> = PUTS.iter().filter(|p| p.2).map(|p| format!("{} {}", p.0, p.1)).collect();
    let mut got = BTreeSet::new();
    // Every round puts all of them, refused and allowed, in the order above; rounds go on
    // until every allowed key has arrived, so the sessions know the watcher's
    // subscription and their puts reach the router. One more round follows, and any
    // refused put that passes shows within its wait.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    let mut last_round = false;
    loop {
        for (p, label) in &publishers {
            p.put(label.as_bytes().to_vec()).await.unwrap();
        }
        let wait = Duration::from_millis(if last_round { 1500 } else { 300 });
        while let Ok(Some(m)) = tokio::time::timeout(wait, seen.recv()).await {
            got.insert(String::from_utf8(m.payload).unwrap());
        }
        if last_round {
            break;
        }
        last_round = allowed.is_subset(&got);
        assert!(tokio::time::Instant::now() < deadline, "only {got:?} of the allowed {allowed:?} reached the watcher");
    }
    assert_eq!(got, allowed, "only the collector instance's own keys and the operator's stop pass");
    drop(publishers);
    for bus in [watcher, viewer, collector, operator] {
        bus.close().await.unwrap();
    }
}

#[test]
fn a_tls_endpoint_without_a_certificate_authority_is_refused_by_name() {
    let out = dmcm()
        .args(["who", "--run", "x", "--mode", "client", "--connect", "tls/127.0.0.1:1", "--connect-timeout-s", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("`tls/127.0.0.1:1` is a TLS endpoint: give the certificate authority (--tls-ca)"), "{err}");
}

#[test]
fn the_shipped_secure_configs_and_roles_parse() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/zenoh");
    for f in ["router-secure.json5", "client-secure.json5", "router.json5", "peer.json5"] {
        zenoh::Config::from_file(root.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    }
    let roles = dmcm_common::bus::Roles::from_file(&root.join("roles.toml")).unwrap();
    let kinds: Vec<&str> = roles.roles.iter().flat_map(|r| r.publish_as.iter().map(String::as_str)).collect();
    assert_eq!(dmcm::registry::unknown_kinds(&roles), Vec::<String>::new(), "every kind is an actor kind");
    assert!(kinds.contains(&"collector/collector0") && kinds.contains(&"meta_learner"), "{kinds:?}");
}
