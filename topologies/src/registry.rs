//! Every actor kind a topology can name, and how to run it.

use dmcm_actors::collector::{Collector, CollectorConfig};
use dmcm_actors::context_extractor::{ContextExtractor, ContextExtractorConfig};
use dmcm_actors::load_source::{LoadSource, LoadSourceConfig};
use dmcm_actors::meta_learner::{MetaLearner, MetaLearnerConfig};
use dmcm_actors::ppo_learner::{PpoLearner, PpoLearnerConfig};
use dmcm_actors::sine_source::{SineSource, SineSourceConfig};
use dmcm_actors::task_stats::{TaskStats, TaskStatsConfig};
use dmcm_common::actor::{run_supervised, Actor, ActorError, OutputSpec, Wiring};
use dmcm_common::bus::Bus;
use dmcm_common::schema::ActorResult;

#[derive(Clone, Debug)]
pub enum ActorKind {
    SineSource(SineSourceConfig),
    LoadSource(LoadSourceConfig),
    TaskStats(TaskStatsConfig),
    MetaLearner(Box<MetaLearnerConfig>),
    Collector(Box<CollectorConfig>),
    ContextExtractor(Box<ContextExtractorConfig>),
    PpoLearner(Box<PpoLearnerConfig>),
}

impl ActorKind {
    pub const NAMES: &'static [&'static str] = &[
        SineSource::KIND,
        LoadSource::KIND,
        TaskStats::KIND,
        MetaLearner::KIND,
        Collector::KIND,
        ContextExtractor::KIND,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            ActorKind::SineSource(_) => SineSource::KIND,
            ActorKind::LoadSource(_) => LoadSource::KIND,
            ActorKind::TaskStats(_) => TaskStats::KIND,
            ActorKind::MetaLearner(_) => MetaLearner::KIND,
            ActorKind::Collector(_) => Collector::KIND,
            ActorKind::ContextExtractor(_) => ContextExtractor::KIND,
            ActorKind::PpoLearner(_) => PpoLearner::KIND,
        }
    }

    pub fn outputs(&self) -> Vec<OutputSpec> {
        match self {
            ActorKind::SineSource(c) => SineSource::outputs(c),
            ActorKind::LoadSource(c) => LoadSource::outputs(c),
            ActorKind::TaskStats(c) => TaskStats::outputs(c),
            ActorKind::MetaLearner(c) => MetaLearner::outputs(c),
            ActorKind::Collector(c) => Collector::outputs(c),
            ActorKind::ContextExtractor(c) => ContextExtractor::outputs(c),
            ActorKind::PpoLearner(c) => PpoLearner::outputs(c),
        }
    }

    /// Runs the actor under supervision until it finishes.
    pub async fn run(&self, wiring: Wiring, bus: &dyn Bus) -> Result<ActorResult, ActorError> {
        match self {
            ActorKind::SineSource(c) => run_supervised::<SineSource>(c.clone(), wiring, bus).await,
            ActorKind::LoadSource(c) => run_supervised::<LoadSource>(c.clone(), wiring, bus).await,
            ActorKind::TaskStats(c) => run_supervised::<TaskStats>(c.clone(), wiring, bus).await,
            ActorKind::MetaLearner(c) => run_supervised::<MetaLearner>((**c).clone(), wiring, bus).await,
            ActorKind::Collector(c) => run_supervised::<Collector>((**c).clone(), wiring, bus).await,
            ActorKind::ContextExtractor(c) => run_supervised::<ContextExtractor>((**c).clone(), wiring, bus).await,
            ActorKind::PpoLearner(c) => run_supervised::<PpoLearner>((**c).clone(), wiring, bus).await,
        }
    }
}
