//! PPO (proximal policy optimisation) on tch for locomotion policies that take
//! disentangled contexts as input: a vectorised environment trait, a Gaussian
//! actor-critic, the clipped-surrogate update with GAE and a KL-adaptive learning rate
//! (the paper's settings: horizon 25, lr 3e-4, KL target 0.008, gamma 0.99, entropy 0.001,
//! clip 0.2), the Go1 environment with its context bank, and the paper's policy evaluation.

pub mod adam;
pub mod algo;
pub mod contexts;
pub mod env;
pub mod eval_contexts;
pub mod export;
pub mod go1_env;
mod go1_grid;
pub mod nets;
pub mod observation;
pub mod online_policy;
pub mod policy_eval;
pub mod rewards;
pub mod rollout;
pub mod state;
pub mod update;
pub mod worker;

pub use algo::{IterationStats, PolicySettings, Ppo, PpoConfig, PpoError, PpoState};
pub use contexts::ContextBank;
pub use env::{EnvPart, PartCounts, StepOut, Tally, VecEnv};
pub use eval_contexts::{AdaptedContextPolicy, ContextAdapter, ContextData, ContextOrigin};
pub use go1_env::{EnvState, Go1Env, Go1EnvConfig};
pub use nets::{Precision, UpdatePrecision};
pub use online_policy::{OnlineContextPolicy, OnlineReading};
pub use policy_eval::{
    climb_conditions, climb_ladder_conditions, joint_conditions, online_conditions, paper_conditions,
    rl_walk_conditions, walk_conditions, Condition, ConditionResult, Controller, TrainedPolicy, Trot,
};
pub use rollout::Rollout;
pub use update::UpdateThreads;
pub use worker::RolloutWorker;
