//! dmcm's shared vocabulary and plumbing: every actor speaks these types over these buses.
//!
//! - [`schema`]: the messages (serde types, one module per concept)
//! - [`codec`]: the one encode/decode pair (rmp-serde inside a versioned envelope)
//! - [`topics`]: the one place key expressions are built
//! - [`bus`]: the `Bus` trait, in-process and zenoh implementations, MCAP recording and replay
//! - [`actor`]: the `Actor` trait, its runtime loop, supervision and shutdown

pub mod actor;
pub mod bus;
pub mod clock;
pub mod codec;
pub mod topics;

/// The message types live in their own crate (engines use them without the buses).
pub use dmcm_schema as schema;
