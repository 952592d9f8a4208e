//! `dmcm go1 eval`: a trained dynamics model (a meta-learner checkpoint) read on a
//! collected dataset: the three pool readings (self-adapted, zero-shot recombined,
//! random contexts) and how disentangled the extracted contexts are.

use anyhow::{Context, Result};
use dmcm_actors::meta::extract::{between_group_share, extract_contexts, Extraction, Rounds, OWN_SAMPLE_ROUNDS};
use dmcm_actors::meta::pool_eval::POOL_EVAL_SEED;
use dmcm_actors::meta::{evaluate_pool_per_context, Learner, Method, PoolEval, TaskPool, TaskSampler};
use dmcm_common::bus::read_tasks;
use dmcm_common::schema::{ModelCheckpoint, Task};
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Serialize)]
pub struct Go1Eval {
    pub model: String,
    pub step: u64,
    pub dataset: String,
    pub tasks_in_dataset: usize,
    pub readings: PoolEval,
    pub contexts: Vec<String>,
    /// The order test-time adaptation visits the contexts in (own samples and readings).
    pub eval_order: Vec<String>,
    pub factors: Vec<String>,
    /// Whether the loss readings' adaptation resets each context at its turn (the
    /// learner's `eval_reset`; the paper-setting models carry them from round to round).
    pub readings_reset: bool,
    /// `[context][factor]`: share of the context's variance between equal factor values,
    /// contexts adapted on each task's own points, each reset at its turn.
    pub between_group_share: Vec<Vec<f64>>,
    /// The same with the readings' own adaptation (contexts carried from round to round):
    /// the contexts the readings recombine. Empty where that is the reset one.
    pub between_group_share_readings: Vec<Vec<f64>>,
    /// The same with DMCM contexts extracted along chains of other tasks (a full grid);
    /// empty when not asked for (`--no-chains`).
    pub between_group_share_chain: Vec<Vec<f64>>,
}

/// A checkpoint's model adapting its contexts in `order` at test time (names; empty: the
/// checkpoint's order), with the factor names it was trained on.
pub fn load_model(checkpoint: &Path, order: &[String]) -> Result<(ModelCheckpoint, Learner, Vec<String>)> {
    let ck = ModelCheckpoint::read(checkpoint)?;
    let (mut learner, trained_on) =
        Learner::from_checkpoint(&ck).with_context(|| format!("{}", checkpoint.display()))?;
    learner.set_eval_order(order).with_context(|| format!("the eval order for {}", checkpoint.display()))?;
    Ok((ck, learner, trained_on))
}

/// `load_model`, and a pool of `dataset`'s tasks under the model's normalisation, checked
/// to fit each other.
pub fn model_on(
    checkpoint: &Path,
    tasks: Vec<Task>,
    points: usize,
    dataset: &Path,
    order: &[String],
) -> Result<(ModelCheckpoint, Learner, TaskPool)> {
    let (ck, learner, trained_on) = load_model(checkpoint, order)?;
    let pool =
        TaskPool::new(tasks, points, learner.normalizer.clone()).with_context(|| format!("{}", dataset.display()))?;
    learner
        .check_fits(&trained_on, &pool.factor_names(), pool.dims())
        .with_context(|| format!("{} on {}", checkpoint.display(), dataset.display()))?;
    Ok((ck, learner, pool))
}

/// Which context shares an evaluation reads after the pool readings. At 700 points on a
/// 352-task grid the own-sample shares alone cost about as much as 150 target readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shares {
    /// The readings only (`--no-shares`): both share tables are left empty.
    None,
    /// Contexts adapted on each task's own points (`--no-chains`).
    OwnSamples,
    /// Own samples, and contexts extracted along chains of other tasks.
    OwnAndChains,
}

impl Shares {
    /// The command line's two flags; `--no-shares` implies `--no-chains`.
    pub fn from_flags(no_shares: bool, no_chains: bool) -> Self {
        match (no_shares, no_chains) {
            (true, _) => Shares::None,
            (false, true) => Shares::OwnSamples,
            (false, false) => Shares::OwnAndChains,
        }
    }
}

/// `order`: the contexts' test-time order by name, empty for the checkpoint's. `shares`
/// picks which share tables are read; the others are left empty. `progress` is told what
/// is read as each part starts.
#[allow(clippy::too_many_arguments)]
pub fn eval(
    checkpoint: &Path,
    dataset: &Path,
    points: usize,
    tasks: usize,
    sets: usize,
    order: &[String],
    shares: Shares,
    progress: &mut dyn FnMut(&str),
) -> Result<Go1Eval> {
    progress("reading the dataset");
    let collected: Vec<Task> = read_tasks(dataset)?.into_iter().map(|(_, t)| t).collect();
    let n = collected.len();
    let (ck, learner, mut pool) = model_on(checkpoint, collected, points, dataset, order)?;
    progress(&format!("self-adapted, recombined and random contexts on {tasks} targets"));
    let readings = evaluate_pool_per_context(&learner, &mut pool, tasks, POOL_EVAL_SEED)?;
    let k = learner.cfg.contexts.len();
    // The paper's S_adapt rounds on the task's own points, each context reset at its turn
    // (and, beside it, carried from round to round as the readings adapt).
    let at = |reset| Rounds {
        rounds: learner.cfg.eval_rounds.max(OWN_SAMPLE_ROUNDS),
        reset,
        chain: learner.cfg.warmup.max(k),
    };
    let mut share = |how: Extraction, reset: bool| -> Result<Vec<Vec<f64>>> {
        if !matches!(learner.cfg.method, Method::Dmcm | Method::Cavia) {
            return Ok(Vec::new());
        }
        let turn = if reset { "each reset at its turn" } else { "carried from round to round" };
        progress(&format!("contexts of every task ({how:?}, {turn}) for their shares"));
        let extracted = extract_contexts(&learner, &pool, sets, how, at(reset), POOL_EVAL_SEED)?;
        Ok(between_group_share(&extracted, k, pool.factor_names().len()))
    };
    let readings_reset = learner.cfg.eval_reset;
    let own = if shares == Shares::None { Vec::new() } else { share(Extraction::OwnSamples, true)? };
    let own_readings =
        if shares == Shares::None || readings_reset { Vec::new() } else { share(Extraction::OwnSamples, false)? };
    let along = if shares == Shares::OwnAndChains { share(Extraction::Chain, true)? } else { Vec::new() };
    Ok(Go1Eval {
        model: ck.model.clone(),
        step: ck.step,
        dataset: dataset.display().to_string(),
        tasks_in_dataset: n,
        readings,
        contexts: learner.cfg.contexts.iter().map(|c| c.name.clone()).collect(),
        eval_order: learner.eval_order_names()?,
        factors: pool.factor_names(),
        readings_reset,
        between_group_share: own,
        between_group_share_readings: own_readings,
        between_group_share_chain: along,
    })
}

pub fn text(e: &Go1Eval) -> String {
    let row = |name: &str, s: Option<&dmcm_actors::meta::eval::Summary>| match s {
        Some(s) => format!("  {name:<34} {:.4} ± {:.4} ({} targets)\n", s.mean, s.ci95, s.n),
        None => String::new(),
    };
    let mut out = format!(
        "{} at step {} on {} ({} tasks; contexts adapted in the order {}), MSE in normalised units:\n",
        e.model,
        e.step,
        e.dataset,
        e.tasks_in_dataset,
        e.eval_order.join(", ")
    );
    out += &row("no adaptation (contexts at zero)", Some(&e.readings.no_adaptation));
    out += &row("self-adapted", Some(&e.readings.self_adapted));
    out += &row("zero-shot recombined", e.readings.recombined.as_ref());
    out += &row("contexts of other factor values", e.readings.random_context.as_ref());
    out += &row("recombined - other values (paired)", e.readings.gap.as_ref());
    out += &row("self-adapted - none (paired)", Some(&e.readings.self_minus_none));
    out += &row("recombined - none (paired)", e.readings.recombined_minus_none.as_ref());
    out += &row("other values - none (paired)", e.readings.random_minus_none.as_ref());
    for (c, cost) in e.contexts.iter().zip(&e.readings.one_wrong_cost) {
        out += &row(&format!("cost of a wrong {c} context (paired)"), Some(cost));
    }
    let readings = if e.readings_reset { "reset at each turn" } else { "carried from round to round" };
    out += &format!("the readings adapt the contexts {readings}\n");
    for (how, shares) in [
        ("own samples, each context reset at its turn", &e.between_group_share),
        ("own samples, carried from round to round as the readings adapt", &e.between_group_share_readings),
        ("chains", &e.between_group_share_chain),
    ] {
        if shares.is_empty() {
            continue;
        }
        out += &format!("share of each context's variance between tasks of equal value (adapted on {how}):\n");
        out += &format!("  {:<12}{}\n", "context", e.factors.iter().map(|f| format!("{f:>10}")).collect::<String>());
        for (c, row) in e.contexts.iter().zip(shares) {
            out += &format!("  {c:<12}{}\n", row.iter().map(|v| format!("{v:>10.3}")).collect::<String>());
        }
    }
    out
}
