//! `dmcm bench sim|bus|stream|store|meta|ppo`: the collector against bare MuJoCo, the bus against raw
//! zenoh, and a long stream through a stateful actor.

use super::output::{print, spinner};
use anyhow::Result;
use clap::Subcommand;
use dmcm::bench;

#[derive(Subcommand)]
pub enum BenchCommand {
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
    /// 1, 2 and 4 collector processes feeding one consumer and one recorder over a router:
    /// tasks/s, router MB/s, CPU per process, the 4-to-1 scaling ratio and the ingest limit.
    Cluster {
        /// Tasks in all, for each collector count.
        #[arg(long, default_value_t = 48)]
        tasks: u32,
        /// Control steps per task (the paper's 2000: 40 s).
        #[arg(long, default_value_t = 2000)]
        control_steps: u32,
        #[arg(long)]
        json: bool,
    },
    /// Mutation fuzzing of the message codec and the topology parser for a fixed budget:
    /// inputs tried, accepted, refused and panics found (panicking inputs are kept).
    Fuzz {
        /// Seconds per target.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// At most this many inputs per target.
        #[arg(long, default_value_t = u64::MAX)]
        max_inputs: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The topology files to start from.
        #[arg(long, default_value = "data/topologies")]
        topologies: std::path::PathBuf,
        /// Where panicking inputs are written.
        #[arg(long, default_value = "out/fuzz-panics")]
        keep: std::path::PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// A stream of sine tasks through the stateful `task_stats` reducer, at several
    /// lengths: wall time and time per task (flat when snapshots cost O(stream)).
    Stream {
        /// Stream lengths, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "100000,300000,1000000")]
        tasks: Vec<u64>,
        #[arg(long)]
        json: bool,
    },
    /// Go1-sized tasks into the meta-learner's task store vs plain decoding of the same
    /// messages, the store's bytes per sample, and a meta-batch draw.
    Store {
        #[arg(long, default_value_t = 220)]
        tasks: usize,
        #[arg(long, default_value_t = 5)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
    /// One DMCM meta-step at the paper's Go1 setting (35 tasks x 700 points,
    /// 512-256-128-64, 10 inner steps) against libtorch matrix products of the same
    /// shapes on the same threads: achieved FLOP rate over that rate (`flops_ratio`).
    Meta {
        #[arg(long, default_value_t = 700)]
        points: usize,
        /// Timed meta-steps per thread count (after one warm-up step).
        #[arg(long, default_value_t = 2)]
        steps: usize,
        /// libtorch thread counts to time, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<i32>,
        /// How carried contexts enter the meta-gradient: detached or differentiable.
        #[arg(long, default_value = "detached", value_parser = parse_carry)]
        carry: dmcm_actors::meta::Carry,
        #[arg(long)]
        json: bool,
    },
    /// Env steps per second of the whole PPO training loop (simulation, inference,
    /// update) against the bare simulation of the same worlds in the same run (`ratio`,
    /// goal >= 0.6), on 1 and 2 threads.
    Ppo {
        #[arg(long, default_value_t = 256)]
        envs: usize,
        /// Timed PPO iterations per thread count (after one warm-up iteration).
        #[arg(long, default_value_t = 10)]
        iterations: u64,
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// The update's weight products: `auto` (the training's default: bf16 on a CPU
        /// with bf16 dot products, else f32), `f32` or `bf16` (mixed precision).
        #[arg(long, default_value = "auto")]
        update_precision: dmcm_actors::ppo::UpdatePrecision,
        /// The update's actor and critic side by side on threads of their own (`apart`,
        /// default) or one after the other on all threads (`together`, for comparison).
        #[arg(long, default_value = "apart")]
        update_threads: dmcm_actors::ppo::UpdateThreads,
        /// Step the whole env between the policy's forwards on one thread, as the rollout
        /// did before each thread took its own share of the worlds (for comparison).
        #[arg(long)]
        whole_env: bool,
        #[arg(long)]
        json: bool,
    },
    /// The fault matrix, every party a `dmcm` process: router restarted, links cut and
    /// throttled between separate hosts (network namespaces, as root), publisher and
    /// recorder restarted, a fault past the recovery cache; per case tasks sent, received,
    /// recovered, duplicated, lost and seconds to recover; then the throughput of our
    /// zenoh path with recovery on against off (`recovery_vs_plain`, goal >= 0.8).
    Faults {
        /// Tasks per case (50-sample synthetic tasks, 15.6 KB).
        #[arg(long, default_value_t = 3000)]
        tasks: u64,
        /// Tasks a second the publisher sends (a collector's pace, not the bus's).
        #[arg(long, default_value_t = 300.0)]
        rate: f64,
        /// Messages per throughput run.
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
        /// Plain zenoh subscribers (the sender's `--no-recovery` run).
        #[arg(long)]
        no_recovery: bool,
        /// Listen over TLS with the certificates `dmcm certs` wrote into this folder.
        #[arg(long)]
        tls_dir: Option<std::path::PathBuf>,
    },
}

pub async fn bench(what: BenchCommand) -> Result<()> {
    match what {
        BenchCommand::Bus { messages, reps, json } => {
            let pb = spinner("bench bus");
            let b = bench::bench_bus(messages, reps.max(1), &pb).await?;
            pb.finish_and_clear();
            print(json, &b, || {
                format!(
                    "task: {} ({} bytes encoded)\nencode {:.1} us, decode {:.1} us (medians)\n\
                     {:<28} {:>10} {:>12}\n{:<28} {:>10.0} {:>12.0}\n{:<28} {:>10.0} {:>12.0}\n{:<28} {:>10.0} {:>12.0}\n\
                     {:<28} {:>10.0} {:>12.0}\n{:<28} {:>10.0} {:>12.0}\n\
                     ours / raw zenoh: {:.1} %; TLS / TCP: {:.1} %; recovery on / off: {:.1} %",
                    b.task_shape, b.task_bytes, b.encode_us_median, b.decode_us_median,
                    "path", "MB/s", "messages/s",
                    "in-process bus", b.in_process.mb_per_s, b.in_process.messages_per_s,
                    "zenoh tcp loopback (ours)", b.zenoh.mb_per_s, b.zenoh.messages_per_s,
                    "zenoh tcp loopback (raw)", b.zenoh_raw.mb_per_s, b.zenoh_raw.messages_per_s,
                    "zenoh tcp, recovery off", b.zenoh_no_recovery.mb_per_s, b.zenoh_no_recovery.messages_per_s,
                    "zenoh tls loopback (ours)", b.zenoh_tls.mb_per_s, b.zenoh_tls.messages_per_s,
                    100.0 * b.zenoh_vs_raw, 100.0 * b.tls_vs_tcp, 100.0 * b.recovery_vs_plain
                )
            })
        }
        BenchCommand::Sim { steps, reps, json } => {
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
        BenchCommand::Stream { tasks, json } => {
            let pb = spinner("bench stream");
            let b = dmcm::bench_stream::bench_stream(&tasks).await?;
            pb.finish_and_clear();
            print(json, &b, || {
                let mut s = format!(
                    "{:>10} {:>10} {:>12} {:>10} {:>16} {:>12}\n",
                    "tasks", "seconds", "us/task", "snapshots", "largest (bytes)", "snapshot ms"
                );
                for r in &b.runs {
                    s += &format!(
                        "{:>10} {:>10.2} {:>12.2} {:>10} {:>16} {:>12.1}\n",
                        r.tasks, r.seconds, r.us_per_task, r.snapshots, r.largest_snapshot_bytes, r.snapshot_ms
                    );
                }
                s + &format!("time per task, longest / shortest stream: {:.2}", b.per_task_ratio)
            })
        }
        BenchCommand::Meta { points, steps, threads, carry, json } => {
            let pb = spinner("bench meta");
            let b = tokio::task::spawn_blocking(move || dmcm::bench_meta::bench_meta(points, steps, &threads, carry))
                .await??;
            pb.finish_and_clear();
            print(json, &b, || {
                let mut out = format!(
                    "DMCM meta-step ({:?} carry), {} tasks x {} points, hidden {:?}, {} inner steps (counted FLOPs: weight products and their backward)\n",
                    b.carry, b.tasks_per_step, b.points, b.hidden, b.inner_steps
                );
                for r in &b.runs {
                    out += &format!(
                        "  {} thread(s): {:.2} s per meta-step, {:.1} GFLOP, {:.1} GFLOP/s; matmuls of the same shapes {:.1} GFLOP/s; ratio {:.2}\n",
                        r.threads, r.meta_step_s, r.meta_step_gflop, r.achieved_gflops, r.matmul_gflops, r.flops_ratio
                    );
                }
                out + &format!("flops_ratio (best) {:.2} (goal >= 0.5)", b.flops_ratio)
            })
        }
        BenchCommand::Ppo { envs, iterations, threads, update_precision, update_threads, whole_env, json } => {
            use dmcm::bench_ppo::RolloutSteps;
            let steps = if whole_env { RolloutSteps::Whole } else { RolloutSteps::Parts };
            let pb = spinner("bench ppo");
            let b = tokio::task::spawn_blocking(move || {
                dmcm::bench_ppo::bench_ppo(envs, iterations, &threads, update_precision, update_threads, steps)
            })
            .await??;
            pb.finish_and_clear();
            print(json, &b, || {
                let mut out = format!(
                    "PPO training loop vs bare simulation, {} worlds x {} steps per iteration, {} iterations, update in {:?} with the networks {:?}, rollout in {:?}\n",
                    b.envs, b.horizon, b.iterations, b.update_precision, b.update_threads, b.rollout_steps
                );
                for r in &b.runs {
                    out += &format!(
                        "  {} thread(s): training {:.0} env steps/s ({:.0} % env steps, {:.0} % update, {:.0} % inference and the rest), env alone {:.0}, bare simulation {:.0} steps/s standing (ratio {:.2}), {:.0} replaying the loop's actions (ratio {:.2})\n",
                        r.threads, r.train_steps_per_s, 100.0 * r.env_share, 100.0 * r.update_share,
                        100.0 * (1.0 - r.env_share - r.update_share), r.env_steps_per_s, r.sim_steps_per_s, r.ratio,
                        r.replay_steps_per_s, r.ratio_same_actions
                    );
                }
                out + &format!(
                    "ratio ({} threads) {:.2} (goal >= 0.6)",
                    b.runs.last().map_or(0, |r| r.threads),
                    b.ratio
                )
            })
        }
        BenchCommand::Store { tasks, reps, json } => {
            let pb = spinner("bench store");
            let b = tokio::task::spawn_blocking(move || dmcm::bench_store::bench_store(tasks, reps)).await??;
            pb.finish_and_clear();
            print(json, &b, || {
                format!(
                    "{} tasks of {} bytes (2000 x 45 + 2000 x 33 f32), medians of the repetitions\n\
                     plain decode, tasks kept {:.1} us/task, tasks dropped {:.1} us/task; ingest into the store {:.1} us/task\n\
                     ingest / decode rate {:.2} (goal >= 0.8); against decoding into dropped tasks {:.2}\n\
                     store {} bytes for {} samples: {:.3} x the 312 raw bytes per sample (goal <= 1.15)\n\
                     meta-batch draw (35 tasks x 700 + 700 points): {:.2} ms",
                    b.tasks, b.message_bytes, b.decode_us_per_task, b.decode_dropped_us_per_task, b.ingest_us_per_task,
                    b.ingest_vs_decode_ratio, b.ingest_vs_decode_dropped_ratio,
                    b.store_bytes, b.samples, b.bytes_per_sample_ratio, b.draw_ms_per_meta_batch
                )
            })
        }
        BenchCommand::Cluster { tasks, control_steps, json } => {
            let pb = spinner("bench cluster");
            let b = tokio::task::spawn_blocking(move || dmcm::bench_cluster::bench_cluster(tasks, control_steps, &pb))
                .await??;
            print(json, &b, || {
                let mut lines = vec![format!(
                    "{:<10} {:>9} {:>6} {:>8} {:>8} {:>10} {:>22} {:>9} {:>9} {:>8}",
                    "producer",
                    "processes",
                    "tasks",
                    "seconds",
                    "tasks/s",
                    "router MB/s",
                    "CPU s per producer",
                    "consumer",
                    "recorder",
                    "router"
                )];
                for r in &b.runs {
                    let cpu: Vec<String> = r.cpu_s_producers.iter().map(|c| format!("{c:.1}")).collect();
                    lines.push(format!(
                        "{:<10} {:>9} {:>6} {:>8.1} {:>8.2} {:>10.1} {:>22} {:>9.1} {:>9.1} {:>8.1}",
                        r.producer,
                        r.producers,
                        r.tasks,
                        r.seconds,
                        r.tasks_per_s,
                        r.router_in_mb_per_s,
                        cpu.join(" "),
                        r.cpu_s_consumer,
                        r.cpu_s_recorder,
                        r.cpu_s_router
                    ));
                }
                lines.push(format!(
                    "scaling_ratio (4 / 1 collector processes): {:.2} on {} cores; ingest limit {:.0} tasks/s",
                    b.scaling_ratio, b.cores, b.ingest_limit_tasks_per_s
                ));
                lines.join("\n")
            })
        }
        BenchCommand::Fuzz { seconds, max_inputs, seed, topologies, keep, json } => {
            let pb = spinner("bench fuzz");
            let tallies =
                tokio::task::spawn_blocking(move || dmcm::fuzz::fuzz(seconds, max_inputs, seed, &topologies, &keep))
                    .await??;
            pb.finish_and_clear();
            let panics: u64 = tallies.iter().map(|t| t.panics).sum();
            print(
                json,
                &serde_json::json!({ "seconds_per_target": seconds, "seed": seed, "targets": tallies, "panics": panics }),
                || {
                    let mut lines = vec![format!(
                        "{:<10} {:>10} {:>10} {:>10} {:>7} {:>10}",
                        "target", "inputs", "accepted", "refused", "panics", "inputs/s"
                    )];
                    for t in &tallies {
                        lines.push(format!(
                            "{:<10} {:>10} {:>10} {:>10} {:>7} {:>10.0}",
                            t.target, t.inputs, t.accepted, t.refused, t.panics, t.inputs_per_s
                        ));
                        for k in &t.kept {
                            lines.push(format!("  panicking input kept: {}", k.display()));
                        }
                    }
                    lines.join("\n")
                },
            )
        }
        BenchCommand::Faults { tasks, rate, messages, reps, json } => {
            let pb = spinner("bench faults");
            let b = dmcm::bench_faults::bench_faults(tasks, rate, messages, reps, &pb).await?;
            pb.finish_and_clear();
            print(json, &b, || faults_table(&b))
        }
        BenchCommand::BusSink { listen, messages, raw, no_recovery, tls_dir } => {
            let v = bench::bus_sink(&listen, messages, raw, !no_recovery, tls_dir.as_deref()).await?;
            println!("{v}");
            Ok(())
        }
    }
}

fn parse_carry(s: &str) -> Result<dmcm_actors::meta::Carry, String> {
    match s {
        "detached" => Ok(dmcm_actors::meta::Carry::Detached),
        "differentiable" => Ok(dmcm_actors::meta::Carry::Differentiable),
        _ => Err(format!("`{s}` is not a carry mode (detached, differentiable)")),
    }
}

fn faults_table(b: &dmcm::bench_faults::FaultsBench) -> String {
    let mut s = format!(
        "{} tasks a case at {} a second\n{:<26} {:<9} {:>5} {:>8} {:>9} {:>10} {:>5} {:>5} {:>10} {:>7} {:>9}\n",
        b.tasks,
        b.rate_per_s,
        "case",
        "place",
        "sent",
        "received",
        "recovered",
        "dup.dropped",
        "dup.",
        "lost",
        "recover s",
        "digest",
        "expected"
    );
    for c in &b.cases {
        s += &format!(
            "{:<26} {:<9} {:>5} {:>8} {:>9} {:>10} {:>5} {:>5} {:>10.2} {:>7} {:>9}\n",
            c.name,
            c.place,
            c.sent,
            c.received,
            c.recovered,
            c.duplicates_dropped,
            c.duplicated,
            c.lost,
            c.seconds_to_recover,
            if c.digest_matches_clean { "same" } else { "differs" },
            if c.as_expected { "yes" } else { "NO" }
        );
        if let Some(e) = &c.receiver_error {
            s += &format!("  receiver: {e}\n");
        }
    }
    for k in &b.skipped {
        s += &format!("skipped: {k}\n");
    }
    s + &format!(
        "throughput, recovery on / off: {:.0} / {:.0} MB/s = {:.1} %",
        b.throughput_recovery_on.mb_per_s,
        b.throughput_recovery_off.mb_per_s,
        100.0 * b.recovery_vs_plain
    )
}
