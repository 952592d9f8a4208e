//! Training one learner (R runs side by side) with evaluation checkpoints along the way.

use anyhow::{Context, Result};
use dmcm_meta::eval::{summarize, EvalSet, Summary};
use dmcm_meta::{Learner, MetaConfig, MetaError, SineSampler, TaskSampler};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::Path;
use std::time::Instant;

use crate::resume;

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
/// steps (and at the end). With `state`, the training is kept in that file as it goes and
/// continues from it (`resume`).
pub fn train(
    cfg: &MetaConfig,
    runs: Vec<RunSpec>,
    steps: u64,
    eval_every: u64,
    eval: &EvalSet,
    what: &str,
    state: Option<&Path>,
) -> Result<Curve> {
    train_observed(cfg, runs, steps, eval_every, eval, what, state, &mut |_| Ok(()))
}

/// `train`, also calling `observe` with the learner at every evaluation (for measures
/// beyond the evaluation loss, such as zero-shot recombination along training).
#[allow(clippy::too_many_arguments)] // train's arguments and the observer
pub fn train_observed(
    cfg: &MetaConfig,
    runs: Vec<RunSpec>,
    steps: u64,
    eval_every: u64,
    eval: &EvalSet,
    what: &str,
    state: Option<&Path>,
    observe: &mut dyn FnMut(&mut Learner) -> Result<()>,
) -> Result<Curve> {
    let names = runs[0].sampler.factor_names();
    let labels: Vec<String> = runs.iter().map(|r| r.label.clone()).collect();
    let mut samplers: Vec<Box<dyn TaskSampler>> =
        runs.into_iter().map(|r| Box::new(r.sampler) as Box<dyn TaskSampler>).collect();
    let every = eval_every.max(1);
    let asked = resume::Asked { cfg, what, labels: &labels, factor_names: &names, steps, eval_every: every, eval };
    let saved = match state {
        Some(p) => resume::load(p, &asked)?,
        None => None,
    };
    let resumed = saved.is_some();
    let (mut learner, mut curve_steps, mut evals, before, mut diverged) = match saved {
        Some((l, st)) => {
            tracing::info!("{what}: resuming at meta-step {} of {steps}", l.step);
            (l, st.curve_steps, st.evals, st.seconds, st.diverged)
        }
        None => {
            (Learner::new(cfg.clone(), &names, (1, 1), samplers.len())?, vec![], vec![vec![]; labels.len()], 0.0, None)
        }
    };
    let mut record = |l: &mut Learner, curve_steps: &mut Vec<u64>, evals: &mut Vec<Vec<Summary>>| -> Result<()> {
        observe(l)?;
        let losses = l.evaluate(&eval.train, &eval.test)?;
        for (r, v) in losses.iter().enumerate() {
            evals[r].push(summarize(v));
        }
        curve_steps.push(l.step);
        Ok(())
    };
    let start = Instant::now();
    let keep = |l: &Learner, curve_steps: &[u64], evals: &[Vec<Summary>], diverged: Option<u64>| -> Result<()> {
        let Some(p) = state else { return Ok(()) };
        let st = resume::TrainingState {
            what: what.into(),
            labels: labels.clone(),
            steps,
            eval_every: every,
            eval_factors: eval.factors.clone(),
            curve_steps: curve_steps.to_vec(),
            evals: evals.to_vec(),
            seconds: before + start.elapsed().as_secs_f64(),
            diverged,
            checkpoint: l.checkpoint(&names)?,
        };
        resume::save(p, &st)
    };
    if !resumed {
        record(&mut learner, &mut curve_steps, &mut evals)?;
        keep(&learner, &curve_steps, &evals, None)?;
    }
    // Between evaluations the state is also kept four times, so that a stop loses little.
    let save_every = (every / 4).max(1);
    let pb = progress(steps, what);
    pb.set_position(learner.step.min(steps));
    if diverged.is_none() {
        for s in learner.step + 1..=steps {
            match learner.meta_step(&mut samplers) {
                Ok(_) => {}
                // A diverging method is a result, not a crash: the rest of its curve is NaN.
                Err(e @ MetaError::NonFinite { .. }) => {
                    tracing::warn!("{what}: {e}");
                    diverged = Some(s);
                    keep(&learner, &curve_steps, &evals, diverged)?;
                    break;
                }
                Err(e) => return Err(e).with_context(|| format!("{what}: meta-step {s}")),
            }
            pb.inc(1);
            if s % every == 0 || s == steps {
                record(&mut learner, &mut curve_steps, &mut evals)?;
                // A line per evaluation: long runs in the background show where they are.
                let mean = evals.iter().filter_map(|e| e.last()).map(|v| v.mean).sum::<f64>() / evals.len() as f64;
                pb.suspend(|| {
                    tracing::info!("{what}: meta-step {s} of {steps}, evaluation MSE {mean:.4} (mean of runs)")
                });
            }
            if s % save_every == 0 || s == steps {
                keep(&learner, &curve_steps, &evals, None)?;
            }
        }
    }
    pb.finish_and_clear();
    if let Some(at) = diverged {
        let nan = Summary { mean: f64::NAN, ci95: f64::NAN, n: 0 };
        let mut s = at;
        while s <= steps {
            if s % every == 0 || s == steps {
                curve_steps.push(s);
                evals.iter_mut().for_each(|e| e.push(nan));
            }
            s += 1;
        }
    }
    let seconds = before + start.elapsed().as_secs_f64();
    Ok(Curve { steps: curve_steps, evals, labels, seconds, learner, diverged })
}

#[cfg(test)]
mod tests {
    use super::*;
    use dmcm_meta::eval::eval_set;
    use dmcm_meta::{presets, Method, SineConfig, SineFamily};

    fn runs() -> Vec<RunSpec> {
        (0..2)
            .map(|r| RunSpec {
                label: format!("run {r}"),
                sampler: SineSampler::new(SineConfig::new(SineFamily::TwoFactor, 10), None),
            })
            .collect()
    }

    fn means(c: &Curve) -> Vec<Vec<f64>> {
        c.evals.iter().map(|e| e.iter().map(|s| s.mean).collect()).collect()
    }

    #[test]
    fn a_stopped_training_resumes_to_the_curve_and_weights_of_one_never_stopped() {
        let cfg = presets::sine(Method::Dmcm);
        let eval = eval_set(SineFamily::TwoFactor, 10, 20, 7, None).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("resume/dmcm.state");
        let straight = train(&cfg, runs(), 6, 2, &eval, "dmcm", None).unwrap();
        assert_eq!(straight.steps, vec![0, 2, 4, 6]);

        // Stopped at the evaluation of meta-step 4, as a session's end would stop it.
        let mut evaluations = 0;
        let mut stop_at_third = |_: &mut Learner| -> Result<()> {
            evaluations += 1;
            anyhow::ensure!(evaluations < 3, "stopped");
            Ok(())
        };
        let stopped = train_observed(&cfg, runs(), 6, 2, &eval, "dmcm", Some(&path), &mut stop_at_third);
        assert!(stopped.is_err());
        assert!(path.exists());

        let resumed = train(&cfg, runs(), 6, 2, &eval, "dmcm", Some(&path)).unwrap();
        assert_eq!(resumed.steps, straight.steps);
        assert_eq!(means(&resumed), means(&straight));
        assert_eq!(resumed.learner.step, 6);
        for ((name, a), (_, b)) in resumed.learner.weights.named().into_iter().zip(straight.learner.weights.named()) {
            assert!(a.equal(b), "{name} differs after resuming");
        }

        // A finished training is not run again: its curve comes back from the state.
        let again = train(&cfg, runs(), 6, 2, &eval, "dmcm", Some(&path)).unwrap();
        assert_eq!(means(&again), means(&straight));

        // Another training's state is refused, naming what differs, and stays as it was.
        let before = std::fs::read(&path).unwrap();
        let longer = train(&cfg, runs(), 8, 2, &eval, "dmcm", Some(&path)).err().unwrap().to_string();
        assert!(longer.contains("another training (the number of meta-steps"), "{longer}");
        let other = presets::sine(Method::Cavia);
        let e = train(&other, runs(), 6, 2, &eval, "dmcm", Some(&path)).err().unwrap().to_string();
        assert!(e.contains("the model's settings differs"), "{e}");
        let renamed = train(&cfg, runs(), 6, 2, &eval, "cavia", Some(&path)).err().unwrap().to_string();
        assert!(renamed.contains("its name differs"), "{renamed}");
        assert_eq!(std::fs::read(&path).unwrap(), before);
    }

    #[test]
    fn state_files_are_named_by_the_training() {
        let dir = Path::new("out");
        assert_eq!(resume::state_path(dir, "3[A][Y][P] OOD"), dir.join("3_a_y_p_ood.state"));
        assert_eq!(resume::state_path(dir, "DMCM 10-shot 40%"), dir.join("dmcm_10_shot_40.state"));
        assert_ne!(resume::state_path(dir, "1[A,P,Y] full"), resume::state_path(dir, "1[A,P,Y] OOD"));
    }
}
