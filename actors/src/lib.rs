//! dmcm's actors. Each module is one actor kind: its `Clone` config, its state, and its
//! `Actor` implementation. Until the Go1 collectors and the learners exist, a small real
//! pipeline exercises the runtime: `sine_source` and `load_source` publish labelled
//! tasks, `task_stats` reduces them.

pub mod dataset_source;
pub mod load_source;
pub mod meta_curve;
pub mod meta_learner;
pub mod sine_source;
pub mod task_stats;

mod rng;

pub mod collector;
pub mod context_extractor;
pub mod go1_controller;
pub mod mujoco_robot;
pub mod online_context;
pub mod online_walker;
pub mod ppo_curve;
pub mod ppo_learner;
pub mod ppo_resume;
pub mod ppo_rollout_worker;
pub mod saved_contexts;
mod ppo_window;

// The engines are crates of their own (they build and test without zenoh); these names
// keep `dmcm_actors::meta::…` and friends reading as before.
pub use dmcm_go1 as go1;
pub use dmcm_meta as meta;
pub use dmcm_ppo as ppo;
