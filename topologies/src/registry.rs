//! Every actor kind a topology can name, in one table: the `ActorKind` enum, the
//! topology file's `[[actor]]` entry (one optional table per kind), the list of names in
//! errors and help, and how each kind runs, are all generated from it.

use dmcm_actors::collector::{Collector, CollectorConfig};
use dmcm_actors::context_extractor::{ContextExtractor, ContextExtractorConfig};
use dmcm_actors::dataset_source::{DatasetSource, DatasetSourceConfig};
use dmcm_actors::go1_controller::{Go1Controller, Go1ControllerConfig};
use dmcm_actors::load_source::{LoadSource, LoadSourceConfig};
use dmcm_actors::meta_learner::{MetaLearner, MetaLearnerConfig};
use dmcm_actors::mujoco_robot::{MujocoRobot, MujocoRobotConfig};
use dmcm_actors::online_context::{OnlineContext, OnlineContextConfig};
use dmcm_actors::online_walker::{OnlineWalker, OnlineWalkerConfig};
use dmcm_actors::ppo_learner::{PpoLearner, PpoLearnerConfig};
use dmcm_actors::ppo_rollout_worker::{PpoRolloutWorker, RolloutWorkerConfig};
use dmcm_actors::sine_source::{SineSource, SineSourceConfig};
use dmcm_actors::task_stats::{TaskStats, TaskStatsConfig};
use dmcm_common::actor::{run_supervised, Actor, ActorError, InputPort, OutputSpec, Supervision, Wiring};
use dmcm_common::bus::Bus;
use dmcm_common::schema::ActorResult;
use serde::Deserialize;

macro_rules! actor_kinds {
    ($($variant:ident: $actor:ty, $config:ty, $table:ident, $about:literal;)*) => {
        #[derive(Clone, Debug)]
        pub enum ActorKind {
            $($variant(Box<$config>),)*
        }

        impl ActorKind {
            /// Every kind's name, as its table is spelled in a topology file.
            pub const NAMES: &'static [&'static str] = &[$(stringify!($table),)*];

            /// What each kind is, for help text: (name, one line).
            pub const ABOUT: &'static [(&'static str, &'static str)] = &[$((stringify!($table), $about),)*];

            pub fn name(&self) -> &'static str {
                match self {
                    $(ActorKind::$variant(_) => <$actor as Actor>::KIND,)*
                }
            }

            pub fn outputs(&self) -> Vec<OutputSpec> {
                match self {
                    $(ActorKind::$variant(c) => <$actor as Actor>::outputs(c),)*
                }
            }

            /// The message types this kind reads.
            pub fn inputs(&self) -> Vec<InputPort> {
                match self {
                    $(ActorKind::$variant(c) => <$actor as Actor>::inputs(c),)*
                }
            }

            /// Actors its config names as senders of its inputs.
            pub fn named_senders(&self) -> Vec<String> {
                match self {
                    $(ActorKind::$variant(c) => <$actor as Actor>::named_senders(c),)*
                }
            }

            /// Runs the actor under supervision until it finishes.
            pub async fn run(&self, wiring: Wiring, bus: &dyn Bus) -> Result<ActorResult, ActorError> {
                match self {
                    $(ActorKind::$variant(c) => run_supervised::<$actor>((**c).clone(), wiring, bus).await,)*
                }
            }
        }

        /// One `[[actor]]` table of a topology file: exactly one kind table must be present.
        #[derive(Debug, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub(crate) struct ActorEntry {
            pub name: toml::Spanned<String>,
            /// Streams read, as `actor.stream` (e.g. `source.task`).
            #[serde(default)]
            pub inputs: Vec<String>,
            /// Where a cluster run places it (a host name; informational for `dmcm actor`).
            #[serde(default)]
            pub host: Option<String>,
            #[serde(default)]
            pub restart: Option<Supervision>,
            $(#[serde(default)] $table: Option<$config>,)*
        }

        impl ActorEntry {
            /// The kinds whose tables this entry has.
            pub fn kinds(&self) -> Vec<ActorKind> {
                let mut present = Vec::new();
                $(if let Some(c) = &self.$table {
                    present.push(ActorKind::$variant(Box::new(c.clone())));
                })*
                present
            }
        }

        #[cfg(test)]
        #[test]
        fn table_names_are_the_kinds() {
            $(assert_eq!(stringify!($table), <$actor as Actor>::KIND);)*
        }
    };
}

actor_kinds! {
    SineSource: SineSource, SineSourceConfig, sine_source, "generative sine tasks labelled with their factors";
    LoadSource: LoadSource, LoadSourceConfig, load_source, "synthetic tasks of a given size, for load tests";
    DatasetSource: DatasetSource, DatasetSourceConfig, dataset_source, "plays the tasks of an MCAP recording onto the bus";
    TaskStats: TaskStats, TaskStatsConfig, task_stats, "counts tasks per sender and factor value";
    MetaLearner: MetaLearner, MetaLearnerConfig, meta_learner, "trains DMCM, CAVIA, MAML or ANIL; publishes checkpoints";
    Collector: Collector, CollectorConfig, collector, "rolls out the Go1 in MuJoCo over a terrain x robot grid";
    ContextExtractor: ContextExtractor, ContextExtractorConfig, context_extractor, "adapts terrain and robot contexts per task";
    PpoLearner: PpoLearner, PpoLearnerConfig, ppo_learner, "trains a Go1 locomotion policy with PPO, with contexts";
    PpoRolloutWorker: PpoRolloutWorker, RolloutWorkerConfig, ppo_rollout_worker, "steps Go1 worlds with a PPO learner's latest weights, sends rollouts";
    OnlineWalker: OnlineWalker, OnlineWalkerConfig, online_walker, "one Go1 walking a policy at 50 Hz; streams its transitions, reads live contexts";
    OnlineContext: OnlineContext, OnlineContextConfig, online_context, "adapts a walking robot's contexts online from its live transitions";
    Go1Controller: Go1Controller, Go1ControllerConfig, go1_controller, "the robot bridge: answers a robot's state with a policy's joint targets at 50 Hz, with a watchdog";
    MujocoRobot: MujocoRobot, MujocoRobotConfig, mujoco_robot, "a simulated Go1 that speaks the robot bridge's messages";
}

/// The help text's list of actor kinds (from the table above).
/// The actor kinds a roles file names that no actor has (a typo would grant nothing).
pub fn unknown_kinds(roles: &dmcm_common::bus::Roles) -> Vec<String> {
    let known = |k: &str| ActorKind::ABOUT.iter().any(|(n, _)| *n == k);
    let kind = |entry: &String| dmcm_common::bus::split_publisher(entry).0.to_string();
    roles.roles.iter().flat_map(|r| &r.publish_as).map(kind).filter(|k| !known(k)).collect()
}

pub fn kinds_help() -> String {
    let width = ActorKind::ABOUT.iter().map(|(n, _)| n.len()).max().unwrap_or(0);
    let lines: Vec<String> = ActorKind::ABOUT.iter().map(|(n, a)| format!("  {n:<width$}  {a}")).collect();
    format!("Actor kinds (an [[actor]] entry's kind table, e.g. [actor.meta_learner]):\n{}", lines.join("\n"))
}
