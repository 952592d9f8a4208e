//! `dmcm go1 matrix`: the paper's cross-context matrix of a DMCM dynamics model on a
//! dataset of a few (terrain, robot) datasets (e.g. flat and wavy ground x a robot with
//! +1.5 kg and without, `go1-collect-matrix.toml`): text with intervals, a CSV and a heat
//! map.

use anyhow::{Context, Result};
use dmcm_actors::meta::cross::{cross_context_matrix, CrossMatrix};
use dmcm_actors::meta::eval::Summary;
use dmcm_actors::meta::extract::{Rounds, OWN_SAMPLE_ROUNDS};
use dmcm_actors::meta::{TaskPool, TaskSampler, TaskStore};
use dmcm_common::bus::read_tasks;
use plotters::prelude::*;
use std::io::Write;
use std::path::Path;
use std::sync::{Arc, RwLock};

/// Samples per second of a rollout (50 Hz control).
const HZ: f64 = 50.0;

/// `order`: the contexts' test-time order by name, empty for the checkpoint's.
pub fn matrix(
    checkpoint: &Path,
    dataset: &Path,
    points: usize,
    window_s: f64,
    trials: usize,
    order: &[String],
) -> Result<CrossMatrix> {
    let (_, learner, trained_on) = crate::go1_eval::load_model(checkpoint, order)?;
    let mut store = TaskStore::new(points);
    for (_, t) in read_tasks(dataset)? {
        store.add_task(&t).with_context(|| dataset.display().to_string())?;
    }
    let pool = TaskPool::over_tasks(Arc::new(RwLock::new(store)), points, learner.normalizer.clone())
        .with_context(|| dataset.display().to_string())?;
    learner.check_fits(&trained_on, &pool.factor_names(), pool.dims())?;
    let at = Rounds { rounds: learner.cfg.eval_rounds.max(OWN_SAMPLE_ROUNDS), reset: true, chain: 0 };
    Ok(cross_context_matrix(&learner, &pool, (window_s * HZ) as usize, trials, at, 20_250_701)?)
}

pub fn text(m: &CrossMatrix) -> String {
    let mut out = String::from("MSE (normalised) of each dataset (rows) with the terrain and robot contexts of each pair of values (columns); * = aligned\n");
    out += &format!("{:<36}", "dataset \\ contexts from");
    for p in &m.pairs {
        out += &format!(" {p:>26}");
    }
    out += "\n";
    for (i, (d, row)) in m.datasets.iter().zip(&m.loss).enumerate() {
        out += &format!("{d:<36}");
        for (j, s) in row.iter().enumerate() {
            let mark = if m.aligned[i] == j { "*" } else { " " };
            out += &format!(" {:>17.4} ± {:.4}{mark}", s.mean, s.ci95);
        }
        out += "\n";
    }
    out + &format!("aligned pair lowest in {} of {} rows\n", m.aligned_lowest(), m.datasets.len())
}

pub fn write_csv(m: &CrossMatrix, path: &Path) -> Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "dataset,contexts_from,aligned,mse,ci95,n")?;
    for (d, row) in m.loss.iter().enumerate() {
        for (p, s) in row.iter().enumerate() {
            let s: &Summary = s;
            writeln!(f, "{},{},{},{},{},{}", m.datasets[d], m.pairs[p], m.aligned[d] == p, s.mean, s.ci95, s.n)?;
        }
    }
    Ok(f.flush()?)
}

/// A heat map: a cell per (dataset, pair), darker = lower loss (per row, so that each
/// row's best pair stands out), aligned cells outlined.
pub fn write_png(m: &CrossMatrix, path: &Path) -> Result<()> {
    crate::sine::plot::ensure_font()?;
    let (cell, left, top) = (90i32, 260i32, 40i32);
    let (n, p) = (m.datasets.len() as i32, m.pairs.len() as i32);
    let size = ((left + p * cell + 20) as u32, (top + n * cell + 20 + 18 * p) as u32);
    let area = BitMapBackend::new(path, size).into_drawing_area();
    area.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
    let font = ("sans-serif", 13).into_font();
    for (r, row) in m.loss.iter().enumerate() {
        let (lo, hi) = row.iter().fold((f64::MAX, f64::MIN), |(a, b), s| (a.min(s.mean), b.max(s.mean)));
        for (c, s) in row.iter().enumerate() {
            let u = if hi > lo { (s.mean - lo) / (hi - lo) } else { 0.0 };
            let shade = (40.0 + 200.0 * u) as u8;
            let (x, y) = (left + c as i32 * cell, top + r as i32 * cell);
            let rect = [(x, y), (x + cell - 2, y + cell - 2)];
            area.draw(&Rectangle::new(rect, RGBColor(shade, shade, 255).filled()))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            if m.aligned[r] == c {
                area.draw(&Rectangle::new(rect, RED.stroke_width(3))).map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            let label = format!("{}: {:.4}", c + 1, s.mean);
            area.draw(&Text::new(label, (x + 12, y + cell / 2 - 6), font.clone()))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        area.draw(&Text::new(m.datasets[r].clone(), (8, top + r as i32 * cell + cell / 2 - 6), font.clone()))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    for (c, name) in m.pairs.iter().enumerate() {
        let (x, y) = (8, top + n * cell + 10 + c as i32 * 18);
        area.draw(&Text::new(format!("{}: {name}", c + 1), (x, y), font.clone()))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    area.draw(&Text::new(
        "rows: dataset; columns: contexts from (terrain / robot), darker: lower loss in the row; red: aligned",
        (8, 12),
        font,
    ))
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    area.present().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(())
}
