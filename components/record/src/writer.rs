//! Writing an MCAP file of dtp traffic.
//!
//! - **Channels**: one per key received, topic = the zenoh key, message
//!   encoding `json`, schema encoding `jsonschema` with the message's schema
//!   from the protocol (`dtp_interfaces::codec::describe`); channel metadata
//!   `dtp.type` names the message. A payload that does not decode with the one
//!   codec (or a key that is not dtp's) goes, as received, to a channel of
//!   the same key without schema, metadata `dtp.malformed` / `dtp.unknown`,
//!   and is counted. Two derived channels carry the Foxglove scene
//!   (`/<prefix>/<robot>/tf`, `/<prefix>/<robot>/scene`; see
//!   [`crate::scene`]); their topics start with `/`, which no zenoh key can,
//!   and `dtp replay` skips them.
//! - **Times**: log time = receive time (ns since the Unix epoch, kept
//!   monotonic within the file), publish time = the message's own `t` on the
//!   active clock ([`crate::topics::stamp`]); a message without one (horizon,
//!   disturbance) gets the newest `t` seen before it arrived.
//! - **Chunks**: zstd-compressed chunks of at most `chunk_bytes`
//!   (uncompressed), each built in memory and written whole
//!   (`disable_seeking`), and a chunk is closed at least every `flush_every`
//!   of wall time. A file cut by SIGKILL therefore holds every chunk closed
//!   before the cut, readable without the summary; only the summary, the
//!   final statistics and the messages of the open chunk are lost.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use dtp_interfaces::{codec, Keys, Msg, Topic};
use serde::{Deserialize, Serialize};

use crate::meta::{self, RunInfo};
use crate::scene::Scene;
use crate::topics::{nanos, stamp, topic_of};

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: MCAP: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error(transparent)]
    Keys(#[from] dtp_interfaces::KeyError),
    #[error(transparent)]
    Peer(#[from] dtp_peer::PeerError),
}

/// How the file is written.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteOptions {
    /// Target uncompressed size of a chunk, bytes.
    pub chunk_bytes: u64,
    /// Close the open chunk at least this often (wall time).
    pub flush_every: Duration,
    /// Scene messages per second of the system's time; 0 = no scene.
    pub scene_hz: f64,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            chunk_bytes: 1 << 20,
            flush_every: Duration::from_secs(1),
            scene_hz: crate::scene::DEFAULT_HZ,
        }
    }
}

/// What a recording received, kept and lost (stored as the `dtp.recording`
/// metadata record and printed by `dtp record`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Samples the subscriber received.
    pub received: u64,
    /// Samples written (= received − dropped).
    pub written: u64,
    /// Samples lost because the queue to the writer was full.
    pub dropped: u64,
    /// Written samples that did not decode (kept as received).
    pub malformed: u64,
    /// Written samples on keys that are not dtp's.
    pub unknown: u64,
    /// Scene messages (transforms + scene updates) derived.
    pub scene_messages: u64,
    /// Samples written per key.
    pub per_key: BTreeMap<String, u64>,
    /// Newest joint state time, s.
    pub last_t: f64,
    /// Whether a clock key was seen (the system ran in lockstep).
    pub lockstep: bool,
    /// Size of the finished file, bytes.
    pub file_bytes: u64,
}

struct Chan {
    id: u16,
    seq: u32,
}

struct KeyChans {
    topic: Option<Topic>,
    /// Known, malformed, unknown.
    by_kind: [Option<Chan>; 3],
}

/// An open MCAP file receiving dtp samples.
pub struct McapSink {
    path: PathBuf,
    w: mcap::Writer<BufWriter<File>>,
    keys: Keys,
    schemas: serde_json::Map<String, serde_json::Value>,
    schema_ids: HashMap<&'static str, u16>,
    /// Per key: its dtp topic (looked up once) and its channels by kind.
    channels: HashMap<String, KeyChans>,
    scene: Option<Scene>,
    scene_chans: Option<(u16, u16)>,
    scene_seq: u32,
    latest_t: f64,
    last_log: u64,
    last_flush: Instant,
    flush_every: Duration,
    stats: Stats,
}

const KNOWN: u8 = 0;
const MALFORMED: u8 = 1;
const UNKNOWN: u8 = 2;

impl McapSink {
    /// Creates `path` and writes the run's metadata and attachments.
    pub fn create(
        path: &Path,
        info: &RunInfo,
        opts: &WriteOptions,
        started_unix_ns: u64,
    ) -> Result<McapSink, RecordError> {
        let io = |source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mc = |source| RecordError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(opts.chunk_bytes.max(1024)))
            .disable_seeking(true)
            .profile("")
            .library(format!("dtp-record {}", meta::VERSION))
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(mc)?;
        w.write_metadata(&mcap::records::Metadata {
            name: meta::META_RUN.into(),
            metadata: info.metadata(started_unix_ns),
        })
        .map_err(mc)?;
        let params = serde_json::to_vec_pretty(&info.params).map_err(|e| RecordError::Invalid {
            path: path.to_path_buf(),
            reason: format!("params: {e}"),
        })?;
        let mut attach = |name: &str, media: &str, data: Vec<u8>| {
            w.attach(&mcap::Attachment {
                log_time: started_unix_ns,
                create_time: started_unix_ns,
                name: name.into(),
                media_type: media.into(),
                data: data.into(),
            })
        };
        attach(meta::ATTACH_PARAMS, "application/json", params).map_err(mc)?;
        if let Some(sc) = &info.scenario {
            let text = serde_json::to_vec_pretty(sc).unwrap_or_default();
            attach(meta::ATTACH_SCENARIO, "application/json", text).map_err(mc)?;
        }
        attach(
            meta::ATTACH_URDF,
            "application/xml",
            info.urdf.clone().into_bytes(),
        )
        .map_err(mc)?;
        let keys = Keys::new(&info.prefix, &info.robot)?;
        let schemas = codec::message_schemas();
        let scene = if opts.scene_hz > 0.0 {
            let r = &info.params.robot;
            match Scene::new(&info.urdf, &r.base, &r.tip, opts.scene_hz) {
                Ok(s) => Some(s),
                Err(e) => {
                    tracing::warn!("no Foxglove scene: the URDF does not load: {e}");
                    None
                }
            }
        } else {
            None
        };
        Ok(McapSink {
            path: path.to_path_buf(),
            w,
            keys,
            schemas,
            schema_ids: HashMap::new(),
            channels: HashMap::new(),
            scene,
            scene_chans: None,
            scene_seq: 0,
            latest_t: 0.0,
            last_log: 0,
            last_flush: Instant::now(),
            flush_every: opts.flush_every,
            stats: Stats::default(),
        })
    }

    fn mc(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn channel(
        &mut self,
        key: &str,
        kind: u8,
        topic: Option<Topic>,
        json: bool,
    ) -> Result<u16, RecordError> {
        if let Some(c) = self
            .channels
            .get(key)
            .and_then(|k| k.by_kind[kind as usize].as_ref())
        {
            return Ok(c.id);
        }
        let mut md = BTreeMap::new();
        let schema_id = match (kind, topic) {
            (KNOWN, Some(t)) => {
                let name = dtp_interfaces::Msg::type_name(t);
                md.insert("dtp.type".to_string(), name.to_string());
                match self.schema_ids.get(name) {
                    Some(id) => *id,
                    None => {
                        let data = serde_json::to_vec(
                            self.schemas.get(name).unwrap_or(&serde_json::Value::Null),
                        )
                        .unwrap_or_default();
                        let id = self
                            .w
                            .add_schema(name, "jsonschema", &data)
                            .map_err(|e| self.mc(e))?;
                        self.schema_ids.insert(name, id);
                        id
                    }
                }
            }
            (MALFORMED, _) => {
                md.insert("dtp.malformed".into(), "true".into());
                0
            }
            _ => {
                md.insert("dtp.unknown".into(), "true".into());
                0
            }
        };
        let enc = if json {
            "json"
        } else {
            "application/octet-stream"
        };
        let id = self
            .w
            .add_channel(schema_id, key, enc, &md)
            .map_err(|e| self.mc(e))?;
        let keys = &self.keys;
        let k = self
            .channels
            .entry(key.to_string())
            .or_insert_with(|| KeyChans {
                topic: topic_of(keys, key),
                by_kind: [None, None, None],
            });
        k.by_kind[kind as usize] = Some(Chan { id, seq: 0 });
        Ok(id)
    }

    fn put(
        &mut self,
        key: &str,
        kind: u8,
        id: u16,
        log: u64,
        publish: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let c = self
            .channels
            .get_mut(key)
            .and_then(|k| k.by_kind[kind as usize].as_mut())
            .ok_or_else(|| RecordError::Invalid {
                path: self.path.clone(),
                reason: format!("no channel for {key}"),
            })?;
        c.seq = c.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: c.seq,
            log_time: log,
            publish_time: publish,
        };
        self.w
            .write_to_known_channel(&header, data)
            .map_err(|e| self.mc(e))
    }

    /// Writes one sample received on `key` at `recv_unix_ns` (and, for a
    /// joint state due for one, a scene).
    pub fn write(
        &mut self,
        key: &str,
        payload: &[u8],
        recv_unix_ns: u64,
    ) -> Result<(), RecordError> {
        let log = recv_unix_ns.max(self.last_log);
        self.last_log = log;
        self.stats.received += 1;
        self.stats.written += 1;
        match self.stats.per_key.get_mut(key) {
            Some(n) => *n += 1,
            None => {
                self.stats.per_key.insert(key.to_string(), 1);
            }
        }
        let topic = match self.channels.get(key) {
            Some(k) => k.topic,
            None => topic_of(&self.keys, key),
        };
        let decoded = topic.map(|t| Msg::decode(t, payload));
        match decoded {
            Some(Ok(m)) => {
                let t = stamp(&m);
                if let Some(t) = t {
                    if t > self.latest_t {
                        self.latest_t = t;
                    }
                }
                let publish = nanos(t.unwrap_or(self.latest_t));
                let topic = m.topic();
                if topic == Topic::Clock {
                    self.stats.lockstep = true;
                }
                if let Msg::JointState(j) = &m {
                    self.stats.last_t = self.stats.last_t.max(j.t);
                }
                let id = self.channel(key, KNOWN, Some(topic), true)?;
                self.put(key, KNOWN, id, log, publish, payload)?;
                self.scene_of(&m, log)?;
            }
            other => {
                let kind = if matches!(other, Some(Err(_))) {
                    self.stats.malformed += 1;
                    MALFORMED
                } else {
                    self.stats.unknown += 1;
                    UNKNOWN
                };
                let json = serde_json::from_slice::<serde_json::Value>(payload).is_ok();
                let id = self.channel(key, kind, None, json)?;
                let publish = nanos(self.latest_t);
                self.put(key, kind, id, log, publish, payload)?;
            }
        }
        self.flush_if_due()
    }

    /// Closes the open chunk if `flush_every` has passed since the last.
    pub fn flush_if_due(&mut self) -> Result<(), RecordError> {
        if self.last_flush.elapsed() >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    fn scene_of(&mut self, m: &Msg, log: u64) -> Result<(), RecordError> {
        let Some(frame) = self.scene.as_mut().and_then(|s| s.update(m, log)) else {
            return Ok(());
        };
        let (tf, sc) = match self.scene_chans {
            Some(c) => c,
            None => {
                let base = format!("/{}", self.keys);
                let mut md = BTreeMap::new();
                md.insert("dtp.derived".to_string(), "scene".to_string());
                let tf_schema = serde_json::to_vec(&crate::foxglove::frame_transforms_schema())
                    .unwrap_or_default();
                let sc_schema =
                    serde_json::to_vec(&crate::foxglove::scene_update_schema()).unwrap_or_default();
                let a = self
                    .w
                    .add_schema(crate::foxglove::FRAME_TRANSFORMS, "jsonschema", &tf_schema)
                    .map_err(|e| self.mc(e))?;
                let b = self
                    .w
                    .add_schema(crate::foxglove::SCENE_UPDATE, "jsonschema", &sc_schema)
                    .map_err(|e| self.mc(e))?;
                let tf = self
                    .w
                    .add_channel(a, &format!("{base}/tf"), "json", &md)
                    .map_err(|e| self.mc(e))?;
                let sc = self
                    .w
                    .add_channel(b, &format!("{base}/scene"), "json", &md)
                    .map_err(|e| self.mc(e))?;
                self.scene_chans = Some((tf, sc));
                (tf, sc)
            }
        };
        let publish = nanos(frame.t);
        self.scene_seq = self.scene_seq.wrapping_add(1);
        for (id, data) in [
            (tf, serde_json::to_vec(&frame.transforms)),
            (sc, serde_json::to_vec(&frame.update)),
        ] {
            let data = data.map_err(|e| RecordError::Invalid {
                path: self.path.clone(),
                reason: format!("scene: {e}"),
            })?;
            let header = mcap::records::MessageHeader {
                channel_id: id,
                sequence: self.scene_seq,
                log_time: log,
                publish_time: publish,
            };
            self.w
                .write_to_known_channel(&header, &data)
                .map_err(|e| self.mc(e))?;
            self.stats.scene_messages += 1;
        }
        Ok(())
    }

    /// Closes the open chunk and flushes it to the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.last_flush = Instant::now();
        self.w.flush().map_err(|e| self.mc(e))
    }

    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// Writes the statistics (with `dropped` samples lost before the
    /// writer) and the summary; returns the statistics.
    pub fn finish(mut self, dropped: u64) -> Result<Stats, RecordError> {
        self.stats.dropped = dropped;
        self.stats.received += dropped;
        let mut md = BTreeMap::new();
        let v = serde_json::to_value(&self.stats).unwrap_or_default();
        if let Some(o) = v.as_object() {
            for (k, v) in o {
                if k == "file_bytes" {
                    continue;
                }
                let s = match v {
                    serde_json::Value::String(s) => s.clone(),
                    other => other.to_string(),
                };
                md.insert(k.clone(), s);
            }
        }
        self.w
            .write_metadata(&mcap::records::Metadata {
                name: meta::META_STATS.into(),
                metadata: md,
            })
            .map_err(|e| self.mc(e))?;
        self.w.finish().map_err(|e| self.mc(e))?;
        let mut buf = self.w.into_inner();
        std::io::Write::flush(&mut buf).map_err(|source| RecordError::Io {
            path: self.path.clone(),
            source,
        })?;
        drop(buf);
        self.stats.file_bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        Ok(self.stats)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dtp_interfaces::{Clock, Disturbance, DisturbanceKind, JointState};

    /// Written and read back: channels per key with the protocol's schema,
    /// malformed and foreign payloads kept apart and counted, publish times
    /// from the messages (the newest t for a disturbance), log times
    /// monotonic even if the receive clock is not.
    #[test]
    fn round_trip() {
        let dir = std::env::temp_dir().join(format!("dtp-record-rt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("rt.mcap");
        let info = RunInfo {
            prefix: "dtp".into(),
            robot: "arm6".into(),
            key_expr: "dtp/arm6/**".into(),
            time: Some(dtp_interfaces::TimeMode::Sim),
            params: dtp_params::Params::default(),
            scenario: dtp_scenario::Scenario::builtin("free"),
            urdf: dtp_robot::arm6::URDF.into(),
            writer: "test".into(),
            version: meta::VERSION.into(),
        };
        let mut w = McapSink::create(&path, &info, &WriteOptions::default(), 1000).unwrap();
        let js = Msg::JointState(JointState {
            t: 0.5,
            seq: 500,
            q: dtp_robot::arm6::HOME_Q.to_vec().into(),
            qd: vec![0.0; 6].into(),
            tau: vec![].into(),
            interaction_force: [0.0; 3],
            interaction_torque: [0.0; 3],
        });
        let d = Msg::Disturbance(Disturbance {
            t_start: 3.0,
            t_end: 4.0,
            kind: DisturbanceKind::Push {
                force: [1.0, 0.0, 0.0],
                ramp: 0.0,
            },
        });
        w.write("dtp/arm6/joint_state", &js.encode().unwrap(), 2000)
            .unwrap();
        w.write("dtp/arm6/disturbance", &d.encode().unwrap(), 1500)
            .unwrap();
        w.write("dtp/arm6/clock", b"{\"schema\": 2, \"t\": null}", 3000)
            .unwrap();
        w.write("dtp/arm6/other", b"\x00\x01", 4000).unwrap();
        let c = Msg::Clock(Clock { t: 0.6 });
        w.write("dtp/arm6/clock", &c.encode().unwrap(), 5000)
            .unwrap();
        let st = w.finish(0).unwrap();
        assert_eq!((st.written, st.malformed, st.unknown), (5, 1, 1));
        assert_eq!(st.scene_messages, 2);
        let back = crate::read(&path).unwrap();
        assert!(back.truncated.is_none());
        assert_eq!(back.scenario.unwrap().name, "free");
        assert_eq!(back.params.unwrap(), info.params);
        assert_eq!(back.run["time"], "sim");
        let e: Vec<_> = back
            .entries
            .iter()
            .filter(|e| !e.topic.starts_with('/'))
            .map(|e| (e.topic.as_str(), e.log_time, e.publish_time))
            .collect();
        assert_eq!(
            e,
            [
                ("dtp/arm6/joint_state", 2000, 500_000_000),
                ("dtp/arm6/disturbance", 2000, 500_000_000),
                ("dtp/arm6/clock", 3000, 500_000_000),
                ("dtp/arm6/other", 4000, 500_000_000),
                ("dtp/arm6/clock", 5000, 600_000_000),
            ]
        );
        assert_eq!(back.recording.joints.len(), 1);
        assert_eq!(back.counts["/dtp/arm6/tf"], 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
