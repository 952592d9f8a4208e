//! Gradient-based meta-learning on tch: MAML, ANIL, CAVIA and DMCM over a task-batched
//! MLP whose inner-loop gradient is written out explicitly (see `mlp`). A `Training`
//! drives a `Learner` from a `TaskSampler` (the meta-learner actor is a thin adapter over
//! it); collected tasks arrive in an `Inbox` over a `TaskStore`; `eval` holds the paper's
//! fixed evaluation sets.

pub mod checkpoint;
pub mod config;
pub mod cross;
pub mod device;
pub mod eval;
pub mod extract;
pub mod inbox;
pub mod learner;
pub mod mlp;
pub mod online;
pub mod params;
pub mod pool;
pub mod pool_eval;
pub mod presets;
pub mod sampler;
pub mod source;
pub mod store;
pub mod threads;
pub mod training;

pub use config::{Carry, ContextGroup, MetaConfig, Method};
pub use device::DeviceSetting;
pub use inbox::Inbox;
pub use learner::{Adapted, Learner, MetaError, PackedTasks, StepLoss, Timing};
pub use pool::{Normalizer, PoolError, SharedStore, TaskPool};
pub use pool_eval::{compare_self_adapted, evaluate_pool, evaluate_pool_per_context, PairedComparison, PoolEval};
pub use sampler::{
    Cell, FactorValue, MislabelReading, Region, SampledTask, SineConfig, SineFamily, SineSampler, TaskData,
    TaskSampler, ValueId,
};
pub use source::{InputsSourceConfig, RegionConfig, SineSourceConfig, SourceConfig, Start};
pub use store::TaskStore;
pub use threads::IntraOpThreads;
pub use training::{EvalSource, FinalEval, Training};
