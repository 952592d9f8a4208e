//! The meta-learning settings, one struct for every method (TOML in topology files).

use super::mlp::{ContextSlot, MlpSpec};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Every weight adapted in the inner loop.
    Maml,
    /// Only the head (last layer) adapted.
    Anil,
    /// One context vector, reset to zero per task, the only thing adapted.
    Cavia,
    /// K disentangled contexts over factor-ordered task chains (Alg. 1).
    Dmcm,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Maml => "MAML",
            Method::Anil => "ANIL",
            Method::Cavia => "CAVIA",
            Method::Dmcm => "DMCM",
        }
    }
}

/// Whether meta-gradients flow back through the contexts DMCM carries from task to task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Carry {
    /// Carried contexts are constants to the outer loop. Each task's inner loop then
    /// depends only on theta and its own data, so the chain is first run without a graph
    /// and the tasks after warm-up are re-adapted side by side in one graph.
    Detached,
    /// Carried contexts keep their history: one graph over the whole chain.
    Differentiable,
}

/// One context vector: its size, the layer whose input it joins, and the factors of
/// the task it stands for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContextGroup {
    pub name: String,
    pub dim: usize,
    #[serde(default)]
    pub layer: usize,
    /// Factor names (as the sampler names them).
    pub factors: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetaConfig {
    pub method: Method,
    #[serde(default = "default_hidden")]
    pub hidden: Vec<usize>,
    /// CAVIA: exactly one; DMCM: one per factor group; MAML and ANIL: none.
    #[serde(default)]
    pub contexts: Vec<ContextGroup>,
    #[serde(default = "default_inner_steps")]
    pub inner_steps: usize,
    pub inner_lr: f64,
    /// The inner learning rate is multiplied by this after every step.
    #[serde(default = "one")]
    pub inner_lr_decay: f64,
    /// Drop the second-order terms (the inner gradients become constants).
    #[serde(default)]
    pub first_order: bool,
    #[serde(default = "default_meta_lr")]
    pub meta_lr: f64,
    /// Tasks per meta-update; for DMCM the chain length N including warm-up.
    #[serde(default = "default_tasks")]
    pub tasks_per_step: usize,
    /// DMCM warm-up tasks B: adapted, no meta-loss.
    #[serde(default)]
    pub warmup: usize,
    #[serde(default)]
    pub recombination: bool,
    /// The recombination loss's weight in the meta-loss (the paper adds the two, 1).
    #[serde(default = "one")]
    pub recombination_weight: f64,
    #[serde(default = "default_carry")]
    pub carry: Carry,
    /// DMCM: independent chains side by side per meta-update (1 = the paper).
    #[serde(default = "one_usize")]
    pub chains: usize,
    /// Test-time rounds of sequential adaptation over the K contexts (S_adapt).
    #[serde(default = "one_usize")]
    pub eval_rounds: usize,
    /// DMCM at test time: reset each context to zero before its turn in every round, as
    /// the training chain resets the context of the factor that changed (otherwise a
    /// round continues from the previous round's values).
    #[serde(default)]
    pub eval_reset: bool,
    /// DMCM at test time: the order (context names) in which each round adapts the
    /// contexts; empty: the order of `contexts`.
    #[serde(default)]
    pub eval_order: Vec<String>,
    /// At test time, keep per task the contexts of the round with the lowest loss on the
    /// task's own adaptation points, so that a round that overshoots cannot spoil a good
    /// fit (it uses no data beyond the adaptation points).
    #[serde(default)]
    pub eval_keep_best: bool,
    /// DMCM at test time: adapt every context together in each round instead of one after
    /// the other (a diagnostic, not the paper's procedure: it tells how well the shared
    /// weights fit a task apart from how the sequential rounds find its contexts).
    #[serde(default)]
    pub eval_joint: bool,
    #[serde(default)]
    pub seed: u64,
}

fn default_hidden() -> Vec<usize> {
    vec![40, 40]
}
fn default_inner_steps() -> usize {
    10
}
fn one() -> f64 {
    1.0
}
fn one_usize() -> usize {
    1
}
fn default_meta_lr() -> f64 {
    0.001
}
fn default_tasks() -> usize {
    25
}
fn default_carry() -> Carry {
    Carry::Detached
}

impl MetaConfig {
    /// The network for points of `input` -> `output` dimensions.
    pub fn spec(&self, input: usize, output: usize) -> MlpSpec {
        MlpSpec {
            input,
            hidden: self.hidden.clone(),
            output,
            contexts: self.contexts.iter().map(|c| ContextSlot { dim: c.dim, layer: c.layer }).collect(),
        }
    }

    /// Checks that the settings make sense for a sampler with these factor names.
    pub fn check(&self, factor_names: &[String]) -> Result<(), String> {
        let k = self.contexts.len();
        match self.method {
            Method::Maml | Method::Anil if k > 0 => {
                return Err(format!("{} adapts weights and takes no contexts, got {k}", self.method.name()))
            }
            Method::Cavia if k != 1 => return Err(format!("CAVIA takes exactly one context, got {k}")),
            Method::Dmcm if k == 0 => return Err("DMCM needs at least one context".into()),
            _ => {}
        }
        if self.inner_steps == 0 || self.tasks_per_step == 0 || self.chains == 0 || self.eval_rounds == 0 {
            return Err("inner_steps, tasks_per_step, chains and eval_rounds must be positive".into());
        }
        if self.method == Method::Dmcm && self.warmup >= self.tasks_per_step {
            return Err(format!(
                "warmup ({}) must be below tasks_per_step ({}): no task would add meta-loss",
                self.warmup, self.tasks_per_step
            ));
        }
        let mut seen = vec![false; factor_names.len()];
        for c in &self.contexts {
            for f in &c.factors {
                let i = factor_names.iter().position(|n| n == f).ok_or_else(|| {
                    format!("context {} names factor {f:?}; the sampler has {factor_names:?}", c.name)
                })?;
                if seen[i] {
                    return Err(format!("factor {f} belongs to two contexts"));
                }
                seen[i] = true;
            }
        }
        self.test_order()?;
        if !(self.inner_lr.is_finite() && self.meta_lr.is_finite() && self.meta_lr > 0.0) {
            return Err("learning rates must be finite and the meta lr positive".into());
        }
        if !(self.recombination_weight.is_finite() && self.recombination_weight >= 0.0) {
            return Err(format!(
                "recombination_weight must be finite and not negative, got {}",
                self.recombination_weight
            ));
        }
        self.spec(1, 1).check()
    }

    /// Context indices in the order test-time rounds adapt them (`eval_order`).
    pub fn test_order(&self) -> Result<Vec<usize>, String> {
        if self.eval_order.is_empty() {
            return Ok((0..self.contexts.len()).collect());
        }
        let names: Vec<&str> = self.contexts.iter().map(|c| c.name.as_str()).collect();
        let order: Vec<usize> = self
            .eval_order
            .iter()
            .map(|n| {
                names
                    .iter()
                    .position(|c| c == n)
                    .ok_or_else(|| format!("eval_order names context {n:?}; the contexts are {names:?}"))
            })
            .collect::<Result<_, _>>()?;
        let mut sorted = order.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != names.len() || order.len() != names.len() {
            return Err(format!("eval_order {:?} must name each of the contexts {names:?} once", self.eval_order));
        }
        Ok(order)
    }

    /// Factor indices that change when each context's task factors change. A factor no
    /// context stands for (the paper's "phase missing" `2[A][Y]`) changes every time.
    pub fn group_factors(&self, factor_names: &[String]) -> Vec<Vec<usize>> {
        let named: Vec<Vec<usize>> = self
            .contexts
            .iter()
            .map(|c| c.factors.iter().filter_map(|f| factor_names.iter().position(|n| n == f)).collect())
            .collect();
        let orphans: Vec<usize> = (0..factor_names.len()).filter(|i| !named.iter().any(|g| g.contains(i))).collect();
        named.into_iter().map(|g| [g, orphans.clone()].concat()).collect()
    }
}
