//! `dmcm run`, `dmcm actor` and `dmcm collect`: a topology in this process, one actor of
//! it over zenoh, and a collection topology recorded to a dataset.

use super::output::{print, report_text, spinner};
use super::zenoh_flags::ZenohFlags;
use anyhow::Result;
use clap::Args;
use dmcm::{run_actor, run_in_process, runner, Topology};
use dmcm_common::bus::{InProcessBus, Recorded, Recorder, SharedBus, ZenohBus};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Args)]
#[command(after_help = dmcm::registry::kinds_help())]
pub struct RunArgs {
    topology: PathBuf,
    /// Record every published message to this MCAP file.
    #[arg(long)]
    record: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
#[command(after_help = dmcm::registry::kinds_help())]
pub struct ActorArgs {
    name: String,
    #[arg(long)]
    topology: PathBuf,
    #[command(flatten)]
    zenoh: ZenohFlags,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct CollectArgs {
    topology: PathBuf,
    #[arg(long, default_value = "out/dataset.mcap")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

pub async fn run(a: RunArgs) -> Result<()> {
    let topology = Topology::load(&a.topology)?;
    let report = run_here(&topology, a.record.as_deref(), "running").await?;
    print(a.json, &report, || report_text(&report))
}

pub async fn actor(a: ActorArgs) -> Result<()> {
    let topology = Topology::load(&a.topology)?;
    let spec = topology.actor(&a.name)?.clone();
    let bus = ZenohBus::open(&a.zenoh.args()?).await?;
    runner::stop_on_ctrl_c(Arc::new(bus.clone()), topology.run.clone());
    let report = run_actor(&topology, &spec, &bus).await;
    bus.close().await?;
    let report = report?;
    print(a.json, &report, || report_text(&report))
}

pub async fn collect(a: CollectArgs) -> Result<()> {
    let topology = Topology::load(&a.topology)?;
    if let Some(dir) = a.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let report = run_here(&topology, Some(&a.out), "collecting").await?;
    let summary = dmcm::go1_cli::summarize_dataset(&a.out)?;
    let value = serde_json::json!({ "dataset": a.out, "run": report, "summary": summary });
    print(a.json, &value, || {
        format!("{}{}: {}", report_text(&report), a.out.display(), dmcm::go1_cli::dataset_text(&summary))
    })
}

/// Runs a topology in this process on the in-process bus, recording everything to
/// `record` if given (the file is finished before the report is returned).
async fn run_here(topology: &Topology, record: Option<&Path>, doing: &str) -> Result<runner::RunReport> {
    let base: SharedBus = Arc::new(InProcessBus::new());
    let recorder = record.map(Recorder::create).transpose()?;
    let bus: SharedBus = match &recorder {
        Some(r) => Arc::new(Recorded::new(base, r.tap())),
        None => base,
    };
    runner::stop_on_ctrl_c(bus.clone(), topology.run.clone());
    let pb = spinner(&format!("{doing} {}", topology.run));
    super::progress::follow(topology, bus.clone(), pb.clone(), doing.to_string()).await?;
    let report = run_in_process(topology, bus.clone()).await;
    pb.finish_and_clear();
    drop(bus);
    if let Some(r) = recorder {
        let stats = r.finish()?;
        tracing::info!(messages = stats.messages, bytes = stats.bytes, "recording written");
    }
    Ok(report?)
}
