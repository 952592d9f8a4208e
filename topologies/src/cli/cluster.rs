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
    let mut args = a.zenoh.args();
    args.mode = Some(Mode::Router);
    if args.listen.is_empty() && args.config.is_none() {
        bail!("a router needs --listen (e.g. --listen tcp/0.0.0.0:7447) or a --zenoh config");
    }
    let bus = ZenohBus::open(&args).await?;
    tracing::info!(listen = ?args.listen, "router up; Ctrl-C to stop");
    tokio::signal::ctrl_c().await?;
    bus.close().await?;
    Ok(())
}

pub async fn who(a: WhoArgs) -> Result<()> {
    let bus = ZenohBus::open(&a.zenoh.args()).await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let up = bus.alive(&dmcm_common::topics::alive_pattern(&a.run)).await?;
    bus.close().await?;
    let value = serde_json::json!({ "run": a.run, "alive": up });
    print(a.json, &value, || up.join("\n"))
}

pub async fn stop(a: StopArgs) -> Result<()> {
    let bus = ZenohBus::open(&a.zenoh.args()).await?;
    runner::publish_stop(&bus, &a.run, "cli", "dmcm stop").await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    bus.close().await?;
    Ok(())
}
