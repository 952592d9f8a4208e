//! Actors: a `Clone` config separate from the state, declared outputs, a handle loop fed
//! by the runtime (control before data), supervision that restarts from the config, and
//! blocking work on dedicated threads.

mod blocking;
mod durable;
mod outputs;
mod ports;
mod retained;
mod runtime;
mod sequence;

pub use blocking::{run_blocking, Worker};
pub use outputs::Outputs;
pub use ports::{Input, InputPort, Output, OutputSpec, Schema};
pub use runtime::{run_supervised, FaultPlan, InputSpec, Supervision, Wiring};
pub use sequence::{Arrival, SeqTracker};

use crate::bus::BusError;
use crate::codec::{CodecError, Envelope};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::future::Future;

/// What an actor knows about where it runs.
#[derive(Clone, Debug)]
pub struct Ctx {
    pub run: String,
    pub kind: &'static str,
    /// Instance name in the topology; also the sender id on the wire.
    pub id: String,
    /// 0 for the first start, n after n restarts.
    pub incarnation: u32,
    /// Failures a test planned (none in a run from a topology file).
    pub faults: FaultPlan,
}

#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// A message the actor cannot use: counted and logged, and the actor keeps running.
    #[error("rejected input: {0}")]
    Rejected(#[from] CodecError),
    #[error("bus: {0}")]
    Bus(#[from] BusError),
    #[error("config: {0}")]
    Config(String),
    /// Anything else: the supervisor restarts the actor from its config.
    #[error("{0}")]
    Failed(String),
}

/// Whether a producing actor has more to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    More,
    Done,
    /// Nothing to do until a message arrives on an input; once every input has ended,
    /// `inputs_ended` is called and `produce` runs again (`Waiting` then means done).
    Waiting,
    /// Done, without waiting for the inputs to end: the actor finishes now and what still
    /// arrives is not read. For an actor in a cycle, whose upstream ends only after it
    /// (a rollout worker told by its learner that the training is over).
    Finish,
}

/// One data message handed to an actor.
pub struct Inbound<'a> {
    /// Index into the wiring's inputs this message came through.
    pub input: usize,
    pub key: &'a str,
    pub envelope: Envelope<'a>,
}

impl Inbound<'_> {
    pub fn decode<M: crate::schema::Message>(&self) -> Result<M, CodecError> {
        self.envelope.decode::<M>()
    }
}

/// An actor kind. The runtime calls `produce` until it returns `Done` (sources), hands
/// every data message to `handle` (sinks and transforms; a producer with inputs gets
/// them between its steps), then calls `finish`.
pub trait Actor: Send + Sized + 'static {
    type Config: DeserializeOwned + Clone + Send + Sync + 'static;
    /// The kind's name in topologies and topics.
    const KIND: &'static str;

    /// What survives a restart, snapshotted as msgpack (`()`: restart from the config).
    type State: Serialize + DeserializeOwned + Send;

    /// The streams this kind publishes (besides the metrics and control every actor has).
    fn outputs(cfg: &Self::Config) -> Vec<OutputSpec>;

    /// The message types this kind reads; a topology may wire any number of streams of
    /// these types into it, and nothing else. Default: no inputs.
    fn inputs(_cfg: &Self::Config) -> Vec<InputPort> {
        Vec::new()
    }

    /// Actors this config names as the senders of some of its inputs (e.g. the learner's
    /// `eval_from`); the topology parser checks each is wired into it. Default: none.
    fn named_senders(_cfg: &Self::Config) -> Vec<String> {
        Vec::new()
    }

    /// Builds a fresh actor from its config.
    fn new(cfg: &Self::Config, ctx: &Ctx) -> Result<Self, ActorError>;

    /// One step of production; sources publish here. Default: nothing to produce.
    fn produce(&mut self, _out: &Outputs) -> impl Future<Output = Result<Flow, ActorError>> + Send {
        async { Ok(Flow::Done) }
    }

    /// One data message. Default: ignore it.
    fn handle(&mut self, _msg: Inbound<'_>, _out: &Outputs) -> impl Future<Output = Result<(), ActorError>> + Send {
        async { Ok(()) }
    }

    /// Every input of messages of `schema` has ended (each upstream announced its end and
    /// everything it announced arrived; a port nobody is wired into ends at once), while
    /// inputs of other schemas may still be open: an actor that needs all of one input
    /// before it can use another (a learner's contexts before its rollouts) starts here.
    /// Called once per input port, before `inputs_ended`, and again after a restart.
    /// Default: nothing to do.
    fn input_ended(&mut self, _schema: Schema) {}

    /// Every input has ended while the actor was still producing (it returned `More` or
    /// `Waiting`): nothing more will arrive. Default: nothing to do.
    fn inputs_ended(&mut self) {}

    /// The actor's summary once all inputs ended (or a stop arrived).
    fn finish(&mut self, out: &Outputs) -> impl Future<Output = Result<serde_json::Value, ActorError>> + Send;

    /// State to carry over a restart; `None` (the default) restarts from the config alone.
    /// State built from a retained input is left out: the supervisor replays that input.
    fn snapshot(&mut self) -> Option<Self::State> {
        None
    }

    /// Whether a snapshot is due after a `produce` step. Default: after every step (a
    /// source that publishes each step must not publish the same item twice).
    fn snapshot_due(&self) -> bool {
        true
    }

    /// Takes back a snapshot after a restart.
    fn restore(&mut self, _state: Self::State) -> Result<(), ActorError> {
        Ok(())
    }
}
