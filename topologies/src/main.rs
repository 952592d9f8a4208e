//! `dmcm`: run a topology in one process, one actor of it over zenoh, a zenoh router,
//! record / replay / inspect MCAP streams, and benchmarks.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use dmcm::{bench, run_actor, run_in_process, runner, Topology};
use dmcm_common::bus::{self, Bus, InProcessBus, Mode, Pace, Qos, Recorded, Recorder, SharedBus, ZenohArgs, ZenohBus};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracing_subscriber::EnvFilter;

// Tasks are 600 kB buffers allocated and freed at kHz rates on several threads; glibc's
// allocator hands them back to the kernel and page-faults them in again every time.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(name = "dmcm", version, about = "Disentangled Multi-Context Meta-Learning as a distributed actor system")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// How to join zenoh (one conversion for every command: file, then flags).
#[derive(Args, Clone, Debug, Default)]
struct ZenohFlags {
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
    fn args(&self) -> ZenohArgs {
        ZenohArgs {
            config: self.config.clone(),
            mode: self.mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            multicast: self.multicast,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Run every actor of a topology in this process, on the in-process bus.
    Run {
        topology: PathBuf,
        /// Record every published message to this MCAP file.
        #[arg(long)]
        record: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Run one actor of a topology as this process, over zenoh.
    Actor {
        name: String,
        #[arg(long)]
        topology: PathBuf,
        #[command(flatten)]
        zenoh: ZenohFlags,
        #[arg(long)]
        json: bool,
    },
    /// Run a zenoh router for a cluster.
    Router {
        #[command(flatten)]
        zenoh: ZenohFlags,
    },
    /// Record everything published on zenoh under a key expression to MCAP.
    Record {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "dmcm/**")]
        key: String,
        /// Stop after this many messages.
        #[arg(long)]
        max_messages: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
        #[command(flatten)]
        zenoh: ZenohFlags,
        #[arg(long)]
        json: bool,
    },
    /// Publish an MCAP recording back over zenoh, on its recorded keys.
    Replay {
        file: PathBuf,
        /// As fast as possible instead of at the recorded pace.
        #[arg(long)]
        fast: bool,
        /// Speed factor at the recorded pace.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        #[command(flatten)]
        zenoh: ZenohFlags,
        #[arg(long)]
        json: bool,
    },
    /// Per channel of an MCAP file: schema, messages, bytes, first and last time.
    Inspect {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// List the actors of a run that are up (their liveliness tokens).
    Who {
        #[arg(long)]
        run: String,
        #[command(flatten)]
        zenoh: ZenohFlags,
        #[arg(long)]
        json: bool,
    },
    /// Ask every actor of a run to finish cleanly.
    Stop {
        #[arg(long)]
        run: String,
        #[command(flatten)]
        zenoh: ZenohFlags,
    },
    /// Check that libtorch and libmujoco are found and work on this machine.
    Doctor {
        #[arg(long)]
        json: bool,
    },
    /// The paper's sine-regression experiments (tables beside the paper's, CSV, PNG).
    Sine {
        #[command(subcommand)]
        experiment: dmcm::sine::Experiment,
    },
    /// Run a collection topology in this process and write its tasks to an MCAP dataset.
    Collect {
        topology: PathBuf,
        #[arg(long, default_value = "out/dataset.mcap")]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// The Go1 dynamics model.
    Go1 {
        #[command(subcommand)]
        what: Go1Command,
    },
    /// Terrains of the Go1 world.
    Terrain {
        #[command(subcommand)]
        what: TerrainCommand,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand)]
enum Go1Command {
    /// Read a meta-learner checkpoint on a collected dataset: self-adapted, zero-shot
    /// recombined and random-context losses, and the extracted contexts' disentanglement.
    Eval {
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long)]
        dataset: PathBuf,
        /// Points per adaptation (and as many to test on).
        #[arg(long, default_value_t = 100)]
        points: usize,
        /// Target tasks drawn (with repetition) from the dataset's grid.
        #[arg(long, default_value_t = 100)]
        tasks: usize,
        /// Context sets extracted per task.
        #[arg(long, default_value_t = 3)]
        sets: usize,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum TerrainCommand {
    /// Write a top view of one terrain as a PNG height map.
    Preview {
        id: u32,
        /// dynamics (44 terrains) or rl (58).
        #[arg(long, default_value = "dynamics", value_parser = parse_set)]
        set: dmcm_actors::go1::TerrainSet,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Pixels per 0.1 m heightfield cell.
        #[arg(long, default_value_t = 4.0)]
        px: f64,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// List a terrain set.
    List {
        #[arg(long, default_value = "dynamics", value_parser = parse_set)]
        set: dmcm_actors::go1::TerrainSet,
    },
}

fn parse_set(s: &str) -> Result<dmcm_actors::go1::TerrainSet, String> {
    match s {
        "dynamics" => Ok(dmcm_actors::go1::TerrainSet::Dynamics),
        "rl" => Ok(dmcm_actors::go1::TerrainSet::Rl),
        _ => Err(format!("`{s}` is not a terrain set (dynamics, rl)")),
    }
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Collector control steps per second per thread vs a bare MuJoCo loop (same model,
    /// same substeps, the same PD targets), for 1 and 2 threads.
    Sim {
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        #[arg(long, default_value_t = 5)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
    /// Task-message throughput: in-process, our zenoh path, raw zenoh.
    Bus {
        #[arg(long, default_value_t = 2000)]
        messages: u64,
        #[arg(long, default_value_t = 3)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
    /// The receiving process of `bench bus` (started by it).
    #[command(hide = true)]
    BusSink {
        #[arg(long)]
        listen: String,
        #[arg(long)]
        messages: u64,
        #[arg(long)]
        raw: bool,
    },
}

/// Runs a topology in this process on the in-process bus, recording everything to
/// `record` if given (the file is finished before the report is returned).
async fn run_here(topology: &Topology, record: Option<&std::path::Path>, doing: &str) -> Result<runner::RunReport> {
    let base: SharedBus = Arc::new(InProcessBus::new());
    let recorder = record.map(Recorder::create).transpose()?;
    let bus: SharedBus = match &recorder {
        Some(r) => Arc::new(Recorded::new(base, r.tap())),
        None => base,
    };
    runner::stop_on_ctrl_c(bus.clone(), topology.run.clone());
    let pb = spinner(&format!("{doing} {}", topology.run));
    let report = run_in_process(topology, bus.clone()).await;
    pb.finish_and_clear();
    drop(bus);
    if let Some(r) = recorder {
        let stats = r.finish()?;
        tracing::info!(messages = stats.messages, bytes = stats.bytes, "recording written");
    }
    Ok(report?)
}

fn print(json: bool, value: &impl serde::Serialize, text: impl FnOnce() -> String) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(value)?);
    } else {
        println!("{}", text());
    }
    Ok(())
}

fn spinner(msg: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new_spinner();
    pb.set_message(msg.to_string());
    pb.enable_steady_tick(Duration::from_millis(200));
    pb
}

fn report_text(r: &runner::RunReport) -> String {
    let mut s = format!("run {} on the {} bus: {:.2} s\n", r.run, r.bus, r.seconds);
    for (name, a) in &r.actors {
        s += &format!(
            "  {name} ({}): received {} rejected {} gaps {} duplicates {} restarts {}\n    {}\n",
            a.kind, a.received, a.rejected, a.gaps, a.duplicates, a.restarts, a.summary
        );
    }
    s
}

#[tokio::main]
async fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn")))
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Run { topology, record, json } => {
            let topology = Topology::load(&topology)?;
            let report = run_here(&topology, record.as_deref(), "running").await?;
            print(json, &report, || report_text(&report))
        }
        Command::Actor { name, topology, zenoh, json } => {
            let topology = Topology::load(&topology)?;
            let spec = topology.actor(&name)?.clone();
            let bus = ZenohBus::open(&zenoh.args()).await?;
            runner::stop_on_ctrl_c(Arc::new(bus.clone()), topology.run.clone());
            let report = run_actor(&topology, &spec, &bus).await;
            bus.close().await?;
            let report = report?;
            print(json, &report, || report_text(&report))
        }
        Command::Router { zenoh } => {
            let mut args = zenoh.args();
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
        Command::Record { out, key, max_messages, seconds, zenoh, json } => {
            let bus = ZenohBus::open(&zenoh.args()).await?;
            let recorder = Recorder::create(&out)?;
            let tap = recorder.tap();
            let mut sub = bus.subscribe(&key, Qos::Reliable { depth: 256 }).await?;
            let deadline = seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
            let pb = spinner(&format!("recording {key} to {}", out.display()));
            let mut n = 0u64;
            loop {
                if max_messages.is_some_and(|m| n >= m) {
                    break;
                }
                let left =
                    deadline.map(|d| d.saturating_duration_since(Instant::now())).unwrap_or(Duration::from_secs(3600));
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => break,
                    msg = tokio::time::timeout(left, sub.recv()) => match msg {
                        Ok(Some(msg)) => { tap.record(&msg.key, &msg.payload); n += 1; pb.set_message(format!("{n} messages")); }
                        Ok(None) => break,
                        Err(_) if deadline.is_some() => break,
                        Err(_) => {}
                    }
                }
            }
            pb.finish_and_clear();
            drop(tap);
            let stats = recorder.finish()?;
            bus.close().await?;
            print(json, &stats, || {
                format!(
                    "{}: {} messages, {} bytes, {} channels",
                    out.display(),
                    stats.messages,
                    stats.bytes,
                    stats.channels
                )
            })
        }
        Command::Replay { file, fast, speed, zenoh, json } => {
            let bus = ZenohBus::open(&zenoh.args()).await?;
            let pace = if fast { Pace::AsFastAsPossible } else { Pace::Recorded { speed } };
            let pb = spinner(&format!("replaying {}", file.display()));
            let stats = bus::replay(&file, &bus as &dyn Bus, pace).await?;
            pb.finish_and_clear();
            bus.close().await?;
            print(json, &stats, || format!("replayed {} messages, {} bytes", stats.messages, stats.bytes))
        }
        Command::Inspect { file, json } => {
            let channels = bus::inspect(&file).with_context(|| format!("inspecting {}", file.display()))?;
            let tasks = bus::read_tasks(&file).with_context(|| format!("reading tasks of {}", file.display()))?;
            let per_factor = bus::tasks_per_factor(tasks.iter().map(|(_, t)| t));
            let value = serde_json::json!({ "file": file, "channels": channels, "tasks": tasks.len(), "tasks_per_factor": per_factor });
            print(json, &value, || {
                let mut s =
                    format!("{:<56} {:<22} {:>9} {:>14} {:>10}\n", "channel", "schema", "messages", "bytes", "seconds");
                for c in &channels {
                    let secs = (c.last_ns.saturating_sub(c.first_ns)) as f64 / 1e9;
                    s +=
                        &format!("{:<56} {:<22} {:>9} {:>14} {:>10.3}\n", c.topic, c.schema, c.messages, c.bytes, secs);
                }
                for (factor, values) in &per_factor {
                    s += &format!(
                        "tasks per {factor}: {} values, {} to {} tasks each\n",
                        values.len(),
                        values.values().min().unwrap_or(&0),
                        values.values().max().unwrap_or(&0)
                    );
                    // Every value when they fit on a screen (the terrains do; 350 robots do not).
                    if values.len() <= 60 {
                        for (v, n) in values {
                            s += &format!("  {v:<40} {n}\n");
                        }
                    }
                }
                s
            })
        }
        Command::Who { run, zenoh, json } => {
            let bus = ZenohBus::open(&zenoh.args()).await?;
            tokio::time::sleep(Duration::from_millis(300)).await;
            let up = bus.alive(&dmcm_common::topics::alive_pattern(&run)).await?;
            bus.close().await?;
            let value = serde_json::json!({ "run": run, "alive": up });
            print(json, &value, || up.join("\n"))
        }
        Command::Stop { run, zenoh } => {
            let bus = ZenohBus::open(&zenoh.args()).await?;
            runner::publish_stop(&bus, &run, "cli", "dmcm stop").await?;
            tokio::time::sleep(Duration::from_millis(500)).await;
            bus.close().await?;
            Ok(())
        }
        Command::Sine { experiment } => {
            let start = Instant::now();
            tokio::task::spawn_blocking(move || dmcm::sine::run(&experiment)).await??;
            eprintln!("done in {:.1} s", start.elapsed().as_secs_f64());
            Ok(())
        }
        Command::Doctor { json } => {
            let d = dmcm::doctor::run()?;
            print(json, &d, || {
                format!(
                    "libtorch: ok (cuda {} with {} devices, {} threads; d/dx x^3 = {}, d2/dx2 = {} at x = 2)\n\
                     libmujoco {}: ok (ball at {:.3} m after 0.2 s of free fall from 1 m)",
                    d.libtorch.cuda_available,
                    d.libtorch.cuda_devices,
                    d.libtorch.threads,
                    d.libtorch.first_order,
                    d.libtorch.second_order,
                    d.mujoco.version,
                    d.mujoco.ball_height_after_0_2_s
                )
            })
        }
        Command::Bench { what: BenchCommand::Bus { messages, reps, json } } => {
            let pb = spinner("bench bus");
            let b = bench::bench_bus(messages, reps.max(1), &pb).await?;
            pb.finish_and_clear();
            print(json, &b, || {
                format!(
                    "task: {} ({} bytes encoded)\nencode {:.1} us, decode {:.1} us (medians)\n\
                     {:<28} {:>10} {:>12}\n{:<28} {:>10.0} {:>12.0}\n{:<28} {:>10.0} {:>12.0}\n{:<28} {:>10.0} {:>12.0}\n\
                     ours / raw zenoh: {:.1} %",
                    b.task_shape, b.task_bytes, b.encode_us_median, b.decode_us_median,
                    "path", "MB/s", "messages/s",
                    "in-process bus", b.in_process.mb_per_s, b.in_process.messages_per_s,
                    "zenoh tcp loopback (ours)", b.zenoh.mb_per_s, b.zenoh.messages_per_s,
                    "zenoh tcp loopback (raw)", b.zenoh_raw.mb_per_s, b.zenoh_raw.messages_per_s,
                    100.0 * b.zenoh_vs_raw
                )
            })
        }
        Command::Collect { topology, out, json } => {
            let topology = Topology::load(&topology)?;
            if let Some(dir) = out.parent() {
                std::fs::create_dir_all(dir)?;
            }
            let report = run_here(&topology, Some(&out), "collecting").await?;
            let summary = dmcm::go1_cli::summarize_dataset(&out)?;
            let value = serde_json::json!({ "dataset": out, "run": report, "summary": summary });
            print(json, &value, || {
                format!("{}{}: {}", report_text(&report), out.display(), dmcm::go1_cli::dataset_text(&summary))
            })
        }
        Command::Go1 { what: Go1Command::Eval { checkpoint, dataset, points, tasks, sets, json } } => {
            let e =
                tokio::task::spawn_blocking(move || dmcm::go1_eval::eval(&checkpoint, &dataset, points, tasks, sets))
                    .await??;
            print(json, &e, || dmcm::go1_eval::text(&e))
        }
        Command::Terrain { what: TerrainCommand::Preview { id, set, seed, px, out } } => {
            let out = out.unwrap_or_else(|| PathBuf::from(format!("out/terrain-{}-{id:02}.png", set.name())));
            if let Some(dir) = out.parent() {
                std::fs::create_dir_all(dir)?;
            }
            let t = dmcm::go1_cli::terrain_preview(set, id, seed, px, &out)?;
            println!("{} terrain {id} ({}, friction {:.2}): {}", set.name(), t.spec.label(), t.friction, out.display());
            Ok(())
        }
        Command::Terrain { what: TerrainCommand::List { set } } => {
            for s in dmcm_actors::go1::terrain::terrain_set(set)? {
                println!(
                    "{:>3}  {:<12} level {:<6} difficulty {}  {}",
                    s.id,
                    s.kind.name(),
                    s.level,
                    s.difficulty,
                    s.label()
                );
            }
            Ok(())
        }
        Command::Bench { what: BenchCommand::Sim { steps, reps, json } } => {
            let pb = spinner("bench sim");
            let b =
                tokio::task::spawn_blocking(move || dmcm::go1_cli::bench_sim(&[1, 2], steps, reps.max(1))).await??;
            pb.finish_and_clear();
            print(json, &b, || {
                let mut s = format!(
                    "{} at {} s physics, {} substeps, {} control steps x {} reps (medians, per thread)\n{:<8} {:>18} {:>14} {:>8}\n",
                    b.terrain, b.physics_dt, b.substeps, b.control_steps, b.reps, "threads", "collector steps/s", "bare steps/s", "ratio"
                );
                for r in &b.rates {
                    s += &format!(
                        "{:<8} {:>18.0} {:>14.0} {:>7.1} %\n",
                        r.threads,
                        r.collector_steps_per_s,
                        r.bare_steps_per_s,
                        100.0 * r.ratio
                    );
                }
                s
            })
        }
        Command::Bench { what: BenchCommand::BusSink { listen, messages, raw } } => {
            let v = bench::bus_sink(&listen, messages, raw).await?;
            println!("{v}");
            Ok(())
        }
    }
}
