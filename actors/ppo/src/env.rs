//! What PPO needs of an environment: N copies stepped together, each resetting itself
//! when its episode ends.

/// One step of all N environments.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOut {
    /// `[N, obs_dim]` after the step (after a reset where the episode ended).
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    /// The episode ended at this step (fell, or ran out of time).
    pub done: Vec<bool>,
    /// Of those, the ones that ran out of time: not a terminal state, so PPO bootstraps
    /// their return from the value (empty: none did).
    pub timeout: Vec<bool>,
}

pub trait VecEnv {
    fn envs(&self) -> usize;
    fn obs_dim(&self) -> usize;
    fn act_dim(&self) -> usize;
    /// Resets every environment; `[N, obs_dim]`.
    fn reset(&mut self) -> Vec<f32>;
    /// Applies `[N, act_dim]` actions.
    fn step(&mut self, actions: &[f32]) -> StepOut;
    /// The counts so far (default: none kept).
    fn tally(&self) -> Tally {
        Tally::default()
    }
    /// The worlds cut into disjoint parts, in world order, each stepping on a thread of
    /// its own: a rollout then runs each part's policy on the part's thread, so no core
    /// waits for the others between control steps. `None` (the default): the env steps as
    /// a whole on the calling thread. After the parts are done, their counts go back
    /// through `absorb`.
    fn parts(&mut self) -> Option<Vec<Box<dyn EnvPart + '_>>> {
        None
    }
    /// Adds what the parts counted to the env's own counts.
    fn absorb(&mut self, _counts: &[PartCounts]) {}
}

/// A share of a `VecEnv`'s worlds, stepped on its own thread (`VecEnv::parts`).
pub trait EnvPart: Send {
    fn envs(&self) -> usize;
    /// Applies `[n, act_dim]` actions to this part's `n` worlds.
    fn step(&mut self, actions: &[f32]) -> StepOut;
    /// What this part counted since it was cut.
    fn counts(&self) -> PartCounts;
}

/// The additive counts of `Tally` (falls, episodes, tracking error), as a part keeps them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PartCounts {
    pub falls: u64,
    pub episodes: u64,
    pub tracking_sq: f64,
    pub tracking_n: u64,
}

/// An environment's running counts (falls, episodes, squared velocity error and its
/// steps) and its mean curriculum level: a rollout reports how they moved.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Tally {
    pub falls: u64,
    pub episodes: u64,
    pub tracking_sq: f64,
    pub tracking_n: u64,
    pub terrain_level: f64,
}
