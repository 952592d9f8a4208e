//! Training one learner (R runs side by side) with evaluation checkpoints along the way.

use anyhow::{Context, Result};
use dmcm_meta::eval::{summarize, EvalSet, Summary};
use dmcm_meta::{Learner, MetaConfig, MetaError, SineSampler, TaskSampler};
use indicatif::{ProgressBar, ProgressStyle};
use std::time::Instant;

/// One training run's samplers and name.
pub struct RunSpec {
    pub label: String,
    pub sampler: SineSampler,
}

/// Evaluation losses of each run at each evaluation step.
pub struct Curve {
    pub steps: Vec<u64>,
    /// `[run][evaluation]`
    pub evals: Vec<Vec<Summary>>,
    pub labels: Vec<String>,
    pub seconds: f64,
    pub learner: Learner,
    /// The meta-step whose loss was not finite, if training stopped there.
    pub diverged: Option<u64>,
}

pub fn progress(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template("{msg:>28} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}") {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_message(what.to_string());
    pb
}

/// Trains `steps` meta-steps, evaluating on `eval` at step 0 and every `eval_every`
/// steps (and at the end).
pub fn train(
    cfg: &MetaConfig,
    runs: Vec<RunSpec>,
    steps: u64,
    eval_every: u64,
    eval: &EvalSet,
    what: &str,
) -> Result<Curve> {
    train_observed(cfg, runs, steps, eval_every, eval, what, &mut |_| Ok(()))
}

/// `train`, also calling `observe` with the learner at every evaluation (for measures
/// beyond the evaluation loss, such as zero-shot recombination along training).
pub fn train_observed(
    cfg: &MetaConfig,
    runs: Vec<RunSpec>,
    steps: u64,
    eval_every: u64,
    eval: &EvalSet,
    what: &str,
    observe: &mut dyn FnMut(&mut Learner) -> Result<()>,
) -> Result<Curve> {
    let names = runs[0].sampler.factor_names();
    let labels = runs.iter().map(|r| r.label.clone()).collect();
    let mut samplers: Vec<Box<dyn TaskSampler>> =
        runs.into_iter().map(|r| Box::new(r.sampler) as Box<dyn TaskSampler>).collect();
    let mut learner = Learner::new(cfg.clone(), &names, (1, 1), samplers.len())?;
    let mut curve_steps = Vec::new();
    let mut evals: Vec<Vec<Summary>> = vec![Vec::new(); samplers.len()];
    let mut record = |l: &mut Learner, evals: &mut Vec<Vec<Summary>>| -> Result<()> {
        observe(l)?;
        let losses = l.evaluate(&eval.train, &eval.test)?;
        for (r, v) in losses.iter().enumerate() {
            evals[r].push(summarize(v));
        }
        curve_steps.push(l.step);
        Ok(())
    };
    record(&mut learner, &mut evals)?;
    let pb = progress(steps, what);
    let start = Instant::now();
    let mut diverged = None;
    for s in 1..=steps {
        match learner.meta_step(&mut samplers) {
            Ok(_) => {}
            // A diverging method is a result, not a crash: the rest of its curve is NaN.
            Err(e @ MetaError::NonFinite { .. }) => {
                tracing::warn!("{what}: {e}");
                diverged = Some(s);
                break;
            }
            Err(e) => return Err(e).with_context(|| format!("{what}: meta-step {s}")),
        }
        pb.inc(1);
        if s % eval_every.max(1) == 0 || s == steps {
            record(&mut learner, &mut evals)?;
        }
    }
    pb.finish_and_clear();
    if let Some(at) = diverged {
        let nan = Summary { mean: f64::NAN, ci95: f64::NAN, n: 0 };
        let mut s = at;
        while s <= steps {
            if s % eval_every.max(1) == 0 || s == steps {
                curve_steps.push(s);
                evals.iter_mut().for_each(|e| e.push(nan));
            }
            s += 1;
        }
    }
    Ok(Curve { steps: curve_steps, evals, labels, seconds: start.elapsed().as_secs_f64(), learner, diverged })
}
