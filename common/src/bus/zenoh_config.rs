//! The one `ZenohArgs -> zenoh::Config` conversion every binary shares: mode, connect,
//! listen, multicast scouting (off unless asked for), TLS, authentication and access
//! control, from a json5 file and/or flags.

use super::security::{exposed_endpoints, Security};
use super::{BusError, Recovery};
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Peer,
    Router,
    Client,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Router => "router",
            Mode::Client => "client",
        }
    }
}

/// How long a process keeps trying its `--connect` endpoints at start.
pub const CONNECT_TIMEOUT_MS: u64 = 30_000;

/// How to join a zenoh network. Flags override the file.
#[derive(Clone, Debug, Default)]
pub struct ZenohArgs {
    /// A zenoh json5 config file.
    pub config: Option<PathBuf>,
    pub mode: Option<Mode>,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.5:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (`tcp/127.0.0.1:0` picks a port).
    pub listen: Vec<String>,
    /// Multicast scouting: off unless asked for.
    pub multicast: bool,
    /// How long to keep trying `connect` endpoints at start (`CONNECT_TIMEOUT_MS` if unset).
    pub connect_timeout_ms: Option<u64>,
    /// TLS, user / password and access-control rules; all off by default.
    pub security: Security,
    /// The publishers' caches and the subscribers' recovery of reliable streams.
    pub recovery: Recovery,
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl ZenohArgs {
    pub fn to_config(&self) -> Result<zenoh::Config, BusError> {
        let err = |what: &str, e: zenoh::Error| BusError::Config(format!("{what}: {e}"));
        let mut config = match &self.config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| err(&format!("reading {}", path.display()), e))?,
            None => zenoh::Config::default(),
        };
        if let Some(mode) = self.mode {
            config.insert_json5("mode", &format!("{:?}", mode.as_str())).map_err(|e| err("mode", e))?;
        }
        if !self.connect.is_empty() {
            config.insert_json5("connect/endpoints", &json_list(&self.connect)).map_err(|e| err("connect", e))?;
            // Actors may start before their router: keep trying for a while, then fail loudly.
            config
                .insert_json5("connect/timeout_ms", &self.connect_timeout_ms.unwrap_or(CONNECT_TIMEOUT_MS).to_string())
                .map_err(|e| err("connect", e))?;
        }
        if !self.listen.is_empty() {
            config.insert_json5("listen/endpoints", &json_list(&self.listen)).map_err(|e| err("listen", e))?;
        }
        if self.config.is_none() || self.multicast {
            let on = if self.multicast { "true" } else { "false" };
            config.insert_json5("scouting/multicast/enabled", on).map_err(|e| err("multicast", e))?;
        }
        // The endpoints this mode uses, from the flags or the file; security does not change them.
        let listen = endpoints(&config, "listen/endpoints");
        let connect = endpoints(&config, "connect/endpoints");
        let listens_tls = listen.iter().any(|e| e.starts_with("tls/"));
        for (path, value) in self.security.insertions(listens_tls)? {
            config.insert_json5(path, &value).map_err(|e| err(path, e))?;
        }
        check_tls_endpoints(&config, listen.iter().chain(&connect))?;
        warn_if_exposed(&config, &listen);
        Ok(config)
    }
}

/// The endpoints under `path` this config's mode uses, whether given as a list or per mode.
fn endpoints(config: &zenoh::Config, path: &str) -> Vec<String> {
    let Ok(json) = config.get_json(path) else { return Vec::new() };
    let value: serde_json::Value = serde_json::from_str(&json).unwrap_or_default();
    let mode = config.get_json("mode").ok().and_then(|m| serde_json::from_str::<String>(&m).ok());
    let list = match &value {
        serde_json::Value::Object(per_mode) => per_mode.get(mode.as_deref().unwrap_or("peer")),
        v => Some(v),
    };
    list.and_then(|l| l.as_array()).into_iter().flatten().filter_map(|e| e.as_str().map(String::from)).collect()
}

fn is_set(config: &zenoh::Config, path: &str) -> bool {
    config.get_json(path).map(|v| v != "null" && v != "false").unwrap_or(false)
}

/// A `tls/` endpoint without a certificate authority would fail deep inside zenoh.
fn check_tls_endpoints<'a>(config: &zenoh::Config, mut all: impl Iterator<Item = &'a String>) -> Result<(), BusError> {
    if let Some(e) = all.find(|e| e.starts_with("tls/")) {
        if !is_set(config, "transport/link/tls/root_ca_certificate") {
            return Err(BusError::Config(format!(
                "`{e}` is a TLS endpoint: give the certificate authority (--tls-ca)"
            )));
        }
    }
    Ok(())
}

/// Anyone who reaches an unauthenticated listener can publish tasks or a Stop into a run.
fn warn_if_exposed(config: &zenoh::Config, listen: &[String]) {
    let exposed = exposed_endpoints(listen);
    let authenticated =
        is_set(config, "transport/auth/usrpwd/dictionary_file") || is_set(config, "transport/link/tls/enable_mtls");
    if !exposed.is_empty() && !authenticated {
        tracing::warn!(
            ?exposed,
            "listening beyond loopback WITHOUT authentication: anyone who reaches these endpoints can publish \
             tasks or a Stop into a run; add --users FILE (user / password) or --mtls, and --roles FILE"
        );
    }
}
