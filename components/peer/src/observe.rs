//! An observer: a session that records a run's traffic into a
//! [`Recording`] (what `dtp up` and the zenoh tests summarise a run from).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dtp_interfaces::Recording;
use dtp_interfaces::{Keys, Topic};

use crate::link::{peers_alive, ready_token, subscribe};
use crate::PeerError;
use zenoh::sample::Locality;

/// The topics a trace is rebuilt from.
pub const RECORDED: [Topic; 7] = [
    Topic::JointState,
    Topic::EeState,
    Topic::Reference,
    Topic::Lock,
    Topic::Horizon,
    Topic::PlannerStatus,
    Topic::Health,
];

/// What `dtp up --watch status` observes: the planner's runs and horizons
/// (5 a second) and the peers' health (2 a second each), none of the 1 kHz
/// streams, so the arm runs as it does with nothing watching it (every
/// subscriber of a key costs its publisher a send per message).
pub const STATUS_ONLY: [Topic; 3] = [Topic::PlannerStatus, Topic::Horizon, Topic::Health];

/// The shared recording and the subscribers filling it (keep them alive).
pub struct Observer {
    pub recording: Arc<Mutex<Recording>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Observer {
    /// Subscribes `session` to the [`RECORDED`] topics.
    pub fn new(session: &zenoh::Session, keys: &Keys) -> Result<Self, PeerError> {
        Self::with_topics(session, keys, &RECORDED)
    }

    /// Subscribes `session` to `topics` only (e.g. [`STATUS_ONLY`]).
    pub fn with_topics(
        session: &zenoh::Session,
        keys: &Keys,
        topics: &[Topic],
    ) -> Result<Self, PeerError> {
        let recording = Arc::new(Mutex::new(Recording::default()));
        let mut subs = Vec::new();
        for &t in topics {
            let r = recording.clone();
            subs.push(subscribe(session, keys, t, Locality::Remote, move |m| {
                if let (Some(m), Ok(mut r)) = (m, r.lock()) {
                    r.record(&m);
                }
            })?);
        }
        Ok(Observer {
            recording,
            _subscribers: subs,
        })
    }

    /// Time of the newest joint state seen.
    pub fn last_t(&self) -> f64 {
        self.recording.lock().map(|r| r.last_t()).unwrap_or(0.0)
    }

    /// [`Recording::sim_health_t`]: what a [`STATUS_ONLY`] observer sees of
    /// the plant's progress.
    pub fn sim_health_t(&self) -> f64 {
        self.recording
            .lock()
            .map(|r| r.sim_health_t())
            .unwrap_or(0.0)
    }

    /// A copy of everything recorded so far.
    pub fn snapshot(&self) -> Recording {
        self.recording.lock().map(|r| r.clone()).unwrap_or_default()
    }
}

/// Why [`wait_then_announce`] gave up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WaitError {
    #[error("peers not ready after {timeout:?} (alive: {alive:?}, linked: {linked})")]
    NotReady {
        timeout: Duration,
        alive: Vec<String>,
        linked: usize,
    },
    #[error("aborted while waiting for the peers")]
    Aborted,
    #[error(transparent)]
    Peer(#[from] PeerError),
}

/// Waits until `peers` are alive and directly linked to `session` (while
/// `keep_waiting` says so, up to `timeout`), then declares the observer's
/// liveliness token `…/ready/<name>` (a lockstep sim waiting for it starts
/// then, so the observation starts at step 0).
pub fn wait_then_announce(
    session: &zenoh::Session,
    keys: &Keys,
    peers: &[&str],
    name: &str,
    timeout: Duration,
    keep_waiting: impl FnMut() -> bool,
) -> Result<zenoh::liveliness::LivelinessToken, WaitError> {
    let links = peers.len();
    wait_then_announce_linked(session, keys, peers, links, name, timeout, keep_waiting)
}

/// [`wait_then_announce`] for peers on `links` sessions (`dtp arm`: four
/// peers, one session).
pub fn wait_then_announce_linked(
    session: &zenoh::Session,
    keys: &Keys,
    peers: &[&str],
    links: usize,
    name: &str,
    timeout: Duration,
    mut keep_waiting: impl FnMut() -> bool,
) -> Result<zenoh::liveliness::LivelinessToken, WaitError> {
    use zenoh::Wait;
    let start = Instant::now();
    loop {
        if !keep_waiting() {
            return Err(WaitError::Aborted);
        }
        let alive = peers_alive(session, keys, Duration::from_millis(300));
        let linked = session.info().peers_zid().wait().count();
        if peers.iter().all(|p| alive.iter().any(|a| a == p)) && linked >= links {
            break;
        }
        if start.elapsed() > timeout {
            return Err(WaitError::NotReady {
                timeout,
                alive,
                linked,
            });
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(ready_token(session, keys, name)?)
}
