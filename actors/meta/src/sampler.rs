//! Where meta-training tasks come from. `TaskSampler` is what the meta-learner needs of
//! a task source: a first task, a next task that differs from the previous one in the
//! named factors, and the data of the task with given factor values (for the
//! recombination loop). A generative source (sine, below) and a pool of collected tasks
//! (the Go1 dataset) both implement it.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Points of one task split: `x` is `[n, input]`, `y` is `[n, output]`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskData {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub n: usize,
}

/// A collected factor value: its index among the sorted values of its factor in a pool.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ValueId(pub u32);

impl ValueId {
    /// Another of a factor's `n` values, uniformly (one draw of `rng`, as usize).
    pub fn other(self, n: usize, rng: &mut ChaCha8Rng) -> ValueId {
        ValueId(((self.0 as usize + rng.random_range(1..n)) % n) as u32)
    }
}

/// A cell of a grid of collected tasks: one value per factor.
pub type Cell = Vec<ValueId>;

/// One factor's value in a sampled task.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FactorValue {
    /// A continuous value (generative tasks).
    Real(f64),
    /// A collected value (a pool's tasks).
    Id(ValueId),
}

/// The real values of `factors`; `None` if one is a collected value's id.
pub fn reals(factors: &[FactorValue]) -> Option<Vec<f64>> {
    factors.iter().map(|f| if let FactorValue::Real(v) = f { Some(*v) } else { None }).collect()
}

/// The cell of `factors`; `None` if one is a continuous value.
pub fn cell_of(factors: &[FactorValue]) -> Option<Cell> {
    factors.iter().map(|f| if let FactorValue::Id(v) = f { Some(*v) } else { None }).collect()
}

#[derive(Clone, Debug, PartialEq)]
pub struct SampledTask {
    /// Value of each factor.
    pub factors: Vec<FactorValue>,
    pub train: TaskData,
    pub test: TaskData,
    /// Set when the sampler gave this task a wrong label on purpose (mislabeling runs),
    /// with how the wrong label reaches it.
    pub mislabeled: Option<MislabelReading>,
}

/// How a wrong task label reaches training. The paper's one sentence ("each task has a
/// 10 % probability of being assigned an incorrect task label") allows both readings.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MislabelReading {
    /// The label steers adaptation, the data stay right. In DMCM's chain another factor
    /// changes than the label names, so the wrong context is reset and the changed
    /// factor keeps its stale one; CAVIA takes the task for the previous one continued,
    /// so its context starts from that task's adapted context instead of zero.
    #[default]
    Steer,
    /// The label picks the data: the task's meta-loss points come from the task its
    /// wrong label names (a neighbour: one factor redrawn), for either method.
    Data,
}

pub trait TaskSampler: Send {
    fn factor_names(&self) -> Vec<String>;
    /// (input, output) dimensions of a point.
    fn dims(&self) -> (usize, usize);
    fn first(&mut self, rng: &mut ChaCha8Rng) -> SampledTask;
    /// A task equal to `prev` except in the factors `changed`.
    fn next(&mut self, prev: &SampledTask, changed: &[usize], rng: &mut ChaCha8Rng) -> SampledTask;
    /// Test points of the task with exactly these factor values; `None` if the source
    /// has no such task.
    fn test_data(&mut self, factors: &[FactorValue], rng: &mut ChaCha8Rng) -> Option<TaskData>;
}

/// The sine families of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SineFamily {
    /// y = A sin(x - P); factors [A, P].
    TwoFactor,
    /// y = A sin(x - P) + Y; factors [A, P, Y].
    ThreeFactor,
    /// y = (A1 + A2) sin(x - P) + Y; factors [A1, A2, P, Y].
    FourFactor,
}

impl SineFamily {
    pub fn names(self) -> Vec<&'static str> {
        match self {
            SineFamily::TwoFactor => vec!["A", "P"],
            SineFamily::ThreeFactor => vec!["A", "P", "Y"],
            SineFamily::FourFactor => vec!["A1", "A2", "P", "Y"],
        }
    }

    /// Training range of each factor.
    pub fn ranges(self) -> Vec<(f64, f64)> {
        let (a, p, y) = ((0.1, 5.0), (0.0, std::f64::consts::PI), (-2.0, 2.0));
        match self {
            SineFamily::TwoFactor => vec![a, p],
            SineFamily::ThreeFactor => vec![a, p, y],
            SineFamily::FourFactor => vec![(0.05, 2.5), (0.05, 2.5), p, y],
        }
    }

    pub fn index(self, name: &str) -> Option<usize> {
        self.names().iter().position(|n| *n == name)
    }

    pub fn value(self, f: &[f64], x: f64) -> f64 {
        match self {
            SineFamily::TwoFactor => f[0] * (x - f[1]).sin(),
            SineFamily::ThreeFactor => f[0] * (x - f[1]).sin() + f[2],
            SineFamily::FourFactor => (f[0] + f[1]) * (x - f[2]).sin() + f[3],
        }
    }

    pub fn amplitude(self, f: &[f64]) -> f64 {
        match self {
            SineFamily::FourFactor => f[0] + f[1],
            _ => f[0],
        }
    }

    /// `n` points with x uniform in [-5, 5].
    pub fn random_points(self, f: &[f64], n: usize, rng: &mut ChaCha8Rng) -> TaskData {
        let x: Vec<f32> = (0..n).map(|_| rng.random_range(-5.0..5.0f64) as f32).collect();
        let y = x.iter().map(|&x| self.value(f, x as f64) as f32).collect();
        TaskData { x, y, n }
    }

    /// `n` points on an even grid over [-5, 5] (the evaluation's test points).
    pub fn grid_points(self, f: &[f64], n: usize) -> TaskData {
        let x: Vec<f32> = (0..n).map(|i| (-5.0 + 10.0 * i as f64 / (n.max(2) - 1) as f64) as f32).collect();
        let y = x.iter().map(|&x| self.value(f, x as f64) as f32).collect();
        TaskData { x, y, n }
    }
}

/// A region of factor space made of grid cells: each factor's range is cut into
/// `intervals[f]` equal parts and only the listed cells are used.
#[derive(Clone, Debug, PartialEq)]
pub struct Region {
    pub intervals: Vec<usize>,
    pub cells: Vec<Vec<usize>>,
}

impl Region {
    /// The paper's two-factor OOD split: an n x n grid with `excluded` random cells left out.
    pub fn exclude_cells(n: usize, excluded: usize, rng: &mut ChaCha8Rng) -> Region {
        let mut cells: Vec<Vec<usize>> = (0..n * n).map(|c| vec![c / n, c % n]).collect();
        for _ in 0..excluded.min(n * n - 1) {
            let i = rng.random_range(0..cells.len());
            cells.swap_remove(i);
        }
        cells.sort();
        Region { intervals: vec![n, n], cells }
    }

    /// The paper's three-factor OOD split: each factor in `n` intervals of which `used`
    /// random ones are kept; the region is their product.
    pub fn per_factor(factors: usize, n: usize, used: usize, rng: &mut ChaCha8Rng) -> Region {
        let kept: Vec<Vec<usize>> = (0..factors)
            .map(|_| {
                let mut all: Vec<usize> = (0..n).collect();
                while all.len() > used.max(1) {
                    let i = rng.random_range(0..all.len());
                    all.remove(i);
                }
                all
            })
            .collect();
        let mut cells = vec![vec![]];
        for k in &kept {
            cells = cells.into_iter().flat_map(|c| k.iter().map(move |&v| [c.clone(), vec![v]].concat())).collect();
        }
        Region { intervals: vec![n; factors], cells }
    }

    pub fn fraction_excluded(&self) -> f64 {
        1.0 - self.cells.len() as f64 / self.intervals.iter().product::<usize>() as f64
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SineConfig {
    pub family: SineFamily,
    /// Points per task for the inner loop and again for the meta-loss (5 or 10).
    pub shots: usize,
    /// Probability that a task is labelled wrongly (see `SineSampler`).
    #[serde(default)]
    pub mislabel: f64,
    /// How a wrong label reaches training.
    #[serde(default)]
    pub mislabel_reading: MislabelReading,
}

impl SineConfig {
    /// Clean tasks (no mislabeling).
    pub fn new(family: SineFamily, shots: usize) -> SineConfig {
        SineConfig { family, shots, mislabel: 0.0, mislabel_reading: MislabelReading::Steer }
    }
}

/// Generative sine tasks, optionally confined to a `Region` (OOD training).
///
/// Mislabeling: with probability `mislabel` a task gets a wrong label, read as
/// `MislabelReading` says.
pub struct SineSampler {
    pub cfg: SineConfig,
    pub region: Option<Region>,
    /// Chains that had to restart because no allowed cell kept the other factors.
    pub restarts: u64,
}

impl SineSampler {
    pub fn new(cfg: SineConfig, region: Option<Region>) -> SineSampler {
        SineSampler { cfg, region, restarts: 0 }
    }

    fn interval(&self, f: usize, v: f64) -> usize {
        let Some(r) = &self.region else { return 0 };
        let (lo, hi) = self.cfg.family.ranges()[f];
        let n = r.intervals[f];
        (((v - lo) / (hi - lo) * n as f64).floor() as usize).min(n - 1)
    }

    fn draw_in(&self, f: usize, cell: Option<&[usize]>, rng: &mut ChaCha8Rng) -> f64 {
        let (lo, hi) = self.cfg.family.ranges()[f];
        match (cell, &self.region) {
            (Some(c), Some(r)) => {
                let w = (hi - lo) / r.intervals[f] as f64;
                lo + w * (c[f] as f64 + rng.random_range(0.0..1.0))
            }
            _ => rng.random_range(lo..hi),
        }
    }

    /// Factor values equal to `keep` outside `changed`, redrawn inside it, within the
    /// region; `None` if no allowed cell matches the kept factors.
    fn redraw(&self, keep: &[f64], changed: &[usize], rng: &mut ChaCha8Rng) -> Option<Vec<f64>> {
        let mut f = keep.to_vec();
        let cell = match &self.region {
            None => None,
            Some(r) => {
                let fits: Vec<&Vec<usize>> = r
                    .cells
                    .iter()
                    .filter(|c| (0..f.len()).all(|i| changed.contains(&i) || c[i] == self.interval(i, keep[i])))
                    .collect();
                if fits.is_empty() {
                    return None;
                }
                Some(fits[rng.random_range(0..fits.len())].clone())
            }
        };
        for &i in changed {
            f[i] = self.draw_in(i, cell.as_deref(), rng);
        }
        Some(f)
    }

    fn task(&self, factors: Vec<f64>, rng: &mut ChaCha8Rng) -> SampledTask {
        let fam = self.cfg.family;
        let train = fam.random_points(&factors, self.cfg.shots, rng);
        let test = fam.random_points(&factors, self.cfg.shots, rng);
        SampledTask { factors: factors.into_iter().map(FactorValue::Real).collect(), train, test, mislabeled: None }
    }

    /// `task` with a wrong label, as `mislabel_reading` says. A steering label only flags
    /// it (the chain already changed another factor; CAVIA's learner starts its context
    /// from the previous task's); a data label moves its meta-loss points.
    fn label_wrongly(&self, task: SampledTask, rng: &mut ChaCha8Rng) -> SampledTask {
        match self.cfg.mislabel_reading {
            MislabelReading::Steer => SampledTask { mislabeled: Some(MislabelReading::Steer), ..task },
            MislabelReading::Data => self.with_neighbour_test(task, rng),
        }
    }

    /// `task` with its meta-loss points drawn from a neighbour (one random factor
    /// redrawn): the data its wrong label names. Unchanged if the region has no neighbour.
    fn with_neighbour_test(&self, mut task: SampledTask, rng: &mut ChaCha8Rng) -> SampledTask {
        let other = rng.random_range(0..self.cfg.family.names().len());
        let own = reals(&task.factors).unwrap_or_default();
        if let Some(f) = self.redraw(&own, &[other], rng) {
            task.test = self.cfg.family.random_points(&f, self.cfg.shots, rng);
            task.mislabeled = Some(MislabelReading::Data);
        }
        task
    }

    fn all_factors(&self) -> Vec<usize> {
        (0..self.cfg.family.names().len()).collect()
    }
}

impl TaskSampler for SineSampler {
    fn factor_names(&self) -> Vec<String> {
        self.cfg.family.names().iter().map(|s| s.to_string()).collect()
    }

    fn dims(&self) -> (usize, usize) {
        (1, 1)
    }

    fn first(&mut self, rng: &mut ChaCha8Rng) -> SampledTask {
        let all = self.all_factors();
        let zeros = vec![0.0; all.len()];
        let factors = self.redraw(&zeros, &all, rng).unwrap_or(zeros);
        let task = self.task(factors, rng);
        if self.cfg.mislabel > 0.0 && rng.random_bool(self.cfg.mislabel.min(1.0)) {
            return self.label_wrongly(task, rng);
        }
        task
    }

    fn next(&mut self, prev: &SampledTask, changed: &[usize], rng: &mut ChaCha8Rng) -> SampledTask {
        let mut changed = changed.to_vec();
        let n = self.cfg.family.names().len();
        let mislabeled = self.cfg.mislabel > 0.0 && changed.len() < n && rng.random_bool(self.cfg.mislabel.min(1.0));
        let steer = mislabeled && self.cfg.mislabel_reading == MislabelReading::Steer;
        if steer {
            let others: Vec<usize> = (0..n).filter(|i| !changed.contains(i)).collect();
            changed = vec![others[rng.random_range(0..others.len())]];
        }
        // A task of another sampler (no real values) starts a fresh chain.
        match reals(&prev.factors).and_then(|prev| self.redraw(&prev, &changed, rng)) {
            Some(f) if mislabeled => {
                let task = self.task(f, rng);
                self.label_wrongly(task, rng)
            }
            Some(f) => self.task(f, rng),
            None => {
                self.restarts += 1;
                self.first(rng)
            }
        }
    }

    fn test_data(&mut self, factors: &[FactorValue], rng: &mut ChaCha8Rng) -> Option<TaskData> {
        Some(self.cfg.family.random_points(&reals(factors)?, self.cfg.shots, rng))
    }
}
