//! The Go1 commands: `dmcm collect` (summary of a collected dataset), `dmcm terrain
//! preview` (a terrain as a top-view height map) and `dmcm bench sim` (collector
//! throughput against a bare MuJoCo loop on the same model and substeps).

use crate::bench::median;
use anyhow::{Context, Result};
use dmcm_actors::go1::rollout::rollout;
use dmcm_actors::go1::{Command, NaiveTrot, RobotProperties, Spawner, Terrain, TerrainSet, TrotParams, World};
use dmcm_common::bus::{count_factors, each_task, FactorCounts};
use plotters::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// What a dataset holds: tasks, samples, falls and tasks per factor value.
#[derive(Debug, Serialize)]
pub struct DatasetSummary {
    pub tasks: usize,
    pub samples: u64,
    pub falls: u64,
    pub mean_distance_m: f64,
    pub duplicate_ids: usize,
    pub per_factor: BTreeMap<String, BTreeMap<String, u64>>,
    /// Per terrain value: (tasks, falls, mean distance walked in m).
    pub per_terrain: BTreeMap<String, (u64, u64, f64)>,
}

/// Reads the recording one task at a time (the paper's 15,400-task grid is 9 GB; a
/// summary needs only counts).
pub fn summarize_dataset(path: &Path) -> Result<DatasetSummary> {
    let mut ids = std::collections::HashSet::new();
    let (mut tasks, mut samples, mut falls, mut dist) = (0usize, 0, 0, 0.0);
    let mut per_terrain: BTreeMap<String, (u64, u64, f64)> = BTreeMap::new();
    let mut per_factor = FactorCounts::new();
    each_task(path, |_, t| {
        if let (Some(f), Some(r)) = (t.factors.get("terrain"), t.rollout) {
            let e = per_terrain.entry(f.value_id.clone()).or_default();
            e.0 += 1;
            e.1 += r.falls;
            e.2 += r.distance_m;
        }
        count_factors(&mut per_factor, &t);
        let r = t.rollout.unwrap_or_default();
        samples += t.targets.shape().first().copied().unwrap_or(0) as u64;
        falls += r.falls;
        dist += r.distance_m;
        tasks += 1;
        ids.insert(t.task_id);
        true
    })
    .with_context(|| format!("reading {}", path.display()))?;
    Ok(DatasetSummary {
        tasks,
        samples,
        falls,
        mean_distance_m: if tasks == 0 { 0.0 } else { dist / tasks as f64 },
        duplicate_ids: tasks - ids.len(),
        per_factor,
        per_terrain: per_terrain.into_iter().map(|(k, (n, f, d))| (k, (n, f, d / n.max(1) as f64))).collect(),
    })
}

pub fn dataset_text(s: &DatasetSummary) -> String {
    let mut out = format!(
        "{} tasks, {} samples, {} falls, {:.2} m walked per task on average, {} duplicate ids\n",
        s.tasks, s.samples, s.falls, s.mean_distance_m, s.duplicate_ids
    );
    if !s.per_terrain.is_empty() {
        out += &format!("{:<40} {:>6} {:>6} {:>12}\n", "terrain", "tasks", "falls", "m per task");
        for (t, (n, f, d)) in &s.per_terrain {
            out += &format!("{t:<40} {n:>6} {f:>6} {d:>12.2}\n");
        }
    }
    for (factor, values) in &s.per_factor {
        out += &format!("tasks per {factor} ({} values):\n", values.len());
        for (v, n) in values {
            out += &format!("  {v:<40} {n}\n");
        }
    }
    out
}

/// A top view of the course, `px_per_cell` pixels per heightfield cell, colour by height
/// (blue low, red high); the start (origin) is marked white.
pub fn terrain_preview(set: TerrainSet, id: u32, seed: u64, px_per_cell: f64, out: &Path) -> Result<Terrain> {
    let t = Terrain::generate(set, id, seed)?;
    let lay = dmcm_actors::go1::terrain::layout()?;
    let px = px_per_cell.clamp(0.25, 16.0) / lay.cell;
    let (w, h) = (((lay.x_max - lay.x_min) * px) as u32, ((2.0 * lay.half_width) * px) as u32);
    let area = BitMapBackend::new(out, (w, h)).into_drawing_area();
    let heights: Vec<f64> = (0..h * w)
        .map(|i| t.height_at(lay.x_min + (i % w) as f64 / px, lay.half_width - (i / w) as f64 / px))
        .collect();
    let (lo, hi) = heights.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    let span = (hi - lo).max(1e-6);
    for (i, z) in heights.iter().enumerate() {
        let u = (z - lo) / span;
        let c = RGBColor(
            (255.0 * u) as u8,
            (80.0 + 100.0 * (1.0 - (2.0 * u - 1.0).abs())) as u8,
            (255.0 * (1.0 - u)) as u8,
        );
        area.draw_pixel(((i as u32 % w) as i32, (i as u32 / w) as i32), &c).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let origin = (((0.0 - lay.x_min) * px) as i32, (lay.half_width * px) as i32);
    area.draw(&Circle::new(origin, (1.5 * px * lay.cell) as i32 + 1, WHITE.filled()))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    area.present().map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    Ok(t)
}

/// Control steps per second of one thread: the collector (policy, PD, state recording)
/// and the bare loop (the same PD targets replayed through MuJoCo steps only).
#[derive(Clone, Debug, Serialize)]
pub struct SimRate {
    pub threads: usize,
    pub collector_steps_per_s: f64,
    pub bare_steps_per_s: f64,
    pub ratio: f64,
}

#[derive(Debug, Serialize)]
pub struct SimBench {
    pub terrain: String,
    pub physics_dt: f64,
    pub substeps: usize,
    pub control_steps: u64,
    pub reps: usize,
    pub rates: Vec<SimRate>,
}

/// One thread's (collector, bare) rates for `reps` repetitions.
fn one_thread(terrain: &Terrain, steps: u64, reps: usize) -> Result<(Vec<f64>, Vec<f64>)> {
    let mut world = World::new(terrain.clone(), RobotProperties::default())?;
    let (mut coll, mut bare) = (vec![], vec![]);
    for _ in 0..reps {
        // The collector, recording the targets it sends.
        let mut policy = Recording { inner: NaiveTrot::new(TrotParams::default()), sent: vec![] };
        let cmd = Command { vx: 0.5, ..Default::default() };
        let t0 = Instant::now();
        let (samples, _) = rollout(&mut world, &mut policy, &cmd.into(), &mut Spawner::course_start(), steps, true)?;
        coll.push(steps as f64 / t0.elapsed().as_secs_f64());
        std::hint::black_box(samples);
        // The bare loop: the same targets through the world's own PD and MuJoCo steps,
        // without policy, state, fall checks or recording.
        world.reset()?;
        let t0 = Instant::now();
        for q_des in &policy.sent {
            world.step(q_des);
        }
        bare.push(policy.sent.len() as f64 / t0.elapsed().as_secs_f64());
    }
    Ok((coll, bare))
}

struct Recording {
    inner: NaiveTrot,
    sent: Vec<[f64; 12]>,
}

impl dmcm_actors::go1::Policy for Recording {
    fn reset(&mut self) {
        self.inner.reset();
    }
    fn act(&mut self, w: &mut World, c: &Command) -> [f64; 12] {
        let q = self.inner.act_on(&w.state(), c);
        self.sent.push(q);
        q
    }
}

pub fn bench_sim(threads: &[usize], steps: u64, reps: usize) -> Result<SimBench> {
    let terrain = Terrain::generate(TerrainSet::Dynamics, 0, 0)?;
    let probe = World::new(terrain.clone(), RobotProperties::default())?;
    let mut rates = vec![];
    for &n in threads {
        let results: Vec<Result<(Vec<f64>, Vec<f64>)>> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..n).map(|_| s.spawn(|| one_thread(&terrain, steps, reps))).collect();
            hs.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("bench thread panicked")))).collect()
        });
        let (mut c, mut b) = (vec![], vec![]);
        for r in results {
            let (x, y) = r?;
            c.extend(x);
            b.extend(y);
        }
        let (c, b) = (median(c), median(b));
        rates.push(SimRate { threads: n, collector_steps_per_s: c, bare_steps_per_s: b, ratio: c / b });
    }
    Ok(SimBench {
        terrain: terrain.spec.label(),
        physics_dt: probe.physics_dt(),
        substeps: probe.substeps(),
        control_steps: steps,
        reps,
        rates,
    })
}
