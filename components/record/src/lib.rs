//! `dtp-record`: record, replay and look at dtp traffic.
//!
//! - [`recorder`]: a zenoh subscriber → bounded queue → writer thread
//!   recording a running system into an MCAP file ([`writer`]: channels,
//!   time stamps, chunking; [`meta`]: parameters, scenario, URDF and version
//!   stored in the file);
//! - [`reader`]: the file read back into a `dtp_interfaces::Recording`, from
//!   which the one trace rebuilding (`trace_from_lockstep` /
//!   `trace_from_realtime`) makes the report — `dtp up --record` and
//!   `dtp report` alike;
//! - [`replay`]: republishing a recording with its original timing, under
//!   another prefix, never onto a live robot's actuation keys by accident;
//! - [`scene`], [`foxglove`]: what Foxglove's 3D panel draws (frame
//!   transforms from forward kinematics, link geometry, reference and actual
//!   tip, the predictive horizon), in Foxglove's JSON schemas;
//! - [`live`]: the same channels served live over the Foxglove WebSocket
//!   protocol (`dtp view`).
//!
//! See README.md next to this crate ("Record, replay and look").

pub mod foxglove;
pub mod live;
pub mod meta;
pub mod reader;
pub mod recorder;
pub mod replay;
pub mod scene;
pub mod topics;
pub mod writer;

pub use meta::RunInfo;
pub use reader::{read, Entry, Loaded};
pub use recorder::Recorder;
pub use writer::{McapSink, RecordError, Stats, WriteOptions};
