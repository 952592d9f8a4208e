//! The `dmcm` command line: one module per subcommand (its arguments and what it does);
//! this file only lists them.

mod bench;
mod cluster;
mod doctor;
mod go1;
mod output;
mod progress;
mod record;
mod run;
mod view;
mod watch;
mod zenoh_flags;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "dmcm", version, about = "Disentangled Multi-Context Meta-Learning as a distributed actor system")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run every actor of a topology in this process, on the in-process bus.
    Run(run::RunArgs),
    /// Run one actor of a topology as this process, over zenoh.
    Actor(run::ActorArgs),
    /// Run a zenoh router for a cluster.
    Router(cluster::RouterArgs),
    /// Make a certificate authority and router / client certificates for TLS and mutual TLS.
    Certs(cluster::CertsArgs),
    /// Record everything published on zenoh under a key expression to MCAP.
    Record(record::RecordArgs),
    /// Publish an MCAP recording back over zenoh, on its recorded keys.
    Replay(record::ReplayArgs),
    /// Per channel of an MCAP file: schema, messages, bytes, first and last time.
    Inspect(record::InspectArgs),
    /// List the actors of a run that are up (their liveliness tokens).
    Who(cluster::WhoArgs),
    /// Ask every actor of a run to finish cleanly.
    Stop(cluster::StopArgs),
    /// A live table of a run: who is up, messages per stream and per second, last metrics.
    Watch(watch::WatchArgs),
    /// A live Foxglove WebSocket bridge: a run's metrics and control as JSON channels.
    View(view::ViewArgs),
    /// Check that libtorch and libmujoco are found and work on this machine.
    Doctor(doctor::DoctorArgs),
    /// The paper's sine-regression experiments (tables beside the paper's, CSV, PNG).
    Sine {
        #[command(subcommand)]
        experiment: dmcm::sine::Experiment,
    },
    /// Run a collection topology in this process and write its tasks to an MCAP dataset.
    Collect(run::CollectArgs),
    /// The Go1 world's readings: dynamics models (eval, compare, matrix, curves), policies
    /// (policy-eval, ppo-curves) and contexts adapted online.
    Go1 {
        #[command(subcommand)]
        what: go1::Go1Command,
    },
    /// Terrains of the Go1 world.
    Terrain {
        #[command(subcommand)]
        what: go1::TerrainCommand,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
    /// One Markdown report from the outputs of a run's stages (text as tables, PNGs as
    /// images), written to `--out` and printed.
    Report {
        #[arg(long, default_value = "dmcm report")]
        title: String,
        #[arg(long)]
        out: std::path::PathBuf,
        /// The stages file `scripts/stage.sh` writes: the report opens with a table of
        /// every stage, its headline figure, the paper's, its goal and its time.
        #[arg(long)]
        stages: Option<std::path::PathBuf>,
        /// TITLE=PATH, in order (repeatable).
        #[arg(value_parser = dmcm::report::parse_section, required = true)]
        sections: Vec<dmcm::report::Section>,
    },
}

impl Command {
    pub async fn run(self) -> Result<()> {
        match self {
            Command::Run(a) => run::run(a).await,
            Command::Actor(a) => run::actor(a).await,
            Command::Collect(a) => run::collect(a).await,
            Command::Router(a) => cluster::router(a).await,
            Command::Certs(a) => cluster::certs(a),
            Command::Who(a) => cluster::who(a).await,
            Command::Stop(a) => cluster::stop(a).await,
            Command::Watch(a) => watch::watch(a).await,
            Command::View(a) => view::view(a).await,
            Command::Record(a) => record::record(a).await,
            Command::Replay(a) => record::replay(a).await,
            Command::Inspect(a) => record::inspect(a),
            Command::Doctor(a) => doctor::doctor(a),
            Command::Report { title, out, stages, sections } => {
                print!("{}", dmcm::report::report_with_stages(&title, stages.as_deref(), &sections, &out)?);
                Ok(())
            }
            Command::Sine { experiment } => {
                let start = std::time::Instant::now();
                tokio::task::spawn_blocking(move || dmcm::sine::run(&experiment)).await??;
                eprintln!("done in {:.1} s", start.elapsed().as_secs_f64());
                Ok(())
            }
            Command::Go1 { what } => go1::go1(what).await,
            Command::Terrain { what } => go1::terrain(what),
            Command::Bench { what } => bench::bench(what).await,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_cli_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    /// Every subcommand, nested ones too, prints its help.
    #[test]
    fn run_help_lists_every_actor_kind() {
        let Err(e) = Cli::try_parse_from(["dmcm", "run", "--help"]) else { panic!("--help parsed as a command") };
        let help = e.render().to_string();
        for name in dmcm::registry::ActorKind::NAMES {
            assert!(help.contains(&format!("  {name} ")), "`{name}` missing from: {help}");
        }
    }

    #[test]
    fn every_subcommand_has_help() {
        fn paths(cmd: &clap::Command, prefix: Vec<String>, out: &mut Vec<Vec<String>>) {
            for sub in cmd.get_subcommands() {
                let mut path = prefix.clone();
                path.push(sub.get_name().to_string());
                out.push(path.clone());
                paths(sub, path, out);
            }
        }
        let mut all = Vec::new();
        paths(&Cli::command(), Vec::new(), &mut all);
        assert!(all.len() > 20, "{all:?}");
        for path in all {
            let args = std::iter::once("dmcm".to_string()).chain(path.iter().cloned()).chain(["--help".into()]);
            match Cli::try_parse_from(args) {
                Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelp => {
                    let help = e.render().to_string();
                    assert!(help.contains("Usage: dmcm"), "{path:?}: {help}");
                }
                Err(e) => panic!("{path:?} --help: {e}"),
                Ok(_) => panic!("{path:?} --help parsed as a command"),
            }
        }
    }
}
