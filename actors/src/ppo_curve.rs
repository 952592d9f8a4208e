//! A PPO learner's training curve: one CSV row per metrics window (`curve_path`), with
//! the wall time and env steps so far, so that a run's progress can be plotted while it
//! runs and after it was stopped.

use std::io::Write;
use std::path::{Path, PathBuf};

pub const HEADER: &str = "iteration,env_steps,wall_s,mean_reward,episode_return,episode_length,episodes,falls,velocity_rmse,terrain_level,lr,kl,action_std";

/// One metrics window: episode means over the episodes that ended in it, counts and the
/// velocity error of its steps (exploration noise included).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CurveRow {
    pub iteration: u64,
    pub env_steps: u64,
    pub wall_s: f64,
    pub mean_reward: f64,
    pub episode_return: Option<f64>,
    pub episode_length: Option<f64>,
    pub episodes: u64,
    pub falls: u64,
    pub velocity_rmse: f64,
    pub terrain_level: f64,
    pub lr: f64,
    pub kl: f64,
    pub action_std: f64,
}

impl CurveRow {
    pub fn csv(&self) -> String {
        let opt = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
        format!(
            "{},{},{:.2},{:.6},{},{},{},{},{:.5},{:.3},{:.3e},{:.5},{:.4}",
            self.iteration,
            self.env_steps,
            self.wall_s,
            self.mean_reward,
            opt(self.episode_return),
            opt(self.episode_length),
            self.episodes,
            self.falls,
            self.velocity_rmse,
            self.terrain_level,
            self.lr,
            self.kl,
            self.action_std
        )
    }
}

/// Appends rows to the curve file; a new run starts the file anew with its header.
pub struct CurveWriter {
    path: PathBuf,
}

impl CurveWriter {
    pub fn create(path: &Path) -> std::io::Result<CurveWriter> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(path, format!("{HEADER}\n"))?;
        Ok(CurveWriter { path: path.to_path_buf() })
    }

    /// Continues a curve at iteration `next`: the rows before it stay, later ones (written
    /// after the state being resumed was saved) go.
    pub fn resume(path: &Path, next: u64) -> std::io::Result<CurveWriter> {
        if !path.exists() {
            return CurveWriter::create(path);
        }
        let rows = read(path).map_err(std::io::Error::other)?;
        let w = CurveWriter::create(path)?;
        for r in rows.iter().filter(|r| r.iteration < next) {
            w.append(r)?;
        }
        Ok(w)
    }

    pub fn append(&self, row: &CurveRow) -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new().append(true).open(&self.path)?;
        writeln!(f, "{}", row.csv())
    }
}

/// The curriculum's histogram beside a curve: `<curve stem>-levels.csv`.
pub fn levels_path(curve: &Path) -> PathBuf {
    let stem = curve.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    curve.with_file_name(format!("{stem}-levels.csv"))
}

pub const LEVELS_HEADER: &str = "iteration,family,level,worlds";

/// Appends one window's histogram (worlds per terrain family and level), the header
/// first in a new file. A resumed training appends after the rows it repeats, so a
/// reader keeps the last rows of each iteration.
pub fn append_levels(
    path: &Path,
    iteration: u64,
    counts: &[(dmcm_go1::TerrainKind, u32, usize)],
) -> std::io::Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
    if new {
        writeln!(f, "{LEVELS_HEADER}")?;
    }
    for (family, level, n) in counts {
        writeln!(f, "{iteration},{},{level},{n}", family.name())?;
    }
    Ok(())
}

/// Parses a curve file (for plots and reports): the rows in order.
pub fn read(path: &Path) -> Result<Vec<CurveRow>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    if lines.next() != Some(HEADER) {
        return Err(format!("{}: not a PPO curve (header differs from `{HEADER}`)", path.display()));
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() != 13 {
                return Err(format!("{} line {}: {} fields, expected 13", path.display(), i + 2, f.len()));
            }
            let num = |k: usize| {
                f[k].parse::<f64>().map_err(|e| format!("{} line {}: field {k}: {e}", path.display(), i + 2))
            };
            let opt = |k: usize| if f[k].is_empty() { Ok(None) } else { num(k).map(Some) };
            Ok(CurveRow {
                iteration: num(0)? as u64,
                env_steps: num(1)? as u64,
                wall_s: num(2)?,
                mean_reward: num(3)?,
                episode_return: opt(4)?,
                episode_length: opt(5)?,
                episodes: num(6)? as u64,
                falls: num(7)? as u64,
                velocity_rmse: num(8)?,
                terrain_level: num(9)?,
                lr: num(10)?,
                kl: num(11)?,
                action_std: num(12)?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_read_back_as_written_and_a_foreign_file_is_refused() {
        let dir = std::env::temp_dir().join(format!("dmcm-curve-{}", std::process::id()));
        let path = dir.join("curve.csv");
        let w = CurveWriter::create(&path).unwrap();
        let a = CurveRow {
            iteration: 10,
            env_steps: 6144,
            wall_s: 12.5,
            mean_reward: 0.25,
            episode_return: Some(3.5),
            episode_length: Some(120.0),
            episodes: 7,
            falls: 5,
            velocity_rmse: 0.5,
            terrain_level: 1.0,
            lr: 1e-4,
            kl: 0.01,
            action_std: 0.9,
        };
        let b = CurveRow { iteration: 20, episode_return: None, episode_length: None, ..a.clone() };
        w.append(&a).unwrap();
        w.append(&b).unwrap();
        let rows = read(&path).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0].iteration, rows[0].episodes, rows[0].episode_return), (10, 7, Some(3.5)));
        assert_eq!(rows[1].episode_length, None);
        std::fs::write(&path, "a,b\n1,2\n").unwrap();
        assert!(read(&path).unwrap_err().contains("not a PPO curve"));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
