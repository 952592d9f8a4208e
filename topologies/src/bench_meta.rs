//! `dmcm bench meta`: one DMCM meta-step at the paper's Go1 setting (35 tasks x 700
//! points, a 512-256-128-64 network, 10 inner steps, B = 10, recombination, a terrain
//! and a robot context of 20) against libtorch's own matrix products of the same shapes
//! on the same threads, measured side by side in one run.
//!
//! The meta-step's FLOPs are counted, not guessed: `mlp::matmul_flops` adds up every
//! weight product the step builds and, for each, one product more per operand that
//! needs a gradient (what the backward through the graph computes). Elementwise work
//! (ReLU masks, biases, the loss) and products built without a graph are counted once.

use crate::bench::median;
use dmcm_actors::load_source::{synthetic_task, LoadSourceConfig};
use dmcm_actors::meta::mlp::{matmul_flops, matmul_flops_no_graph};
use dmcm_actors::meta::{Carry, Learner, MetaConfig, TaskPool, TaskSampler};
use dmcm_common::actor::ActorError;
use serde::Serialize;
use std::time::Instant;
use tch::{Kind, Tensor};

/// The paper's Go1 dynamics-model setting (NOTES.md, "Go1 dynamics model").
pub const PAPER_GO1: &str = r#"
method = "dmcm"
hidden = [512, 256, 128, 64]
inner_steps = 10
inner_lr = 0.1
meta_lr = 0.001
tasks_per_step = 35
warmup = 10
eval_rounds = 10
recombination = true
seed = 1
contexts = [
  { name = "terrain", dim = 20, layer = 0, factors = ["terrain"] },
  { name = "robot", dim = 20, layer = 0, factors = ["robot"] },
]
"#;

#[derive(Clone, Debug, Serialize)]
pub struct ThreadsRun {
    pub threads: i32,
    /// Median wall time of one meta-step.
    pub meta_step_s: f64,
    /// Counted FLOPs of one meta-step (weight products and their backward).
    pub meta_step_gflop: f64,
    pub achieved_gflops: f64,
    /// Share of the counted FLOPs built without a graph (the detached carry's pass over
    /// the chain, one task of `points` rows at a time).
    pub no_graph_share: f64,
    /// libtorch matrix products of the network's shapes (forward and both backward
    /// products of each layer) on the same threads: at `points` rows for the no-graph
    /// share, and for the rest at (tasks - B) x `points` rows (detached carry: the tasks
    /// re-adapted side by side in one graph) or `points` rows (differentiable: one task
    /// at a time), combined by those shares.
    pub matmul_gflops: f64,
    /// achieved / matmul (goal >= 0.5).
    pub flops_ratio: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct MetaBench {
    pub points: usize,
    pub carry: Carry,
    pub tasks_per_step: usize,
    pub inner_steps: usize,
    pub hidden: Vec<usize>,
    pub runs: Vec<ThreadsRun>,
    /// The best ratio over the thread counts.
    pub flops_ratio: f64,
}

fn failed(e: impl std::fmt::Display) -> ActorError {
    ActorError::Failed(e.to_string())
}

/// GFLOP/s of the forward and the two backward products of every layer at `rows` rows.
fn matmul_rate(dims: &[(i64, i64)], rows: i64, reps: usize) -> f64 {
    let shapes: Vec<(Tensor, Tensor, Tensor, Tensor)> = dims
        .iter()
        .map(|&(i, o)| {
            let a = Tensor::randn([rows, i], (Kind::Float, tch::Device::Cpu));
            let w = Tensor::randn([i, o], (Kind::Float, tch::Device::Cpu));
            let d = Tensor::randn([rows, o], (Kind::Float, tch::Device::Cpu));
            (a, w.shallow_clone(), d, w.tr())
        })
        .collect();
    let flops: f64 = dims.iter().map(|&(i, o)| 3.0 * 2.0 * (rows * i * o) as f64).sum();
    let mut times = Vec::new();
    for _ in 0..reps.max(1) {
        let start = Instant::now();
        for (a, w, d, wt) in &shapes {
            let _ = a.matmul(w);
            let _ = d.matmul(wt);
            let _ = a.tr().matmul(d);
        }
        times.push(start.elapsed().as_secs_f64());
    }
    flops / median(times) / 1e9
}

pub fn bench_meta(points: usize, steps: usize, threads: &[i32], carry: Carry) -> Result<MetaBench, ActorError> {
    let mut cfg: MetaConfig = toml::from_str(PAPER_GO1).map_err(failed)?;
    cfg.carry = carry;
    // 4 robots x 44 terrains of Go1-shaped synthetic tasks (45 -> 33).
    let load = LoadSourceConfig { tasks: 176, samples: 2000, input_dim: 45, target_dim: 33, seed: 5, rate_per_s: None };
    let tasks = (0..load.tasks).map(|i| synthetic_task(&load, i)).collect::<Result<Vec<_>, _>>()?;
    let pool = TaskPool::new(tasks, points, None).map_err(failed)?;
    // Contexts join as a per-task bias (`ctx @ Wc`), not as extra input columns.
    let mut dims = vec![(45, cfg.hidden[0] as i64)];
    dims.extend(cfg.hidden.windows(2).map(|w| (w[0] as i64, w[1] as i64)));
    dims.push((*cfg.hidden.last().unwrap_or(&33) as i64, 33));
    // The graph's products: the detached carry re-adapts the tasks after warm-up side by
    // side (one product over all their points); the differentiable carry walks the chain
    // one task at a time.
    let rows = match carry {
        Carry::Detached => (cfg.tasks_per_step.saturating_sub(cfg.warmup).max(1) * points) as i64,
        Carry::Differentiable => points as i64,
    };
    let mut runs = Vec::new();
    for &t in threads {
        tch::set_num_threads(t.max(1));
        let mut learner = Learner::new(cfg.clone(), &pool.factor_names(), pool.dims(), 1).map_err(failed)?;
        let mut samplers: Vec<Box<dyn TaskSampler>> = vec![Box::new(pool.clone())];
        learner.meta_step(&mut samplers).map_err(failed)?; // warm-up: allocations, caches
        let (mut times, mut flops, mut no_graph) = (Vec::new(), 0u64, 0u64);
        for _ in 0..steps.max(1) {
            let (before, before_ng) = (matmul_flops(), matmul_flops_no_graph());
            let start = Instant::now();
            learner.meta_step(&mut samplers).map_err(failed)?;
            times.push(start.elapsed().as_secs_f64());
            flops = matmul_flops().wrapping_sub(before);
            no_graph = matmul_flops_no_graph().wrapping_sub(before_ng);
        }
        let meta_step_s = median(times);
        let gflop = flops as f64 / 1e9;
        let achieved = gflop / meta_step_s;
        let share = no_graph as f64 / flops.max(1) as f64;
        let (one_task, side_by_side) = (matmul_rate(&dims, points as i64, 20), matmul_rate(&dims, rows, 5));
        // Time-weighted: the FLOPs at each size over that size's rate.
        let matmul = 1.0 / (share / one_task + (1.0 - share) / side_by_side);
        runs.push(ThreadsRun {
            threads: t,
            meta_step_s,
            meta_step_gflop: gflop,
            achieved_gflops: achieved,
            no_graph_share: share,
            matmul_gflops: matmul,
            flops_ratio: achieved / matmul,
        });
    }
    let best = runs.iter().map(|r| r.flops_ratio).fold(0.0, f64::max);
    Ok(MetaBench {
        points,
        carry,
        tasks_per_step: cfg.tasks_per_step,
        inner_steps: cfg.inner_steps,
        hidden: cfg.hidden.clone(),
        runs,
        flops_ratio: best,
    })
}
