//! The contexts a policy sees: for each factor value (a terrain id, a robot id), the
//! context vectors the extractor adapted on tasks with that value. Each episode draws its
//! terrain context from a random task sharing the terrain and its robot context from one
//! sharing the robot (the paper's "probabilistically drawn" multi-DMCM contexts). A
//! context that carries several factors (single-CAVIA's, labelled terrain and robot) is
//! keyed by all of them, so it is drawn from the same task's context sets. The other
//! assignments of the paper's tables: deterministic (every context from the world's own
//! task) and wrong (each context from a task with another value of its factors).

use dmcm_schema::TaskContexts;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How a world's contexts are drawn from the bank at each episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Assignment {
    /// Each context from any task sharing its factors' values (the paper's multi-DMCM).
    #[default]
    Probabilistic,
    /// Every context from the task of the world's own values (all factors equal).
    Deterministic,
    /// Each context from a task with another value of its factors (the paper's
    /// wrong-context check).
    Wrong,
}

#[derive(Debug, thiserror::Error)]
pub enum ContextError {
    #[error("no contexts for {factor} = {value:?} (the bank has {known} values of it)")]
    Missing { factor: String, value: String, known: usize },
    #[error("no context {name} from a task other than {value:?} to assign as a wrong one")]
    NoOther { name: String, value: String },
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
    /// The same vectors keyed by all of their task's factor values.
    by_task: BTreeMap<Vec<String>, Vec<Vec<f32>>>,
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

/// Every factor of a task as `name=value`, by name.
fn task_key(labels: &dmcm_schema::FactorLabels) -> Vec<String> {
    let mut k: Vec<String> = labels.factors.iter().map(|f| format!("{}={}", f.name, f.value_id)).collect();
    k.sort();
    k
}

fn key_of(factors: &[String], labels: &dmcm_schema::FactorLabels) -> Option<Vec<String>> {
    factors.iter().map(|f| labels.get(f).map(|v| v.value_id.clone())).collect()
}

#[derive(Clone, Debug, Default)]
pub struct ContextBank {
    groups: Vec<Group>,
    assignment: Assignment,
}

impl ContextBank {
    pub fn with_assignment(mut self, assignment: Assignment) -> Self {
        self.assignment = assignment;
        self
    }

    pub fn assignment(&self) -> Assignment {
        self.assignment
    }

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
                        by_task: BTreeMap::new(),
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
            let rows: Vec<Vec<f32>> = values.chunks_exact(dim.max(1)).map(<[f32]>::to_vec).collect();
            g.by_task.entry(task_key(&t.factors)).or_default().extend(rows.iter().cloned());
            g.by_value.entry(value).or_default().extend(rows);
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

    /// Each group's name and width, in the order a drawn observation ends with them.
    pub fn layout(&self) -> Vec<(String, usize)> {
        self.groups.iter().map(|g| (g.name.clone(), g.dim)).collect()
    }

    pub fn names(&self) -> Vec<String> {
        self.groups.iter().map(|g| g.name.clone()).collect()
    }

    /// Checks that every group has vectors to draw for a world with these labels.
    pub fn check(&self, labels: &dmcm_schema::FactorLabels) -> Result<(), ContextError> {
        for g in &self.groups {
            self.rows(g, labels)?;
        }
        Ok(())
    }

    /// The vectors a group may draw from for a world with these labels.
    fn rows<'a>(&self, g: &'a Group, labels: &dmcm_schema::FactorLabels) -> Result<Vec<&'a [f32]>, ContextError> {
        let own = g.key(labels).filter(|k| g.by_value.contains_key(k)).ok_or_else(|| g.missing(labels))?;
        let rows: Vec<&[f32]> = match self.assignment {
            Assignment::Probabilistic => g.by_value[&own].iter().map(Vec::as_slice).collect(),
            Assignment::Deterministic => {
                let task = g.by_task.get(&task_key(labels)).ok_or_else(|| g.missing(labels))?;
                task.iter().map(Vec::as_slice).collect()
            }
            Assignment::Wrong => {
                g.by_value.iter().filter(|(k, _)| **k != own).flat_map(|(_, r)| r.iter().map(Vec::as_slice)).collect()
            }
        };
        if rows.is_empty() {
            return Err(ContextError::NoOther { name: g.name.clone(), value: own.join(" / ") });
        }
        Ok(rows)
    }

    /// The contexts for a world with these labels, one vector per group drawn as the
    /// bank's assignment says, concatenated.
    pub fn draw(&self, labels: &dmcm_schema::FactorLabels, rng: &mut ChaCha8Rng) -> Result<Vec<f32>, ContextError> {
        let mut out = Vec::with_capacity(self.width());
        for g in &self.groups {
            let rows = self.rows(g, labels)?;
            out.extend_from_slice(rows[rng.random_range(0..rows.len())]);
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

    /// Tasks flat/a, flat/b and wavy/a, each context of task i all i.
    fn three_tasks() -> ContextBank {
        let mut bank = ContextBank::default();
        for (i, (t, r)) in [("flat", "a"), ("flat", "b"), ("wavy", "a")].into_iter().enumerate() {
            bank.add(&task(t, r, i as f32)).unwrap();
        }
        bank
    }

    #[test]
    fn a_context_of_several_factors_is_drawn_from_the_same_task_only() {
        let bank = three_tasks();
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

    #[test]
    fn deterministic_contexts_come_from_the_own_task_and_wrong_ones_from_other_values() {
        let bank = three_tasks();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let own = bank.clone().with_assignment(Assignment::Deterministic);
        let wrong = bank.with_assignment(Assignment::Wrong);
        for _ in 0..50 {
            // flat/b is task 1: both contexts from it.
            assert_eq!(own.draw(&labels("flat", "b"), &mut rng).unwrap(), [1.0; 4]);
            // Wrong: the task context from any other task (0 or 2), the terrain context
            // from a task of another terrain (wavy: 2).
            let w = wrong.draw(&labels("flat", "b"), &mut rng).unwrap();
            assert!(w[0] == 0.0 || w[0] == 2.0, "{w:?}");
            assert_eq!(w[2], 2.0, "{w:?}");
        }
        // One terrain only: no wrong terrain context to give, said so.
        let mut single = ContextBank::default().with_assignment(Assignment::Wrong);
        single.add(&task("flat", "a", 0.0)).unwrap();
        let e = single.check(&labels("flat", "a")).unwrap_err().to_string();
        assert!(e.contains("no context task from a task other than"), "{e}");
    }
}
