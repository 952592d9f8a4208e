//! How to join zenoh: one conversion for every command (file, then flags).

use clap::Args;
use dmcm_common::bus::{Login, Mode, Recovery, Roles, Security, Tls, ZenohArgs};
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
    /// Seconds to keep trying the --connect endpoints at start (default 30).
    #[arg(long, value_name = "SECONDS")]
    connect_timeout_s: Option<u64>,
    /// TLS: the certificate authority that signed the other side's certificate
    /// (needed for tls/ endpoints; make one with `dmcm certs`).
    #[arg(long, value_name = "CA.pem")]
    tls_ca: Option<PathBuf>,
    /// TLS: this process's certificate (a router's, or a client's under --mtls).
    #[arg(long, value_name = "CERT.pem", requires = "tls_ca")]
    tls_cert: Option<PathBuf>,
    /// TLS: the private key of --tls-cert.
    #[arg(long, value_name = "KEY.pem", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Mutual TLS: a listener refuses clients without a certificate signed by --tls-ca.
    #[arg(long, requires = "tls_ca")]
    mtls: bool,
    /// User name for zenoh's user / password authentication (with --password-file).
    #[arg(long, value_name = "NAME", requires = "password_file")]
    user: Option<String>,
    /// A file whose first line is the password of --user (kept off the command line).
    #[arg(long, value_name = "FILE", requires = "user")]
    password_file: Option<PathBuf>,
    /// A listener's `user:password` file: only those users may connect.
    #[arg(long, value_name = "FILE")]
    users: Option<PathBuf>,
    /// Access-control roles (TOML, e.g. data/zenoh/roles.toml): who may put on which keys.
    #[arg(long, value_name = "FILE")]
    roles: Option<PathBuf>,
    /// Recovery: the most messages each reliable publisher keeps for subscribers that
    /// missed them (a restarted router, a cut link) [default: 4096].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    recovery_cache_messages: Option<u64>,
    /// Recovery: about how many MB each reliable publisher's cache holds; its length in
    /// messages is sized from the stream's first message [default: 256].
    #[arg(long, value_name = "MB", value_parser = clap::value_parser!(u64).range(1..))]
    recovery_cache_mb: Option<u64>,
    /// Plain zenoh publishers and subscribers on reliable streams: no cache, and a loss
    /// fails the receiver.
    #[arg(long, conflicts_with_all = ["recovery_cache_messages", "recovery_cache_mb"])]
    no_recovery: bool,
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
    pub fn args(&self) -> anyhow::Result<ZenohArgs> {
        let tls = self.tls_ca.as_ref().map(|ca| Tls {
            ca: ca.clone(),
            cert: self.tls_cert.clone(),
            key: self.tls_key.clone(),
            mutual: self.mtls,
        });
        let login = match (&self.user, &self.password_file) {
            (Some(user), Some(file)) => Some(Login::from_file(user, file)?),
            _ => None,
        };
        let roles = self.roles.as_deref().map(Roles::from_file).transpose()?;
        Ok(ZenohArgs {
            config: self.config.clone(),
            mode: self.mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            multicast: self.multicast,
            connect_timeout_ms: self.connect_timeout_s.map(|s| s * 1000),
            security: Security { tls, login, users: self.users.clone(), roles },
            recovery: self.recovery(),
        })
    }

    fn recovery(&self) -> Recovery {
        let d = Recovery::default();
        Recovery {
            enabled: !self.no_recovery,
            cache_messages: self.recovery_cache_messages.map_or(d.cache_messages, |n| n as usize),
            cache_bytes: self.recovery_cache_mb.map_or(d.cache_bytes, |mb| (mb as usize) << 20),
            ..d
        }
    }
}
