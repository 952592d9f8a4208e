//! Contexts adapted online from a live stream of one robot's transitions (issue 15): the
//! paper adapts its contexts once, offline, on 700 samples of a task, so a robot that
//! picks up a payload mid-run keeps a stale context. `OnlineAdapter` keeps a sliding
//! window of the newest transitions and, every `every` samples, re-adapts the contexts it
//! is told to adapt online on that window alone (each from zero, the others carried at
//! their current values, S_adapt rounds: own-sample extraction on the window). The
//! others stay at the values it started from (the paper's real-world case: the robot
//! context adapted online on flat ground, the terrain context fixed).
//!
//! `ContextReader` is the reading side: the newest contexts with their time, and a bound
//! on their age past which the reader falls back to its fallback contexts and counts it,
//! so a stale context is never used silently.

use super::learner::{Learner, MetaError};
use super::mlp::task_mse;
use super::pool::Normalizer;
use super::sampler::TaskData;
use std::collections::VecDeque;
use std::time::Instant;
use tch::{Kind, Tensor};

/// How the online adaptation runs.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnlineSettings {
    /// Transitions in the window (the newest ones).
    pub window: usize,
    /// New transitions between two adaptations.
    pub every: usize,
    /// Sequential rounds over the online contexts per adaptation (the paper's S_adapt;
    /// with one online context a single round is the same).
    pub rounds: usize,
    /// The contexts adapted online, by name; the others keep their starting values.
    pub adapt: Vec<String>,
}

/// One adaptation's outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct ContextUpdate {
    /// The stream's sample count when it was made (the window ends there).
    pub sample: u64,
    /// Every context, the model's order.
    pub contexts: Vec<Vec<f32>>,
    /// MSE on the window with the contexts before and after the adaptation.
    pub loss_before: f64,
    pub loss_after: f64,
    /// Wall time of the adaptation (s).
    pub seconds: f64,
}

pub struct OnlineAdapter {
    learner: Learner,
    settings: OnlineSettings,
    norm: Option<Normalizer>,
    online: Vec<usize>,
    window: VecDeque<(Vec<f32>, Vec<f32>)>,
    contexts: Vec<Vec<f32>>,
    samples: u64,
    since: usize,
}

/// Contexts laid end to end (the model's order) split into one vector per width.
pub fn split_contexts(flat: &[f32], dims: &[usize]) -> Vec<Vec<f32>> {
    let mut at = 0;
    dims.iter()
        .map(|&d| {
            at += d;
            flat[at - d..at].to_vec()
        })
        .collect()
}

/// The nearest-rank quantile `p` (0 to 1) of `values` (the online loop's timings); none
/// of no values.
pub fn quantile(values: &[f64], p: f64) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[((v.len() - 1) as f64 * p).round() as usize])
}

/// The positions in `learner`'s contexts of those named in `adapt`; an unknown name, or
/// none, is refused naming the model's contexts.
pub fn context_indices(learner: &Learner, adapt: &[String]) -> Result<Vec<usize>, MetaError> {
    let names: Vec<&str> = learner.cfg.contexts.iter().map(|c| c.name.as_str()).collect();
    let bad = |why: String| MetaError::Config(format!("online contexts: {why}"));
    let online = adapt
        .iter()
        .map(|name| {
            names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| bad(format!("no context {name:?} to adapt; the model's are {names:?}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    if online.is_empty() {
        return Err(bad(format!("`adapt` names no context; the model's are {names:?}")));
    }
    Ok(online)
}

impl OnlineAdapter {
    /// An adapter on a CAVIA or DMCM model, starting from `start` (every context, the
    /// model's order: e.g. the offline contexts of the robot at the episode's start).
    /// `norm` maps the stream's physical units to the model's (default: the model's own).
    pub fn new(
        learner: Learner,
        settings: OnlineSettings,
        start: Vec<Vec<f32>>,
        norm: Option<Normalizer>,
    ) -> Result<OnlineAdapter, MetaError> {
        let bad = |why: String| Err(MetaError::Config(format!("online contexts: {why}")));
        let spec = &learner.spec.contexts;
        if spec.is_empty() {
            return bad("the model has no contexts to adapt (MAML or ANIL)".into());
        }
        if settings.window == 0 || settings.every == 0 || settings.rounds == 0 {
            return bad(format!(
                "window, every and rounds must be at least 1 (window {}, every {}, rounds {})",
                settings.window, settings.every, settings.rounds
            ));
        }
        let online = context_indices(&learner, &settings.adapt)?;
        let dims: Vec<usize> = spec.iter().map(|c| c.dim).collect();
        let given: Vec<usize> = start.iter().map(Vec::len).collect();
        if given != dims {
            return bad(format!("starting contexts of widths {given:?} for a model of {dims:?}"));
        }
        let norm = norm.or_else(|| learner.normalizer.clone());
        Ok(OnlineAdapter {
            learner,
            settings,
            norm,
            online,
            window: VecDeque::new(),
            contexts: start,
            samples: 0,
            since: 0,
        })
    }

    /// The model back (to adapt another stream with it).
    pub fn into_learner(self) -> Learner {
        self.learner
    }

    /// The contexts now, the model's order.
    pub fn contexts(&self) -> &[Vec<f32>] {
        &self.contexts
    }

    /// Takes one transition (input row and target row, physical units); adapts when the
    /// window is full and `every` transitions came since the last adaptation.
    pub fn push(&mut self, input: &[f32], target: &[f32]) -> Result<Option<ContextUpdate>, MetaError> {
        let (din, dout) = self.learner.dims();
        if input.len() != din || target.len() != dout {
            return Err(MetaError::Tasks(format!(
                "a transition of {} inputs and {} targets for a model of {din} and {dout}",
                input.len(),
                target.len()
            )));
        }
        self.window.push_back((input.to_vec(), target.to_vec()));
        if self.window.len() > self.settings.window {
            self.window.pop_front();
        }
        self.samples += 1;
        self.since += 1;
        if self.window.len() < self.settings.window || self.since < self.settings.every {
            return Ok(None);
        }
        self.since = 0;
        self.adapt().map(Some)
    }

    fn adapt(&mut self) -> Result<ContextUpdate, MetaError> {
        let started = Instant::now();
        let data = self.window_data();
        let packed = self.learner.pack(&[vec![&data]])?;
        let l = &self.learner;
        let to_tensor =
            |c: &Vec<f32>| Tensor::from_slice(c).view([1, 1, c.len() as i64]).to_kind(l.kind).to_device(l.device);
        let mut ctx: Vec<Tensor> = self.contexts.iter().map(to_tensor).collect();
        let loss = |ctx: &[Tensor]| -> Result<f64, MetaError> {
            let adapted = super::Adapted::Contexts(ctx.iter().map(Tensor::shallow_clone).collect());
            Ok(task_mse(&l.predict(&adapted, &packed.x), &packed.y)
                .to_kind(Kind::Double)
                .mean(Kind::Double)
                .try_into()?)
        };
        let loss_before = loss(&ctx)?;
        // A round resets each online context and adapts it with the others carried: with
        // one online context every round after the first repeats it exactly.
        let rounds = if self.online.len() == 1 { 1 } else { self.settings.rounds };
        for _ in 0..rounds {
            for &j in &self.online {
                ctx = l.adapt_carried(&packed, &ctx, j)?;
            }
        }
        let loss_after = loss(&ctx)?;
        self.contexts = ctx
            .iter()
            .map(|t| Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1)))
            .collect::<Result<_, _>>()?;
        Ok(ContextUpdate {
            sample: self.samples,
            contexts: self.contexts.clone(),
            loss_before,
            loss_after,
            seconds: started.elapsed().as_secs_f64(),
        })
    }

    /// The window as one task's points, normalised as the model's data.
    fn window_data(&self) -> TaskData {
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for (i, t) in &self.window {
            x.extend_from_slice(i);
            y.extend_from_slice(t);
        }
        if let Some(n) = &self.norm {
            standardize(&mut x, &n.input_mean, &n.input_std);
            standardize(&mut y, &n.target_mean, &n.target_std);
        }
        TaskData { x, y, n: self.window.len() }
    }
}

fn standardize(rows: &mut [f32], mean: &[f32], std: &[f32]) {
    for row in rows.chunks_exact_mut(mean.len()) {
        for ((v, m), s) in row.iter_mut().zip(mean).zip(std) {
            *v = (*v - m) / s;
        }
    }
}

/// The reading side of a latest-value context stream: the newest contexts and their time;
/// older than `max_age` they are not used: `read` returns the fallback and counts it.
pub struct ContextReader {
    max_age: f64,
    fallback: Vec<f32>,
    latest: Option<(f64, Vec<f32>)>,
    /// Reads answered with the fallback because the newest contexts were too old.
    pub stale_reads: u64,
    /// Reads answered with the fallback because none had come yet.
    pub empty_reads: u64,
    pub fresh_reads: u64,
}

impl ContextReader {
    /// `fallback`: what a read gets when the newest contexts are older than `max_age` (s),
    /// e.g. the contexts fixed at the episode's start.
    pub fn new(max_age: f64, fallback: Vec<f32>) -> ContextReader {
        ContextReader { max_age, fallback, latest: None, stale_reads: 0, empty_reads: 0, fresh_reads: 0 }
    }

    /// New contexts, made at time `at` (s, the stream's clock). An older one than the
    /// newest held is ignored (the stream is latest-value).
    pub fn update(&mut self, at: f64, contexts: Vec<f32>) {
        if self.latest.as_ref().is_none_or(|(t, _)| at >= *t) {
            self.latest = Some((at, contexts));
        }
    }

    /// How old the newest contexts are at `now` (none yet: `None`).
    pub fn age(&self, now: f64) -> Option<f64> {
        self.latest.as_ref().map(|(at, _)| now - at)
    }

    /// The contexts to act with at time `now`.
    pub fn read(&mut self, now: f64) -> &[f32] {
        match &self.latest {
            Some((at, c)) if now - at <= self.max_age => {
                self.fresh_reads += 1;
                c
            }
            Some(_) => {
                self.stale_reads += 1;
                &self.fallback
            }
            None => {
                self.empty_reads += 1;
                &self.fallback
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contexts_split_by_width_and_quantiles_pick_the_nearest_rank() {
        assert_eq!(split_contexts(&[1.0, 2.0, 3.0], &[2, 1]), vec![vec![1.0, 2.0], vec![3.0]]);
        let v = [5.0, 1.0, 3.0, 2.0, 4.0];
        assert_eq!((quantile(&v, 0.0), quantile(&v, 0.5), quantile(&v, 1.0)), (Some(1.0), Some(3.0), Some(5.0)));
        assert_eq!(quantile(&[], 0.5), None);
    }

    #[test]
    fn a_reader_uses_fresh_contexts_and_falls_back_on_stale_ones_counting_them() {
        let mut r = ContextReader::new(0.5, vec![0.0, 0.0]);
        assert_eq!(r.read(0.0), &[0.0, 0.0], "nothing came yet: the fallback");
        r.update(1.0, vec![1.0, 2.0]);
        assert_eq!(r.read(1.2), &[1.0, 2.0]);
        assert_eq!(r.read(1.5), &[1.0, 2.0], "exactly at the bound is still fresh");
        assert_eq!(r.read(1.6), &[0.0, 0.0], "0.6 s old: stale");
        // A late older update does not replace the newer one.
        r.update(2.0, vec![3.0, 3.0]);
        r.update(1.9, vec![9.0, 9.0]);
        assert_eq!(r.read(2.1), &[3.0, 3.0]);
        assert_eq!((r.fresh_reads, r.stale_reads, r.empty_reads), (3, 1, 1));
        assert_eq!(r.age(2.5), Some(0.5));
    }
}
