//! Distributed PPO: the learner's policy weights as rollout workers receive them (a
//! latest-value stream, versioned by the learner's update count) and the rollouts the
//! workers send back, stamped with the version that acted.

use super::{F32Array, Message, ModelCheckpoint};
use serde::{Deserialize, Serialize};

/// The policy a rollout worker acts with. `version` counts the learner's updates (0: the
/// untrained policy); `last` tells the workers the training is over, so they finish.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyWeights {
    pub version: u64,
    pub last: bool,
    /// Actor, critic and action noise, with the settings that built them (model
    /// `ppo/go1`, as the learner's saved policies).
    pub policy: ModelCheckpoint,
}

impl Message for PolicyWeights {
    const SCHEMA: &'static str = "dmcm.PolicyWeights";
    const VERSION: u16 = 1;

    fn size_hint(&self) -> usize {
        self.policy.size_hint() + 64
    }
}

/// What the worker's worlds did during one rollout (the learner's curve is built from it).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RolloutCounters {
    pub reward_sum: f64,
    pub episode_returns: Vec<f64>,
    pub episode_lengths: Vec<f64>,
    pub falls: u64,
    pub episodes: u64,
    /// Squared velocity-tracking error summed over steps, and the steps.
    pub tracking_sq: f64,
    pub tracking_n: u64,
    /// Mean terrain-curriculum level of the worker's worlds at the rollout's end.
    pub terrain_level: f64,
    /// Wall time of the rollout and of its env steps alone (s).
    pub rollout_s: f64,
    pub env_s: f64,
}

/// One rollout of `steps` steps from `envs` worlds: `[steps, envs, ..]` arrays. Rewards
/// already carry the bootstrap of timeouts; `last_value` is `[envs]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoRollout {
    /// The worker's index (rollouts of one update are ordered by it).
    pub worker: u32,
    /// The policy version that acted.
    pub policy_version: u64,
    pub obs: F32Array,
    pub actions: F32Array,
    pub logp: F32Array,
    pub values: F32Array,
    pub rewards: F32Array,
    pub dones: F32Array,
    pub last_value: F32Array,
    pub counters: RolloutCounters,
}

impl Message for PpoRollout {
    const SCHEMA: &'static str = "dmcm.PpoRollout";
    const VERSION: u16 = 1;

    fn size_hint(&self) -> usize {
        let arrays = [&self.obs, &self.actions, &self.logp, &self.values, &self.rewards, &self.dones, &self.last_value];
        arrays.iter().map(|a| a.len() * 4 + 32).sum::<usize>() + 256 + self.counters.episode_returns.len() * 18
    }
}
