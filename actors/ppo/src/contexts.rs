//! The contexts a policy sees: for each factor value (a terrain id, a robot id), the
//! context vectors the extractor adapted on tasks with that value. Each episode draws its
//! terrain context from a random task sharing the terrain and its robot context from one
//! sharing the robot (the paper's "probabilistically drawn" multi-DMCM contexts). A
//! context that carries several factors (single-CAVIA's, labelled terrain and robot) is
//! keyed by all of them, so it is drawn from the same task's context sets.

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

/// One context group: the factors it carries, then their value ids (in that order) ->
/// vectors.
#[derive(Clone, Debug, Default)]
struct Group {
    name: String,
    factors: Vec<String>,
    dim: usize,
    by_value: BTreeMap<Vec<String>, Vec<Vec<f32>>>,
}

impl Group {
    /// The value ids `labels` gives this group's factors; `None` if one is missing.
    fn key(&self, labels: &dmcm_schema::FactorLabels) -> Option<Vec<String>> {
        key_of(&self.factors, labels)
    }

    fn missing(&self, labels: &dmcm_schema::FactorLabels) -> ContextError {
        let value = self.factors.iter().map(|f| labels.get(f).map_or("", |v| v.value_id.as_str())).collect::<Vec<_>>();
        ContextError::Missing { factor: self.factors.join(" + "), value: value.join(" / "), known: self.by_value.len() }
    }
}

fn key_of(factors: &[String], labels: &dmcm_schema::FactorLabels) -> Option<Vec<String>> {
    factors.iter().map(|f| labels.get(f).map(|v| v.value_id.clone())).collect()
}

#[derive(Clone, Debug, Default)]
pub struct ContextBank {
    groups: Vec<Group>,
}

impl ContextBank {
    /// Adds every set of every context of a task under its factor's value.
    pub fn add(&mut self, t: &TaskContexts) -> Result<(), ContextError> {
        for c in &t.contexts {
            // A context without factors, or with one the task lacks, has no key.
            let Some(value) = key_of(&c.factors, &t.factors).filter(|k| !k.is_empty()) else { continue };
            let dim = c.sets.shape().get(1).copied().unwrap_or(0) as usize;
            let g = match self.groups.iter().position(|g| g.name == c.name) {
                Some(i) => &mut self.groups[i],
                None => {
                    self.groups.push(Group {
                        name: c.name.clone(),
                        factors: c.factors.clone(),
                        dim,
                        by_value: BTreeMap::new(),
                    });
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

    /// Checks that every group has vectors for the values `labels` gives its factors.
    pub fn check(&self, labels: &dmcm_schema::FactorLabels) -> Result<(), ContextError> {
        for g in &self.groups {
            if !g.key(labels).is_some_and(|k| g.by_value.contains_key(&k)) {
                return Err(g.missing(labels));
            }
        }
        Ok(())
    }

    /// The contexts for a task with these labels: for each group, a random vector of a
    /// task sharing that group's factor values, concatenated.
    pub fn draw(&self, labels: &dmcm_schema::FactorLabels, rng: &mut ChaCha8Rng) -> Result<Vec<f32>, ContextError> {
        let mut out = Vec::with_capacity(self.width());
        for g in &self.groups {
            let rows = g.key(labels).and_then(|k| g.by_value.get(&k)).filter(|r| !r.is_empty());
            let rows = rows.ok_or_else(|| g.missing(labels))?;
            out.extend_from_slice(&rows[rng.random_range(0..rows.len())]);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dmcm_schema::factors::Factor;
    use dmcm_schema::{ContextVectors, F32Array, FactorLabels};
    use rand::SeedableRng;

    fn labels(terrain: &str, robot: &str) -> FactorLabels {
        let f = |name: &str, v: &str| Factor { name: name.into(), value_id: v.into(), values: vec![] };
        FactorLabels { factors: vec![f("terrain", terrain), f("robot", robot)] }
    }

    fn task(terrain: &str, robot: &str, value: f32) -> TaskContexts {
        let ctx = |name: &str, factors: &[&str]| ContextVectors {
            name: name.into(),
            factors: factors.iter().map(|f| f.to_string()).collect(),
            sets: F32Array::new(vec![1, 2], &[value, value]).unwrap(),
        };
        TaskContexts {
            task_id: format!("{terrain}/{robot}"),
            factors: labels(terrain, robot),
            model: "meta/test".into(),
            model_step: 1,
            contexts: vec![ctx("task", &["terrain", "robot"]), ctx("terrain", &["terrain"])],
            loss: vec![0.0],
        }
    }

    #[test]
    fn a_context_of_several_factors_is_drawn_from_the_same_task_only() {
        let mut bank = ContextBank::default();
        for (i, (t, r)) in [("flat", "a"), ("flat", "b"), ("wavy", "a")].into_iter().enumerate() {
            bank.add(&task(t, r, i as f32)).unwrap();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut terrain_seen = std::collections::BTreeSet::new();
        for _ in 0..50 {
            let v = bank.draw(&labels("flat", "b"), &mut rng).unwrap();
            // The two-factor context comes from flat/b alone; the terrain one from any flat task.
            assert_eq!(&v[..2], &[1.0, 1.0]);
            terrain_seen.insert(v[2] as i32);
        }
        assert_eq!(terrain_seen.into_iter().collect::<Vec<_>>(), vec![0, 1]);
        let e = bank.check(&labels("wavy", "b")).unwrap_err();
        assert_eq!(e.to_string(), "no contexts for terrain + robot = \"wavy / b\" (the bank has 3 values of it)");
    }
}
