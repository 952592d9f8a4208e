//! The contexts a policy sees: for each factor value (a terrain id, a robot id), the
//! context vectors the extractor adapted on tasks with that value. Each episode draws its
//! terrain context from a random task sharing the terrain and its robot context from one
//! sharing the robot (the paper's "probabilistically drawn" multi-DMCM contexts).

use dmcm_schema::TaskContexts;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

#[derive(Debug, thiserror::Error)]
pub enum ContextError {
    #[error("no contexts for {factor} = {value:?} (the bank has {known} values of it)")]
    Missing { factor: String, value: String, known: usize },
    #[error("task {task}: context {name} is {found} wide, others are {expected}")]
    Width { task: String, name: String, found: usize, expected: usize },
}

/// One context group: factor name it carries, then value id -> vectors.
#[derive(Clone, Debug, Default)]
struct Group {
    name: String,
    factor: String,
    dim: usize,
    by_value: BTreeMap<String, Vec<Vec<f32>>>,
}

#[derive(Clone, Debug, Default)]
pub struct ContextBank {
    groups: Vec<Group>,
}

impl ContextBank {
    /// Adds every set of every context of a task under its factor's value.
    pub fn add(&mut self, t: &TaskContexts) -> Result<(), ContextError> {
        for c in &t.contexts {
            let factor = c.factors.first().cloned().unwrap_or_default();
            let Some(value) = t.factors.get(&factor).map(|f| f.value_id.clone()) else { continue };
            let dim = c.sets.shape().get(1).copied().unwrap_or(0) as usize;
            let g = match self.groups.iter().position(|g| g.name == c.name) {
                Some(i) => &mut self.groups[i],
                None => {
                    self.groups.push(Group { name: c.name.clone(), factor, dim, by_value: BTreeMap::new() });
                    let last = self.groups.len() - 1;
                    &mut self.groups[last]
                }
            };
            if dim != g.dim {
                return Err(ContextError::Width {
                    task: t.task_id.clone(),
                    name: c.name.clone(),
                    found: dim,
                    expected: g.dim,
                });
            }
            let values = c.sets.to_vec();
            let rows = g.by_value.entry(value).or_default();
            rows.extend(values.chunks_exact(dim.max(1)).map(<[f32]>::to_vec));
        }
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    /// Total width of the contexts (what the observation grows by).
    pub fn width(&self) -> usize {
        self.groups.iter().map(|g| g.dim).sum()
    }

    pub fn names(&self) -> Vec<String> {
        self.groups.iter().map(|g| g.name.clone()).collect()
    }

    /// Checks that every group has vectors for the value `labels` gives its factor.
    pub fn check(&self, labels: &dmcm_schema::FactorLabels) -> Result<(), ContextError> {
        for g in &self.groups {
            let value = labels.get(&g.factor).map(|f| f.value_id.clone()).unwrap_or_default();
            if !g.by_value.contains_key(&value) {
                return Err(ContextError::Missing { factor: g.factor.clone(), value, known: g.by_value.len() });
            }
        }
        Ok(())
    }

    /// The contexts for a task with these labels: for each group, a random vector of a
    /// task sharing that group's factor value, concatenated.
    pub fn draw(&self, labels: &dmcm_schema::FactorLabels, rng: &mut ChaCha8Rng) -> Result<Vec<f32>, ContextError> {
        let mut out = Vec::with_capacity(self.width());
        for g in &self.groups {
            let value = labels.get(&g.factor).map(|f| f.value_id.clone()).unwrap_or_default();
            let rows = g.by_value.get(&value).filter(|r| !r.is_empty()).ok_or_else(|| ContextError::Missing {
                factor: g.factor.clone(),
                value: value.clone(),
                known: g.by_value.len(),
            })?;
            out.extend_from_slice(&rows[rng.random_range(0..rows.len())]);
        }
        Ok(out)
    }
}
