//! `dmcm go1 curves`: learning curves of dynamics models (the meta-learner's `curve_csv`
//! files, e.g. a DMCM and a CAVIA run) in one plot: self-adapted loss of each run, and
//! for DMCM the zero-shot recombined and random-context losses (the paper's
//! dynamics-loss figure), with their 95 % intervals; and the loss gap (recombined minus
//! random) along training, the paper's gap curve.

use crate::sine::plot::{line_plot, Plot, Series};
use anyhow::{bail, Context, Result};
use std::path::Path;

/// One curve file: steps and, per reading, (mean, ci95) per step (NaN where absent).
struct Curve {
    name: String,
    step: Vec<f64>,
    readings: Vec<(&'static str, Vec<f64>, Vec<f64>)>,
}

fn read(path: &Path) -> Result<Curve> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if !header.starts_with("step,self_adapted,self_adapted_ci95") {
        bail!("{}: not a learning curve (header {header:?})", path.display());
    }
    let names = ["self-adapted", "recombined", "random contexts"];
    let mut c = Curve {
        name: path.file_stem().map_or("run".into(), |s| s.to_string_lossy().into_owned()),
        step: vec![],
        readings: names.iter().map(|&n| (n, vec![], vec![])).collect(),
    };
    for (i, line) in lines.enumerate() {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect();
        // 7 columns, or 9 with the paired gap (read from the other columns here).
        if !(v.len() == 7 || v.len() == 9) || !v[0].is_finite() {
            bail!("{}: line {} is not 7 or 9 numbers: {line:?}", path.display(), i + 2);
        }
        c.step.push(v[0]);
        for (k, r) in c.readings.iter_mut().enumerate() {
            r.1.push(v[1 + 2 * k]);
            r.2.push(v[2 + 2 * k]);
        }
    }
    Ok(c)
}

/// Writes `out` (losses) and `out` with `-gap` before the extension (recombined minus
/// random, where a run has both).
pub fn curves(csvs: &[std::path::PathBuf], out: &Path) -> Result<()> {
    let curves = csvs.iter().map(|p| read(p)).collect::<Result<Vec<_>>>()?;
    let mut series = Vec::new();
    let mut gaps = Vec::new();
    for (ci, c) in curves.iter().enumerate() {
        for (k, (name, mean, ci95)) in c.readings.iter().enumerate() {
            if mean.iter().all(|v| v.is_nan()) {
                continue;
            }
            let lo = mean.iter().zip(ci95).map(|(m, h)| m - h).collect();
            let hi = mean.iter().zip(ci95).map(|(m, h)| m + h).collect();
            series.push(Series {
                label: format!("{} {name}", c.name),
                x: c.step.clone(),
                y: mean.clone(),
                band: Some((lo, hi)),
                points: false,
                color: Some(3 * ci + k),
            });
        }
        let (rec, rnd) = (&c.readings[1].1, &c.readings[2].1);
        if rec.iter().any(|v| v.is_finite()) && rnd.iter().any(|v| v.is_finite()) {
            gaps.push(Series {
                label: format!("{} recombined - random", c.name),
                x: c.step.clone(),
                y: rec.iter().zip(rnd).map(|(a, b)| a - b).collect(),
                band: None,
                points: false,
                color: Some(ci),
            });
        }
    }
    let plot = Plot {
        title: "Go1 dynamics model along training",
        x_label: "meta-step",
        y_label: "MSE (normalised)",
        log_y: false,
    };
    line_plot(out, &plot, &series)?;
    if !gaps.is_empty() {
        let gap_path = out.with_file_name(format!(
            "{}-gap.png",
            out.file_stem().map_or("curves".into(), |s| s.to_string_lossy().into_owned())
        ));
        let plot = Plot {
            title: "Loss gap: recombined minus random contexts",
            x_label: "meta-step",
            y_label: "MSE gap",
            log_y: false,
        };
        line_plot(&gap_path, &plot, &gaps)?;
    }
    Ok(())
}
