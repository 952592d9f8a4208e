//! One training run of a meta-learner, as the meta-learner actor drives it: the
//! `Learner`, the sampler it trains from (generative sine tasks, or a pool of collected
//! tasks that may be swapped for a larger one), and what its final evaluation reads.

use crate::eval::{eval_set, summarize, EVAL_SEED};
use crate::pool_eval::POOL_EVAL_SEED;
use crate::source::{sine_sampler, SourceConfig};
use crate::{evaluate_pool, Learner, MetaConfig, MetaError, SampledTask, SineConfig, StepLoss, TaskData};
use crate::{TaskPool, TaskSampler, Timing};
use dmcm_schema::ModelCheckpoint;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// What the final evaluation reads.
pub enum EvalSource {
    /// The paper's fixed sine set.
    Sine(SineConfig),
    /// Targets drawn from a pool (the training pool, or a separate collection).
    Pool(TaskPool),
}

/// The final evaluation: mean and 95 % interval of the MSE of self-adapted contexts, and
/// on a pool of collected tasks also of recombined and of random contexts.
#[derive(Clone, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(default)]
pub struct FinalEval {
    pub eval_mse: Option<f64>,
    pub eval_ci95: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_recombined_mse: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_recombined_ci95: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_random_context_mse: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_random_context_ci95: Option<f64>,
    /// Recombined minus random, paired on the same targets.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_gap: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_gap_ci95: Option<f64>,
}

pub struct Training {
    pub learner: Learner,
    samplers: Vec<Box<dyn TaskSampler>>,
    names: Vec<String>,
    pub eval: EvalSource,
    /// Set by `train` for the one step a test's fault plan poisons.
    poison: Arc<AtomicBool>,
}

impl Training {
    /// A run from `source`'s settings, fresh or resumed from `from`, on `device`. A
    /// source of collected tasks trains from `pool` (required then) and evaluates on it
    /// unless told otherwise.
    pub fn new(
        cfg: &MetaConfig,
        source: &SourceConfig,
        from: Option<&ModelCheckpoint>,
        pool: Option<TaskPool>,
        device: tch::Device,
    ) -> Result<Training, MetaError> {
        let resumed = from.map(Learner::from_checkpoint).transpose()?;
        let (sampler, eval): (Box<dyn TaskSampler>, EvalSource) = match source {
            SourceConfig::Sine(src) => (sine_sampler(src)?, EvalSource::Sine(src.sine())),
            SourceConfig::Inputs(_) => {
                let pool = pool.ok_or_else(|| MetaError::Config("no tasks have arrived yet".into()))?;
                (Box::new(pool.clone()), EvalSource::Pool(pool))
            }
        };
        let names = sampler.factor_names();
        let mut learner = match resumed {
            Some((l, trained_on)) => {
                l.check_fits(&trained_on, &names, sampler.dims())?;
                l
            }
            None => Learner::new(cfg.clone(), &names, sampler.dims(), 1)?,
        };
        if let EvalSource::Pool(pool) = &eval {
            learner.normalizer = Some(pool.norm.clone());
        }
        learner.to_device(device);
        let poison = Arc::new(AtomicBool::new(false));
        let samplers: Vec<Box<dyn TaskSampler>> = vec![Box::new(Poisoned { inner: sampler, armed: poison.clone() })];
        Ok(Training { learner, samplers, names, eval, poison })
    }

    /// Trains from `pool` from now on (it grew); evaluates on it too unless `keep_eval`.
    pub fn swap_pool(&mut self, pool: TaskPool, keep_eval: bool) {
        if !keep_eval {
            self.eval = EvalSource::Pool(pool.clone());
        }
        self.samplers[0] = Box::new(Poisoned { inner: Box::new(pool), armed: self.poison.clone() });
    }

    pub fn step(&self) -> u64 {
        self.learner.step
    }

    pub fn timing(&self) -> &Timing {
        &self.learner.timing
    }

    /// Up to `steps` meta-steps; the last one's loss. `poison_at`: a test's fault plan
    /// puts NaN into the targets of that meta-step. An error carries the step it hit.
    pub fn train(&mut self, steps: u64, poison_at: Option<u64>) -> Result<Option<StepLoss>, (MetaError, u64)> {
        let mut last = None;
        for _ in 0..steps {
            let at = self.learner.step;
            self.poison.store(poison_at == Some(at), Ordering::Relaxed);
            last = Some(self.learner.meta_step(&mut self.samplers).map_err(|e| (e, at))?);
        }
        Ok(last)
    }

    pub fn checkpoint(&self) -> Result<ModelCheckpoint, MetaError> {
        self.learner.checkpoint(&self.names)
    }

    /// The final evaluation on `tasks` targets (0 skips it).
    pub fn final_eval(&mut self, tasks: usize) -> Result<FinalEval, MetaError> {
        if tasks == 0 {
            return Ok(FinalEval::default());
        }
        match &mut self.eval {
            EvalSource::Sine(sine) => {
                let set = eval_set(sine.family, sine.shots, tasks, EVAL_SEED, None)?;
                let s = summarize(&self.learner.evaluate(&set.train, &set.test)?[0]);
                Ok(FinalEval { eval_mse: Some(s.mean), eval_ci95: Some(s.ci95), ..FinalEval::default() })
            }
            EvalSource::Pool(pool) => {
                let e = evaluate_pool(&self.learner, pool, tasks, POOL_EVAL_SEED)?;
                Ok(FinalEval {
                    eval_mse: Some(e.self_adapted.mean),
                    eval_ci95: Some(e.self_adapted.ci95),
                    eval_recombined_mse: e.recombined.map(|s| s.mean),
                    eval_recombined_ci95: e.recombined.map(|s| s.ci95),
                    eval_random_context_mse: e.random_context.map(|s| s.mean),
                    eval_random_context_ci95: e.random_context.map(|s| s.ci95),
                    eval_gap: e.gap.map(|s| s.mean),
                    eval_gap_ci95: e.gap.map(|s| s.ci95),
                })
            }
        }
    }
}

/// Passes a sampler's tasks through, with NaN targets while armed (the fault plan's
/// non-finite-loss path; never armed outside tests).
struct Poisoned {
    inner: Box<dyn TaskSampler>,
    armed: Arc<AtomicBool>,
}

impl Poisoned {
    fn poison(&self, mut t: SampledTask) -> SampledTask {
        if self.armed.load(Ordering::Relaxed) {
            t.test.y.iter_mut().for_each(|v| *v = f32::NAN);
        }
        t
    }
}

impl TaskSampler for Poisoned {
    fn factor_names(&self) -> Vec<String> {
        self.inner.factor_names()
    }
    fn dims(&self) -> (usize, usize) {
        self.inner.dims()
    }
    fn first(&mut self, rng: &mut ChaCha8Rng) -> SampledTask {
        let t = self.inner.first(rng);
        self.poison(t)
    }
    fn next(&mut self, prev: &SampledTask, changed: &[usize], rng: &mut ChaCha8Rng) -> SampledTask {
        let t = self.inner.next(prev, changed, rng);
        self.poison(t)
    }
    fn test_data(&mut self, factors: &[crate::sampler::FactorValue], rng: &mut ChaCha8Rng) -> Option<TaskData> {
        self.inner.test_data(factors, rng)
    }
}
