//! A context policy whose contexts follow the robot while it walks (issue 15): each trial
//! starts from the contexts adapted offline on the trial's world (as
//! `AdaptedContextPolicy`), then the dynamics model re-adapts the online contexts (e.g.
//! the robot's) on a sliding window of the trial's own transitions (`OnlineAdapter`),
//! and the policy reads the newest at each step through a `ContextReader`: contexts
//! older than the bound are not used, the policy falls back to the start contexts and
//! the fallback is counted.
//!
//! Here the adaptation runs inside the control step, so a context is at most one cadence
//! old; the live system (`online_context` actor) adapts beside the robot and its latency
//! is measured there.

use crate::eval_contexts::{ContextAdapter, ContextOrigin};
use crate::policy_eval::{Controller, OnlineCounts, PolicyEvalError, TrainedPolicy};
use dmcm_go1::world::{State, CONTROL_DT};
use dmcm_go1::{Command, Policy, World};
use dmcm_meta::online::{split_contexts, ContextReader, OnlineAdapter, OnlineSettings};
use dmcm_meta::Learner;

/// How the online contexts are read: the adaptation's settings and the age bound.
#[derive(Clone, Debug, PartialEq)]
pub struct OnlineReading {
    pub settings: OnlineSettings,
    /// Contexts older than this (s) are not used.
    pub max_age_s: f64,
}

/// Where the online adapter is between trials: the model is handed to each trial's
/// adapter and taken back at the next.
enum Model {
    Idle(Box<Learner>),
    Adapting(Box<OnlineAdapter>),
    /// Lost to a failed start of a trial (that trial's error ends the evaluation).
    Gone,
}

pub struct OnlineContextPolicy {
    policy: TrainedPolicy,
    start: ContextAdapter,
    /// Where the start contexts come from when not the trial's own world (e.g. the
    /// terrain context of flat ground, for a change of ground ahead).
    origin: ContextOrigin,
    model: Model,
    reading: OnlineReading,
    dims: Vec<usize>,
    reader: ContextReader,
    /// The last step's state and joint targets: with this step's state, a transition.
    prev: Option<(State, [f64; 12])>,
    step: u64,
    /// Counters of the trials before the current one.
    counts: OnlineCounts,
    /// The current trial's adapter counters (the reader counts its reads).
    updates: u64,
    failed: u64,
    row: (Vec<f32>, Vec<f32>),
}

impl OnlineContextPolicy {
    /// `start` adapts the contexts each trial starts from; `learner` is the same dynamics
    /// model (loaded again: it adapts online). The policy must read that model's contexts.
    pub fn new(
        policy: TrainedPolicy,
        start: ContextAdapter,
        learner: Learner,
        reading: OnlineReading,
    ) -> Result<OnlineContextPolicy, PolicyEvalError> {
        let bad = |e: String| PolicyEvalError::Contexts(e);
        start.check_policy(&policy)?;
        let layout = start.layout();
        if reading.max_age_s.is_nan() || reading.max_age_s <= 0.0 {
            return Err(bad(format!("the context age bound must be positive, not {}", reading.max_age_s)));
        }
        let dims: Vec<usize> = layout.iter().map(|(_, d)| *d).collect();
        // Refuses unknown context names and empty windows now, not in a trial.
        let zeros = dims.iter().map(|&d| vec![0.0; d]).collect();
        let learner = OnlineAdapter::new(learner, reading.settings.clone(), zeros, None)
            .map_err(|e| bad(e.to_string()))?
            .into_learner();
        Ok(OnlineContextPolicy {
            policy,
            start,
            origin: ContextOrigin::default(),
            model: Model::Idle(Box::new(learner)),
            reader: ContextReader::new(reading.max_age_s, Vec::new()),
            reading,
            dims,
            prev: None,
            step: 0,
            counts: OnlineCounts::default(),
            updates: 0,
            failed: 0,
            row: (Vec::new(), Vec::new()),
        })
    }

    /// Start contexts from `origin` instead of the trial's own world.
    pub fn with_origin(self, origin: ContextOrigin) -> OnlineContextPolicy {
        OnlineContextPolicy { origin, ..self }
    }

    fn trial_counts(&self) -> OnlineCounts {
        OnlineCounts {
            updates: self.updates,
            fresh_reads: self.reader.fresh_reads,
            stale_reads: self.reader.stale_reads,
            before_first: self.reader.empty_reads,
            failed_updates: self.failed,
        }
    }

    /// Feeds the transition that ended at `world`'s state to the adapter.
    fn observe(&mut self, state: &State, now: f64) {
        let (Some((prev, q)), Model::Adapting(online)) = (&self.prev, &mut self.model) else {
            return;
        };
        let (input, target) = &mut self.row;
        input.clear();
        target.clear();
        prev.write(input);
        input.extend(q.iter().map(|&v| v as f32));
        state.write(target);
        match online.push(input, target) {
            Ok(Some(u)) => {
                self.updates += 1;
                self.reader.update(now, u.contexts.concat());
            }
            Ok(None) => {}
            Err(_) => self.failed += 1,
        }
    }
}

impl Policy for OnlineContextPolicy {
    fn reset(&mut self) {
        self.policy.reset();
        self.prev = None;
        self.step = 0;
    }
    fn act(&mut self, world: &mut World, command: &Command) -> [f64; 12] {
        let now = self.step as f64 * CONTROL_DT;
        let state = world.state();
        self.observe(&state, now);
        let contexts = self.reader.read(now);
        if contexts != self.policy.contexts() && self.policy.set_contexts(contexts.to_vec()).is_err() {
            self.failed += 1;
        }
        let q = self.policy.act(world, command);
        self.prev = Some((state, q));
        self.step += 1;
        q
    }
}

impl Controller for OnlineContextPolicy {
    fn action_scale(&self) -> f64 {
        self.policy.action_scale()
    }
    fn prepare(&mut self, world: &World, seed: u64) -> Result<(), PolicyEvalError> {
        let start = self.start.contexts_from(world, &self.origin, seed)?;
        self.counts += self.trial_counts();
        let learner = match std::mem::replace(&mut self.model, Model::Gone) {
            Model::Idle(l) => *l,
            Model::Adapting(a) => a.into_learner(),
            Model::Gone => {
                return Err(PolicyEvalError::Contexts("the online model was lost to an earlier error".into()))
            }
        };
        let online =
            OnlineAdapter::new(learner, self.reading.settings.clone(), split_contexts(&start, &self.dims), None)
                .map_err(|e| PolicyEvalError::Contexts(e.to_string()))?;
        self.model = Model::Adapting(Box::new(online));
        self.reader = ContextReader::new(self.reading.max_age_s, start.clone());
        (self.updates, self.failed) = (0, 0);
        self.policy.set_contexts(start)
    }
    fn online_counts(&self) -> Option<OnlineCounts> {
        let mut c = self.counts;
        c += self.trial_counts();
        Some(c)
    }
}
