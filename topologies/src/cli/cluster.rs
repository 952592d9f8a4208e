//! `dmcm router`, `dmcm who` and `dmcm stop`: the pieces of a cluster run.

use super::output::print;
use super::zenoh_flags::ZenohFlags;
use anyhow::{bail, Result};
use clap::Args;
use dmcm::runner;
use dmcm_common::bus::{Bus, Mode, ZenohBus};
use std::time::Duration;

#[derive(Args)]
pub struct RouterArgs {
    #[command(flatten)]
    zenoh: ZenohFlags,
}

#[derive(Args)]
pub struct CertsArgs {
    /// Folder for the certificates (nothing in it is overwritten).
    #[arg(long)]
    out: std::path::PathBuf,
    /// Names and addresses the router is reached by (repeatable).
    #[arg(long = "host", default_values_t = ["localhost".to_string(), "127.0.0.1".to_string()])]
    hosts: Vec<String>,
    /// A client certificate with this common name (repeatable): the identity roles name.
    #[arg(long = "client")]
    clients: Vec<String>,
    /// Days the certificates are valid.
    #[arg(long, default_value_t = 365)]
    days: u32,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct WhoArgs {
    #[arg(long)]
    run: String,
    #[command(flatten)]
    zenoh: ZenohFlags,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct StopArgs {
    #[arg(long)]
    run: String,
    #[command(flatten)]
    zenoh: ZenohFlags,
}

pub async fn router(a: RouterArgs) -> Result<()> {
    let mut args = a.zenoh.args()?;
    args.mode = Some(Mode::Router);
    if args.listen.is_empty() && args.config.is_none() {
        bail!("a router needs --listen (e.g. --listen tcp/0.0.0.0:7447) or a --zenoh config");
    }
    if let Some(roles) = &args.security.roles {
        let unknown = dmcm::registry::unknown_kinds(roles);
        if !unknown.is_empty() {
            bail!("the roles name actor kinds that do not exist: {unknown:?}\n{}", dmcm::registry::kinds_help());
        }
    }
    let bus = ZenohBus::open(&args).await?;
    tracing::info!(listen = ?args.listen, "router up; Ctrl-C to stop");
    tokio::signal::ctrl_c().await?;
    bus.close().await?;
    Ok(())
}

pub fn certs(a: CertsArgs) -> Result<()> {
    let files = dmcm::certs::make(&a.out, &a.hosts, &a.clients, a.days)?;
    let value = serde_json::to_value(&files)?;
    print(a.json, &value, || {
        let mut lines = vec![
            format!(
                "certificate authority: --tls-ca {} (keep its key {} off the cluster)",
                files.ca.display(),
                files.ca_key.display()
            ),
            format!("router: --tls-cert {} --tls-key {}", files.router.0.display(), files.router.1.display()),
        ];
        for (name, cert, key) in &files.clients {
            lines.push(format!("client {name}: --tls-cert {} --tls-key {}", cert.display(), key.display()));
        }
        lines.join("\n")
    })
}

pub async fn who(a: WhoArgs) -> Result<()> {
    let bus = ZenohBus::open(&a.zenoh.args()?).await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let up = bus.alive(&dmcm_common::topics::alive_pattern(&a.run)).await?;
    bus.close().await?;
    let value = serde_json::json!({ "run": a.run, "alive": up });
    print(a.json, &value, || up.join("\n"))
}

pub async fn stop(a: StopArgs) -> Result<()> {
    let bus = ZenohBus::open(&a.zenoh.args()?).await?;
    runner::publish_stop(&bus, &a.run, "cli", "dmcm stop").await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    bus.close().await?;
    Ok(())
}
