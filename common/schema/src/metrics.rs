//! Scalar metrics an actor reports while it works (losses, rates, counts).

use super::Message;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// The actor's own step counter (messages handled, meta-steps, …).
    pub step: u64,
    pub values: BTreeMap<String, f64>,
}

impl Message for Metrics {
    const SCHEMA: &'static str = "dmcm.Metrics";
    const VERSION: u16 = 1;
}
