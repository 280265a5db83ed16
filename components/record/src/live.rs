//! `dtp view`: the same channels a recording has — every dtp key as JSON
//! with its protocol schema, and the derived Foxglove scene — served live
//! from a running system over the Foxglove WebSocket protocol (the
//! `foxglove` crate's server, subprotocol `foxglove.websocket.v1`). Open
//! Foxglove, "Open connection", `ws://HOST:PORT`.
//!
//! As in the recorder, the zenoh callback only queues (bounded, drops
//! counted); one thread decodes, builds the scene and logs to the server,
//! whose per-client queues drop the oldest messages for a slow client.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, RecvTimeoutError, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use dtp_interfaces::{codec, Keys, Msg};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema};
use zenoh::Wait;

use crate::recorder::RecvClock;
use crate::scene::Scene;
use crate::topics::topic_of;
use crate::writer::RecordError;

/// Where and what to serve.
#[derive(Debug, Clone)]
pub struct ViewOptions {
    pub host: String,
    /// 0 = any free port.
    pub port: u16,
    pub scene_hz: f64,
    /// URDF text and the chain's base and tip links.
    pub urdf: String,
    pub base: String,
    pub tip: String,
}

/// What a view session did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewStats {
    pub received: u64,
    pub dropped: u64,
    pub scenes: u64,
}

fn err(reason: impl std::fmt::Display) -> RecordError {
    RecordError::Invalid {
        path: "dtp view".into(),
        reason: reason.to_string(),
    }
}

fn channel(topic: &str, schema: Option<(&str, Vec<u8>)>) -> Result<Arc<RawChannel>, RecordError> {
    let mut b = ChannelBuilder::new(topic).message_encoding("json");
    if let Some((name, data)) = schema {
        b = b.schema(Schema::new(name, "jsonschema", data));
    }
    b.build_raw().map_err(err)
}

/// Serves until `stop` is set; `started` is told the bound port once the
/// server listens.
pub fn serve(
    session: &zenoh::Session,
    keys: &Keys,
    opts: &ViewOptions,
    stop: &AtomicBool,
    started: impl FnOnce(u16),
) -> Result<ViewStats, RecordError> {
    let server = foxglove::WebSocketServer::new()
        .name(format!("dtp {keys}"))
        .bind(opts.host.clone(), opts.port)
        .start_blocking()
        .map_err(err)?;
    started(server.port());
    let schemas = codec::message_schemas();
    let mut scene = if opts.scene_hz > 0.0 {
        Some(Scene::new(&opts.urdf, &opts.base, &opts.tip, opts.scene_hz).map_err(err)?)
    } else {
        None
    };
    let base = format!("/{keys}");
    let tf = channel(
        &format!("{base}/tf"),
        Some((
            crate::foxglove::FRAME_TRANSFORMS,
            serde_json::to_vec(&crate::foxglove::frame_transforms_schema()).unwrap_or_default(),
        )),
    )?;
    let sc = channel(
        &format!("{base}/scene"),
        Some((
            crate::foxglove::SCENE_UPDATE,
            serde_json::to_vec(&crate::foxglove::scene_update_schema()).unwrap_or_default(),
        )),
    )?;
    // Every key of the protocol is advertised from the start, so a client
    // can subscribe before the first message (health keys when first seen).
    let mut chans: HashMap<String, Arc<RawChannel>> = HashMap::new();
    for t in dtp_interfaces::Topic::ALL {
        if t == dtp_interfaces::Topic::Health {
            continue;
        }
        let key = t.key(keys);
        let name = Msg::type_name(t);
        let data = serde_json::to_vec(schemas.get(name).unwrap_or(&serde_json::Value::Null))
            .unwrap_or_default();
        chans.insert(key.clone(), channel(&key, Some((name, data)))?);
    }

    let (tx, rx) = sync_channel::<(String, Vec<u8>, u64)>(1 << 14);
    let dropped = Arc::new(AtomicU64::new(0));
    let d = dropped.clone();
    let clock = RecvClock::new();
    let sub = session
        .declare_subscriber(keys.all())
        .callback(move |s| {
            let item = (
                s.key_expr().as_str().to_string(),
                s.payload().to_bytes().into_owned(),
                clock.now_ns(),
            );
            if let Err(TrySendError::Full(_)) = tx.try_send(item) {
                d.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(err)?;
    let mut st = ViewStats::default();
    while !stop.load(Ordering::Relaxed) {
        let (key, payload, ns) = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(x) => x,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        st.received += 1;
        let topic = topic_of(keys, &key);
        if !chans.contains_key(&key) {
            let schema = topic.map(|t| {
                let name = Msg::type_name(t);
                (
                    name,
                    serde_json::to_vec(schemas.get(name).unwrap_or(&serde_json::Value::Null))
                        .unwrap_or_default(),
                )
            });
            chans.insert(key.clone(), channel(&key, schema)?);
        }
        let meta = PartialMetadata { log_time: Some(ns) };
        if let Some(c) = chans.get(&key) {
            c.log_with_meta(&payload, meta);
        }
        let (Some(t), Some(scene)) = (topic, scene.as_mut()) else {
            continue;
        };
        let Ok(m) = Msg::decode(t, &payload) else {
            continue;
        };
        if let Some(f) = scene.update(&m, ns) {
            if let (Ok(a), Ok(b)) = (
                serde_json::to_vec(&f.transforms),
                serde_json::to_vec(&f.update),
            ) {
                tf.log_with_meta(&a, meta);
                sc.log_with_meta(&b, meta);
                st.scenes += 1;
            }
        }
    }
    let _ = sub.undeclare().wait();
    st.dropped = dropped.load(Ordering::Relaxed);
    let _ = server.stop();
    Ok(st)
}
