//! Recording a running system: one zenoh subscriber on a key expression,
//! whose callback only copies the sample into a bounded queue (never
//! blocking zenoh's receive path), and a writer thread that decodes, writes
//! the MCAP file and derives the scene. When the queue is full a sample is
//! dropped and counted (the count goes into the file's statistics and
//! `dtp record`'s summary), so a slow disk can never stall the control loop.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, TryRecvError, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use zenoh::Wait;

use crate::meta::RunInfo;
use crate::writer::{McapSink, RecordError, Stats, WriteOptions};

/// Default capacity of the queue between the subscriber and the writer,
/// samples (≈ 20 s of every key at 1 kHz).
pub const DEFAULT_QUEUE: usize = 1 << 16;

/// Nanoseconds since the Unix epoch, monotonic: the wall clock read once at
/// start plus a monotonic clock since (a wall clock step during a recording
/// cannot reorder log times).
#[derive(Debug, Clone, Copy)]
pub struct RecvClock {
    start: Instant,
    start_unix_ns: u64,
}

impl RecvClock {
    pub fn new() -> RecvClock {
        let unix = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        RecvClock {
            start: Instant::now(),
            start_unix_ns: unix,
        }
    }

    pub fn start_unix_ns(&self) -> u64 {
        self.start_unix_ns
    }

    pub fn now_ns(&self) -> u64 {
        self.start_unix_ns + self.start.elapsed().as_nanos() as u64
    }
}

impl Default for RecvClock {
    fn default() -> Self {
        Self::new()
    }
}

struct Item {
    key: String,
    payload: Vec<u8>,
    ns: u64,
}

/// A recording in progress.
pub struct Recorder {
    path: PathBuf,
    sub: Option<zenoh::pubsub::Subscriber<()>>,
    dropped: Arc<AtomicU64>,
    queued: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    last_t: Arc<AtomicU64>,
    lockstep: Arc<AtomicBool>,
    writer: Option<JoinHandle<Result<Stats, RecordError>>>,
}

impl Recorder {
    /// Creates `path`, subscribes `session` to `info.key_expr` and starts
    /// writing.
    pub fn start(
        session: &zenoh::Session,
        path: &Path,
        info: &RunInfo,
        opts: &WriteOptions,
        queue: usize,
    ) -> Result<Recorder, RecordError> {
        let clock = RecvClock::new();
        let sink = McapSink::create(path, info, opts, clock.start_unix_ns())?;
        let (tx, rx) = sync_channel::<Item>(queue.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        let queued = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let last_t = Arc::new(AtomicU64::new(0f64.to_bits()));
        let lockstep = Arc::new(AtomicBool::new(false));
        let (d, q) = (dropped.clone(), queued.clone());
        let sub = session
            .declare_subscriber(info.key_expr.clone())
            .callback(move |sample| {
                let item = Item {
                    key: sample.key_expr().as_str().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                    ns: clock.now_ns(),
                };
                match tx.try_send(item) {
                    Ok(()) => {
                        q.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TrySendError::Full(_)) => {
                        d.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TrySendError::Disconnected(_)) => {}
                }
            })
            .wait()
            .map_err(|source| dtp_peer::PeerError::Declare {
                what: "the recorder's subscriber",
                key: info.key_expr.clone(),
                source,
            })?;
        let shared = Shared {
            stop: stop.clone(),
            last_t: last_t.clone(),
            lockstep: lockstep.clone(),
            dropped: dropped.clone(),
        };
        let writer = std::thread::Builder::new()
            .name("dtp-record-writer".into())
            .spawn(move || write_loop(sink, rx, &shared))
            .map_err(|source| RecordError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Recorder {
            path: path.to_path_buf(),
            sub: Some(sub),
            dropped,
            queued,
            stop,
            last_t,
            lockstep,
            writer: Some(writer),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Newest joint-state time written, s.
    pub fn last_t(&self) -> f64 {
        f64::from_bits(self.last_t.load(Ordering::Relaxed))
    }

    /// Whether a clock key was seen (lockstep).
    pub fn lockstep(&self) -> bool {
        self.lockstep.load(Ordering::Relaxed)
    }

    /// Samples queued so far and dropped (queue full) so far.
    pub fn counts(&self) -> (u64, u64) {
        (
            self.queued.load(Ordering::Relaxed),
            self.dropped.load(Ordering::Relaxed),
        )
    }

    /// Unsubscribes, writes what is queued, closes the file.
    pub fn stop(mut self) -> Result<Stats, RecordError> {
        self.finish()
    }

    fn finish(&mut self) -> Result<Stats, RecordError> {
        if let Some(sub) = self.sub.take() {
            // After undeclaring no callback runs any more, so everything
            // received is in the queue.
            let _ = sub.undeclare().wait();
        }
        self.stop.store(true, Ordering::Relaxed);
        let dropped = self.dropped.load(Ordering::Relaxed);
        match self.writer.take() {
            Some(h) => match h.join() {
                Ok(r) => r.map(|mut s| {
                    s.dropped = dropped;
                    s.received = s.written + dropped;
                    s
                }),
                Err(_) => Err(RecordError::Invalid {
                    path: self.path.clone(),
                    reason: "the writer thread panicked".into(),
                }),
            },
            None => Err(RecordError::Invalid {
                path: self.path.clone(),
                reason: "already stopped".into(),
            }),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.writer.is_some() {
            if let Err(e) = self.finish() {
                tracing::warn!("recording {}: {e}", self.path.display());
            }
        }
    }
}

/// What the writer thread shares with the [`Recorder`].
struct Shared {
    stop: Arc<AtomicBool>,
    last_t: Arc<AtomicU64>,
    lockstep: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
}

fn write_loop(mut sink: McapSink, rx: Receiver<Item>, sh: &Shared) -> Result<Stats, RecordError> {
    // Drain in batches and sleep between them rather than blocking on the
    // queue: a blocked receiver costs a futex wake-up per sample on both
    // sides (measured: most of the writer's CPU at 1 kHz × every key).
    loop {
        let stopping = sh.stop.load(Ordering::Relaxed);
        let mut n = 0;
        loop {
            match rx.try_recv() {
                Ok(item) => {
                    sink.write(&item.key, &item.payload, item.ns)?;
                    n += 1;
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    return sink.finish(sh.dropped.load(Ordering::Relaxed));
                }
            }
        }
        if n > 0 {
            let s = sink.stats();
            sh.last_t.store(s.last_t.to_bits(), Ordering::Relaxed);
            if s.lockstep {
                sh.lockstep.store(true, Ordering::Relaxed);
            }
        }
        if stopping {
            // The subscriber was gone before this last drain.
            break;
        }
        sink.flush_if_due()?;
        std::thread::sleep(BATCH);
    }
    sink.finish(sh.dropped.load(Ordering::Relaxed))
}

/// How long the writer sleeps between drains of the queue.
const BATCH: Duration = Duration::from_millis(5);

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dtp_interfaces::{Clock, Keys, Msg};

    fn info(keys: &Keys) -> RunInfo {
        RunInfo {
            prefix: "dtp".into(),
            robot: "arm6".into(),
            key_expr: keys.all(),
            time: None,
            params: dtp_params::Params::default(),
            scenario: None,
            urdf: dtp_robot::arm6::URDF.into(),
            writer: "test".into(),
            version: crate::meta::VERSION.into(),
        }
    }

    /// A queue too small for a burst: what cannot be kept is counted, and
    /// written + dropped = published, in the stats and in the file.
    #[test]
    fn a_full_queue_drops_and_counts() {
        let session = dtp_peer::session::ZenohArgs::loopback(None, &[])
            .open()
            .unwrap();
        let keys = Keys::default();
        let dir = std::env::temp_dir().join(format!("dtp-record-drop-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("drop.mcap");
        let rec =
            Recorder::start(&session, &path, &info(&keys), &WriteOptions::default(), 4).unwrap();
        let publisher = session.declare_publisher(keys.clock()).wait().unwrap();
        let n = 5000u64;
        for k in 0..n {
            let m = Msg::Clock(Clock { t: k as f64 * 1e-3 });
            publisher.put(m.encode().unwrap()).wait().unwrap();
        }
        let st = rec.stop().unwrap();
        assert_eq!(st.written + st.dropped, n, "{st:?}");
        assert!(
            st.dropped > 0,
            "a 4-sample queue kept up with a burst of {n}?"
        );
        let back = crate::read(&path).unwrap();
        let file = back.stats.unwrap();
        assert_eq!(file["dropped"], st.dropped.to_string());
        assert_eq!(file["written"], st.written.to_string());
        assert_eq!(back.counts["dtp/arm6/clock"], st.written);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
