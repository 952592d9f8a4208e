//! Message types. Each carries a schema name and version that travel in the envelope,
//! so a peer built from another version fails loudly instead of misreading bytes.

pub mod array;
pub mod checkpoint;
pub mod contexts;
pub mod control;
pub mod factors;
pub mod file;
pub mod metrics;
pub mod online;
pub mod robot;
pub mod rollout;
pub mod task;

pub use array::{F32Array, F32View};
pub use checkpoint::{CheckpointFileError, ModelCheckpoint};
pub use contexts::{ContextVectors, TaskContexts};
pub use control::{ActorResult, Control, SnapshotStats};
pub use factors::FactorLabels;
pub use file::replace_file;
pub use metrics::Metrics;
pub use online::{unix_ns, RobotContexts, RobotTransition};
pub use robot::{ControlMode, JointTargets, RobotState, StateTruth};
pub use rollout::{PolicyWeights, PpoRollout, RolloutCounters};
pub use task::{CommandSpan, RolloutStats, Task, TaskView};

use serde::{de::DeserializeOwned, Serialize};

/// A message type that can travel on the bus.
pub trait Message: Serialize + DeserializeOwned + Send + 'static {
    /// Schema name on the wire and in MCAP channels, e.g. `dmcm.Task`.
    const SCHEMA: &'static str;
    /// Bumped on every incompatible change of the type.
    const VERSION: u16;

    /// Roughly how many bytes the encoded message takes, so the encoder allocates once.
    fn size_hint(&self) -> usize {
        256
    }
}
