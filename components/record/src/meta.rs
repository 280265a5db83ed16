//! What a recording stores besides the traffic, so it can be reported,
//! replayed and viewed on its own: the dtp version, the keys, the clock,
//! the parameters, the scenario and the URDF.
//!
//! In the file: a metadata record `dtp` written first (strings: `version`,
//! `schema_version`, `prefix`, `robot`, `keys`, `time`, `scenario`,
//! `started_unix_ns`), attachments `params.json`, `scenario.json` (when the
//! run had one) and `robot.urdf`, and at the end a metadata record
//! `dtp.recording` with what was received, written and lost (see
//! [`crate::writer::Stats`]). A file cut short has all but the last.

use std::collections::BTreeMap;

use dtp_interfaces::{TimeMode, SCHEMA_VERSION};
use dtp_params::Params;
use dtp_scenario::Scenario;

/// Name of the first metadata record.
pub const META_RUN: &str = "dtp";
/// Name of the final metadata record (counts).
pub const META_STATS: &str = "dtp.recording";
pub const ATTACH_PARAMS: &str = "params.json";
pub const ATTACH_SCENARIO: &str = "scenario.json";
pub const ATTACH_URDF: &str = "robot.urdf";

/// The dtp version writing the file.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Everything about a run that is not traffic.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInfo {
    pub prefix: String,
    pub robot: String,
    /// The key expression recorded.
    pub key_expr: String,
    /// The active clock (`None`: not known when the recording started;
    /// the reader then infers it: simulated if a clock key was recorded).
    pub time: Option<TimeMode>,
    pub params: Params,
    pub scenario: Option<Scenario>,
    /// The URDF text of `params.robot`.
    pub urdf: String,
    /// Who wrote it (`dtp record`, `dtp up`), and its version.
    pub writer: String,
    pub version: String,
}

impl RunInfo {
    /// The `dtp` metadata record's entries.
    pub fn metadata(&self, started_unix_ns: u64) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("version".into(), self.version.clone());
        m.insert("writer".into(), self.writer.clone());
        m.insert("schema_version".into(), SCHEMA_VERSION.to_string());
        m.insert("prefix".into(), self.prefix.clone());
        m.insert("robot".into(), self.robot.clone());
        m.insert("keys".into(), self.key_expr.clone());
        m.insert(
            "time".into(),
            self.time.map_or("unknown", |t| t.as_str()).into(),
        );
        m.insert(
            "scenario".into(),
            self.scenario
                .as_ref()
                .map_or(String::new(), |s| s.name.clone()),
        );
        m.insert("started_unix_ns".into(), started_unix_ns.to_string());
        m.insert(
            "timestamps".into(),
            "log_time = receive time (ns since the Unix epoch, monotonic within the file); \
             publish_time = the message's own t on the active clock (ns), or the newest t \
             seen when it arrived for messages without one (horizon, disturbance)"
                .into(),
        );
        m
    }
}
