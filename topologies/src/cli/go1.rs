//! `dmcm go1 eval|compare|matrix|online|policy-eval|curves|ppo-curves` and `dmcm terrain list|preview`.

use super::output::{print, spinner};
use anyhow::{Context, Result};
use clap::Subcommand;
use dmcm_actors::go1::TerrainSet;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum Go1Command {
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
        /// Adapt the contexts in this order at test time (names, e.g. `robot,terrain`)
        /// instead of the checkpoint's.
        #[arg(long, value_delimiter = ',')]
        eval_order: Vec<String>,
        /// Skip the shares of contexts extracted along chains (most of the run's time on
        /// a large grid); the own-sample shares are still read.
        #[arg(long)]
        no_chains: bool,
        /// Read only the pool readings (self-adapted, recombined, other values), no
        /// context shares: at 700 points this saves about 35 min on a 352-task grid.
        #[arg(long)]
        no_shares: bool,
        #[arg(long)]
        json: bool,
    },
    /// Two checkpoints (e.g. DMCM and CAVIA on the same data) self-adapted on the same
    /// targets and test points of a dataset: both losses and the paired difference.
    Compare {
        #[arg(long)]
        a: PathBuf,
        #[arg(long)]
        b: PathBuf,
        #[arg(long)]
        dataset: PathBuf,
        /// Points per adaptation (and as many to test on).
        #[arg(long, default_value_t = 100)]
        points: usize,
        /// Target tasks drawn (with repetition) from the dataset's grid.
        #[arg(long, default_value_t = 100)]
        tasks: usize,
        /// Adapt model a's contexts in this order at test time (names, e.g.
        /// `robot,terrain`) instead of its checkpoint's.
        #[arg(long, value_delimiter = ',')]
        a_eval_order: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// The paper's cross-context matrix: every dataset's terrain context with every
    /// dataset's robot context, on every dataset of a small recording (e.g. flat / wavy
    /// x +1.5 kg / none from dynamics/go1-collect-matrix.toml); text, CSV and a heat map.
    Matrix {
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long)]
        dataset: PathBuf,
        /// Points per adaptation (and as many to test on), from one window.
        #[arg(long, default_value_t = 700)]
        points: usize,
        /// The window the points come from, seconds of the 40 s rollout.
        #[arg(long, default_value_t = 20.0)]
        window_s: f64,
        #[arg(long, default_value_t = 10)]
        trials: usize,
        /// Write `matrix.csv` and `matrix.png` here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Adapt the contexts in this order at test time (names, e.g. `robot,terrain`)
        /// instead of the checkpoint's.
        #[arg(long, value_delimiter = ',')]
        eval_order: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// Contexts adapted online: the walking policy walks, a payload is attached
    /// mid-episode, and the robot context is re-adapted from a sliding window of its own
    /// transitions; how it moves from the old robot's offline context to the new one's,
    /// and the adaptation's time per update against its cadence.
    Online {
        /// The dynamics model (a DMCM or CAVIA meta-learner checkpoint).
        #[arg(long, default_value = "data/results/go1/walker/dmcm-1500.ckpt")]
        dynamics: PathBuf,
        /// The walking policy (a PPO checkpoint without contexts: the one that collected the
        /// dynamics model's data), under its own training command range.
        #[arg(long, default_value = "data/results/go1/walk/sweep/seed-1/walk-1500.ckpt")]
        walker: PathBuf,
        /// Dynamics terrain id (0: flat).
        #[arg(long, default_value_t = 0)]
        terrain: u32,
        /// Payload attached (kg).
        #[arg(long, default_value_t = 6.0)]
        payload: f64,
        /// When it is attached (s).
        #[arg(long, default_value_t = 10.0)]
        change_at: f64,
        #[arg(long, default_value_t = 30.0)]
        seconds: f64,
        /// Transitions in the window.
        #[arg(long, default_value_t = 100)]
        window: usize,
        /// Transitions between updates (10: every 0.2 s).
        #[arg(long, default_value_t = 10)]
        every: usize,
        /// Sequential rounds per update (the paper's S_adapt: 10).
        #[arg(long, default_value_t = 10)]
        rounds: usize,
        /// Contexts adapted online (repeatable); the others stay at the old robot's offline values.
        #[arg(long = "adapt", default_value = "robot")]
        adapt: Vec<String>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write every update's row here (CSV).
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Plot the online context's distance to the new robot's over time here (PNG).
        #[arg(long)]
        png: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The paper's policy evaluation: trials on the steepest stair (0.27 m), an OOD random
    /// terrain, OOD robots on that stair, and payloads 0/3/6/9 kg on 5 cm stairs; success
    /// counter, velocity RMSE, reward, lifespan and distance beside the paper's numbers.
    PolicyEval {
        /// A PPO learner's `policy_path` checkpoint, or `trot` (the naive collection policy).
        #[arg(long)]
        policy: String,
        /// Trials per condition (the paper: 2000).
        #[arg(long, default_value_t = 2000)]
        trials: usize,
        #[arg(long, default_value_t = 20.0)]
        episode_s: f64,
        #[arg(long, default_value_t = 2)]
        threads: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The conditions run when none is named: `paper` (its tables), `walk` (the
        /// default robot walking ahead at 0.5-1.0 m/s on flat ground and 4 cm waves) or
        /// `rl-walk` (the same with a robot of the paper's RL range per trial).
        #[arg(long, value_enum, default_value = "paper")]
        suite: dmcm::go1_policy_eval::Suite,
        /// Conditions to run by name, of any suite (repeatable).
        #[arg(long = "condition")]
        conditions: Vec<String>,
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Write the first `--watch` trials of each condition here, as an MCAP that
        /// Foxglove draws (the trunk's pose at 50 Hz, its box and the stairs).
        #[arg(long)]
        trajectories: Option<PathBuf>,
        #[arg(long, default_value_t = 3)]
        watch: usize,
        /// A policy that reads contexts: the dynamics model (a meta-learner checkpoint)
        /// that adapts them before each trial, on the trot's task in the trial's world.
        #[arg(long)]
        dynamics: Option<PathBuf>,
        /// The policy that walks for the context data (a PPO checkpoint without contexts,
        /// e.g. the one that collected the dynamics model's data), under its own training
        /// command range; the trot under the paper's ranges if left out.
        #[arg(long)]
        context_policy: Option<PathBuf>,
        /// Seconds of that task (the paper's tasks: 40 s, 2000 samples).
        #[arg(long, default_value_t = 40.0)]
        context_s: f64,
        /// Points adapted on (the paper: 700).
        #[arg(long, default_value_t = 700)]
        context_points: usize,
        /// Wrong contexts on purpose: the robot contexts adapted on the trial's robot
        /// carrying this payload (kg) instead (the paper's body height against the mass
        /// context).
        #[arg(long)]
        robot_context_payload: Option<f64>,
        /// Wrong contexts on purpose: the robot contexts adapted on a robot of the paper's
        /// RL range drawn per trial (the paper's "randomly selected robot-specific contexts").
        #[arg(long)]
        robot_context_random: bool,
        /// Wrong contexts on purpose: the terrain contexts adapted on this terrain
        /// instead, as `SET:ID` (e.g. `rl:6`, the 4 cm waves; `eval:0`, the high stair).
        #[arg(long, value_parser = parse_terrain)]
        terrain_context_from: Option<(dmcm_actors::go1::TerrainSet, u32)>,
        /// Contexts adapted online: from the start contexts, the `--online-adapt`
        /// contexts are re-adapted on a window of this many of the trial's own newest
        /// transitions while it walks (needs --dynamics).
        #[arg(long)]
        online_window: Option<usize>,
        /// New transitions between two online adaptations (10: every 200 ms).
        #[arg(long, default_value_t = 10)]
        online_every: usize,
        /// Sequential rounds per online adaptation (with one online context, one is the same).
        #[arg(long, default_value_t = 1)]
        online_rounds: usize,
        /// Contexts adapted online (repeatable); the others keep their start values.
        #[arg(long = "online-adapt", default_value = "robot")]
        online_adapt: Vec<String>,
        /// Online contexts older than this (s) are not used: the policy falls back to the
        /// start contexts and counts it.
        #[arg(long, default_value_t = 0.5)]
        online_max_age_s: f64,
        #[arg(long)]
        json: bool,
    },
    /// Plot learning curves (the meta-learner's `curve_csv` files: e.g. DMCM and CAVIA):
    /// losses with intervals, and the recombined-minus-random gap beside (`OUT-gap.png`).
    Curves {
        /// Curve CSVs, one per run; each run is labelled by its file name.
        #[arg(long = "csv", required = true)]
        csvs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Plot PPO training curves (the PPO learner's `curve_path` files) over wall time:
    /// `OUT-return.png`, `OUT-length.png`, `OUT-rmse.png`, `OUT-level.png`.
    PpoCurves {
        /// Curve CSVs, one per run; each run is labelled by its file name.
        #[arg(long = "csv", required = true)]
        csvs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Adapt a dynamics model's contexts on a robot's own log: a recording of the robot
    /// bridge (`robot_state` and `joint_targets`), its first `--seconds`; prints them
    /// and the `contexts = [...]` line a `go1_controller` reads.
    Adapt {
        #[arg(long)]
        log: PathBuf,
        /// A meta-learner checkpoint of the Go1 dynamics model.
        #[arg(long)]
        dynamics: PathBuf,
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// Points adapted on (default: half the log's rows, at most 700).
        #[arg(long)]
        points: Option<usize>,
        /// The terrain context from this log instead (another ground, e.g. stairs).
        #[arg(long)]
        terrain_from: Option<PathBuf>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Read the contexts against this many offline readings of the same robot (and
        /// as many of the nominal Go1): the robot of `--robot-from`.
        #[arg(long, requires = "robot_from")]
        offline: Option<usize>,
        /// The bridge topology the log was recorded from: its `mujoco_robot`'s ground and
        /// robot with its `go1_controller`'s gains.
        #[arg(long, requires = "offline")]
        robot_from: Option<PathBuf>,
        /// Where the trunk's velocity comes from: the simulator's truth (where the states
        /// carry it) or the controller's estimates (`auto`: truth if the log has it).
        #[arg(long, value_enum, default_value = "auto")]
        velocity: dmcm::go1_adapt::Velocity,
        /// Who walks the offline readings: the naive trot as `dmcm go1 eval` reads a task
        /// (40 s, 700 points), or the controller's policy as the log was made.
        #[arg(long, value_enum, default_value = "trot")]
        offline_walker: dmcm::go1_adapt_spread::OfflineWalker,
        #[arg(long)]
        json: bool,
    },
    /// Write a PPO policy for use outside dmcm: `policy.pt` (TorchScript), `policy.onnx`,
    /// the estimator alone likewise where it has one, and `policy.json`, the interface
    /// (docs/deploy.md).
    Export {
        /// A PPO learner's `policy_path` checkpoint.
        #[arg(long)]
        policy: PathBuf,
        /// The folder to write (made if missing; files of the same names are replaced).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
pub enum TerrainCommand {
    /// Write a top view of one terrain as a PNG height map.
    Preview {
        id: u32,
        /// dynamics (44 terrains) or rl (58).
        #[arg(long, default_value = "dynamics", value_parser = parse_set)]
        set: TerrainSet,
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
        set: TerrainSet,
    },
}

fn parse_set(s: &str) -> Result<TerrainSet, String> {
    match s {
        "dynamics" => Ok(TerrainSet::Dynamics),
        "rl" => Ok(TerrainSet::Rl),
        "eval" => Ok(TerrainSet::Eval),
        _ => Err(format!("`{s}` is not a terrain set (dynamics, rl, eval)")),
    }
}

pub async fn go1(what: Go1Command) -> Result<()> {
    match what {
        Go1Command::Eval { checkpoint, dataset, points, tasks, sets, eval_order, no_chains, no_shares, json } => {
            let shares = dmcm::go1_eval::Shares::from_flags(no_shares, no_chains);
            let pb = spinner("go1 eval");
            let shown = pb.clone();
            let e = tokio::task::spawn_blocking(move || {
                let mut progress = |what: &str| shown.set_message(format!("go1 eval: {what}"));
                dmcm::go1_eval::eval(&checkpoint, &dataset, points, tasks, sets, &eval_order, shares, &mut progress)
            })
            .await?;
            pb.finish_and_clear();
            let e = e?;
            print(json, &e, || dmcm::go1_eval::text(&e))
        }
        Go1Command::Compare { a, b, dataset, points, tasks, a_eval_order, json } => {
            let c = tokio::task::spawn_blocking(move || {
                dmcm::go1_compare::compare(&a, &b, &dataset, points, tasks, &a_eval_order)
            })
            .await??;
            print(json, &c, || dmcm::go1_compare::text(&c))
        }
        Go1Command::PolicyEval {
            policy,
            suite,
            trials,
            episode_s,
            threads,
            seed,
            conditions,
            csv,
            trajectories,
            watch,
            dynamics,
            context_policy,
            context_s,
            context_points,
            robot_context_payload,
            robot_context_random,
            terrain_context_from,
            online_window,
            online_every,
            online_rounds,
            online_adapt,
            online_max_age_s,
            json,
        } => {
            let online = online_window.map(|window| dmcm_actors::ppo::OnlineReading {
                settings: dmcm_actors::meta::online::OnlineSettings {
                    window,
                    every: online_every,
                    rounds: online_rounds,
                    adapt: online_adapt,
                },
                max_age_s: online_max_age_s,
            });
            let keep = if trajectories.is_some() { watch } else { 0 };
            if context_s.is_nan() || context_s <= 0.0 {
                anyhow::bail!("--context-s must be positive, not {context_s}");
            }
            let data = dmcm_actors::ppo::ContextData {
                steps: (context_s / dmcm_actors::go1::world::CONTROL_DT).round() as u64,
                points: context_points,
                ..Default::default()
            };
            let pb = spinner("policy-eval");
            let shown = pb.clone();
            let e = tokio::task::spawn_blocking(move || {
                let walker = context_policy.as_deref();
                if walker.is_some() && dynamics.is_none() {
                    anyhow::bail!("--context-policy walks for a dynamics model's contexts: give --dynamics too");
                }
                let origin = dmcm_actors::ppo::ContextOrigin {
                    payload_kg: robot_context_payload,
                    robot: robot_context_random.then_some(dmcm_actors::go1::PropertySet::Rl),
                    terrain: terrain_context_from,
                };
                if online.is_some() && dynamics.is_none() {
                    anyhow::bail!("--online-window adapts a context policy's contexts online: give --dynamics too");
                }
                if origin != Default::default() && dynamics.is_none() {
                    anyhow::bail!("--robot-context-* and --terrain-context-from move a context policy's contexts: give --dynamics too");
                }
                let contexts = dynamics
                    .as_deref()
                    .map(|dynamics| dmcm::go1_policy_eval::Contexts {
                        dynamics,
                        walker,
                        data,
                        origin,
                        online: online.as_ref(),
                    });
                let plan = dmcm::go1_policy_eval::Plan {
                    suite,
                    policy: &policy,
                    trials,
                    episode_s,
                    threads,
                    seed,
                    only: &conditions,
                    keep,
                    contexts,
                };
                let mut progress = |i: usize, n: usize, name: &str| {
                    shown.set_message(format!("policy-eval: condition {} of {n}, {name} ({trials} trials)", i + 1))
                };
                dmcm::go1_policy_eval::run_with_progress(&plan, &mut progress)
            })
            .await?;
            pb.finish_and_clear();
            let e = e?;
            if let Some(path) = &csv {
                dmcm::go1_policy_eval::write_csv(&e, path)?;
            }
            if let Some(path) = &trajectories {
                let kept: Vec<_> = e.conditions.iter().map(|c| (c.name.clone(), c.trajectories.clone())).collect();
                let n = dmcm::go1_trajectories::write(path, &kept)?;
                eprintln!("{n} messages of {} conditions' trials: {}", kept.len(), path.display());
            }
            print(json, &e, || dmcm::go1_policy_eval::text(&e))
        }
        Go1Command::Adapt {
            log,
            dynamics,
            seconds,
            points,
            terrain_from,
            seed,
            offline,
            robot_from,
            offline_walker,
            velocity,
            json,
        } => {
            let mut a =
                dmcm::go1_adapt::adapt(&log, &dynamics, seconds, points, terrain_from.as_deref(), seed, velocity)?;
            if let (Some(n), Some(from)) = (offline, robot_from) {
                let c = dmcm::go1_adapt_spread::check(&a.flat, a.points, &dynamics, &from, offline_walker, n, seed)?;
                a.offline = Some(c);
            }
            print(json, &a, || dmcm::go1_adapt::text(&a))
        }
        Go1Command::Export { policy, out } => {
            let ck = dmcm_common::schema::ModelCheckpoint::read(&policy)
                .with_context(|| format!("--policy {}", policy.display()))?;
            let done = dmcm_actors::ppo::export::export(&ck, &out)?;
            for p in &done.paths {
                println!("{}", p.display());
            }
            Ok(())
        }
        Go1Command::PpoCurves { csvs, out } => {
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            for p in dmcm::ppo_curves::curves(&csvs, &out)? {
                println!("{}", p.display());
            }
            Ok(())
        }
        Go1Command::Curves { csvs, out } => {
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            dmcm::go1_curves::curves(&csvs, &out)?;
            println!("{}", out.display());
            Ok(())
        }
        Go1Command::Online {
            dynamics,
            walker,
            terrain,
            payload,
            change_at,
            seconds,
            window,
            every,
            rounds,
            adapt,
            seed,
            csv,
            png,
            json,
        } => {
            let settings = dmcm_actors::meta::online::OnlineSettings { window, every, rounds, adapt };
            let scenario = dmcm::go1_online::Scenario {
                dynamics,
                walker,
                terrain,
                payload_kg: payload,
                change_at_s: change_at,
                seconds,
                settings,
                seed,
            };
            let o = tokio::task::spawn_blocking(move || dmcm::go1_online::run(&scenario)).await??;
            if let Some(path) = &csv {
                std::fs::write(path, dmcm::go1_online::csv(&o))?;
            }
            if let Some(path) = &png {
                dmcm::go1_online::png(&o, path)?;
            }
            print(json, &o, || dmcm::go1_online::text(&o))
        }
        Go1Command::Matrix { checkpoint, dataset, points, window_s, trials, eval_order, out, json } => {
            let m = tokio::task::spawn_blocking(move || {
                dmcm::go1_matrix::matrix(&checkpoint, &dataset, points, window_s, trials, &eval_order)
            })
            .await??;
            if let Some(dir) = &out {
                std::fs::create_dir_all(dir)?;
                dmcm::go1_matrix::write_csv(&m, &dir.join("matrix.csv"))?;
                dmcm::go1_matrix::write_png(&m, &dir.join("matrix.png"))?;
            }
            print(json, &m, || dmcm::go1_matrix::text(&m))
        }
    }
}

pub fn terrain(what: TerrainCommand) -> Result<()> {
    match what {
        TerrainCommand::Preview { id, set, seed, px, out } => {
            let out = out.unwrap_or_else(|| PathBuf::from(format!("out/terrain-{}-{id:02}.png", set.name())));
            if let Some(dir) = out.parent() {
                std::fs::create_dir_all(dir)?;
            }
            let t = dmcm::go1_cli::terrain_preview(set, id, seed, px, &out)?;
            println!("{} terrain {id} ({}, friction {:.2}): {}", set.name(), t.spec.label(), t.friction, out.display());
        }
        TerrainCommand::List { set } => {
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
        }
    }
    Ok(())
}

/// `SET:ID`: a terrain of a named set (`dynamics`, `rl` or `eval`).
fn parse_terrain(s: &str) -> Result<(dmcm_actors::go1::TerrainSet, u32), String> {
    use dmcm_actors::go1::TerrainSet;
    let (set, id) = s.split_once(':').ok_or_else(|| format!("`{s}`: give SET:ID, e.g. rl:6"))?;
    let set = [TerrainSet::Dynamics, TerrainSet::Rl, TerrainSet::Eval]
        .into_iter()
        .find(|t| t.name() == set)
        .ok_or_else(|| format!("`{set}`: no terrain set of that name (dynamics, rl, eval)"))?;
    let id = id.parse().map_err(|e| format!("`{id}`: not a terrain id ({e})"))?;
    dmcm_actors::go1::Terrain::generate(set, id, 0).map_err(|e| format!("`{s}`: {e}"))?;
    Ok((set, id))
}
