//! `dmcm go1 ppo-curves`: PPO training curves (the learners' `curve_path` CSVs) as PNGs
//! over wall time: episode return, episode length, velocity error and terrain level, one
//! line per run.

use crate::sine::plot::{line_plot, Plot, Series};
use anyhow::{anyhow, Result};
use dmcm_actors::ppo_curve::{read, CurveRow};
use std::path::{Path, PathBuf};

type Reading = (&'static str, &'static str, &'static str, fn(&CurveRow) -> f64);

const READINGS: [Reading; 4] = [
    ("return", "Episode return (reward per episode)", "return", |r| r.episode_return.unwrap_or(f64::NAN)),
    ("length", "Episode length", "seconds", |r| r.episode_length.map_or(f64::NAN, |l| l * 0.02)),
    ("rmse", "Velocity RMSE against the command (training, with exploration)", "m/s", |r| r.velocity_rmse),
    ("level", "Mean terrain level of the worlds", "level", |r| r.terrain_level),
];

/// Writes `<out stem>-return.png`, `-length.png`, `-rmse.png` and `-level.png` beside
/// `out`; returns their paths.
pub fn curves(csvs: &[PathBuf], out: &Path) -> Result<Vec<PathBuf>> {
    let runs: Vec<(String, Vec<CurveRow>)> = csvs
        .iter()
        .map(|p| {
            let name = p.file_stem().map_or("run".into(), |s| s.to_string_lossy().into_owned());
            read(p).map(|rows| (name, rows)).map_err(|e| anyhow!(e))
        })
        .collect::<Result<_>>()?;
    let stem = out.file_stem().map_or("ppo".into(), |s| s.to_string_lossy().into_owned());
    let mut written = Vec::new();
    for (suffix, title, y_label, value) in READINGS {
        let series: Vec<Series> = runs
            .iter()
            .map(|(name, rows)| Series {
                label: name.clone(),
                x: rows.iter().map(|r| r.wall_s / 60.0).collect(),
                y: rows.iter().map(value).collect(),
                band: None,
                points: false,
                color: None,
            })
            .collect();
        let path = out.with_file_name(format!("{stem}-{suffix}.png"));
        line_plot(&path, &Plot { title, x_label: "wall time (min)", y_label, log_y: false }, &series)?;
        written.push(path);
    }
    Ok(written)
}
