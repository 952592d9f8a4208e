//! The one `ZenohArgs -> zenoh::Config` conversion every binary shares: mode, connect,
//! listen, multicast scouting (off unless asked for), from a json5 file and/or flags.

use super::BusError;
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
                .insert_json5("connect/timeout_ms", &CONNECT_TIMEOUT_MS.to_string())
                .map_err(|e| err("connect", e))?;
        }
        if !self.listen.is_empty() {
            config.insert_json5("listen/endpoints", &json_list(&self.listen)).map_err(|e| err("listen", e))?;
        }
        if self.config.is_none() || self.multicast {
            let on = if self.multicast { "true" } else { "false" };
            config.insert_json5("scouting/multicast/enabled", on).map_err(|e| err("multicast", e))?;
        }
        Ok(config)
    }
}
