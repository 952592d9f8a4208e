//! How to join zenoh: one conversion for every command (file, then flags).

use clap::Args;
use dmcm_common::bus::{Mode, ZenohArgs};
use std::path::PathBuf;

#[derive(Args, Clone, Debug, Default)]
pub struct ZenohFlags {
    /// A zenoh json5 config file.
    #[arg(long = "zenoh")]
    config: Option<PathBuf>,
    /// peer, router or client.
    #[arg(long, value_parser = parse_mode)]
    mode: Option<Mode>,
    /// Endpoint to connect to, e.g. tcp/10.0.0.5:7447 (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Turn multicast scouting on (off by default).
    #[arg(long)]
    multicast: bool,
}

fn parse_mode(s: &str) -> Result<Mode, String> {
    match s {
        "peer" => Ok(Mode::Peer),
        "router" => Ok(Mode::Router),
        "client" => Ok(Mode::Client),
        _ => Err(format!("`{s}` is not a zenoh mode (peer, router, client)")),
    }
}

impl ZenohFlags {
    pub fn args(&self) -> ZenohArgs {
        ZenohArgs {
            config: self.config.clone(),
            mode: self.mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            multicast: self.multicast,
        }
    }
}
