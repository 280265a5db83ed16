//! Every message type, every key expression and the one codec of dtp.
//!
//! The transport-free cores (planner, selector, controller, simulator) use the
//! message structs of [`msg`] directly as their inputs and outputs, so what a
//! core produces is exactly what travels on the wire.

pub mod msg;

pub use msg::*;
