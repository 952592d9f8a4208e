//! Factor labels: which value of each factor of variation a task was drawn with.

use serde::{Deserialize, Serialize};

/// One factor of a task: its name, the id of its value (e.g. a terrain id or a
/// property-set id) and the numeric values behind it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Factor {
    pub name: String,
    pub value_id: String,
    pub values: Vec<f64>,
}

/// All factors of a task, in the order the meta-learner assigns contexts to them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FactorLabels {
    pub factors: Vec<Factor>,
}

impl FactorLabels {
    /// The factor with this name, if the task has it.
    pub fn get(&self, name: &str) -> Option<&Factor> {
        self.factors.iter().find(|f| f.name == name)
    }
}
