//! Shared by the zenoh test targets (`#[path = "zenoh_harness.rs"] mod harness;`):
//! spawns real `dtp` peer processes on loopback, observes their traffic with
//! a zenoh session of its own, and bounds every wait with a timeout.
#![allow(dead_code, clippy::unwrap_used)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dtp::up::{free_ports, Launch, PeerProc, PEERS};
use dtp_interfaces::Recording;
use dtp_interfaces::{Keys, Schedule};
use dtp_params::Params;
use dtp_peer::observe::{wait_then_announce_linked, Observer};
use dtp_peer::session::ZenohArgs;
use dtp_scenario::Scenario;

/// The `dtp` executable built by `cargo build --release --workspace --bins`
/// (next to this test's `deps/` directory).
pub fn dtp_exe() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let p = dir.join("dtp");
    assert!(
        p.exists(),
        "{} not found: build the binaries first (cargo build --release --workspace --bins)",
        p.display()
    );
    p
}

/// Runs `dtp up ARGS --quiet --no-plots --stall-timeout 60 --out DIR` to
/// its end and returns the summary it printed; panics with its stderr if it
/// failed.
pub fn up(args: &[&str], dir: &Path) -> dtp_scenario::Summary {
    let out = std::process::Command::new(dtp_exe())
        .arg("up")
        .args(args)
        .args(["--quiet", "--no-plots", "--stall-timeout", "60", "--out"])
        .arg(dir)
        .output()
        .expect("run dtp up");
    assert!(
        out.status.success(),
        "dtp up {args:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("summary on stdout")
}

/// A scratch directory under the target dir, fresh for each test.
pub fn scratch(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let root = exe
        .parent()
        .and_then(Path::parent)
        .expect("target dir")
        .join("zenoh-tests");
    // Keep only the newest run of each test (its logs help when it fails).
    if let Ok(entries) = std::fs::read_dir(&root) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().to_string();
            if n.rsplit_once('-')
                .is_some_and(|(stem, pid)| stem == name && pid.parse::<u32>().is_ok())
            {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    let dir = root.join(format!("{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// A lockstep run of the four peers, started one by one.
pub struct Run {
    pub launch: Launch,
    pub params: Params,
    pub procs: HashMap<String, PeerProc>,
    pub rec: Arc<Mutex<Recording>>,
    _observer: Observer,
    pub session: dtp_peer::zenoh::Session,
    token: Option<dtp_peer::zenoh::liveliness::LivelinessToken>,
}

impl Run {
    /// Writes the scenario's parameters and opens the observer session
    /// (listening on the observer port, as `dtp up` does); lockstep.
    pub fn new(sc: &Scenario, dir: &Path) -> Run {
        Run::with_params(sc, sc.params(), dir, true)
    }

    /// The same on the wall clock (active time from now).
    pub fn new_wall(sc: &Scenario, params: Params, dir: &Path) -> Run {
        Run::with_params(sc, params, dir, false)
    }

    pub fn with_params(sc: &Scenario, params: Params, dir: &Path, lockstep: bool) -> Run {
        let path = dir.join("params.json");
        std::fs::write(&path, serde_json::to_string_pretty(&params).unwrap()).unwrap();
        let ports = free_ports(5);
        assert_eq!(ports.len(), 5, "free ports");
        let launch = Launch {
            exe: dtp_exe(),
            ports: ports.clone(),
            params: path,
            lockstep,
            epoch: if lockstep {
                0.0
            } else {
                dtp_peer::wall_now(0.0)
            },
            until: sc.run_time,
            prefix: "dtp".into(),
            robot: "arm6".into(),
            log_dir: dir.to_path_buf(),
            sim_program: None,
        };
        let keys = Keys::default();
        let others: Vec<u16> = ports.iter().copied().filter(|p| *p != ports[3]).collect();
        let session = ZenohArgs::loopback(Some(ports[3]), &others)
            .open()
            .expect("observer session");
        let observer = Observer::new(&session, &keys).expect("subscribers");
        Run {
            launch,
            params,
            procs: HashMap::new(),
            rec: observer.recording.clone(),
            _observer: observer,
            session,
            token: None,
        }
    }

    /// Once every peer is started: waits until they are up and linked to
    /// the observer, then lets the sim start (the observer's token).
    pub fn observe(&mut self) {
        let procs = &mut self.procs;
        let mut dead = None;
        let links = procs.len();
        let t = wait_then_announce_linked(
            &self.session,
            &Keys::default(),
            &PEERS,
            links,
            "up",
            Duration::from_secs(60),
            || {
                dead = procs.values_mut().find_map(|p| {
                    p.exited()
                        .map(|s| format!("{} exited with {s}:\n{}", p.name, p.log_tail(20)))
                });
                dead.is_none()
            },
        );
        if let Some(d) = dead {
            panic!("{d}");
        }
        self.token = Some(t.expect("peers ready"));
    }

    pub fn start(&mut self, name: &str) {
        let i = PEERS.iter().position(|p| *p == name).expect("peer name");
        let p = self.launch.spawn(i).expect("spawn");
        self.procs.insert(name.to_string(), p);
    }

    /// Starts the four peers as one `dtp arm` process (`dtp up --one-process`).
    pub fn start_arm(&mut self) {
        let p = self.launch.spawn_arm().expect("spawn dtp arm");
        self.procs.insert("arm".to_string(), p);
    }

    /// Kills a peer abruptly (a crash, not a clean stop).
    pub fn kill(&mut self, name: &str) {
        if let Some(mut p) = self.procs.remove(name) {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }

    pub fn last_t(&self) -> f64 {
        self.rec.lock().map(|r| r.last_t()).unwrap_or(0.0)
    }

    /// Waits until the simulated time reaches `t`; panics on timeout or if
    /// a peer exits, with its last log lines.
    pub fn wait_until(&mut self, t: f64, timeout: Duration) {
        let start = Instant::now();
        loop {
            if self.last_t() >= t - 1e-9 {
                return;
            }
            for p in self.procs.values_mut() {
                if let Some(s) = p.exited() {
                    panic!("peer {} exited with {s}:\n{}", p.name, p.log_tail(20));
                }
            }
            assert!(
                start.elapsed() < timeout,
                "simulated time stuck at {} s (waiting for {t} s) after {timeout:?}; logs in {}",
                self.last_t(),
                self.launch.log_dir.display()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until the messages of the last instants up to `t` (lockstep)
    /// have arrived, stops every peer, returns the traffic.
    pub fn finish_at(self, t: f64) -> Recording {
        let sched = Schedule::new(&self.params.timing);
        let start = Instant::now();
        while !self.rec.lock().unwrap().complete_until(&sched, t) {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "the last messages up to {t} s did not arrive; logs in {}",
                self.launch.log_dir.display()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        self.stop_all()
    }

    /// Stops every peer and returns the traffic.
    pub fn stop_all(mut self) -> Recording {
        for p in self.procs.values_mut() {
            p.stop(Duration::from_secs(3));
        }
        let r = self.rec.lock().map(|r| r.clone()).unwrap_or_default();
        r
    }
}

/// Every message of some topics in arrival order, with the arrival time
/// (restarts included: nothing is keyed by seq).
pub struct Stream {
    pub msgs: Arc<Mutex<Vec<(Instant, dtp_interfaces::Msg)>>>,
    _subs: Vec<dtp_peer::zenoh::pubsub::Subscriber<()>>,
}

impl Stream {
    pub fn new(session: &dtp_peer::zenoh::Session, topics: &[dtp_interfaces::Topic]) -> Stream {
        let msgs = Arc::new(Mutex::new(Vec::new()));
        let mut subs = Vec::new();
        for &t in topics {
            let m = msgs.clone();
            subs.push(
                dtp_peer::link::subscribe(
                    session,
                    &Keys::default(),
                    t,
                    dtp_peer::zenoh::sample::Locality::Remote,
                    move |msg| {
                        if let Some(msg) = msg {
                            m.lock().unwrap().push((Instant::now(), msg));
                        }
                    },
                )
                .expect("subscribe"),
            );
        }
        Stream { msgs, _subs: subs }
    }

    pub fn snapshot(&self) -> Vec<(Instant, dtp_interfaces::Msg)> {
        self.msgs.lock().unwrap().clone()
    }

    /// With `DTP_DUMP=FILE` set, writes every message as a line
    /// `<s since the first> <topic> <json>` (for looking at a failure).
    pub fn dump(&self) {
        let Ok(path) = std::env::var("DTP_DUMP") else {
            return;
        };
        let msgs = self.snapshot();
        let Some(t0) = msgs.first().map(|(at, _)| *at) else {
            return;
        };
        let lines: Vec<String> = msgs
            .iter()
            .map(|(at, m)| {
                let json = String::from_utf8(m.encode().unwrap_or_default()).unwrap_or_default();
                format!("{:.4} {:?} {json}", (*at - t0).as_secs_f64(), m.topic())
            })
            .collect();
        std::fs::write(path, lines.join("\n")).unwrap();
    }

    /// The newest joint-state time seen.
    pub fn last_joint_t(&self) -> f64 {
        self.msgs
            .lock()
            .unwrap()
            .iter()
            .rev()
            .find_map(|(_, m)| match m {
                dtp_interfaces::Msg::JointState(j) => Some(j.t),
                _ => None,
            })
            .unwrap_or(f64::NEG_INFINITY)
    }

    /// Waits until a joint state at or after `t` (active time) was seen.
    pub fn wait_joint_t(&self, t: f64, timeout: Duration) {
        let start = Instant::now();
        while self.last_joint_t() < t {
            assert!(
                start.elapsed() < timeout,
                "no joint state at {t} s after {timeout:?} (newest {})",
                self.last_joint_t()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits until an EE state is within `tol` of `start + offset`, where
    /// `start` is the first EE position seen (the motion completed).
    pub fn wait_reached(&self, offset: [f64; 3], tol: f64, timeout: Duration) {
        let start = Instant::now();
        loop {
            let done = {
                let m = self.msgs.lock().unwrap();
                let mut ee = m.iter().filter_map(|(_, m)| match m {
                    dtp_interfaces::Msg::EeState(e) => Some(e.position),
                    _ => None,
                });
                let first = ee.next();
                let last = ee.next_back();
                match (first, last) {
                    (Some(f), Some(l)) => {
                        (0..3)
                            .map(|i| (l[i] - f[i] - offset[i]).powi(2))
                            .sum::<f64>()
                            .sqrt()
                            <= tol
                    }
                    _ => false,
                }
            };
            if done {
                return;
            }
            assert!(
                start.elapsed() < timeout,
                "the motion did not complete within {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until `f` holds for some message seen after `since`.
    pub fn wait_for(
        &self,
        since: Instant,
        timeout: Duration,
        what: &str,
        f: impl Fn(&dtp_interfaces::Msg) -> bool,
    ) {
        let start = Instant::now();
        loop {
            if self
                .msgs
                .lock()
                .unwrap()
                .iter()
                .any(|(at, m)| *at >= since && f(m))
            {
                return;
            }
            assert!(
                start.elapsed() < timeout,
                "{what}: not seen within {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}
