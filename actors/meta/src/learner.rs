//! The meta-learner: MAML, ANIL, CAVIA and DMCM (Alg. 1) on one task-batched network.
//!
//! One `Learner` trains R independent runs at once (a leading dimension of every
//! weight), each from its own sampler; their losses are summed, so their gradients stay
//! apart. Everything a meta-step draws comes from an RNG seeded by (seed, run, step),
//! which is what makes a resumed checkpoint continue bit-identically.

use super::config::{Carry, MetaConfig, Method};
use super::mlp::{
    backward_scaled, context_grads, forward, layer_contexts, no_contexts, task_mse, zero_contexts, MlpSpec, Want,
    Weights,
};
use super::params::{init_weights, Adam, TensorsError};
use super::pool::Normalizer;
use super::sampler::{MislabelReading, SampledTask, TaskData, TaskSampler};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::time::Instant;
use tch::{Device, Kind, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum MetaError {
    #[error("invalid meta-learning config: {0}")]
    Config(String),
    #[error(
        "meta-step {step}: run {run} has a non-finite loss ({loss}); the update was not applied, the weights are those of step {step}"
    )]
    NonFinite { step: u64, run: usize, loss: f64 },
    #[error("tasks: {0}")]
    Tasks(String),
    #[error(transparent)]
    Tensors(#[from] TensorsError),
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// What a meta-step reports, per run.
#[derive(Clone, Debug, PartialEq)]
pub struct StepLoss {
    pub basic: Vec<f64>,
    pub recombination: Vec<f64>,
}

/// Where the time of meta-steps went, in seconds.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Timing {
    pub steps: u64,
    pub inner_steps: u64,
    /// Drawing tasks and packing them into tensors (our code).
    pub sampling_s: f64,
    /// Inner loops and meta-loss: building the graph (libtorch ops).
    pub forward_s: f64,
    /// The outer backward (libtorch).
    pub backward_s: f64,
    /// The Adam update (libtorch ops).
    pub optimizer_s: f64,
}

/// How a test-time adaptation ended: contexts (CAVIA, DMCM) or weights (MAML, ANIL).
pub enum Adapted {
    Contexts(Vec<Tensor>),
    Weights(Weights),
}

/// Points of M tasks packed for evaluation: `[1, M, n, d]` (shared by every run).
pub struct PackedTasks {
    pub x: Tensor,
    pub y: Tensor,
}

impl PackedTasks {
    pub fn shallow(&self) -> PackedTasks {
        PackedTasks { x: self.x.shallow_clone(), y: self.y.shallow_clone() }
    }

    /// These points on `device` (no copy if they are there already).
    pub fn on(&self, device: Device) -> PackedTasks {
        PackedTasks { x: self.x.to_device(device), y: self.y.to_device(device) }
    }
}

enum Adapt {
    Frozen,
    All,
    Masked(Tensor),
}

pub struct Learner {
    pub cfg: MetaConfig,
    pub spec: MlpSpec,
    pub weights: Weights,
    pub adam: Adam,
    pub runs: usize,
    pub kind: Kind,
    /// Where every tensor of the learner lives (`to_device`); inputs are moved there.
    pub device: Device,
    pub step: u64,
    pub timing: Timing,
    /// How the data was normalised (a pool of collected tasks); saved in checkpoints so
    /// that a model's predictions map back to physical units.
    pub normalizer: Option<Normalizer>,
    groups: Vec<Vec<usize>>,
}

/// `[R, T, n, d]` from R rows of T task splits.
pub fn pack(rows: &[Vec<&TaskData>], dims: (usize, usize), kind: Kind) -> Result<PackedTasks, MetaError> {
    let (r, t) = (rows.len(), rows.first().map_or(0, Vec::len));
    let n = rows.first().and_then(|row| row.first()).map_or(0, |d| d.n);
    if r == 0 || t == 0 || n == 0 {
        return Err(MetaError::Tasks("nothing to pack: no runs, tasks or points".into()));
    }
    let mut xs = Vec::with_capacity(r * t * n * dims.0);
    let mut ys = Vec::with_capacity(r * t * n * dims.1);
    for row in rows {
        if row.len() != t {
            return Err(MetaError::Tasks(format!("runs have different task counts: {} and {t}", row.len())));
        }
        for d in row {
            if d.n != n || d.x.len() != n * dims.0 || d.y.len() != n * dims.1 {
                return Err(MetaError::Tasks(format!(
                    "a task has {} points of {}+{} values; the batch needs {n} points of {}+{}",
                    d.n,
                    d.x.len() / d.n.max(1),
                    d.y.len() / d.n.max(1),
                    dims.0,
                    dims.1
                )));
            }
            xs.extend_from_slice(&d.x);
            ys.extend_from_slice(&d.y);
        }
    }
    let shape = |d: usize| [r as i64, t as i64, n as i64, d as i64];
    Ok(PackedTasks {
        x: Tensor::from_slice(&xs).view(shape(dims.0)).to_kind(kind),
        y: Tensor::from_slice(&ys).view(shape(dims.1)).to_kind(kind),
    })
}

fn values(t: &Tensor) -> Result<Vec<f64>, MetaError> {
    Ok(Vec::<f64>::try_from(t.detach().to_kind(Kind::Double).flatten(0, -1))?)
}

fn elapsed(t: &mut Instant) -> f64 {
    let s = t.elapsed().as_secs_f64();
    *t = Instant::now();
    s
}

impl Learner {
    pub fn new(
        cfg: MetaConfig,
        factor_names: &[String],
        dims: (usize, usize),
        runs: usize,
    ) -> Result<Learner, MetaError> {
        Self::with_kind(cfg, factor_names, dims, runs, Kind::Float)
    }

    /// `kind` Double is for gradient checks.
    pub fn with_kind(
        cfg: MetaConfig,
        factor_names: &[String],
        dims: (usize, usize),
        runs: usize,
        kind: Kind,
    ) -> Result<Learner, MetaError> {
        cfg.check(factor_names).map_err(MetaError::Config)?;
        if runs == 0 {
            return Err(MetaError::Config("runs must be at least 1".into()));
        }
        let spec = cfg.spec(dims.0, dims.1);
        let weights = init_weights(&spec, runs, cfg.seed, kind);
        let adam = Adam::new(cfg.meta_lr, &weights.all());
        let groups = cfg.group_factors(factor_names);
        Ok(Learner {
            cfg,
            spec,
            weights,
            adam,
            runs,
            kind,
            device: Device::Cpu,
            step: 0,
            timing: Timing::default(),
            normalizer: None,
            groups,
        })
    }

    pub fn dims(&self) -> (usize, usize) {
        (self.spec.input, self.spec.output)
    }

    /// Moves weights and optimiser state to `device`; everything the learner makes from
    /// then on is made there.
    pub fn to_device(&mut self, device: Device) {
        if device == self.device {
            return;
        }
        let mv = |t: &Tensor| t.detach().to_device(device).set_requires_grad(true);
        self.weights.w = self.weights.w.iter().map(mv).collect();
        self.weights.b = self.weights.b.iter().map(mv).collect();
        self.weights.ctx_w = self.weights.ctx_w.iter().map(|c| c.as_ref().map(mv)).collect();
        self.adam.m = self.adam.m.iter().map(|t| t.to_device(device)).collect();
        self.adam.v = self.adam.v.iter().map(|t| t.to_device(device)).collect();
        self.device = device;
    }

    /// `pack` onto this learner's device, in its kind.
    pub fn pack(&self, rows: &[Vec<&TaskData>]) -> Result<PackedTasks, MetaError> {
        Ok(pack(rows, self.dims(), self.kind)?.on(self.device))
    }

    /// The RNG for everything run `run` draws at meta-step `step`.
    pub fn step_rng(seed: u64, run: usize, step: u64) -> ChaCha8Rng {
        let mix = seed ^ (run as u64).rotate_left(40) ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        ChaCha8Rng::seed_from_u64(mix)
    }

    fn adapt_contexts(
        &self,
        x: &Tensor,
        y: &Tensor,
        mut ctx: Vec<Tensor>,
        adapt: &[Adapt],
        steps: usize,
    ) -> Vec<Tensor> {
        let mut lr = self.cfg.inner_lr;
        for _ in 0..steps {
            let f = forward(&self.weights, x, &layer_contexts(&self.spec, &ctx));
            // Scaled by minus the learning rate: the step below is an addition.
            let g = backward_scaled(&self.weights, &f, y, Want::Contexts, -lr);
            let grads = context_grads(&self.spec, &g);
            for (k, a) in adapt.iter().enumerate() {
                let gk = if self.cfg.first_order { grads[k].detach() } else { grads[k].shallow_clone() };
                match a {
                    Adapt::Frozen => {}
                    Adapt::All => ctx[k] = &ctx[k] + gk,
                    Adapt::Masked(m) => ctx[k] = &ctx[k] + gk * m,
                }
            }
            lr *= self.cfg.inner_lr_decay;
        }
        ctx
    }

    fn adapt_weights(&self, x: &Tensor, y: &Tensor, steps: usize) -> Weights {
        let want = if self.cfg.method == Method::Maml { Want::AllWeights } else { Want::Head };
        let none = no_contexts(self.spec.layers());
        let mut cur = self.weights.shallow_clone();
        let mut lr = self.cfg.inner_lr;
        for _ in 0..steps {
            let f = forward(&cur, x, &none);
            let g = backward_scaled(&cur, &f, y, want, -lr);
            for l in 0..self.spec.layers() {
                let fo = |t: &Tensor| if self.cfg.first_order { t.detach() } else { t.shallow_clone() };
                if let Some(gw) = &g.w[l] {
                    cur.w[l] = &cur.w[l] + fo(gw);
                }
                if let Some(gb) = &g.b[l] {
                    cur.b[l] = &cur.b[l] + fo(gb);
                }
            }
            lr *= self.cfg.inner_lr_decay;
        }
        cur
    }

    fn only(&self, k: usize) -> Vec<Adapt> {
        (0..self.spec.contexts.len()).map(|j| if j == k { Adapt::All } else { Adapt::Frozen }).collect()
    }

    /// One meta-update from one sampler per run.
    pub fn meta_step(&mut self, samplers: &mut [Box<dyn TaskSampler>]) -> Result<StepLoss, MetaError> {
        if samplers.len() != self.runs {
            return Err(MetaError::Tasks(format!("{} samplers for {} runs", samplers.len(), self.runs)));
        }
        let loss = self.meta_loss(samplers)?;
        self.finish_step(loss)
    }

    /// The meta-loss of the current step per run (basic, recombination), with its graph,
    /// without updating anything: what `meta_step` differentiates.
    pub fn meta_loss(&mut self, samplers: &mut [Box<dyn TaskSampler>]) -> Result<(Tensor, Option<Tensor>), MetaError> {
        match self.cfg.method {
            Method::Dmcm => self.step_dmcm(samplers),
            _ => self.step_independent(samplers),
        }
    }

    fn step_independent(
        &mut self,
        samplers: &mut [Box<dyn TaskSampler>],
    ) -> Result<(Tensor, Option<Tensor>), MetaError> {
        let mut clock = Instant::now();
        let n = self.cfg.tasks_per_step;
        let tasks: Vec<Vec<SampledTask>> = samplers
            .iter_mut()
            .enumerate()
            .map(|(r, s)| {
                let mut rng = Self::step_rng(self.cfg.seed, r, self.step);
                (0..n).map(|_| s.first(&mut rng)).collect()
            })
            .collect();
        let train = pack(
            &tasks.iter().map(|r| r.iter().map(|t| &t.train).collect()).collect::<Vec<_>>(),
            self.dims(),
            self.kind,
        )?;
        let test = pack(
            &tasks.iter().map(|r| r.iter().map(|t| &t.test).collect()).collect::<Vec<_>>(),
            self.dims(),
            self.kind,
        )?;
        self.timing.sampling_s += elapsed(&mut clock);
        let mse = match self.cfg.method {
            Method::Cavia => {
                let ctx = self.cavia_start(&tasks, &train);
                let ctx = self.adapt_contexts(&train.x, &train.y, ctx, &[Adapt::All], self.cfg.inner_steps);
                task_mse(&forward(&self.weights, &test.x, &layer_contexts(&self.spec, &ctx)).out, &test.y)
            }
            _ => {
                let adapted = self.adapt_weights(&train.x, &train.y, self.cfg.inner_steps);
                task_mse(&forward(&adapted, &test.x, &no_contexts(self.spec.layers())).out, &test.y)
            }
        };
        self.timing.inner_steps += self.cfg.inner_steps as u64;
        let basic = mse.mean_dim([1i64].as_slice(), false, None);
        self.timing.forward_s += elapsed(&mut clock);
        Ok((basic, None))
    }

    /// CAVIA's starting contexts: zero, except for a task whose wrong label steers it
    /// (`MislabelReading::Steer`): it is taken for the previous task of its batch
    /// continued, so it starts from that task's adapted context (detached, as a carried
    /// value).
    fn cavia_start(&self, tasks: &[Vec<SampledTask>], train: &PackedTasks) -> Vec<Tensor> {
        let n = self.cfg.tasks_per_step as i64;
        let zero = zero_contexts(&self.spec, self.runs as i64, n, (self.kind, self.device));
        let steered: Vec<f32> = tasks
            .iter()
            .flatten()
            .map(|t| if t.mislabeled == Some(MislabelReading::Steer) { 1.0 } else { 0.0 })
            .collect();
        if !steered.contains(&1.0) {
            return zero;
        }
        let mask =
            Tensor::from_slice(&steered).view([self.runs as i64, n, 1]).to_kind(self.kind).to_device(self.device);
        let adapted = tch::no_grad(|| {
            let z = zero.iter().map(|t| t.shallow_clone()).collect();
            self.adapt_contexts(&train.x, &train.y, z, &[Adapt::All], self.cfg.inner_steps)
        });
        // Task i starts from task i - 1's adapted context (the first from the last's).
        adapted.iter().map(|a| a.detach().roll([1i64].as_slice(), [1i64].as_slice()) * &mask).collect()
    }

    /// Source task of each saved context joined with task i's context in the
    /// recombination loop: context (s - j) comes from task i - j (K + 1), j = 1..K-1,
    /// the task that adapted it. `None` before the first K+1 steps back exist.
    pub fn recombination_sources(i: usize, k: usize) -> Option<Vec<(usize, usize)>> {
        let s = i % k;
        (1..k)
            .map(|j| {
                let back = j * (k + 1);
                (i >= back).then(|| ((s + k - j % k) % k, i - back))
            })
            .collect()
    }

    /// The chains of one meta-step, `[run][chain][task]`, with the recombination test
    /// data of each task that has one.
    #[allow(clippy::type_complexity)]
    fn draw_chains(
        &self,
        samplers: &mut [Box<dyn TaskSampler>],
    ) -> Result<(Vec<Vec<Vec<SampledTask>>>, Vec<Vec<Vec<Option<TaskData>>>>), MetaError> {
        let (n, k) = (self.cfg.tasks_per_step, self.groups.len());
        let mut chains = Vec::new();
        let mut recomb = Vec::new();
        for (r, s) in samplers.iter_mut().enumerate() {
            let mut rng = Self::step_rng(self.cfg.seed, r, self.step);
            let mut run_chains = Vec::new();
            let mut run_recomb = Vec::new();
            for _ in 0..self.cfg.chains {
                let mut chain: Vec<SampledTask> = Vec::with_capacity(n);
                for i in 0..n {
                    let t = match chain.last() {
                        None => s.first(&mut rng),
                        Some(prev) => s.next(prev, &self.groups[i % k], &mut rng),
                    };
                    chain.push(t);
                }
                let mut data = Vec::with_capacity(n);
                for i in 0..n {
                    let joined = match (self.cfg.recombination && i >= self.cfg.warmup && k > 1)
                        .then(|| Self::recombination_sources(i, k))
                        .flatten()
                    {
                        None => None,
                        Some(sources) => {
                            let mut f = chain[i].factors.clone();
                            for (ctx, task) in sources {
                                for &fi in &self.groups[ctx] {
                                    f[fi] = chain[task].factors[fi];
                                }
                            }
                            s.test_data(&f, &mut rng)
                        }
                    };
                    data.push(joined);
                }
                run_chains.push(chain);
                run_recomb.push(data);
            }
            chains.push(run_chains);
            recomb.push(run_recomb);
        }
        Ok((chains, recomb))
    }

    fn step_dmcm(&mut self, samplers: &mut [Box<dyn TaskSampler>]) -> Result<(Tensor, Option<Tensor>), MetaError> {
        let mut clock = Instant::now();
        let (n, b, k, c) = (self.cfg.tasks_per_step, self.cfg.warmup, self.groups.len(), self.cfg.chains);
        let (chains, recomb) = self.draw_chains(samplers)?;
        let at = |i: usize, test: bool| -> Vec<Vec<&TaskData>> {
            chains
                .iter()
                .map(|run| run.iter().map(|ch| if test { &ch[i].test } else { &ch[i].train }).collect())
                .collect()
        };
        let train: Vec<PackedTasks> = (0..n).map(|i| self.pack(&at(i, false))).collect::<Result<_, _>>()?;
        let test: Vec<PackedTasks> = (0..n).map(|i| self.pack(&at(i, true))).collect::<Result<_, _>>()?;
        // Tasks whose recombination data exist in every run and chain (the same
        // positions everywhere, since the schedule is shared).
        let recomb_at: Vec<usize> =
            (b..n).filter(|&i| recomb.iter().all(|run| run.iter().all(|ch| ch[i].is_some()))).collect();
        let recomb_data: Vec<PackedTasks> = recomb_at
            .iter()
            .map(|&i| {
                let rows: Vec<Vec<&TaskData>> =
                    recomb.iter().map(|run| run.iter().filter_map(|ch| ch[i].as_ref()).collect()).collect();
                self.pack(&rows)
            })
            .collect::<Result<_, _>>()?;
        self.timing.sampling_s += elapsed(&mut clock);
        let steps = self.cfg.inner_steps;
        self.timing.inner_steps += (n * steps) as u64;
        let zeros = zero_contexts(&self.spec, self.runs as i64, c as i64, (self.kind, self.device));

        // adapted[i][j]: context j after task i (task i adapted context i % K).
        let (adapted, basic) = match self.cfg.carry {
            Carry::Differentiable => {
                let mut ctx: Vec<Tensor> = zeros.iter().map(Tensor::shallow_clone).collect();
                let mut adapted = Vec::with_capacity(n);
                let mut losses = Vec::new();
                for i in 0..n {
                    let s = i % k;
                    ctx[s] = zeros[s].shallow_clone();
                    ctx = self.adapt_contexts(&train[i].x, &train[i].y, ctx, &self.only(s), steps);
                    if i >= b {
                        let out = forward(&self.weights, &test[i].x, &layer_contexts(&self.spec, &ctx)).out;
                        losses.push(task_mse(&out, &test[i].y));
                    }
                    adapted.push(ctx.iter().map(Tensor::shallow_clone).collect::<Vec<_>>());
                }
                let basic = Tensor::cat(&losses, 1).mean_dim([1i64].as_slice(), false, None);
                (adapted, basic)
            }
            Carry::Detached => {
                let adapted: Vec<Vec<Tensor>> = tch::no_grad(|| {
                    let mut ctx: Vec<Tensor> = zeros.iter().map(Tensor::shallow_clone).collect();
                    let mut adapted = Vec::with_capacity(n);
                    for (i, task) in train.iter().enumerate() {
                        let s = i % k;
                        ctx[s] = zeros[s].shallow_clone();
                        ctx = self.adapt_contexts(&task.x, &task.y, ctx, &self.only(s), steps);
                        adapted.push(ctx.iter().map(Tensor::shallow_clone).collect());
                    }
                    adapted
                });
                // Re-adapt tasks B..N side by side from their carried contexts, in one graph.
                let init: Vec<Tensor> = (0..k)
                    .map(|j| {
                        let parts: Vec<Tensor> = (b..n)
                            .map(|i| {
                                if i % k == j || i == 0 {
                                    zeros[j].shallow_clone()
                                } else {
                                    adapted[i - 1][j].shallow_clone()
                                }
                            })
                            .collect();
                        Tensor::cat(&parts, 1)
                    })
                    .collect();
                let masks: Vec<Adapt> = (0..k)
                    .map(|j| {
                        let m: Vec<f64> =
                            (b..n).flat_map(|i| std::iter::repeat_n(((i % k) == j) as u8 as f64, c)).collect();
                        Adapt::Masked(
                            Tensor::from_slice(&m)
                                .view([1, ((n - b) * c) as i64, 1])
                                .to_kind(self.kind)
                                .to_device(self.device),
                        )
                    })
                    .collect();
                let cat = |p: &[PackedTasks], y: bool| {
                    Tensor::cat(
                        &p[b..n]
                            .iter()
                            .map(|t| if y { t.y.shallow_clone() } else { t.x.shallow_clone() })
                            .collect::<Vec<_>>(),
                        1,
                    )
                };
                let ctx = self.adapt_contexts(&cat(&train, false), &cat(&train, true), init, &masks, steps);
                let out = forward(&self.weights, &cat(&test, false), &layer_contexts(&self.spec, &ctx)).out;
                let basic = task_mse(&out, &cat(&test, true)).mean_dim([1i64].as_slice(), false, None);
                // Task i's own adapted context, with its graph, replaces the no-graph one.
                let mut adapted = adapted;
                for i in b..n {
                    adapted[i][i % k] = ctx[i % k].narrow(1, ((i - b) * c) as i64, c as i64);
                }
                (adapted, basic)
            }
        };

        let recombination = (!recomb_at.is_empty()).then(|| {
            let mut losses = Vec::with_capacity(recomb_at.len());
            for (&i, data) in recomb_at.iter().zip(&recomb_data) {
                let s = i % k;
                let mut ctx: Vec<Tensor> = (0..k).map(|j| adapted[i][j].shallow_clone()).collect();
                for (j, from) in Self::recombination_sources(i, k).unwrap_or_default() {
                    let saved = &adapted[from][j];
                    ctx[j] = if self.cfg.carry == Carry::Detached { saved.detach() } else { saved.shallow_clone() };
                }
                ctx[s] = adapted[i][s].shallow_clone();
                let out = forward(&self.weights, &data.x, &layer_contexts(&self.spec, &ctx)).out;
                losses.push(task_mse(&out, &data.y));
            }
            Tensor::cat(&losses, 1).mean_dim([1i64].as_slice(), false, None)
        });
        self.timing.forward_s += elapsed(&mut clock);
        Ok((basic, recombination))
    }

    fn finish_step(&mut self, (basic, recomb): (Tensor, Option<Tensor>)) -> Result<StepLoss, MetaError> {
        let mut clock = Instant::now();
        let basic_v = values(&basic)?;
        let recomb_v = match &recomb {
            Some(r) => values(r)?,
            None => vec![0.0; self.runs],
        };
        for (run, (a, r)) in basic_v.iter().zip(&recomb_v).enumerate() {
            if !(a + r).is_finite() {
                return Err(MetaError::NonFinite { step: self.step, run, loss: a + r });
            }
        }
        let total = match recomb {
            Some(r) => basic + r * self.cfg.recombination_weight,
            None => basic,
        };
        total.sum(None).backward();
        self.timing.backward_s += elapsed(&mut clock);
        self.adam.step(&self.weights.all());
        self.timing.optimizer_s += elapsed(&mut clock);
        self.timing.steps += 1;
        self.step += 1;
        Ok(StepLoss { basic: basic_v, recombination: recomb_v })
    }

    /// Test-time adaptation in this order of the contexts (their names; empty: the
    /// configured order), e.g. a dominant factor's context first.
    pub fn set_eval_order(&mut self, names: &[String]) -> Result<(), MetaError> {
        if names.is_empty() {
            return Ok(());
        }
        let mut cfg = self.cfg.clone();
        cfg.eval_order = names.to_vec();
        cfg.test_order().map_err(MetaError::Config)?;
        self.cfg = cfg;
        Ok(())
    }

    /// The context names in the order test-time adaptation visits them.
    pub fn eval_order_names(&self) -> Result<Vec<String>, MetaError> {
        let order = self.cfg.test_order().map_err(MetaError::Config)?;
        Ok(order.into_iter().map(|j| self.cfg.contexts[j].name.clone()).collect())
    }

    /// Test-time adaptation on `[1 or R, M, n, d]` points: CAVIA and MAML/ANIL take
    /// `inner_steps` steps (times `eval_rounds`); DMCM adapts its contexts one after the
    /// other, `inner_steps` each, over `eval_rounds` rounds. No graph is kept. Fails on an
    /// `eval_order` that does not name the contexts (the config is public and may have
    /// changed since the learner was built).
    pub fn adapt(&self, train: &PackedTasks) -> Result<Adapted, MetaError> {
        self.adapt_rounds(train, self.cfg.eval_rounds, self.cfg.eval_reset, self.cfg.eval_keep_best)
    }

    /// `adapt` with its rounds given: `rounds` rounds over the contexts; with `reset`,
    /// each context restarts from zero at its turn (the others carried), as in a chain.
    pub fn adapt_rounds(
        &self,
        train: &PackedTasks,
        rounds: usize,
        reset: bool,
        keep_best: bool,
    ) -> Result<Adapted, MetaError> {
        let order = self.cfg.test_order().map_err(MetaError::Config)?;
        let train = &train.on(self.device);
        Ok(tch::no_grad(|| {
            let m = train.x.size()[1];
            let steps = self.cfg.inner_steps;
            match self.cfg.method {
                Method::Maml | Method::Anil => Adapted::Weights(self.adapt_weights(&train.x, &train.y, steps * rounds)),
                _ => {
                    let mut ctx = zero_contexts(&self.spec, self.runs as i64, m, (self.kind, self.device));
                    let mut best: Option<(Vec<Tensor>, Tensor)> = None;
                    let all: Vec<Adapt> = (0..ctx.len()).map(|_| Adapt::All).collect();
                    for _ in 0..rounds {
                        if self.cfg.eval_joint {
                            // Every context at once, continuing across rounds.
                            ctx = self.adapt_contexts(&train.x, &train.y, ctx, &all, steps);
                        } else {
                            for &j in &order {
                                if reset {
                                    ctx[j] = ctx[j].zeros_like();
                                }
                                ctx = self.adapt_contexts(&train.x, &train.y, ctx, &self.only(j), steps);
                            }
                        }
                        if keep_best {
                            best = Some(self.keep_better(best, &ctx, train));
                        }
                    }
                    Adapted::Contexts(best.map_or(ctx, |(b, _)| b))
                }
            }
        }))
    }

    /// The inner loop's own step at test time: context `j` reset and adapted on `train`
    /// for `inner_steps`, the other contexts kept at `carried` (a task that differs from
    /// the previous one only in context j's factors). No graph is kept.
    pub fn adapt_carried(&self, train: &PackedTasks, carried: &[Tensor], j: usize) -> Result<Vec<Tensor>, MetaError> {
        if carried.len() != self.spec.contexts.len() || j >= carried.len() {
            return Err(MetaError::Config(format!(
                "adapt context {j} of {} with {} carried",
                self.spec.contexts.len(),
                carried.len()
            )));
        }
        let train = &train.on(self.device);
        let mut ctx: Vec<Tensor> = carried.iter().map(|t| t.to_device(self.device)).collect();
        ctx[j] = ctx[j].zeros_like();
        Ok(tch::no_grad(|| self.adapt_contexts(&train.x, &train.y, ctx, &self.only(j), self.cfg.inner_steps)))
    }

    /// Per task, whichever of `best` and `ctx` fits the adaptation points better, with
    /// its loss `[R, M]`.
    fn keep_better(
        &self,
        best: Option<(Vec<Tensor>, Tensor)>,
        ctx: &[Tensor],
        train: &PackedTasks,
    ) -> (Vec<Tensor>, Tensor) {
        let loss = task_mse(&forward(&self.weights, &train.x, &layer_contexts(&self.spec, ctx)).out, &train.y);
        match best {
            None => (ctx.iter().map(Tensor::shallow_clone).collect(), loss),
            Some((b, bl)) => {
                let better = loss.lt_tensor(&bl).unsqueeze(-1);
                let kept = b.iter().zip(ctx).map(|(b, c)| c.where_self(&better, b)).collect();
                (kept, loss.minimum(&bl))
            }
        }
    }

    /// Predictions `[R, M, n, out]` at `x` after `adapted`.
    pub fn predict(&self, adapted: &Adapted, x: &Tensor) -> Tensor {
        let x = &x.to_device(self.device);
        tch::no_grad(|| match adapted {
            Adapted::Weights(w) => forward(w, x, &no_contexts(self.spec.layers())).out,
            Adapted::Contexts(ctx) => forward(&self.weights, x, &layer_contexts(&self.spec, ctx)).out,
        })
    }

    /// MSE of every task after adaptation on `train`, evaluated on `test`: `[run][task]`.
    pub fn evaluate(&self, train: &PackedTasks, test: &PackedTasks) -> Result<Vec<Vec<f64>>, MetaError> {
        let adapted = self.adapt(train)?;
        self.per_run(&task_mse(&self.predict(&adapted, &test.x), &test.y.to_device(self.device)))
    }

    /// MSE of every task with no adaptation at all, `[run][task]`: contexts at their
    /// initial values (zero), or for MAML / ANIL the meta-learned weights themselves. The
    /// floor any adaptation has to beat.
    pub fn unadapted(&self, target: &PackedTasks) -> Result<Vec<Vec<f64>>, MetaError> {
        match self.cfg.method {
            Method::Maml | Method::Anil => {
                let out = self.predict(&Adapted::Weights(self.weights.shallow_clone()), &target.x);
                self.per_run(&task_mse(&out, &target.y.to_device(self.device)))
            }
            _ => {
                let m = target.x.size()[1];
                self.loss_with_contexts(
                    zero_contexts(&self.spec, self.runs as i64, m, (self.kind, self.device)),
                    target,
                )
            }
        }
    }

    /// Zero-shot recombination: context j is adapted on `sources[j]` (tasks that share
    /// only context j's factors with the target), the contexts are joined, and the
    /// target's test points are predicted with no adaptation on the target.
    pub fn zero_shot(&self, sources: &[PackedTasks], target: &PackedTasks) -> Result<Vec<Vec<f64>>, MetaError> {
        let joined = self.zero_shot_contexts(sources)?;
        self.loss_with_contexts(joined, target)
    }

    /// Per task, the test loss of `target` under given joined contexts (one set per task).
    pub fn loss_with_contexts(&self, contexts: Vec<Tensor>, target: &PackedTasks) -> Result<Vec<Vec<f64>>, MetaError> {
        let out = self.predict(&Adapted::Contexts(contexts), &target.x);
        self.per_run(&task_mse(&out, &target.y.to_device(self.device)))
    }

    /// The joined contexts of zero-shot recombination: context j from adapting on
    /// `sources[j]`, one set per target task.
    pub fn zero_shot_contexts(&self, sources: &[PackedTasks]) -> Result<Vec<Tensor>, MetaError> {
        if sources.len() != self.spec.contexts.len() || self.cfg.method != Method::Dmcm {
            return Err(MetaError::Config(format!(
                "zero-shot recombination needs DMCM and one source set per context ({} given, {} contexts)",
                sources.len(),
                self.spec.contexts.len()
            )));
        }
        let joined: Vec<Tensor> = sources
            .iter()
            .enumerate()
            .map(|(j, src)| match self.adapt(src)? {
                Adapted::Contexts(ctx) => Ok(ctx[j].shallow_clone()),
                Adapted::Weights(_) => Err(MetaError::Config("DMCM adapts contexts".into())),
            })
            .collect::<Result<_, _>>()?;
        Ok(joined)
    }

    fn per_run(&self, mse: &Tensor) -> Result<Vec<Vec<f64>>, MetaError> {
        let m = mse.size()[1] as usize;
        let v = values(mse)?;
        Ok(v.chunks(m).map(<[f64]>::to_vec).collect())
    }
}
