//! Every message type, every key expression and the one codec of dtp.
//!
//! The transport-free cores (planner, selector, controller, simulator) use the
//! message structs of [`msg`] directly as their inputs and outputs, so what a
//! core produces is exactly what travels on the wire. [`keys`] names where each
//! message travels; [`codec`] turns messages into bytes and back.

pub mod codec;
pub mod health;
mod interpolate;
pub mod keys;
pub mod machine;
pub mod msg;
pub mod recording;
pub mod rotation;
pub mod schedule;
pub mod topology;

pub use codec::{decode, encode, CodecError, Message, ENCODING, SCHEMA_VERSION};
pub use interpolate::interpolate;
pub use keys::{KeyError, Keys};
pub use machine::{Action, Event, Level, Machine, Msg, Query, QueryId, Reply, Service, Topic};
pub use msg::*;
pub use recording::Recording;
pub use schedule::{EeStateRate, Schedule, TimeMode, Timing};
pub use topology::{Manifest, PeerId, Topology};
