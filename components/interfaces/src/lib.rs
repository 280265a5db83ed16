//! Every message type, every key expression and the one codec of dtp.
//!
//! The transport-free cores (planner, selector, controller, simulator) use the
//! message structs of [`msg`] directly as their inputs and outputs, so what a
//! core produces is exactly what travels on the wire. [`keys`] names where each
//! message travels; [`codec`] turns messages into bytes and back.

pub mod codec;
pub mod keys;
pub mod msg;

pub use codec::{decode, encode, CodecError, Message, ENCODING, SCHEMA_VERSION};
pub use keys::{KeyError, Keys};
pub use msg::*;
