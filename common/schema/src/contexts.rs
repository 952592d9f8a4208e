//! Context vectors a trained model adapted on one task: what the context extractor
//! publishes and what a context-conditioned policy draws from.

use super::{F32Array, FactorLabels, Message};
use serde::{Deserialize, Serialize};

/// One context group's vectors (e.g. `terrain`), `[sets, dim]`: one row per adaptation
/// of the task from a fresh draw of its points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContextVectors {
    pub name: String,
    /// The factors this context was trained to carry.
    pub factors: Vec<String>,
    pub sets: F32Array,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskContexts {
    pub task_id: String,
    pub factors: FactorLabels,
    /// The model that adapted them (e.g. `meta/DMCM`) and its training step.
    pub model: String,
    pub model_step: u64,
    pub contexts: Vec<ContextVectors>,
    /// Per set: the model's MSE (normalised units) on other points of the task.
    pub loss: Vec<f64>,
}

impl Message for TaskContexts {
    const SCHEMA: &'static str = "dmcm.TaskContexts";
    const VERSION: u16 = 1;

    fn size_hint(&self) -> usize {
        512 + self.contexts.iter().map(|c| c.sets.len() * 4 + 64).sum::<usize>()
    }
}
