//! `dmcm go1 compare`: two dynamics models (e.g. DMCM and CAVIA trained on the same data)
//! read on the same targets and test points of one dataset, self-adapted, with the paired
//! difference target by target.

use anyhow::Result;
use dmcm_actors::meta::pool_eval::POOL_EVAL_SEED;
use dmcm_actors::meta::{compare_self_adapted, Learner, PairedComparison, TaskPool};
use dmcm_common::bus::read_tasks;
use dmcm_common::schema::Task;
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Serialize)]
pub struct Go1Compare {
    pub a: String,
    pub b: String,
    pub dataset: String,
    pub points: usize,
    pub readings: PairedComparison,
}

/// `order`: the model's test-time order of its contexts by name, empty for its own.
fn load(
    checkpoint: &Path,
    tasks: Vec<Task>,
    points: usize,
    dataset: &Path,
    order: &[String],
) -> Result<(Learner, TaskPool, String)> {
    let (ck, learner, pool) = crate::go1_eval::model_on(checkpoint, tasks, points, dataset, order)?;
    let name = format!(
        "{} ({} at step {}, contexts adapted in the order {})",
        checkpoint.display(),
        ck.model,
        ck.step,
        learner.eval_order_names()?.join(", ")
    );
    Ok((learner, pool, name))
}

/// `a_order`: model `a`'s test-time order of its contexts (empty: the checkpoint's).
pub fn compare(
    a: &Path,
    b: &Path,
    dataset: &Path,
    points: usize,
    tasks: usize,
    a_order: &[String],
) -> Result<Go1Compare> {
    let collected: Vec<Task> = read_tasks(dataset)?.into_iter().map(|(_, t)| t).collect();
    let (la, pa, name_a) = load(a, collected.clone(), points, dataset, a_order)?;
    let (lb, pb, name_b) = load(b, collected, points, dataset, &[])?;
    let readings = compare_self_adapted((&la, &pa), (&lb, &pb), tasks, POOL_EVAL_SEED)?;
    Ok(Go1Compare { a: name_a, b: name_b, dataset: dataset.display().to_string(), points, readings })
}

pub fn text(c: &Go1Compare) -> String {
    let r = &c.readings;
    let row = |name: &str, s: &dmcm_actors::meta::eval::Summary| {
        format!("  {name:<12} {:.4} ± {:.4} ({} targets)\n", s.mean, s.ci95, s.n)
    };
    let mut out = format!(
        "self-adapted on {} ({} points), the same targets and test points for both, MSE in normalised units:\n",
        c.dataset, c.points
    );
    out += &format!("  a = {}\n  b = {}\n", c.a, c.b);
    out += &row("a", &r.a);
    out += &row("b", &r.b);
    out += &row("a - b", &r.a_minus_b);
    let d = &r.a_minus_b;
    let verdict = if d.mean + d.ci95 < 0.0 {
        "a is more accurate (the paired interval lies below 0)"
    } else if d.mean - d.ci95 > 0.0 {
        "b is more accurate (the paired interval lies above 0)"
    } else {
        "no difference shown (the paired interval holds 0)"
    };
    out += &format!("  {verdict}\n");
    out += "with no adaptation (contexts at zero), and what adapting buys each (paired):\n";
    out += &row("a, none", &r.a_no_adaptation);
    out += &row("b, none", &r.b_no_adaptation);
    out += &row("a - none", &r.a_minus_none);
    out += &row("b - none", &r.b_minus_none);
    out
}
