//! Typed ports: an actor kind names its streams by message type, so the schema and its
//! version come from the type (never typed by hand) and a topology that wires a stream
//! into an input of another type fails when it is parsed.

use crate::bus::Qos;
use crate::schema::Message;
use crate::topics::Plane;
use std::fmt;
use std::marker::PhantomData;

/// A message schema: the name and version a message type carries on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schema {
    pub name: &'static str,
    pub version: u16,
}

impl Schema {
    pub fn of<M: Message>() -> Schema {
        Schema { name: M::SCHEMA, version: M::VERSION }
    }

    /// Whether this is the schema of message type `M`.
    pub fn is<M: Message>(&self) -> bool {
        *self == Schema::of::<M>()
    }
}

impl fmt::Display for Schema {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} v{}", self.name, self.version)
    }
}

/// One stream an actor kind publishes, as the runtime and the topology parser see it.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputSpec {
    pub stream: String,
    pub plane: Plane,
    pub schema: Schema,
    pub qos: Qos,
}

/// A typed output stream: `Output<Task>` can only send tasks.
pub struct Output<M> {
    pub stream: &'static str,
    pub plane: Plane,
    pub qos: Qos,
    kind: PhantomData<fn(M)>,
}

impl<M: Message> Output<M> {
    pub const fn new(stream: &'static str, plane: Plane, qos: Qos) -> Self {
        Output { stream, plane, qos, kind: PhantomData }
    }

    pub fn spec(&self) -> OutputSpec {
        OutputSpec { stream: self.stream.to_string(), plane: self.plane, schema: Schema::of::<M>(), qos: self.qos }
    }
}

/// What an actor kind reads on its inputs: any number of wired streams may match one port.
#[derive(Clone, Debug, PartialEq)]
pub struct InputPort {
    pub schema: Schema,
    /// Messages of this port build state that grows with the stream (a task store): the
    /// supervisor keeps them in a log on disk instead of in snapshots, and replays the
    /// whole log into a restarted actor, which leaves that state out of its snapshot.
    pub retained: bool,
}

/// A typed input: `Input::<ModelCheckpoint>::port()`.
pub struct Input<M>(PhantomData<fn(M)>);

impl<M: Message> Input<M> {
    pub fn port() -> InputPort {
        InputPort { schema: Schema::of::<M>(), retained: false }
    }

    pub fn retained() -> InputPort {
        InputPort { schema: Schema::of::<M>(), retained: true }
    }
}
