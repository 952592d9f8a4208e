//! Gradient-based meta-learning on tch: MAML, ANIL, CAVIA and DMCM over a task-batched
//! MLP whose inner-loop gradient is written out explicitly (see `mlp`). The meta-learner
//! actor drives a `Learner` from a `TaskSampler`; `eval` holds the paper's fixed
//! evaluation sets.

pub mod checkpoint;
pub mod config;
pub mod eval;
pub mod extract;
pub mod learner;
pub mod mlp;
pub mod params;
pub mod pool;
pub mod pool_eval;
pub mod presets;
pub mod sampler;
pub mod store;

pub use config::{Carry, ContextGroup, MetaConfig, Method};
pub use learner::{Adapted, Learner, MetaError, PackedTasks, StepLoss, Timing};
pub use pool::{Normalizer, PoolError, SharedStore, TaskPool};
pub use pool_eval::{evaluate_pool, PoolEval};
pub use sampler::{Region, SampledTask, SineConfig, SineFamily, SineSampler, TaskData, TaskSampler};
pub use store::TaskStore;
