//! Reading a dtp MCAP file back: its run information, every message in
//! file order, and the [`Recording`] the trace is rebuilt from (with
//! `dtp_scenario::trace_from_lockstep`/`trace_from_realtime`, the one way
//! from traffic to a trace).
//!
//! The file is read linearly, record by record, without its summary, so a
//! file cut short (SIGKILL, power loss) reads up to its last whole chunk:
//! [`Loaded::truncated`] then says so.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dtp_interfaces::Recording;
use dtp_interfaces::{Keys, Msg, TimeMode, Topic};
use dtp_params::Params;
use dtp_scenario::Scenario;

use crate::meta;
use crate::topics::topic_of;
use crate::writer::RecordError;

/// One message of the file.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// The channel's topic (a zenoh key, or a derived `/…` scene topic).
    pub topic: String,
    /// The dtp topic of the key (`None`: scene, unknown or malformed).
    pub dtp: Option<Topic>,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// A recording read back.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub path: PathBuf,
    /// The `dtp` metadata record.
    pub run: BTreeMap<String, String>,
    /// The `dtp.recording` statistics (missing in a file cut short).
    pub stats: Option<BTreeMap<String, String>>,
    pub params: Option<Params>,
    pub scenario: Option<Scenario>,
    pub urdf: Option<String>,
    pub entries: Vec<Entry>,
    /// Messages per channel topic.
    pub counts: BTreeMap<String, u64>,
    /// The traffic as the trace rebuilding needs it.
    pub recording: Recording,
    /// The file ended early (no footer); why reading stopped.
    pub truncated: Option<String>,
}

impl Loaded {
    pub fn prefix(&self) -> &str {
        self.run
            .get("prefix")
            .map_or(dtp_interfaces::keys::DEFAULT_PREFIX, |s| s)
    }

    pub fn robot(&self) -> &str {
        self.run
            .get("robot")
            .map_or(dtp_interfaces::keys::DEFAULT_ROBOT, |s| s)
    }

    /// The active clock of the run: as stored, else simulated if a clock
    /// key was recorded.
    pub fn time(&self) -> TimeMode {
        match self.run.get("time").map(String::as_str) {
            Some("sim") => TimeMode::Sim,
            Some("wall") => TimeMode::Wall,
            _ if self.recording_has_clock() => TimeMode::Sim,
            _ => TimeMode::Wall,
        }
    }

    fn recording_has_clock(&self) -> bool {
        self.entries.iter().any(|e| e.dtp == Some(Topic::Clock))
    }
}

/// Reads `path` (see the module doc).
pub fn read(path: &Path) -> Result<Loaded, RecordError> {
    let buf = std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let invalid = |reason: String| RecordError::Invalid {
        path: path.to_path_buf(),
        reason,
    };
    let opts = mcap::read::Options::IgnoreEndMagic.into();
    let reader = mcap::read::ChunkFlattener::new_with_options(&buf, opts)
        .map_err(|e| invalid(format!("not an MCAP file: {e}")))?;
    let mut channels: BTreeMap<u16, String> = BTreeMap::new();
    let mut run = BTreeMap::new();
    let mut stats = None;
    let mut attachments: BTreeMap<String, Vec<u8>> = BTreeMap::new();
    let mut raw: Vec<(u16, mcap::records::MessageHeader, Vec<u8>)> = Vec::new();
    let mut truncated = Some("no data end record".to_string());
    for rec in reader {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                truncated = Some(e.to_string());
                break;
            }
        };
        use mcap::records::Record;
        match rec {
            Record::Channel(c) => {
                channels.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                raw.push((header.channel_id, header, data.into_owned()));
            }
            Record::Attachment { header, data, .. } => {
                attachments.insert(header.name, data.into_owned());
            }
            Record::Metadata(m) if m.name == meta::META_RUN => run = m.metadata,
            Record::Metadata(m) if m.name == meta::META_STATS => stats = Some(m.metadata),
            Record::DataEnd(_) => {
                truncated = None;
                break;
            }
            _ => {}
        }
    }
    if run.is_empty() {
        return Err(invalid(format!(
            "no `{}` metadata: not a dtp recording",
            meta::META_RUN
        )));
    }
    let text = |name: &str| {
        attachments
            .get(name)
            .map(|b| String::from_utf8_lossy(b).into_owned())
    };
    let params = match text(meta::ATTACH_PARAMS) {
        Some(t) => Some(
            serde_json::from_str::<Params>(&t)
                .map_err(|e| invalid(format!("{}: {e}", meta::ATTACH_PARAMS)))?,
        ),
        None => None,
    };
    let scenario = match text(meta::ATTACH_SCENARIO) {
        Some(t) => Some(
            serde_json::from_str::<Scenario>(&t)
                .map_err(|e| invalid(format!("{}: {e}", meta::ATTACH_SCENARIO)))?,
        ),
        None => None,
    };
    let urdf = text(meta::ATTACH_URDF);
    let keys = Keys::new(
        run.get("prefix").map_or("dtp", |s| s),
        run.get("robot").map_or("arm6", |s| s),
    )?;
    let mut entries = Vec::with_capacity(raw.len());
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut recording = Recording::default();
    for (ch, h, data) in raw {
        let topic = channels
            .get(&ch)
            .cloned()
            .ok_or_else(|| invalid(format!("message on unknown channel {ch}")))?;
        *counts.entry(topic.clone()).or_default() += 1;
        let dtp = topic_of(&keys, &topic);
        if let Some(t) = dtp {
            // A payload that does not decode stays in the file as received
            // but is not part of the trace.
            if let Ok(m) = Msg::decode(t, &data) {
                recording.record(&m);
            }
        }
        entries.push(Entry {
            topic,
            dtp,
            log_time: h.log_time,
            publish_time: h.publish_time,
            data,
        });
    }
    Ok(Loaded {
        path: path.to_path_buf(),
        run,
        stats,
        params,
        scenario,
        urdf,
        entries,
        counts,
        recording,
        truncated,
    })
}
