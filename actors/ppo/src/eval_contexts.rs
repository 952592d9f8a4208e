//! Contexts for a policy under evaluation, adapted as the paper does for its context
//! data: the collection policy (the naive trot, or the trained policy that collected the
//! dynamics model's data) walks the trial's own world (its terrain draw and robot) for a
//! task's length under random commands, and the dynamics model
//! adapts its contexts on the task's own samples (S_adapt sequential rounds on 700
//! points, `Extraction::OwnSamples`). The policy then reads them for the whole episode.
//! Nothing about the trial is looked up in a bank: an OOD robot gets the contexts its own
//! data gives, which is what a context policy is meant to generalise through.

use crate::policy_eval::{policy_settings, Controller, PolicyEvalError, TrainedPolicy};
use dmcm_go1::terrain::{layout, TerrainSet};
use dmcm_go1::{
    labels, Command, CommandSchedule, NaiveTrot, Policy, PropertySet, Spawn, Spawner, Terrain, TrotParams, World,
};
use dmcm_meta::extract::{extract_contexts, Extraction, Rounds, OWN_SAMPLE_ROUNDS};
use dmcm_meta::{Learner, TaskPool, TaskSampler, TaskStore};
use dmcm_schema::{F32Array, ModelCheckpoint, Task};

/// How the context data is gathered and adapted on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContextData {
    /// Control steps of the walk on the trial's world (the paper's tasks: 2000, 40 s).
    pub steps: u64,
    /// Points adapted on (the paper: 700).
    pub points: usize,
    /// The commands walked (the collection grid's).
    pub commands: CommandSchedule,
}

impl Default for ContextData {
    fn default() -> Self {
        ContextData { steps: 2000, points: 700, commands: CommandSchedule::paper(4.0) }
    }
}

/// Where contexts come from when not the trial's own world: the checks that hand a
/// policy the contexts of another robot or ground (the paper's wrong-context table and
/// its body height against the mass context). A context adapts on the other world when
/// one of its factors is moved, so single-CAVIA's one context (terrain and robot) moves
/// with either.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContextOrigin {
    /// The robot contexts: the trial's robot carrying this payload (kg) instead.
    pub payload_kg: Option<f64>,
    /// The robot contexts: a robot of this range (one drawn per trial) instead.
    pub robot: Option<PropertySet>,
    /// The terrain contexts: this terrain (its draw per trial) instead.
    pub terrain: Option<(TerrainSet, u32)>,
}

impl ContextOrigin {
    fn moves(&self, factor: &str) -> bool {
        match factor {
            "robot" => self.payload_kg.is_some() || self.robot.is_some(),
            "terrain" => self.terrain.is_some(),
            _ => false,
        }
    }

    /// The world the moved contexts adapt on, for the trial of `world` and `seed`.
    fn world(&self, world: &World, seed: u64) -> Result<World, PolicyEvalError> {
        let bad = |e: &dyn std::fmt::Display| PolicyEvalError::World(e.to_string());
        let terrain = match self.terrain {
            Some((set, id)) => Terrain::generate(set, id, seed).map_err(|e| bad(&e))?,
            None => world.terrain.clone(),
        };
        let mut props = match self.robot {
            Some(set) => set.sample((seed >> 32) as u32, seed).1,
            None => world.props,
        };
        if let Some(kg) = self.payload_kg {
            props.payload_kg = kg;
        }
        World::new(terrain, props).map_err(|e| bad(&e))
    }
}

/// A dynamics model (a meta-learner checkpoint) that adapts a world's contexts, and the
/// policy that walks for its data.
pub struct ContextAdapter {
    learner: Learner,
    trained_on: Vec<String>,
    data: ContextData,
    walker: Box<dyn Policy>,
}

impl ContextAdapter {
    /// With the naive trot walking for the context data.
    pub fn from_checkpoint(ck: &ModelCheckpoint, data: ContextData) -> Result<ContextAdapter, PolicyEvalError> {
        ContextAdapter::with_walker(ck, data, Box::new(NaiveTrot::new(TrotParams::default())))
    }

    /// With the trained policy in `walker` walking under the commands it was trained on
    /// (e.g. the policy that collected the model's data), or the naive trot without one.
    pub fn walked_by(
        ck: &ModelCheckpoint,
        mut data: ContextData,
        walker: Option<&ModelCheckpoint>,
    ) -> Result<ContextAdapter, PolicyEvalError> {
        let Some(w) = walker else { return ContextAdapter::from_checkpoint(ck, data) };
        data.commands = policy_settings(w)?.trained_commands(data.commands);
        ContextAdapter::with_walker(ck, data, Box::new(TrainedPolicy::from_checkpoint(w)?))
    }

    /// With `walker` (e.g. the trained policy that collected the model's data, under its
    /// own command range in `data.commands`) walking for the context data.
    pub fn with_walker(
        ck: &ModelCheckpoint,
        data: ContextData,
        walker: Box<dyn Policy>,
    ) -> Result<ContextAdapter, PolicyEvalError> {
        let bad = |e: String| PolicyEvalError::Contexts(e);
        let (learner, trained_on) = Learner::from_checkpoint(ck).map_err(|e| bad(format!("{}: {e}", ck.model)))?;
        if learner.spec.contexts.is_empty() {
            return Err(bad(format!("{} has no contexts to adapt", ck.model)));
        }
        if data.steps < 2 * data.points as u64 {
            return Err(bad(format!(
                "{} context steps cannot give {} adaptation points and as many to check them on",
                data.steps, data.points
            )));
        }
        Ok(ContextAdapter { learner, trained_on, data, walker })
    }

    /// How the context data is walked and adapted on.
    pub fn data(&self) -> ContextData {
        self.data
    }

    /// The contexts' total width (what the policy's observation must end with).
    pub fn width(&self) -> usize {
        self.learner.spec.contexts.iter().map(|c| c.dim).sum()
    }

    /// The contexts' names and widths, in the order `contexts` concatenates them.
    pub fn layout(&self) -> Vec<(String, usize)> {
        self.learner.cfg.contexts.iter().map(|c| (c.name.clone(), c.dim)).collect()
    }

    /// Refuses a policy that reads other contexts than this model adapts: another total
    /// width, or (where the policy recorded what it was trained on) other names, widths or
    /// order.
    pub fn check_policy(&self, policy: &TrainedPolicy) -> Result<(), PolicyEvalError> {
        if policy.context_width() != self.width() {
            return Err(PolicyEvalError::Contexts(format!(
                "the policy reads {} context values, the dynamics model adapts {}",
                policy.context_width(),
                self.width()
            )));
        }
        let (trained, adapts) = (policy.context_layout(), self.layout());
        if !trained.is_empty() && trained != adapts.as_slice() {
            return Err(PolicyEvalError::Contexts(format!(
                "the policy was trained on contexts {trained:?}, the dynamics model adapts {adapts:?}"
            )));
        }
        Ok(())
    }

    /// The walker's task on a copy of `world` (same terrain draw and robot), seeded by
    /// `seed`, and the contexts adapted on it, concatenated in the model's order.
    pub fn contexts(&mut self, world: &World, seed: u64) -> Result<Vec<f32>, PolicyEvalError> {
        let world_err = |e: &dyn std::fmt::Display| PolicyEvalError::World(e.to_string());
        let mut copy = World::new(world.terrain.clone(), world.props).map_err(|e| world_err(&e))?;
        let lay = layout().map_err(|e| world_err(&e))?;
        let mut spawner = Spawner::new(Spawn::OnTerrain, lay, world.terrain.spec.kind, seed);
        let plan = self.data.commands.plan(self.data.steps, seed);
        let (samples, _) =
            dmcm_go1::rollout::rollout(&mut copy, self.walker.as_mut(), &plan, &mut spawner, self.data.steps, true)
                .map_err(|e| world_err(&e))?;
        if samples.len() < 2 * self.data.points {
            return Err(PolicyEvalError::Contexts(format!(
                "the context walk left {} samples in {} steps (it fell too often), fewer than 2 x {} points",
                samples.len(),
                self.data.steps,
                self.data.points
            )));
        }
        let factors = labels(&world.terrain, "trial", &world.props);
        self.contexts_on(&samples.inputs, &samples.targets, factors, seed)
    }

    /// The contexts adapted on given samples (`INPUT_DIM` inputs and `STATE_DIM` targets
    /// per row, as a collector's task holds them: a robot's own log), labelled `factors`,
    /// concatenated in the model's order. At least twice `points` rows are needed.
    pub fn contexts_on(
        &mut self,
        inputs: &[f32],
        targets: &[f32],
        factors: dmcm_schema::FactorLabels,
        seed: u64,
    ) -> Result<Vec<f32>, PolicyEvalError> {
        let world_err = |e: &dyn std::fmt::Display| PolicyEvalError::World(e.to_string());
        let n = targets.len() / dmcm_go1::world::STATE_DIM;
        if n < 2 * self.data.points || inputs.len() != n * dmcm_go1::rollout::INPUT_DIM {
            return Err(PolicyEvalError::Contexts(format!(
                "{n} rows ({} input values) to adapt on: at least 2 x {} rows of {} inputs and {} targets",
                inputs.len(),
                self.data.points,
                dmcm_go1::rollout::INPUT_DIM,
                dmcm_go1::world::STATE_DIM
            )));
        }
        let shape = |cols: usize| vec![n as u32, cols as u32];
        let array = |v: &[f32], cols| F32Array::new(shape(cols), v).map_err(|e| world_err(&e));
        let task = Task {
            task_id: "policy-eval/context-data".into(),
            factors,
            inputs: array(inputs, dmcm_go1::rollout::INPUT_DIM)?,
            targets: array(targets, dmcm_go1::world::STATE_DIM)?,
            rollout: None,
            commands: Vec::new(),
        };
        let bad = |e: &dyn std::fmt::Display| PolicyEvalError::Contexts(e.to_string());
        let mut store = TaskStore::new(self.data.points);
        store.add_task(&task).map_err(|e| bad(&e))?;
        // One task, no grid: own-sample extraction needs no other task.
        let store = std::sync::Arc::new(std::sync::RwLock::new(store));
        let pool =
            TaskPool::over_tasks(store, self.data.points, self.learner.normalizer.clone()).map_err(|e| bad(&e))?;
        self.learner.check_fits(&self.trained_on, &pool.factor_names(), pool.dims()).map_err(|e| bad(&e))?;
        let k = self.learner.spec.contexts.len();
        let at = Rounds { rounds: self.learner.cfg.eval_rounds.max(OWN_SAMPLE_ROUNDS), reset: true, chain: k };
        let mut out =
            extract_contexts(&self.learner, &pool, 1, Extraction::OwnSamples, at, seed).map_err(|e| bad(&e))?;
        let t = out.pop().ok_or_else(|| bad(&"no context was extracted"))?;
        Ok(t.contexts.iter().flat_map(|sets| sets[0].iter().copied()).collect())
    }

    /// Each of the model's contexts, in its order: its width, and whether a factor that
    /// `moves` names is one of its factors.
    pub fn moved_by(&self, moves: impl Fn(&str) -> bool) -> Vec<(usize, bool)> {
        self.learner.cfg.contexts.iter().map(|c| (c.dim, c.factors.iter().any(|f| moves(f)))).collect()
    }

    /// The contexts for the trial of `world`: each one adapted on the trial's own world,
    /// or on `origin`'s where that moves one of its factors.
    pub fn contexts_from(
        &mut self,
        world: &World,
        origin: &ContextOrigin,
        seed: u64,
    ) -> Result<Vec<f32>, PolicyEvalError> {
        let groups = self.moved_by(|f| origin.moves(f));
        if !groups.iter().any(|&(_, moved)| moved) {
            return self.contexts(world, seed);
        }
        let other = self.contexts(&origin.world(world, seed)?, seed)?;
        let own = if groups.iter().all(|&(_, moved)| moved) { other.clone() } else { self.contexts(world, seed)? };
        Ok(splice_contexts(&own, &other, &groups))
    }
}

/// The contexts of `own` (concatenated in the model's order), each `(width, moved)` of
/// `groups` that is moved taken from `other` instead.
pub fn splice_contexts(own: &[f32], other: &[f32], groups: &[(usize, bool)]) -> Vec<f32> {
    let mut out = Vec::with_capacity(own.len());
    let mut at = 0;
    for &(dim, moved) in groups {
        out.extend_from_slice(&if moved { other } else { own }[at..at + dim]);
        at += dim;
    }
    out
}

/// A context policy with its contexts adapted on each trial's own world before the trial
/// (or on another, `with_origin`).
pub struct AdaptedContextPolicy {
    policy: TrainedPolicy,
    adapter: ContextAdapter,
    origin: ContextOrigin,
}

impl AdaptedContextPolicy {
    pub fn new(policy: TrainedPolicy, adapter: ContextAdapter) -> Result<AdaptedContextPolicy, PolicyEvalError> {
        adapter.check_policy(&policy)?;
        Ok(AdaptedContextPolicy { policy, adapter, origin: ContextOrigin::default() })
    }

    /// Contexts from `origin` instead of the trial's own world.
    pub fn with_origin(self, origin: ContextOrigin) -> AdaptedContextPolicy {
        AdaptedContextPolicy { origin, ..self }
    }

    /// The contexts the policy reads now.
    pub fn contexts(&self) -> &[f32] {
        self.policy.contexts()
    }
}

impl Policy for AdaptedContextPolicy {
    fn reset(&mut self) {
        self.policy.reset();
    }
    fn act(&mut self, world: &mut World, command: &Command) -> [f64; 12] {
        self.policy.act(world, command)
    }
}

impl Controller for AdaptedContextPolicy {
    fn action_scale(&self) -> f64 {
        self.policy.action_scale()
    }
    fn prepare(&mut self, world: &World, seed: u64) -> Result<(), PolicyEvalError> {
        let c = self.adapter.contexts_from(world, &self.origin, seed)?;
        self.policy.set_contexts(c)
    }
}
