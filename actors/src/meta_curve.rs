//! The meta-learner's learning curve as CSV: written after every evaluation along
//! training (a run stopped between checkpoints keeps the rows so far), and read back
//! when a run resumes, so that a training spread over several starts has one curve.

use crate::meta::FinalEval;
use dmcm_common::schema::replace_file;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One evaluation along training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub step: u64,
    #[serde(flatten)]
    pub eval: FinalEval,
}

const HEADER: &str =
    "step,self_adapted,self_adapted_ci95,recombined,recombined_ci95,random_context,random_context_ci95,gap,gap_ci95";

#[derive(Debug, thiserror::Error)]
pub enum CurveError {
    #[error("curve CSV {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("curve CSV {path}, line {line}: {what}")]
    Format { path: String, line: usize, what: String },
}

/// The curve, replacing the file (`replace_file`: a stop mid-write leaves the previous
/// curve).
pub fn write_curve(path: &Path, curve: &[CurvePoint]) -> Result<(), CurveError> {
    let v = |x: Option<f64>| x.map_or(String::new(), |x| x.to_string());
    let mut text = format!("{HEADER}\n");
    for p in curve {
        let e = &p.eval;
        let cells = [
            e.eval_mse,
            e.eval_ci95,
            e.eval_recombined_mse,
            e.eval_recombined_ci95,
            e.eval_random_context_mse,
            e.eval_random_context_ci95,
            e.eval_gap,
            e.eval_gap_ci95,
        ];
        let row: Vec<String> = cells.into_iter().map(v).collect();
        text.push_str(&format!("{},{}\n", p.step, row.join(",")));
    }
    replace_file(path, text.as_bytes()).map_err(|source| CurveError::Io { path: path.display().to_string(), source })
}

/// The rows of a curve written by `write_curve`; a missing file is an empty curve.
pub fn read_curve(path: &Path) -> Result<Vec<CurvePoint>, CurveError> {
    let name = path.display().to_string();
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(source) => return Err(CurveError::Io { path: name, source }),
    };
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h == HEADER => {}
        _ => return Err(CurveError::Format { path: name, line: 1, what: format!("the header is not `{HEADER}`") }),
    }
    let mut curve = vec![];
    for (i, line) in lines.filter(|(_, l)| !l.is_empty()) {
        let bad = |what: String| CurveError::Format { path: name.clone(), line: i + 1, what };
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != 9 {
            return Err(bad(format!("{} cells, the header has 9", cells.len())));
        }
        let step = cells[0].parse().map_err(|e| bad(format!("step `{}`: {e}", cells[0])))?;
        let mut v = [None; 8];
        for (slot, cell) in v.iter_mut().zip(&cells[1..]) {
            if !cell.is_empty() {
                *slot = Some(cell.parse::<f64>().map_err(|e| bad(format!("`{cell}`: {e}")))?);
            }
        }
        let eval = FinalEval {
            eval_mse: v[0],
            eval_ci95: v[1],
            eval_recombined_mse: v[2],
            eval_recombined_ci95: v[3],
            eval_random_context_mse: v[4],
            eval_random_context_ci95: v[5],
            eval_gap: v[6],
            eval_gap_ci95: v[7],
        };
        curve.push(CurvePoint { step, eval });
    }
    Ok(curve)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(step: u64, mse: f64, gap: Option<f64>) -> CurvePoint {
        let eval = FinalEval { eval_mse: Some(mse), eval_ci95: Some(0.001), eval_gap: gap, ..FinalEval::default() };
        CurvePoint { step, eval }
    }

    #[test]
    fn a_written_curve_reads_back_exactly_with_its_empty_cells() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/curve.csv");
        let curve = vec![point(150, 0.0841, Some(-0.0004)), point(300, 0.052_312_345_678_9, None)];
        write_curve(&path, &curve).unwrap();
        assert_eq!(read_curve(&path).unwrap(), curve);
        let names: Vec<_> =
            std::fs::read_dir(path.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("curve.csv")], "no partial file left beside it");
    }

    #[test]
    fn a_missing_curve_is_empty_and_a_malformed_one_names_its_line() {
        let dir = tempfile::tempdir().unwrap();
        assert!(read_curve(&dir.path().join("none.csv")).unwrap().is_empty());
        let path = dir.path().join("bad.csv");
        std::fs::write(&path, format!("{HEADER}\n150,0.1,,,,,,,\n300,x,,,,,,,\n")).unwrap();
        let e = read_curve(&path).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("`x`"), "{e}");
        std::fs::write(&path, "step,mse\n").unwrap();
        assert!(read_curve(&path).unwrap_err().to_string().contains("header"));
    }
}
