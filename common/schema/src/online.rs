//! A running robot's live stream and the contexts adapted on it (issue 15): the robot
//! publishes one `RobotTransition` per control step; the online context extractor keeps a
//! window of them and publishes the robot's `RobotContexts` on a latest-value stream that
//! the robot's policy reads at its next step.

use super::Message;
use serde::{Deserialize, Serialize};

/// One control step of a robot: the dynamics model's input row (state and joint
/// targets, 45 values for the Go1) and its target row (the next state, 33).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotTransition {
    pub robot: String,
    /// 1 for the first transition of the stream, counting up by one.
    pub sample: u64,
    /// The robot's episode clock at the end of the step (s).
    pub t_s: f64,
    /// Wall clock when it was published (ns since the Unix epoch): latency is read
    /// against it.
    pub sent_unix_ns: u64,
    pub input: Vec<f32>,
    pub target: Vec<f32>,
}

impl Message for RobotTransition {
    const SCHEMA: &'static str = "dmcm.RobotTransition";
    const VERSION: u16 = 1;

    fn size_hint(&self) -> usize {
        96 + 5 * (self.input.len() + self.target.len())
    }
}

/// A robot's contexts (every context of the model, in its order), adapted on its stream
/// up to `sample` (0: the contexts it starts from, adapted offline).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotContexts {
    pub robot: String,
    pub sample: u64,
    /// The episode clock of that sample (s): the contexts' age is read against it.
    pub sample_t_s: f64,
    /// When that sample was published (wall clock, ns since the Unix epoch).
    pub sample_sent_unix_ns: u64,
    /// The contexts' names and values, the model's order.
    pub names: Vec<String>,
    pub contexts: Vec<Vec<f32>>,
    /// Wall time of the adaptation (s; 0 for start contexts).
    pub adapt_s: f64,
}

impl Message for RobotContexts {
    const SCHEMA: &'static str = "dmcm.RobotContexts";
    const VERSION: u16 = 1;

    fn size_hint(&self) -> usize {
        128 + self.contexts.iter().map(|c| 5 * c.len() + 24).sum::<usize>()
    }
}

/// Nanoseconds since the Unix epoch now (0 if the clock is before it).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}
