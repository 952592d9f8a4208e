//! The Go1 locomotion environment for PPO: N MuJoCo worlds over a grid of terrains x
//! robot-property sets (the same grid definition as a collector's, so each world's
//! factor labels match the tasks the contexts were extracted on), stepped on threads.
//!
//! Observation (`observation.rs`): the base 49 values or the paper's 129, then the
//! contexts drawn for the episode. Action: 12
//! joint-target offsets, q_des = home + `action_scale` x action, through the world's PD.
//! Reward per control step: legged_gym's terms with the scales of `[env.rewards]`
//! (`rewards.rs`). An episode ends on a fall or after `episode_s`.

use super::contexts::ContextBank;
use super::env::{EnvPart, PartCounts, StepOut, Tally, VecEnv};
use super::go1_grid::{next_level, Cell, Grid, GridSpec};
use super::rewards::{step_world, FeetAir, RewardScales};
use crate::observation::{observe, ObsHistory, ObservationKind};
use crate::state::RngState;
use dmcm_go1::world::home_pose;
use dmcm_go1::{default_property_set, default_terrain_set};
use dmcm_go1::{heading_yaw_rate, Command, PropertySet, TerrainKind, TerrainSet, World, WorldState};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Every action is clipped to +-this before it becomes a joint target.
pub const ACTION_CLIP: f64 = 10.0;

pub use crate::observation::BASE_OBS;

/// The grid fields (terrain_set .. seed) read like a collector's, so that a policy's
/// worlds can be set to the grid its contexts were extracted on by copying them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Go1EnvConfig {
    #[serde(default = "default_terrain_set")]
    pub terrain_set: TerrainSet,
    /// Terrain ids of the grid (default: the whole set).
    #[serde(default)]
    pub terrains: Option<Vec<u32>>,
    #[serde(default = "default_property_set")]
    pub property_set: PropertySet,
    pub property_sets: u32,
    /// The grid's seed (the collector's `seed` of the tasks the contexts came from).
    #[serde(default)]
    pub seed: u64,
    /// Worlds simulated side by side (each on a grid cell, in turn).
    pub envs: usize,
    #[serde(default = "default_threads")]
    pub threads: usize,
    #[serde(default = "default_episode_s")]
    pub episode_s: f64,
    #[serde(default = "default_action_scale")]
    pub action_scale: f64,
    /// What the policy reads: `base` (49 values) or the paper's 129 (`observation.rs`).
    #[serde(default)]
    pub observation: ObservationKind,
    /// Command ranges: forward and sideways speed (m/s), yaw rate (rad/s); the paper's
    /// by default (vx, vy in [-1, 1], yaw rate in [-pi, pi]).
    #[serde(default = "default_speed")]
    pub vx: (f64, f64),
    #[serde(default = "default_speed")]
    pub vy: (f64, f64),
    #[serde(default = "default_yaw_rate")]
    pub yaw_rate: (f64, f64),
    /// legged_gym's heading command: each command draws a heading (rad, world frame) in
    /// this range, and at every control step the yaw-rate command is 0.5 x the heading
    /// error, clipped to `yaw_rate` (or the stair limits' on high stairs). None: the yaw
    /// rate is drawn in `yaw_rate` and held.
    #[serde(default)]
    pub heading: Option<(f64, f64)>,
    /// Seconds between command resamplings within an episode (legged_gym's 10).
    #[serde(default = "default_command_every_s")]
    pub command_every_s: f64,
    /// The paper's velocity limits on high stairs.
    #[serde(default)]
    pub stair_commands: StairCommands,
    /// Each new episode of a world (after a fall or a timeout) draws its grid cell, a
    /// terrain and a robot, anew; otherwise a world keeps its cell.
    #[serde(default = "default_true")]
    pub resample_cells: bool,
    /// Share of the draws that land on a stairs cell (the paper: 0.4); none: every cell
    /// alike. With the curriculum: the share of worlds on stairs families.
    #[serde(default)]
    pub stairs_share: Option<f64>,
    /// legged_gym's terrain curriculum: each world keeps a terrain family and starts at
    /// its easiest level; an episode that walks more than `curriculum_up_m` moves it up a
    /// level, one that walks less than half of what its command asked moves it down.
    #[serde(default)]
    pub curriculum: bool,
    #[serde(default = "default_curriculum_up_m")]
    pub curriculum_up_m: f64,
    /// The reward terms' scales (`[env.rewards]`; legged_gym's by default).
    #[serde(default)]
    pub rewards: RewardScales,
}

fn default_threads() -> usize {
    2
}
fn default_episode_s() -> f64 {
    20.0
}
fn default_action_scale() -> f64 {
    0.25
}
fn default_speed() -> (f64, f64) {
    (-1.0, 1.0)
}
fn default_yaw_rate() -> (f64, f64) {
    (-std::f64::consts::PI, std::f64::consts::PI)
}
fn default_command_every_s() -> f64 {
    10.0
}
fn default_true() -> bool {
    true
}
fn default_curriculum_up_m() -> f64 {
    4.0
}

/// Commands on stairs of at least `from_m` (the paper's "high stairs": vx 0.4-0.6 m/s,
/// vy 0, yaw rate -0.6..0.6; which stairs are high it does not say, we take 0.15 m and
/// up). `from_m = inf` turns the limits off.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StairCommands {
    pub from_m: f64,
    pub vx: (f64, f64),
    pub vy: (f64, f64),
    pub yaw_rate: (f64, f64),
}

impl Default for StairCommands {
    fn default() -> Self {
        StairCommands { from_m: 0.15, vx: (0.4, 0.6), vy: (0.0, 0.0), yaw_rate: (-0.6, 0.6) }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("go1 env: {0}")]
    Build(String),
    #[error(transparent)]
    Contexts(#[from] super::contexts::ContextError),
}

/// One world's saved episode (`Go1Env::save_state`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlotState {
    pub world: WorldState,
    pub cell: usize,
    pub level: u32,
    pub start: [f64; 2],
    pub command: Command,
    /// The heading the command turns to (heading commands only).
    #[serde(default)]
    pub heading: Option<f64>,
    pub contexts: Vec<f32>,
    pub last_action: [f64; 12],
    /// The paper's observation's past frames (empty for `base`, and in states saved
    /// before it existed).
    #[serde(default)]
    pub history: ObsHistory,
    pub feet: FeetAir,
    pub steps: u64,
    pub rng: RngState,
}

/// The env's saved state: every world's, and the counters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvState {
    pub slots: Vec<SlotState>,
    pub falls: u64,
    pub episodes: u64,
    pub tracking_sq: f64,
    pub tracking_n: u64,
}

struct Slot {
    world: World,
    /// Its grid cell (terrain, robot, labels) and, for the curriculum, its level (the
    /// cell's level, or the one asked for where the grid has no cell at it) and where its
    /// episode began.
    cell: usize,
    level: u32,
    start: [f64; 2],
    command: Command,
    heading: Option<f64>,
    contexts: Vec<f32>,
    last_action: [f64; 12],
    history: ObsHistory,
    feet: FeetAir,
    steps: u64,
    rng: ChaCha8Rng,
}

pub struct Go1Env {
    cfg: Go1EnvConfig,
    grid: Grid,
    slots: Vec<Slot>,
    bank: ContextBank,
    max_steps: u64,
    /// Episodes that ended in a fall, and all that ended.
    pub falls: u64,
    pub episodes: u64,
    /// Squared error of the base velocity against the command, summed, and its count.
    pub tracking_sq: f64,
    pub tracking_n: u64,
}

/// A cell's command ranges (vx, vy, yaw rate): the stair limits on high stairs.
fn command_ranges(cfg: &Go1EnvConfig, cell: &Cell) -> ((f64, f64), (f64, f64), (f64, f64)) {
    let sc = &cfg.stair_commands;
    if cell.high_stairs {
        (sc.vx, sc.vy, sc.yaw_rate)
    } else {
        (cfg.vx, cfg.vy, cfg.yaw_rate)
    }
}

fn uniform(rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

impl Slot {
    /// The cell of the next episode, after this one: the same, drawn anew, or by the
    /// curriculum from what this episode walked.
    fn next_cell(&mut self, cfg: &Go1EnvConfig, grid: &Grid) -> usize {
        if cfg.curriculum {
            let [x, y, _] = self.world.base_position();
            let walked = ((x - self.start[0]).powi(2) + (y - self.start[1]).powi(2)).sqrt();
            let asked = self.command.vx.hypot(self.command.vy) * cfg.episode_s;
            let family = grid.cells[self.cell].family;
            self.level =
                next_level(self.level, grid.max_level(family), walked, asked, cfg.curriculum_up_m, &mut self.rng);
            grid.draw_at(family, self.level, &mut self.rng)
        } else if cfg.resample_cells {
            grid.draw(cfg.stairs_share, &mut self.rng)
        } else {
            self.cell
        }
    }

    /// A new episode on cell `next` (a new world where it differs).
    fn begin(&mut self, cfg: &Go1EnvConfig, bank: &ContextBank, grid: &Grid, next: usize) -> Result<(), EnvError> {
        if next != self.cell {
            self.world = grid.world(next)?;
            self.cell = next;
        }
        self.world.reset().map_err(|e| EnvError::Build(e.to_string()))?;
        let [x, y, _] = self.world.base_position();
        self.start = [x, y];
        self.command = self.draw_command(cfg, &grid.cells[self.cell]);
        let labels = &grid.cells[self.cell].labels;
        self.contexts = if bank.is_empty() { Vec::new() } else { bank.draw(labels, &mut self.rng)? };
        self.last_action = [0.0; 12];
        self.history.clear();
        self.feet = FeetAir::default();
        self.steps = 0;
        Ok(())
    }

    /// The next command; with heading commands also the heading it turns to.
    fn draw_command(&mut self, cfg: &Go1EnvConfig, cell: &Cell) -> Command {
        let (vx, vy, yaw) = command_ranges(cfg, cell);
        let (vx, vy) = (uniform(&mut self.rng, vx), uniform(&mut self.rng, vy));
        let yaw_rate = match cfg.heading {
            Some(range) => {
                let heading = uniform(&mut self.rng, range);
                self.heading = Some(heading);
                heading_yaw_rate(heading, self.world.yaw(), [yaw.0, yaw.1])
            }
            None => uniform(&mut self.rng, yaw),
        };
        Command { vx, vy, yaw_rate }
    }

    fn observe(&mut self, kind: ObservationKind, out: &mut Vec<f32>) {
        observe(kind, &mut self.world, &self.command, &self.last_action, &mut self.history, &self.contexts, out);
    }

    /// One control step; the reward and whether the episode ended (fall, time).
    fn step(&mut self, action: &[f32], cfg: &Go1EnvConfig, grid: &Grid) -> (f32, bool, bool, f64) {
        let (scale, scales) = (cfg.action_scale, &cfg.rewards);
        let every = ((cfg.command_every_s / dmcm_go1::world::CONTROL_DT).round() as u64).max(1);
        if self.steps > 0 && self.steps.is_multiple_of(every) {
            self.command = self.draw_command(cfg, &grid.cells[self.cell]);
        }
        let home = home_pose();
        let mut a = [0.0; 12];
        let mut q_des = [0.0; 12];
        for j in 0..12 {
            a[j] = (action[j] as f64).clamp(-ACTION_CLIP, ACTION_CLIP);
            q_des[j] = home[j] + scale * a[j];
        }
        let cell = &grid.cells[self.cell];
        let scales = scales.on_terrain(cell.family, cell.terrain.spec.level);
        let (r, fell) =
            step_world(&scales, &mut self.world, &q_des, &self.command, &a, &self.last_action, &mut self.feet);
        self.last_action = a;
        self.steps += 1;
        if let Some(heading) = self.heading {
            // legged_gym updates the yaw-rate command after the physics, before the
            // next observation and reward.
            let (_, _, yaw) = command_ranges(cfg, &grid.cells[self.cell]);
            self.command.yaw_rate = heading_yaw_rate(heading, self.world.yaw(), [yaw.0, yaw.1]);
        }
        (r.total as f32, fell, fell, r.velocity_sq_err)
    }
}

impl Go1Env {
    pub fn new(cfg: Go1EnvConfig, bank: ContextBank) -> Result<Go1Env, EnvError> {
        let all = dmcm_go1::terrain::terrain_set(cfg.terrain_set).map_err(|e| EnvError::Build(e.to_string()))?;
        let terrains: Vec<u32> = cfg.terrains.clone().unwrap_or_else(|| all.iter().map(|s| s.id).collect());
        if cfg.envs == 0 || cfg.property_sets == 0 || terrains.is_empty() {
            return Err(EnvError::Build("envs, property_sets and terrains must not be empty".into()));
        }
        if let Some(m) = cfg.rewards.foot_clearance_over_riser {
            if !(0.0..=0.3).contains(&m) {
                return Err(EnvError::Build(format!(
                    "rewards.foot_clearance_over_riser = {m}: a swing between 0 and 0.3 m over the riser"
                )));
            }
        }
        let spec = GridSpec {
            set: cfg.terrain_set,
            terrains: &terrains,
            property_set: cfg.property_set,
            property_sets: cfg.property_sets,
            seed: cfg.seed,
            high_stairs_m: cfg.stair_commands.from_m,
        };
        let grid = Grid::build(&spec, &bank)?;
        let families: Vec<TerrainKind> = {
            let mut f: Vec<TerrainKind> = grid.cells.iter().map(|c| c.family).collect();
            f.dedup();
            f
        };
        let mut slots = Vec::with_capacity(cfg.envs);
        for i in 0..cfg.envs {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let cell = if cfg.curriculum {
                // A family per world in turn (or by the stairs share), at its easiest level.
                let family = match cfg.stairs_share {
                    Some(_) => grid.cells[grid.draw(cfg.stairs_share, &mut rng)].family,
                    None => families[i % families.len()],
                };
                grid.draw_at(family, 1, &mut rng)
            } else if cfg.stairs_share.is_some() {
                grid.draw(cfg.stairs_share, &mut rng)
            } else {
                // World i starts on cell i in turn.
                i % grid.cells.len()
            };
            let world = grid.world(cell)?;
            slots.push(Slot {
                world,
                cell,
                level: grid.cells[cell].level,
                start: [0.0; 2],
                command: Command::default(),
                heading: None,
                contexts: Vec::new(),
                last_action: [0.0; 12],
                history: ObsHistory::default(),
                feet: FeetAir::default(),
                steps: 0,
                rng,
            });
        }
        let max_steps = (cfg.episode_s / dmcm_go1::world::CONTROL_DT).round().max(1.0) as u64;
        let mut env =
            Go1Env { cfg, grid, slots, bank, max_steps, falls: 0, episodes: 0, tracking_sq: 0.0, tracking_n: 0 };
        for s in &mut env.slots {
            let cell = s.cell;
            s.begin(&env.cfg, &env.bank, &env.grid, cell)?;
        }
        Ok(env)
    }

    /// Every world's state and the env's counters, for resuming a training.
    pub fn save_state(&self) -> EnvState {
        let slots = self
            .slots
            .iter()
            .map(|s| SlotState {
                world: s.world.save_state(),
                cell: s.cell,
                level: s.level,
                start: s.start,
                command: s.command,
                heading: s.heading,
                contexts: s.contexts.clone(),
                last_action: s.last_action,
                history: s.history.clone(),
                feet: s.feet,
                steps: s.steps,
                rng: RngState::of(&s.rng),
            })
            .collect();
        EnvState {
            slots,
            falls: self.falls,
            episodes: self.episodes,
            tracking_sq: self.tracking_sq,
            tracking_n: self.tracking_n,
        }
    }

    /// Puts a saved state back into an env built with the same settings.
    pub fn restore_state(&mut self, saved: &EnvState) -> Result<(), EnvError> {
        let bad = |e: String| EnvError::Build(format!("saved env state: {e}"));
        if saved.slots.len() != self.slots.len() {
            return Err(bad(format!("{} worlds saved, {} here", saved.slots.len(), self.slots.len())));
        }
        for (s, v) in self.slots.iter_mut().zip(&saved.slots) {
            if v.cell >= self.grid.cells.len() {
                return Err(bad(format!("cell {} of a grid of {}", v.cell, self.grid.cells.len())));
            }
            if v.cell != s.cell {
                s.world = self.grid.world(v.cell)?;
            }
            s.world.restore_state(&v.world).map_err(|e| bad(e.to_string()))?;
            s.cell = v.cell;
            s.level = v.level;
            s.start = v.start;
            s.command = v.command;
            s.heading = v.heading;
            s.contexts.clone_from(&v.contexts);
            s.last_action = v.last_action;
            s.history.clone_from(&v.history);
            s.feet = v.feet;
            s.steps = v.steps;
            s.rng = v.rng.rng();
        }
        (self.falls, self.episodes) = (saved.falls, saved.episodes);
        (self.tracking_sq, self.tracking_n) = (saved.tracking_sq, saved.tracking_n);
        Ok(())
    }

    /// How many worlds stand at each (terrain family, curriculum level) now, in family
    /// then level order: the curriculum's histogram.
    pub fn level_counts(&self) -> Vec<(TerrainKind, u32, usize)> {
        let mut counts: std::collections::BTreeMap<(&'static str, u32), (TerrainKind, usize)> = Default::default();
        for s in &self.slots {
            let c = &self.grid.cells[s.cell];
            counts.entry((c.family.name(), c.level)).or_insert((c.family, 0)).1 += 1;
        }
        counts.into_iter().map(|((_, level), (family, n))| (family, level, n)).collect()
    }

    /// The mean curriculum level of the worlds' cells now.
    pub fn mean_level(&self) -> f64 {
        self.slots.iter().map(|s| self.grid.cells[s.cell].level as f64).sum::<f64>() / self.slots.len() as f64
    }

    /// The grid cell (terrain id, robot index) world `i` is on now.
    pub fn cell_of(&self, i: usize) -> (u32, usize) {
        let s = &self.slots[i];
        (s.world.terrain.spec.id, s.cell % self.cfg.property_sets as usize)
    }

    /// The command world `i` follows now.
    pub fn command_of(&self, i: usize) -> Command {
        self.slots[i].command
    }

    /// The bare simulation of these worlds, for `dmcm bench ppo`: `steps` control steps
    /// of every world towards the home pose on the same threads as `step`, with no
    /// observation, reward or episode bookkeeping.
    pub fn simulate(&mut self, steps: u64) {
        let home = home_pose();
        std::thread::scope(|scope| {
            for Go1Part { slots, .. } in self.cut() {
                scope.spawn(move || {
                    for _ in 0..steps {
                        slots.iter_mut().for_each(|s| s.world.step(&home));
                    }
                });
            }
        });
    }

    /// The bare simulation of given actions, for `dmcm bench ppo`: per control step the
    /// `[N, 12]` actions of a recorded rollout, turned into joint targets as `step` turns
    /// them, on the same threads, with no observation, reward or episode bookkeeping (a
    /// world that fell stays down: no reset).
    pub fn simulate_actions(&mut self, steps: &[Vec<f32>]) {
        let (home, scale) = (home_pose(), self.cfg.action_scale);
        std::thread::scope(|scope| {
            let mut at = 0;
            for Go1Part { slots, .. } in self.cut() {
                let first = at;
                at += slots.len();
                scope.spawn(move || {
                    for actions in steps {
                        for (i, s) in slots.iter_mut().enumerate() {
                            let a = &actions[(first + i) * 12..][..12];
                            let mut q = [0.0; 12];
                            for j in 0..12 {
                                q[j] = home[j] + scale * (a[j] as f64).clamp(-ACTION_CLIP, ACTION_CLIP);
                            }
                            s.world.step(&q);
                        }
                    }
                });
            }
        });
    }

    /// The contexts' names and widths, in the observation's order.
    pub fn context_layout(&self) -> Vec<(String, usize)> {
        self.bank.layout()
    }

    pub fn envs_count(&self) -> usize {
        self.slots.len()
    }
}

impl VecEnv for Go1Env {
    fn envs(&self) -> usize {
        self.slots.len()
    }

    fn obs_dim(&self) -> usize {
        self.cfg.observation.width() + self.bank.width()
    }

    fn act_dim(&self) -> usize {
        12
    }

    fn tally(&self) -> Tally {
        let (falls, episodes, tracking_sq, tracking_n) = (self.falls, self.episodes, self.tracking_sq, self.tracking_n);
        Tally { falls, episodes, tracking_sq, tracking_n, terrain_level: self.mean_level() }
    }

    fn reset(&mut self) -> Vec<f32> {
        let mut obs = Vec::with_capacity(self.slots.len() * self.obs_dim());
        let kind = self.cfg.observation;
        for s in &mut self.slots {
            // The bank was checked for every cell's labels when the env was built.
            let cell = s.cell;
            let _ = s.begin(&self.cfg, &self.bank, &self.grid, cell);
            s.observe(kind, &mut obs);
        }
        obs
    }

    fn step(&mut self, actions: &[f32]) -> StepOut {
        let obs_dim = self.obs_dim();
        let mut parts = self.cut();
        let outs: Vec<StepOut> = std::thread::scope(|scope| {
            let mut at = 0;
            let handles: Vec<_> = parts
                .iter_mut()
                .map(|part| {
                    let acts = &actions[at * 12..(at + part.slots.len()) * 12];
                    at += part.slots.len();
                    scope.spawn(move || part.step(acts))
                })
                .collect();
            // A world that panicked takes the step down with it (the supervisor restarts the actor).
            handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
        });
        let counts: Vec<PartCounts> = parts.iter().map(|p| p.counts).collect();
        drop(parts);
        self.absorb(&counts);
        let n = self.slots.len();
        let mut out = StepOut {
            obs: Vec::with_capacity(n * obs_dim),
            reward: Vec::with_capacity(n),
            done: Vec::with_capacity(n),
            timeout: Vec::with_capacity(n),
        };
        for o in outs {
            out.obs.extend(o.obs);
            out.reward.extend(o.reward);
            out.done.extend(o.done);
            out.timeout.extend(o.timeout);
        }
        out
    }

    fn parts(&mut self) -> Option<Vec<Box<dyn EnvPart + '_>>> {
        Some(self.cut().into_iter().map(|p| Box::new(p) as Box<dyn EnvPart + '_>).collect())
    }

    fn absorb(&mut self, counts: &[PartCounts]) {
        for c in counts {
            self.episodes += c.episodes;
            self.falls += c.falls;
            self.tracking_sq += c.tracking_sq;
            self.tracking_n += c.tracking_n;
        }
    }
}

/// One thread's share of a `Go1Env`'s worlds (`VecEnv::parts`): its slots, the env's
/// settings, and what it counted.
struct Go1Part<'a> {
    slots: &'a mut [Slot],
    cfg: &'a Go1EnvConfig,
    bank: &'a ContextBank,
    grid: &'a Grid,
    max_steps: u64,
    counts: PartCounts,
}

impl Go1Env {
    /// The worlds cut into `threads` parts of (nearly) equal size, in order.
    fn cut(&mut self) -> Vec<Go1Part<'_>> {
        let n = self.slots.len();
        let per = n.div_ceil(self.cfg.threads.clamp(1, n.max(1)));
        let (cfg, bank, grid, max_steps) = (&self.cfg, &self.bank, &self.grid, self.max_steps);
        self.slots
            .chunks_mut(per.max(1))
            .map(|slots| Go1Part { slots, cfg, bank, grid, max_steps, counts: PartCounts::default() })
            .collect()
    }
}

impl EnvPart for Go1Part<'_> {
    fn envs(&self) -> usize {
        self.slots.len()
    }

    fn step(&mut self, actions: &[f32]) -> StepOut {
        let (cfg, bank, grid) = (self.cfg, self.bank, self.grid);
        let n = self.slots.len();
        let width = cfg.observation.width() + bank.width();
        let mut out = StepOut {
            obs: Vec::with_capacity(n * width),
            reward: Vec::with_capacity(n),
            done: Vec::with_capacity(n),
            timeout: Vec::with_capacity(n),
        };
        for (s, a) in self.slots.iter_mut().zip(actions.chunks(12)) {
            let (r, fell, _, err) = s.step(a, cfg, grid);
            let done = fell || s.steps >= self.max_steps;
            if done {
                // Every cell compiled and had contexts at build time.
                let next = s.next_cell(cfg, grid);
                let _ = s.begin(cfg, bank, grid, next);
            }
            s.observe(cfg.observation, &mut out.obs);
            out.reward.push(r);
            out.done.push(done);
            out.timeout.push(done && !fell);
            self.counts.episodes += done as u64;
            self.counts.falls += fell as u64;
            self.counts.tracking_sq += err;
            self.counts.tracking_n += 1;
        }
        out
    }

    fn counts(&self) -> PartCounts {
        self.counts
    }
}
