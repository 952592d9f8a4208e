//! The collector: runs naive-policy rollouts of the Go1 over a grid of (terrain,
//! robot-property set) tasks and publishes each as a factor-labelled task. The grid is
//! split deterministically (collector i of n takes tasks i, i + n, ...), task ids are
//! stable, and progress survives a restart (the supervisor's snapshot, or ids already in
//! a recorded dataset), so nothing is collected twice. Several worlds run on threads.

use crate::go1::rollout::{rollout, Samples, INPUT_DIM};
use crate::go1::terrain::{layout, terrain_set, TerrainSet};
use crate::go1::world::STATE_DIM;
use crate::go1::{
    default_property_set, default_terrain_set, labels, CommandSchedule, FixedRobot, NaiveTrot, Policy, PropertySet,
    RobotProperties, Spawn, Spawner, Terrain, TrotParams, World,
};
use crate::ppo::TrainedPolicy;
use dmcm_common::actor::{run_blocking, Actor, ActorError, Ctx, Flow, Output, OutputSpec, Outputs};
use dmcm_common::bus::{read_tasks, Qos};
use dmcm_common::schema::{CommandSpan, F32Array, FactorLabels, ModelCheckpoint, RolloutStats, Task};
use dmcm_common::topics::Plane;
use serde::{Deserialize, Serialize};
use std::collections::{HashSet, VecDeque};
use std::path::PathBuf;

pub const TASKS: Output<Task> = Output::new("task", Plane::Data, Qos::TASKS);

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CollectorConfig {
    #[serde(default = "default_terrain_set")]
    pub terrain_set: TerrainSet,
    /// Terrain ids of the grid (default: the whole set).
    #[serde(default)]
    pub terrains: Option<Vec<u32>>,
    #[serde(default = "default_property_set")]
    pub property_set: PropertySet,
    /// Property sets per terrain: indices 0..n of `property_set` (or give `robots`).
    #[serde(default)]
    pub property_sets: u32,
    /// Robots given by their values instead of sampled sets (e.g. the paper's Mass+ and
    /// MassX: `[{ name = "mass+1.5kg", payload_kg = 1.5 }, { name = "massX" }]`).
    #[serde(default)]
    pub robots: Vec<FixedRobot>,
    #[serde(default)]
    pub seed: u64,
    /// Control steps per task (50 Hz; the paper's 2000 = 40 s).
    #[serde(default = "default_steps")]
    pub control_steps: u64,
    /// This collector's share of the grid: index `worker` of `workers`.
    #[serde(default)]
    pub worker: u32,
    #[serde(default = "one")]
    pub workers: u32,
    /// Worlds simulated side by side, one per thread.
    #[serde(default = "one")]
    pub threads: u32,
    /// Forward velocity command (m/s), held throughout (unless `commands` is given).
    #[serde(default = "default_vx")]
    pub command_vx: f64,
    /// Commands resampled within ranges (e.g. `{ every_s = 4.0, vx = [-1.0, 1.0], vy =
    /// [-1.0, 1.0], yaw_rate = [-3.14, 3.14] }`, the paper's); each task draws its own.
    #[serde(default)]
    pub commands: Option<CommandSchedule>,
    #[serde(default)]
    pub policy: TrotParams,
    /// A PPO learner's policy checkpoint (one without contexts) that drives the rollouts
    /// instead of the trot (`policy` is then unused).
    #[serde(default)]
    pub trained_policy: Option<PathBuf>,
    /// Where each episode starts: `on_terrain` (default: a random pose over the terrain's
    /// features, anew after each fall) or `course_start` (the origin, before the run-up).
    #[serde(default)]
    pub spawn: Spawn,
    /// A dataset recorded earlier: tasks whose ids it holds are not collected again.
    #[serde(default)]
    pub skip_recorded: Option<PathBuf>,
}

fn default_steps() -> u64 {
    2000
}
fn one() -> u32 {
    1
}
fn default_vx() -> f64 {
    0.5
}

/// One cell of the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct GridTask {
    pub index: u64,
    pub task_id: String,
    pub terrain: u32,
    /// Index into the sampled property sets, or into `robots`.
    pub robot: u32,
}

/// The id and properties of robot `index` of the grid: a fixed robot, or a sampled set.
pub fn robot(cfg: &CollectorConfig, index: u32) -> Result<(String, RobotProperties), ActorError> {
    match cfg.robots.get(index as usize) {
        Some(r) => Ok((r.name.clone(), r.properties().map_err(|e| ActorError::Config(format!("collector: {e}")))?)),
        None => Ok(cfg.property_set.sample(index, cfg.seed)),
    }
}

/// This collector's tasks, in grid order: every (terrain, property set) whose grid index
/// is `worker` modulo `workers`.
pub fn my_tasks(cfg: &CollectorConfig) -> Result<Vec<GridTask>, ActorError> {
    let all = terrain_set(cfg.terrain_set).map_err(|e| ActorError::Config(e.to_string()))?;
    let terrains: Vec<u32> = match &cfg.terrains {
        Some(t) => t.clone(),
        None => all.iter().map(|s| s.id).collect(),
    };
    if let Some(bad) = terrains.iter().find(|&&t| t as usize >= all.len()) {
        return Err(ActorError::Config(format!(
            "collector: terrain {bad} is not in the {} set (ids 0..{})",
            cfg.terrain_set.name(),
            all.len()
        )));
    }
    let robots = match (cfg.robots.len() as u32, cfg.property_sets) {
        (0, 0) => return Err(ActorError::Config("collector: give property_sets (> 0) or robots".into())),
        (0, n) => n,
        (n, 0) => n,
        _ => return Err(ActorError::Config("collector: give property_sets or robots, not both".into())),
    };
    let mut names = HashSet::new();
    if let Some(r) = cfg.robots.iter().find(|r| !names.insert(r.name.as_str())) {
        return Err(ActorError::Config(format!("collector: robot name {:?} is used twice", r.name)));
    }
    let mut out = Vec::new();
    for (ti, &terrain) in terrains.iter().enumerate() {
        for p in 0..robots {
            let index = ti as u64 * robots as u64 + p as u64;
            if index % cfg.workers as u64 == cfg.worker as u64 {
                let (pid, _) = robot(cfg, p)?;
                let task_id = format!("go1/{}/t{terrain:02}/{pid}", cfg.terrain_set.name());
                out.push(GridTask { index, task_id, terrain, robot: p });
            }
        }
    }
    Ok(out)
}

/// Runs one grid task and builds its message.
pub fn collect(cfg: &CollectorConfig, g: &GridTask) -> Result<Task, ActorError> {
    let fail = |e: &dyn std::fmt::Display| ActorError::Failed(format!("{}: {e}", g.task_id));
    let terrain = Terrain::generate(cfg.terrain_set, g.terrain, cfg.seed).map_err(|e| fail(&e))?;
    let (pid, props) = robot(cfg, g.robot)?;
    let labels = labels(&terrain, &pid, &props);
    let mut world = World::new(terrain, props).map_err(|e| fail(&e))?;
    let mut policy: Box<dyn Policy> = match &cfg.trained_policy {
        None => Box::new(NaiveTrot::new(cfg.policy)),
        Some(path) => {
            let ck = ModelCheckpoint::read(path).map_err(|e| ActorError::Config(format!("trained_policy: {e}")))?;
            Box::new(
                TrainedPolicy::from_checkpoint(&ck)
                    .map_err(|e| ActorError::Config(format!("trained_policy {}: {e}", path.display())))?,
            )
        }
    };
    let schedule = cfg.commands.unwrap_or(CommandSchedule::constant(cfg.command_vx));
    // Each task its own commands, the same in every run.
    let plan = schedule.plan(cfg.control_steps, cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ g.index);
    let lay = layout().map_err(|e| fail(&e))?;
    let kind = world.terrain.spec.kind;
    let mut spawner = Spawner::new(cfg.spawn, lay, kind, cfg.seed.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ g.index);
    let (samples, stats) =
        rollout(&mut world, policy.as_mut(), &plan, &mut spawner, cfg.control_steps, true).map_err(|e| fail(&e))?;
    let mut task = task_message(g.task_id.clone(), labels, &samples, stats).map_err(|e| fail(&e))?;
    task.commands = plan
        .0
        .iter()
        .map(|&(from_step, c)| CommandSpan { from_step, vx: c.vx as f32, vy: c.vy as f32, yaw_rate: c.yaw_rate as f32 })
        .collect();
    Ok(task)
}

fn task_message(
    task_id: String,
    factors: FactorLabels,
    s: &Samples,
    stats: RolloutStats,
) -> Result<Task, dmcm_common::schema::array::ShapeError> {
    let n = s.len() as u32;
    Ok(Task {
        task_id,
        factors,
        inputs: F32Array::new(vec![n, INPUT_DIM as u32], &s.inputs)?,
        targets: F32Array::new(vec![n, STATE_DIM as u32], &s.targets)?,
        rollout: Some(stats),
        commands: Vec::new(),
    })
}

/// Progress carried over a restart: how many of this collector's tasks are out.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Progress {
    next: usize,
    published: u64,
    falls: u64,
    samples: u64,
    sim_wall_s: f64,
}

impl Collector {
    /// Moves `next` past published tasks: tasks go out in grid order, so everything
    /// before it is done (amortised O(1) per task).
    fn advance(&mut self) {
        while self.progress.next < self.tasks.len() && self.skip.contains(&self.tasks[self.progress.next].task_id) {
            self.progress.next += 1;
        }
    }
}

pub struct Collector {
    cfg: CollectorConfig,
    tasks: Vec<GridTask>,
    /// Ids published (by this run or in `skip_recorded`).
    skip: HashSet<String>,
    /// Collected, not yet published: one goes out per `produce`, so the snapshot taken
    /// after it never misses a published task.
    pending: VecDeque<Task>,
    progress: Progress,
}

impl Actor for Collector {
    type Config = CollectorConfig;
    type State = Progress;
    const KIND: &'static str = "collector";

    fn outputs(_cfg: &Self::Config) -> Vec<OutputSpec> {
        vec![TASKS.spec()]
    }

    fn new(cfg: &Self::Config, _ctx: &Ctx) -> Result<Self, ActorError> {
        if cfg.workers == 0 || cfg.worker >= cfg.workers {
            return Err(ActorError::Config(format!(
                "collector: worker {} of {} (needs worker < workers)",
                cfg.worker, cfg.workers
            )));
        }
        if cfg.threads == 0 || cfg.control_steps == 0 {
            return Err(ActorError::Config("collector: threads and control_steps must be positive".into()));
        }
        if let Some(c) = &cfg.commands {
            c.check().map_err(|e| ActorError::Config(format!("collector: {e}")))?;
        }
        let skip = match &cfg.skip_recorded {
            None => HashSet::new(),
            Some(path) => match read_tasks(path) {
                Ok(tasks) => tasks.into_iter().map(|(_, t)| t.task_id).collect(),
                // A first run has no dataset yet.
                Err(_) if !path.exists() => HashSet::new(),
                Err(e) => return Err(ActorError::Config(format!("collector: skip_recorded: {e}"))),
            },
        };
        Ok(Self {
            cfg: cfg.clone(),
            tasks: my_tasks(cfg)?,
            skip,
            pending: VecDeque::new(),
            progress: Progress::default(),
        })
    }

    async fn produce(&mut self, out: &Outputs) -> Result<Flow, ActorError> {
        self.advance();
        if self.pending.is_empty() {
            // The next tasks not published yet, one world per thread.
            let batch: Vec<GridTask> = self.tasks[self.progress.next.min(self.tasks.len())..]
                .iter()
                .filter(|g| !self.skip.contains(&g.task_id))
                .take(self.cfg.threads as usize)
                .cloned()
                .collect();
            if batch.is_empty() {
                return Ok(Flow::Done);
            }
            let cfg = self.cfg.clone();
            let results: Vec<Result<Task, ActorError>> = run_blocking(move || {
                std::thread::scope(|s| {
                    let handles: Vec<_> = batch.iter().map(|g| s.spawn(|| collect(&cfg, g))).collect();
                    handles
                        .into_iter()
                        .map(|h| {
                            h.join().unwrap_or_else(|_| Err(ActorError::Failed("a collector thread panicked".into())))
                        })
                        .collect()
                })
            })
            .await?;
            for task in results {
                self.pending.push_back(task?);
            }
        }
        if let Some(task) = self.pending.pop_front() {
            out.send(&TASKS, &task).await?;
            let st = task.rollout.unwrap_or_default();
            self.progress.published += 1;
            self.progress.falls += st.falls;
            self.progress.samples += st.samples;
            self.progress.sim_wall_s += st.sim_wall_s;
            self.skip.insert(task.task_id);
            self.advance();
        }
        Ok(Flow::More)
    }

    async fn finish(&mut self, _out: &Outputs) -> Result<serde_json::Value, ActorError> {
        let p = &self.progress;
        let steps = p.published * self.cfg.control_steps;
        Ok(serde_json::json!({
            "published": p.published,
            "grid_tasks": self.tasks.len(),
            "falls": p.falls,
            "samples": p.samples,
            "control_steps_per_s_per_thread": if p.sim_wall_s > 0.0 { steps as f64 / p.sim_wall_s } else { 0.0 },
        }))
    }

    fn snapshot(&mut self) -> Option<Progress> {
        Some(self.progress.clone())
    }

    fn restore(&mut self, state: Progress) -> Result<(), ActorError> {
        self.progress = state;
        let done = self.progress.next.min(self.tasks.len());
        self.skip.extend(self.tasks[..done].iter().map(|g| g.task_id.clone()));
        Ok(())
    }
}
