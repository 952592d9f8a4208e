//! Where collected tasks live once they arrive: each sample stored once, as rows of two
//! column sets (inputs, targets) in fixed-size chunks, so memory stays within a chunk of
//! the raw f32 size however many tasks come. Tasks are indexed as they arrive: factor
//! values get small integer ids, the grid's cells are counted, so whether the tasks form
//! a full grid is known at once. Draws gather rows by index.

use super::pool::{Normalizer, PoolError};
use dmcm_schema::{F32Array, F32View, FactorLabels, Task, TaskView};
use std::collections::{HashMap, HashSet};

/// Rows per chunk: 16,384 Go1 samples are 5.1 MB of inputs and targets.
const CHUNK_ROWS: usize = 16_384;

/// Rows of one column set, in chunks of `CHUNK_ROWS`.
struct Columns {
    dim: usize,
    chunks: Vec<Vec<f32>>,
    rows: usize,
}

impl Columns {
    fn new(dim: usize) -> Self {
        Columns { dim, chunks: Vec::new(), rows: 0 }
    }

    /// Appends rows given as little-endian f32 bytes (a whole number of rows).
    fn push_le(&mut self, mut bytes: &[u8]) {
        let row_bytes = self.dim * 4;
        while !bytes.is_empty() {
            if self.rows == self.chunks.len() * CHUNK_ROWS {
                self.chunks.push(Vec::with_capacity(CHUNK_ROWS * self.dim));
            }
            let room = CHUNK_ROWS - self.rows % CHUNK_ROWS;
            let take = (bytes.len() / row_bytes).min(room);
            let (now, rest) = bytes.split_at(take * row_bytes);
            let chunk = self.chunks.last_mut().expect("a chunk was pushed above");
            let at = chunk.len();
            chunk.resize(at + now.len() / 4, 0.0);
            for (v, c) in chunk[at..].iter_mut().zip(now.chunks_exact(4)) {
                *v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            }
            self.rows += take;
            bytes = rest;
        }
    }

    /// Maps every value of rows `from..` to `(v - mean) / std`, per column.
    fn normalize_from(&mut self, from: usize, mean: &[f32], std: &[f32]) {
        for (c, chunk) in self.chunks.iter_mut().enumerate().skip(from / CHUNK_ROWS) {
            let skip = from.saturating_sub(c * CHUNK_ROWS) * self.dim;
            for row in chunk[skip..].chunks_exact_mut(self.dim) {
                for ((v, m), s) in row.iter_mut().zip(mean).zip(std) {
                    *v = (*v - m) / s;
                }
            }
        }
    }

    fn row(&self, r: usize) -> &[f32] {
        let at = (r % CHUNK_ROWS) * self.dim;
        &self.chunks[r / CHUNK_ROWS][at..at + self.dim]
    }

    fn allocated_bytes(&self) -> usize {
        self.chunks.iter().map(|c| c.capacity() * 4).sum()
    }
}

/// One stored task: its labels, its factor-value ids and where its rows are.
pub struct StoredTask {
    pub id: String,
    pub labels: FactorLabels,
    /// Per factor, the store's id of its value (in order of first arrival).
    pub values: Vec<u32>,
    pub first_row: usize,
    pub rows: usize,
}

/// The distinct values of one factor, in order of first arrival.
#[derive(Default)]
struct FactorValues {
    ids: Vec<String>,
    by_id: HashMap<String, u32>,
}

pub struct TaskStore {
    /// Samples a task needs (a draw takes `2 * points`).
    min_rows: usize,
    /// Factor names and point dimensions, set by the first task.
    names: Vec<String>,
    dims: (usize, usize),
    inputs: Columns,
    targets: Columns,
    tasks: Vec<StoredTask>,
    ids: HashSet<String>,
    factors: Vec<FactorValues>,
    cells: HashSet<Vec<u32>>,
    /// The normalisation the stored samples carry (applied once: in place to what was
    /// stored, on arrival to what comes later); `None` while they are raw.
    norm: Option<Normalizer>,
}

impl TaskStore {
    /// An empty store for tasks of which draws take `points` + `points` samples.
    pub fn new(points: usize) -> Self {
        TaskStore {
            min_rows: 2 * points,
            names: Vec::new(),
            dims: (0, 0),
            inputs: Columns::new(0),
            targets: Columns::new(0),
            tasks: Vec::new(),
            ids: HashSet::new(),
            factors: Vec::new(),
            cells: HashSet::new(),
            norm: None,
        }
    }

    /// Stores a task read in place from a message (one copy: message bytes to columns).
    /// `Ok(false)`: a task of this id is stored already, and this one is dropped.
    pub fn add_view(&mut self, t: &TaskView<'_>) -> Result<bool, PoolError> {
        self.add(&t.task_id, &t.factors, t.inputs, t.targets)
    }

    /// Stores a decoded task.
    pub fn add_task(&mut self, t: &Task) -> Result<bool, PoolError> {
        let not_matrix = |a: &F32Array, what: &str| PoolError::BadTask {
            task: t.task_id.clone(),
            reason: format!("{what} {:?} are not a matrix", a.shape()),
        };
        let x = F32View::of(&t.inputs).ok_or_else(|| not_matrix(&t.inputs, "inputs"))?;
        let y = F32View::of(&t.targets).ok_or_else(|| not_matrix(&t.targets, "targets"))?;
        self.add(&t.task_id, &t.factors, x, y)
    }

    fn add(&mut self, id: &str, labels: &FactorLabels, x: F32View<'_>, y: F32View<'_>) -> Result<bool, PoolError> {
        if self.ids.contains(id) {
            return Ok(false);
        }
        let bad = |reason: String| PoolError::BadTask { task: id.to_string(), reason };
        let has: Vec<&str> = labels.factors.iter().map(|f| f.name.as_str()).collect();
        if self.tasks.is_empty() {
            self.names = has.iter().map(|s| s.to_string()).collect();
            self.dims = (x.cols(), y.cols());
            self.inputs = Columns::new(x.cols());
            self.targets = Columns::new(y.cols());
            self.factors = self.names.iter().map(|_| FactorValues::default()).collect();
        } else if has != self.names.iter().map(String::as_str).collect::<Vec<_>>() {
            return Err(bad(format!("factors {has:?}, the pool's first task has {:?}", self.names)));
        }
        if (x.cols(), y.cols()) != self.dims || x.rows() != y.rows() {
            return Err(bad(format!(
                "inputs {:?} and targets {:?}; the pool's points are {:?}",
                [x.rows(), x.cols()],
                [y.rows(), y.cols()],
                self.dims
            )));
        }
        if x.rows() < self.min_rows {
            return Err(bad(format!("{} samples, fewer than the {} a draw takes", x.rows(), self.min_rows)));
        }
        let values: Vec<u32> = labels
            .factors
            .iter()
            .zip(&mut self.factors)
            .map(|(f, vals)| {
                *vals.by_id.entry(f.value_id.clone()).or_insert_with(|| {
                    vals.ids.push(f.value_id.clone());
                    vals.ids.len() as u32 - 1
                })
            })
            .collect();
        let first_row = self.inputs.rows;
        self.inputs.push_le(x.bytes());
        self.targets.push_le(y.bytes());
        if let Some(n) = &self.norm {
            self.inputs.normalize_from(first_row, &n.input_mean, &n.input_std);
            self.targets.normalize_from(first_row, &n.target_mean, &n.target_std);
        }
        self.cells.insert(values.clone());
        self.ids.insert(id.to_string());
        self.tasks.push(StoredTask { id: id.to_string(), labels: labels.clone(), values, first_row, rows: x.rows() });
        Ok(true)
    }

    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }

    pub fn samples(&self) -> usize {
        self.inputs.rows
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn dims(&self) -> (usize, usize) {
        self.dims
    }

    pub fn tasks(&self) -> &[StoredTask] {
        &self.tasks
    }

    /// Whether every combination of the factor values seen so far has a task (O(1)).
    pub fn is_full_grid(&self) -> bool {
        let cells: usize = self.factors.iter().map(|f| f.ids.len()).product();
        !self.tasks.is_empty() && self.cells.len() == cells
    }

    /// Bytes held: the sample chunks as allocated, and each task's labels and id.
    pub fn bytes(&self) -> usize {
        let labels: usize = self
            .tasks
            .iter()
            .map(|t| {
                std::mem::size_of::<StoredTask>()
                    + t.id.len()
                    + t.labels
                        .factors
                        .iter()
                        .map(|f| 64 + f.name.len() + f.value_id.len() + 8 * f.values.len())
                        .sum::<usize>()
            })
            .sum();
        self.inputs.allocated_bytes() + self.targets.allocated_bytes() + labels
    }

    /// The normalisation the stored samples carry, if any.
    pub fn normalized_by(&self) -> Option<&Normalizer> {
        self.norm.as_ref()
    }

    /// Normalises every stored sample by `norm`, in place, and every later one as it
    /// arrives. A store carries one normalisation: asking for another fails.
    pub fn normalize(&mut self, norm: &Normalizer) -> Result<(), PoolError> {
        match &self.norm {
            Some(n) if n == norm => return Ok(()),
            Some(_) => return Err(PoolError::Renormalize),
            None => {}
        }
        for (what, found, expected) in
            [("inputs", norm.input_mean.len(), self.dims.0), ("targets", norm.target_mean.len(), self.dims.1)]
        {
            if found != expected {
                return Err(PoolError::NormDims { what, expected, found });
            }
        }
        self.inputs.normalize_from(0, &norm.input_mean, &norm.input_std);
        self.targets.normalize_from(0, &norm.target_mean, &norm.target_std);
        self.norm = Some(norm.clone());
        Ok(())
    }

    /// Per-column (mean, std) of every stored input and target (one pass over the rows:
    /// a pool asks once, when it sets its normaliser). The stored samples' normalisation
    /// if they carry one.
    pub fn normalizer(&self) -> Normalizer {
        if let Some(n) = &self.norm {
            return n.clone();
        }
        let n = self.samples().max(1) as f64;
        let stats = |cols: &Columns| {
            let (mut sum, mut sq) = (vec![0f64; cols.dim], vec![0f64; cols.dim]);
            for chunk in &cols.chunks {
                for row in chunk.chunks_exact(cols.dim) {
                    for (j, &v) in row.iter().enumerate() {
                        sum[j] += v as f64;
                        sq[j] += (v as f64) * (v as f64);
                    }
                }
            }
            let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
            let std =
                sq.iter().zip(&mean).map(|(q, m)| ((q / n - m * m).max(0.0).sqrt()).max(MIN_STD) as f32).collect();
            (mean.iter().map(|&m| m as f32).collect(), std)
        };
        let ((input_mean, input_std), (target_mean, target_std)) = (stats(&self.inputs), stats(&self.targets));
        Normalizer { input_mean, input_std, target_mean, target_std }
    }

    /// Appends the inputs and targets of rows `rows` of task `task` to `x` and `y` (as
    /// stored: normalised once the store is).
    pub fn gather(&self, task: usize, rows: &[usize], x: &mut Vec<f32>, y: &mut Vec<f32>) {
        let t = &self.tasks[task];
        for &r in rows {
            x.extend_from_slice(self.inputs.row(t.first_row + r));
            y.extend_from_slice(self.targets.row(t.first_row + r));
        }
    }
}

/// Columns whose spread is below this are centred but not scaled (a constant column).
pub(crate) const MIN_STD: f64 = 1e-6;

#[cfg(test)]
mod tests {
    use super::*;
    use dmcm_schema::factors::Factor;

    fn task(id: &str, t: &str, r: &str, rows: usize, seed: f32) -> Task {
        let x: Vec<f32> = (0..rows * 3).map(|i| seed + i as f32).collect();
        let y: Vec<f32> = (0..rows * 2).map(|i| -seed - i as f32).collect();
        let f = |n: &str, v: &str| Factor { name: n.into(), value_id: v.into(), values: vec![] };
        Task {
            task_id: id.into(),
            factors: FactorLabels { factors: vec![f("terrain", t), f("robot", r)] },
            inputs: F32Array::new(vec![rows as u32, 3], &x).unwrap(),
            targets: F32Array::new(vec![rows as u32, 2], &y).unwrap(),
            rollout: None,
            commands: vec![],
        }
    }

    #[test]
    fn rows_come_back_exactly_across_chunk_boundaries_and_the_grid_is_tracked() {
        let mut store = TaskStore::new(1);
        // Three tasks, the second straddling the first chunk's end.
        let tasks =
            [task("a", "t0", "r0", CHUNK_ROWS - 5, 0.0), task("b", "t1", "r0", 20, 1e6), task("c", "t0", "r1", 7, 2e6)];
        assert!(store.add_task(&tasks[0]).unwrap());
        assert!(store.is_full_grid(), "one cell of a 1 x 1 grid");
        assert!(store.add_task(&tasks[1]).unwrap());
        assert!(store.add_task(&tasks[2]).unwrap());
        assert!(!store.is_full_grid(), "t1/r1 is missing");
        assert!(!store.add_task(&tasks[1]).unwrap(), "a stored id is dropped");
        assert!(store.add_task(&task("d", "t1", "r1", 3, 3e6)).unwrap());
        assert!(store.is_full_grid());
        for (i, t) in tasks.iter().enumerate() {
            let rows: Vec<usize> = (0..t.inputs.shape()[0] as usize).rev().collect();
            let (mut x, mut y) = (vec![], vec![]);
            store.gather(i, &rows, &mut x, &mut y);
            let want_x: Vec<f32> = rows.iter().flat_map(|&r| t.inputs.to_vec()[r * 3..r * 3 + 3].to_vec()).collect();
            let want_y: Vec<f32> = rows.iter().flat_map(|&r| t.targets.to_vec()[r * 2..r * 2 + 2].to_vec()).collect();
            assert_eq!((x, y), (want_x, want_y), "task {}", t.task_id);
        }
        assert_eq!(store.samples(), CHUNK_ROWS - 5 + 20 + 7 + 3);
        assert_eq!(store.inputs.chunks.len(), 2);
    }

    #[test]
    fn a_task_that_does_not_fit_is_refused_and_nothing_is_stored() {
        let mut store = TaskStore::new(10);
        store.add_task(&task("a", "t0", "r0", 40, 0.0)).unwrap();
        let e = store.add_task(&task("short", "t1", "r0", 19, 0.0)).unwrap_err().to_string();
        assert!(e.contains("task short: 19 samples, fewer than the 20"), "{e}");
        let mut odd = task("odd", "t1", "r0", 40, 0.0);
        odd.targets = F32Array::new(vec![40, 1], &[0.0; 40]).unwrap();
        let e = store.add_task(&odd).unwrap_err().to_string();
        assert!(e.contains("targets [40, 1]"), "{e}");
        assert_eq!((store.len(), store.samples()), (1, 40));
    }

    #[test]
    fn normalising_applies_once_to_stored_and_to_later_rows() {
        let mut store = TaskStore::new(1);
        store.add_task(&task("a", "t0", "r0", 3, 0.0)).unwrap();
        let norm = Normalizer {
            input_mean: vec![1.0, 2.0, 3.0],
            input_std: vec![2.0, 2.0, 2.0],
            target_mean: vec![0.0, -1.0],
            target_std: vec![1.0, 4.0],
        };
        store.normalize(&norm).unwrap();
        store.normalize(&norm).unwrap();
        store.add_task(&task("b", "t1", "r0", CHUNK_ROWS, 5.0)).unwrap();
        for (i, t) in [task("a", "t0", "r0", 3, 0.0), task("b", "t1", "r0", CHUNK_ROWS, 5.0)].iter().enumerate() {
            let rows: Vec<usize> = (0..t.inputs.shape()[0] as usize).collect();
            let (mut x, mut y) = (vec![], vec![]);
            store.gather(i, &rows, &mut x, &mut y);
            let want_x: Vec<f32> =
                t.inputs.to_vec().iter().enumerate().map(|(j, v)| (v - [1.0, 2.0, 3.0][j % 3]) / 2.0).collect();
            let want_y: Vec<f32> = t
                .targets
                .to_vec()
                .iter()
                .enumerate()
                .map(|(j, v)| (v - [0.0, -1.0][j % 2]) / [1.0, 4.0][j % 2])
                .collect();
            assert_eq!((x, y), (want_x, want_y), "task {}", t.task_id);
        }
        assert_eq!(store.normalizer(), norm, "a normalised store reports its normalisation, not its new stats");
        let other = Normalizer { input_mean: vec![0.0; 3], ..norm.clone() };
        assert!(matches!(store.normalize(&other), Err(PoolError::Renormalize)));
        let mut raw = TaskStore::new(1);
        raw.add_task(&task("a", "t0", "r0", 3, 0.0)).unwrap();
        let short = Normalizer { target_mean: vec![0.0], ..norm };
        assert!(matches!(raw.normalize(&short), Err(PoolError::NormDims { what: "targets", expected: 2, found: 1 })));
    }

    #[test]
    fn column_stats_are_those_of_every_stored_row() {
        let mut store = TaskStore::new(1);
        store.add_task(&task("a", "t0", "r0", 4, 0.0)).unwrap();
        store.add_task(&task("b", "t1", "r0", 2, 10.0)).unwrap();
        let Normalizer { input_mean: mean, input_std: std, .. } = store.normalizer();
        // Column 0: 0, 3, 6, 9, 10, 13.
        let col = [0.0f64, 3.0, 6.0, 9.0, 10.0, 13.0];
        let m = col.iter().sum::<f64>() / 6.0;
        let s = (col.iter().map(|v| (v - m).powi(2)).sum::<f64>() / 6.0).sqrt();
        assert!((mean[0] as f64 - m).abs() < 1e-5 && (std[0] as f64 - s).abs() < 1e-5, "{mean:?} {std:?}");
    }
}
