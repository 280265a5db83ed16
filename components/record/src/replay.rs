//! Republishing a recording on zenoh with its original timing (log-time
//! spacing, or `speed` times faster), under another prefix by default.
//!
//! Safety: the actuation keys ([`crate::topics::ACTUATION`]: torque,
//! reference, horizon, active goal, disturbance) are held back whenever the
//! target namespace is the recording's own or has live dtp peers (their
//! `…/ready/*` liveliness tokens), unless `allow_actuation` is set: a replay
//! cannot move an arm by accident. The derived scene channels are never
//! republished (a viewer rebuilds them).

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use dtp_interfaces::Keys;
use serde::Serialize;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::reader::Loaded;
use crate::topics::{is_actuation, leaf};
use crate::writer::RecordError;

/// Which messages go where.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// (index into `Loaded::entries`, target key), in file order.
    pub items: Vec<(usize, String)>,
    /// Messages held back per original key (actuation keys).
    pub held_back: BTreeMap<String, u64>,
    /// Messages not republished per original topic (scene, other namespaces).
    pub skipped: BTreeMap<String, u64>,
}

/// Which messages of `rec` to republish under `target`. `guard`: hold back
/// actuation keys (the target is the recording's namespace or live).
pub fn plan(rec: &Loaded, target: &Keys, guard: bool) -> Result<Plan, RecordError> {
    let orig = Keys::new(rec.prefix(), rec.robot())?;
    let mut p = Plan {
        items: Vec::new(),
        held_back: BTreeMap::new(),
        skipped: BTreeMap::new(),
    };
    for (i, e) in rec.entries.iter().enumerate() {
        let Some(l) = leaf(&orig, &e.topic) else {
            *p.skipped.entry(e.topic.clone()).or_default() += 1;
            continue;
        };
        if guard && e.dtp.is_some_and(is_actuation) {
            *p.held_back.entry(e.topic.clone()).or_default() += 1;
            continue;
        }
        p.items.push((i, format!("{target}/{l}")));
    }
    Ok(p)
}

/// Whether `target` must be guarded: it is `rec`'s own namespace, or dtp
/// peers are alive under it.
pub fn must_guard(session: &zenoh::Session, rec: &Loaded, target: &Keys) -> bool {
    let own = format!("{}/{}", rec.prefix(), rec.robot()) == target.to_string();
    own || !dtp_peer::link::peers_alive(session, target, Duration::from_millis(500)).is_empty()
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReplayStats {
    pub published: u64,
    pub held_back: BTreeMap<String, u64>,
    pub skipped: BTreeMap<String, u64>,
    /// Wall time of the replay, s, and the recording's span of log time, s.
    pub wall_s: f64,
    pub recorded_span_s: f64,
    /// Largest lateness of a put against its due time, s.
    pub max_late_s: f64,
    pub interrupted: bool,
}

/// Publishes `plan` with the recorded spacing divided by `speed` (`speed`
/// ≤ 0 or infinite: as fast as possible) until done or `stop` is set.
pub fn run(
    session: &zenoh::Session,
    rec: &Loaded,
    plan: &Plan,
    speed: f64,
    stop: &AtomicBool,
) -> Result<ReplayStats, RecordError> {
    let mut pubs: HashMap<&str, zenoh::pubsub::Publisher<'static>> = HashMap::new();
    for (_, key) in &plan.items {
        if pubs.contains_key(key.as_str()) {
            continue;
        }
        let p = session
            .declare_publisher(key.clone())
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|source| dtp_peer::PeerError::Declare {
                what: "a replay publisher",
                key: key.clone(),
                source,
            })?;
        pubs.insert(key.as_str(), p);
    }
    let mut st = ReplayStats {
        held_back: plan.held_back.clone(),
        skipped: plan.skipped.clone(),
        ..ReplayStats::default()
    };
    let Some(&(first, _)) = plan.items.first() else {
        return Ok(st);
    };
    let l0 = rec.entries[first].log_time;
    let paced = speed.is_finite() && speed > 0.0;
    let start = Instant::now();
    for (i, key) in &plan.items {
        if stop.load(Ordering::Relaxed) {
            st.interrupted = true;
            break;
        }
        let e = &rec.entries[*i];
        let offset = e.log_time.saturating_sub(l0) as f64 * 1e-9;
        st.recorded_span_s = offset;
        if paced {
            let due = Duration::from_secs_f64(offset / speed);
            loop {
                let now = start.elapsed();
                if now >= due {
                    st.max_late_s = st.max_late_s.max((now - due).as_secs_f64());
                    break;
                }
                let left = due - now;
                if left > Duration::from_micros(1500) {
                    std::thread::sleep(left - Duration::from_micros(1000));
                } else {
                    std::thread::yield_now();
                }
            }
        }
        if let Some(p) = pubs.get(key.as_str()) {
            if let Err(e) = p.put(e.data.clone()).wait() {
                tracing::warn!("replay put on {key} failed: {e}");
            } else {
                st.published += 1;
            }
        }
    }
    st.wall_s = start.elapsed().as_secs_f64();
    Ok(st)
}
