//! `dtp up --secure`: sessions without credentials, or with the observer's,
//! change nothing, while the observer sees every key and the operator may
//! send goals and disturbances.
//!
//! Attackers, all started while the run is going on:
//! - a stranger (no credentials): its connections are refused (a client
//!   session fails to open on every peer's endpoint; a peer session that
//!   keeps retrying never gets a link), and it puts and queries anyway;
//! - the observer's credentials, as a peer linked to all four peers and as
//!   a client of the sim: it puts hostile variants of every message it sees
//!   (numbers shifted, counters and ids advanced, flags flipped — a torque
//!   for the next step, a newer horizon), a 100 N push, goals, and queries
//!   every queryable.
//!
//! In lockstep the outcome is bit-identical to the same run without
//! `--secure` and without attackers; on the wall clock it is the same as the
//! unattacked run on the virtual wall clock within run-to-run noise. The operator's own goal and push (allowed) take effect,
//! which shows that the same puts would reach the peers if the access
//! control let them.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dtp_interfaces::{codec, Disturbance, DisturbanceKind, Goal, Keys};
use dtp_peer::zenoh::{self, Wait};
use dtp_scenario::wall::{self, Conditions};
use dtp_scenario::{summarize, Scenario};
use serde_json::Value;

/// The tests of this file take turns: the wall-clock comparison must not
/// share two cores with other runs, and one run at a time keeps the others'
/// timing bounds honest.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Polls `f` until it returns `Some`, at most `timeout`.
fn wait_for<T>(what: &str, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(
            start.elapsed() < timeout,
            "timed out after {timeout:?}: {what}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A `dtp up` process.
struct Up {
    child: Child,
    dir: PathBuf,
}

impl Up {
    fn start(name: &str, scenario: &str, secure: bool, realtime: bool, extra: &[&str]) -> Up {
        let dir = harness::scratch(name);
        let mut cmd = Command::new(harness::dtp_exe());
        cmd.args(["up", "--scenario", scenario, "--quiet", "--no-plots"])
            .arg("--out")
            .arg(&dir)
            .args(extra);
        if secure {
            cmd.arg("--secure");
        }
        if realtime {
            // A CI VM's stalls of the 1 kHz loop must not be protective
            // stops of their own: the attackers' effect is what is compared.
            cmd.args(["--realtime", "--shared-host"]);
        }
        let log = std::fs::File::create(dir.join("up.log")).unwrap();
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::from(log.try_clone().unwrap()))
            .stderr(Stdio::from(log))
            .spawn()
            .expect("spawn dtp up");
        Up { child, dir }
    }

    fn running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// Panics with its log if `dtp up` has exited.
    fn alive(&mut self) {
        if let Some(s) = self.child.try_wait().unwrap() {
            let log = std::fs::read_to_string(self.dir.join("up.log")).unwrap_or_default();
            panic!("dtp up exited ({s}):\n{log}");
        }
    }

    /// Waits for the end of the run; panics with its log if it failed.
    fn finish(mut self, timeout: Duration) -> Outcome {
        let status = wait_for("dtp up to finish", timeout, || {
            self.child.try_wait().unwrap()
        });
        let log = std::fs::read_to_string(self.dir.join("up.log")).unwrap_or_default();
        assert!(status.success(), "dtp up failed ({status}):\n{log}");
        let read = |f: &str| std::fs::read_to_string(self.dir.join(f)).unwrap();
        Outcome {
            summary: serde_json::from_str(&read("summary.json")).unwrap(),
            files: ["summary.json", "trace.csv", "mpc_runs.csv", "horizons.json"]
                .map(|f| (f, read(f)))
                .to_vec(),
        }
    }

    /// A config file of this run's `secure/` folder, once written.
    fn secure_file(&self, name: &str) -> PathBuf {
        let p = self.dir.join("secure").join(name);
        wait_for(
            &format!("{} to be written", p.display()),
            Duration::from_secs(30),
            || p.exists().then_some(()),
        );
        p
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

struct Outcome {
    summary: Value,
    files: Vec<(&'static str, String)>,
}

/// The JSON of a config written by `dtp up --secure` (comment lines, then JSON).
fn config_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap();
    let body: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n");
    serde_json::from_str(&body).unwrap()
}

/// Each peer's endpoint, from its config.
fn endpoints(up: &Up) -> BTreeMap<String, String> {
    ["planner", "selector", "controller", "sim"]
        .iter()
        .map(|p| {
            let c = config_json(&up.secure_file(&format!("{p}.json5")));
            (
                p.to_string(),
                c["listen"]["endpoints"][0].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

fn set(c: &mut zenoh::Config, key: &str, value: &str) {
    c.insert_json5(key, value)
        .unwrap_or_else(|e| panic!("{key}: {e}"));
}

/// A session config without credentials.
fn stranger_config(mode: &str, connect: &[&String]) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    set(&mut c, "mode", &format!("{mode:?}"));
    set(
        &mut c,
        "connect/endpoints",
        &serde_json::to_string(connect).unwrap(),
    );
    set(&mut c, "scouting/multicast/enabled", "false");
    set(&mut c, "scouting/gossip/enabled", "false");
    c
}

/// Everything a subscriber on `dtp/arm6/**` saw: count and newest payload per key.
#[derive(Default)]
struct Seen {
    count: BTreeMap<String, u64>,
    latest: BTreeMap<String, Value>,
    /// Every distinct goal/active payload.
    active: Vec<Value>,
}

fn watch(session: &zenoh::Session) -> (Arc<Mutex<Seen>>, zenoh::pubsub::Subscriber<()>) {
    let seen = Arc::new(Mutex::new(Seen::default()));
    let s = seen.clone();
    let sub = session
        .declare_subscriber(Keys::default().all())
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            let v = serde_json::from_slice(&sample.payload().to_bytes()).ok();
            let mut s = s.lock().unwrap();
            *s.count.entry(key.clone()).or_default() += 1;
            if let Some(v) = v {
                if key == Keys::default().goal_active() && !s.active.contains(&v) {
                    s.active.push(v.clone());
                }
                s.latest.insert(key, v);
            }
        })
        .wait()
        .unwrap();
    (seen, sub)
}

/// A hostile variant of a message: every number shifted (integers, i.e.
/// counters and ids, advanced by one), every flag flipped; the schema
/// version kept, so it still decodes.
fn hostile(v: &Value) -> Value {
    match v {
        Value::Object(m) => Value::Object(
            m.iter()
                .map(|(k, x)| {
                    let y = if k == "schema" { x.clone() } else { hostile(x) };
                    (k.clone(), y)
                })
                .collect(),
        ),
        Value::Array(a) => Value::Array(a.iter().map(hostile).collect()),
        Value::Bool(b) => Value::Bool(!b),
        Value::Number(n) => match (n.as_u64(), n.as_f64()) {
            (Some(u), _) => Value::from(u + 1),
            (None, Some(f)) => Value::from(f + 0.05),
            _ => v.clone(),
        },
        _ => v.clone(),
    }
}

const LEAVES: [&str; 11] = [
    "torque",
    "reference",
    "horizon",
    "joint_state",
    "lock",
    "ee_state",
    "clock",
    "planner_status",
    "goal/active",
    "health/sim",
    "health/controller",
];

/// What an attacker did.
#[derive(Default, Debug)]
struct Tally {
    rounds: AtomicU64,
    puts: AtomicU64,
    replies: AtomicU64,
}

/// Every `period` until `stop`: puts a hostile variant of the newest payload
/// `seen` has of each key, and a 100 N push; every 20th round also sends a
/// goal and queries every queryable, counting the answers.
fn attack(
    session: zenoh::Session,
    seen: Arc<Mutex<Seen>>,
    stop: Arc<AtomicBool>,
    tally: Arc<Tally>,
    period: Duration,
) -> std::thread::JoinHandle<zenoh::Session> {
    std::thread::spawn(move || {
        let keys = Keys::default();
        let push = codec::encode(&Disturbance {
            t_start: 0.0,
            t_end: 1e6,
            kind: DisturbanceKind::Push {
                force: [100.0, -100.0, 100.0],
                ramp: 0.0,
            },
        })
        .unwrap();
        let goal = codec::encode(&Goal {
            target: [0.3, 0.3, 0.5],
            duration: Some(3.0),
            orientation: None,
        })
        .unwrap();
        let mut n = 0u64;
        while !stop.load(Ordering::SeqCst) {
            let latest = seen.lock().unwrap().latest.clone();
            for leaf in LEAVES {
                let key = format!("{keys}/{leaf}");
                if let Some(v) = latest.get(&key) {
                    let bytes = serde_json::to_vec(&hostile(v)).unwrap();
                    session.put(&key, bytes).wait().unwrap();
                    tally.puts.fetch_add(1, Ordering::SeqCst);
                }
            }
            session
                .put(keys.disturbance(), push.clone())
                .wait()
                .unwrap();
            tally.puts.fetch_add(1, Ordering::SeqCst);
            if n.is_multiple_of(20) {
                let t = Duration::from_millis(100);
                let mut gets = vec![session.get(keys.goal()).payload(goal.clone()).timeout(t)];
                for k in [keys.goal(), keys.horizon(), keys.lock(), keys.goal_active()] {
                    gets.push(session.get(k).timeout(t));
                }
                for g in gets {
                    let replies = g.wait().unwrap();
                    while let Ok(r) = replies.recv() {
                        if r.result().is_ok() {
                            tally.replies.fetch_add(1, Ordering::SeqCst);
                        }
                    }
                }
            }
            n += 1;
            tally.rounds.fetch_add(1, Ordering::SeqCst);
            std::thread::sleep(period);
        }
        session
    })
}

/// One secure run with every attacker going at it from the start of the
/// motion to its end; returns the outcome and what the observer saw.
fn attacked_run(name: &str, scenario: &str, realtime: bool) -> (Outcome, Seen) {
    let mut up = Up::start(name, scenario, true, realtime, &[]);
    let eps = endpoints(&up);
    let all: Vec<&String> = eps.values().collect();
    // The stranger is refused by every peer: a client session (which must
    // connect to open) fails on each endpoint.
    for (peer, ep) in &eps {
        let r = zenoh::open(stranger_config("client", &[ep])).wait();
        assert!(
            r.is_err(),
            "a session without credentials connected to the {peer}"
        );
    }
    let stranger = zenoh::open(stranger_config("peer", &all)).wait().unwrap();
    // The observer's credentials: a watcher that only subscribes (what the
    // observer sees; the attackers mutate what it saw), an attacker linked
    // to all four peers, and an attacker that is a client of the sim (a peer
    // forwards its clients' puts, if its access control lets them in).
    let observer_cfg = up.secure_file("observer.json5");
    let open_observer = || {
        zenoh::open(zenoh::Config::from_file(&observer_cfg).unwrap())
            .wait()
            .unwrap()
    };
    let watcher = open_observer();
    let observer = open_observer();
    let mut client_cfg = zenoh::Config::from_file(&observer_cfg).unwrap();
    set(&mut client_cfg, "mode", "\"client\"");
    set(
        &mut client_cfg,
        "connect/endpoints",
        &serde_json::to_string(&[&eps["sim"]]).unwrap(),
    );
    let client = zenoh::open(client_cfg).wait().unwrap();
    let (seen, _sub) = watch(&watcher);
    for s in [&watcher, &observer] {
        wait_for(
            "the observer linked to the four peers",
            Duration::from_secs(30),
            || (s.info().peers_zid().wait().count() >= 4).then_some(()),
        );
    }
    let joint_key = Keys::default().joint_state();
    let joints = |s: &Arc<Mutex<Seen>>| {
        s.lock()
            .unwrap()
            .count
            .get(&joint_key)
            .copied()
            .unwrap_or(0)
    };
    wait_for("the motion to start", Duration::from_secs(60), || {
        up.alive();
        (joints(&seen) > 0).then_some(())
    });
    let stop = Arc::new(AtomicBool::new(false));
    let period = Duration::from_millis(if realtime { 10 } else { 3 });
    let tallies: Vec<Arc<Tally>> = (0..3).map(|_| Arc::default()).collect();
    let threads = vec![
        attack(
            observer.clone(),
            seen.clone(),
            stop.clone(),
            tallies[0].clone(),
            period,
        ),
        attack(
            client,
            seen.clone(),
            stop.clone(),
            tallies[1].clone(),
            period,
        ),
        attack(
            stranger.clone(),
            seen.clone(),
            stop.clone(),
            tallies[2].clone(),
            period,
        ),
    ];
    let joints_at_attack = joints(&seen);
    // Nobody else puts a disturbance, and the planner puts goal/active
    // only when it accepts its one goal (at the start, perhaps just after
    // this point): a second, different goal/active (the attackers shift
    // every number) or any disturbance the watcher sees came from an
    // attacker through a peer.
    let witness = (Keys::default().disturbance(), Keys::default().goal_active());
    let counts = |s: &Arc<Mutex<Seen>>| -> (u64, usize) {
        let s = s.lock().unwrap();
        (
            s.count.get(&witness.0).copied().unwrap_or(0),
            s.active.len(),
        )
    };
    assert_eq!(counts(&seen).0, 0, "a disturbance before the attack");
    while up.running() {
        assert_eq!(
            stranger.info().peers_zid().wait().count(),
            0,
            "the stranger got a link"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    stop.store(true, Ordering::SeqCst);
    for t in threads {
        t.join().unwrap();
    }
    let (disturbances, actives) = counts(&seen);
    assert!(
        disturbances == 0 && actives <= 1,
        "the watcher saw attackers' puts ({witness:?}): {disturbances} disturbances, {actives} distinct active goals"
    );
    let joints_during = joints(&seen) - joints_at_attack;
    let outcome = up.finish(Duration::from_secs(120));
    for (who, t) in ["observer (peer)", "observer (client)", "stranger"]
        .iter()
        .zip(&tallies)
    {
        eprintln!("{who}: {t:?}");
        assert!(
            t.rounds.load(Ordering::SeqCst) >= 100,
            "{who} hardly attacked: {t:?}"
        );
        assert_eq!(
            t.replies.load(Ordering::SeqCst),
            0,
            "{who} got answers to its queries"
        );
    }
    assert!(
        joints_during > 5000,
        "the attack overlapped only {joints_during} steps"
    );
    let seen = std::mem::take(&mut *seen.lock().unwrap());
    (outcome, seen)
}

fn assert_observer_saw(seen: &Seen, leaves: &[&str]) {
    for leaf in leaves {
        let key = format!("{}/{leaf}", Keys::default());
        assert!(
            seen.count.get(&key).copied().unwrap_or(0) > 0,
            "the observer saw no {key}; it saw {:?}",
            seen.count
        );
    }
}

const MAIN_KEYS: [&str; 8] = [
    "joint_state",
    "torque",
    "ee_state",
    "reference",
    "lock",
    "horizon",
    "planner_status",
    "clock",
];

#[test]
fn lockstep_attackers_change_nothing() {
    let _turn = one_at_a_time();
    let plain = Up::start("secure-plain", "interrupted", false, false, &[])
        .finish(Duration::from_secs(180));
    let (secure, seen) = attacked_run("secure-attacked", "interrupted", false);
    assert_observer_saw(&seen, &MAIN_KEYS);
    for ((f, a), (_, b)) in plain.files.iter().zip(&secure.files) {
        assert!(
            a == b,
            "{f} differs between the plain run and the attacked secure run"
        );
    }
    assert_eq!(secure.summary["reached"], Value::Bool(true));
}

#[test]
fn wall_clock_attackers_change_nothing() {
    let _turn = one_at_a_time();
    // The run unattacked: the same four wall-clock machines and parameters
    // on the virtual wall clock of an unloaded host (`dtp_scenario::wall`).
    let sc = Scenario::builtin("interrupted").unwrap();
    let (trace, _) =
        wall::run_with(&sc, &sc.params().shared_host(), Conditions::default()).unwrap();
    let plain = serde_json::to_value(summarize(&trace)).unwrap();
    let (secure, seen) = attacked_run("secure-attacked-rt", "interrupted", true);
    // On the wall clock the sim publishes no clock.
    assert_observer_saw(&seen, &MAIN_KEYS[..7]);
    let (a, b) = (&plain, &secure.summary);
    eprintln!("plain:  {a}\nsecure: {b}");
    assert_eq!(a["reached"], Value::Bool(true));
    assert_eq!(b["reached"], Value::Bool(true));
    let f = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    // The attackers' 100 N push (from t = 0, never ending) would lock the
    // run for good and load the holder: their puts arrived nowhere.
    let (fa, fb) = (
        f(a, "max_interaction_force_n"),
        f(b, "max_interaction_force_n"),
    );
    assert!(fb < 1.1 * fa + 1.0, "peak forces {fa} N and {fb} N");
    // Their hostile copies would have been dropped as malformed or refused.
    for (peer, h) in b["faults"].as_object().into_iter().flatten() {
        for why in ["malformed", "refused"] {
            assert_eq!(h["dropped"][why], 0, "the {peer} dropped {why} messages");
        }
    }
    // Real wall-clock runs complete within a second or two of the virtual
    // one (three or four locked MPC runs, depending on where the hold
    // falls). The three attacking threads load this host too; when that
    // costs the sim protective stops (reported in the summary), each stop
    // holds the arm and the motion completes later, as it should.
    let stops = |v: &Value| v["faults"]["sim"]["faults"].as_u64().unwrap_or(0);
    let dt = f(b, "completion_time_s") - f(a, "completion_time_s");
    let extra_stops = stops(b).saturating_sub(stops(a));
    eprintln!("completion {dt:+.2} s, {extra_stops} more protective stops under attack");
    assert!(
        dt.abs() < 3.0 || (extra_stops > 0 && dt > 0.0 && dt < 3.0 + 3.0 * extra_stops as f64),
        "completion times differ by {dt} s with {extra_stops} more protective stops"
    );
}

#[test]
fn operator_may_send_goals_and_disturbances() {
    let _turn = one_at_a_time();
    let mut up = Up::start("secure-operator", "free", true, false, &["--until", "12"]);
    let operator_cfg = up.secure_file("operator.json5");
    let observer_cfg = up.secure_file("observer.json5");
    let observer = zenoh::open(zenoh::Config::from_file(&observer_cfg).unwrap())
        .wait()
        .unwrap();
    let (seen, _sub) = watch(&observer);
    let operator = zenoh::open(zenoh::Config::from_file(&operator_cfg).unwrap())
        .wait()
        .unwrap();
    let keys = Keys::default();
    let t_of = |key: &str| -> f64 {
        let s = seen.lock().unwrap();
        s.latest
            .get(key)
            .and_then(|v| v["t"].as_f64())
            .unwrap_or(-1.0)
    };
    wait_for("the motion to start", Duration::from_secs(60), || {
        up.alive();
        (t_of(&keys.joint_state()) > 1.0).then_some(())
    });
    // A new goal with `dtp goal` and the operator's config, as documented.
    let out = Command::new(harness::dtp_exe())
        .args(["goal", "0.1", "-0.3", "0.4", "--duration", "6", "--json"])
        .arg("--config")
        .arg(&operator_cfg)
        .output()
        .unwrap();
    let reply: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("dtp goal: {e}: {}", String::from_utf8_lossy(&out.stderr)));
    assert_eq!(reply["accepted"], Value::Bool(true), "{reply}");
    let active = wait_for(
        "goal/active from the planner",
        Duration::from_secs(30),
        || {
            seen.lock()
                .unwrap()
                .latest
                .get(&keys.goal_active())
                .cloned()
        },
    );
    assert_eq!(
        active["goal"]["target"],
        serde_json::json!([0.1, -0.3, 0.4])
    );
    // A push on the tip, on the active (simulated) clock.
    let now = t_of(&keys.joint_state());
    let push = Disturbance {
        t_start: now,
        t_end: now + 100.0,
        kind: DisturbanceKind::Push {
            force: [0.0, 0.0, 20.0],
            ramp: 0.0,
        },
    };
    operator
        .put(keys.disturbance(), codec::encode(&push).unwrap())
        .wait()
        .unwrap();
    wait_for("the push to reach the arm", Duration::from_secs(30), || {
        let s = seen.lock().unwrap();
        let f = s.latest.get(&keys.joint_state())?["interaction_force"][2].as_f64()?;
        (f > 19.0).then_some(())
    });
    assert!(up.running(), "the run ended before the checks");
    let outcome = up.finish(Duration::from_secs(120));
    assert!(outcome.summary["max_interaction_force_n"].as_f64().unwrap() > 19.0);
    let s = seen.lock().unwrap();
    assert_observer_saw(&s, &MAIN_KEYS);
    assert_observer_saw(&s, &["goal/active"]);
}

/// A planner killed mid-run and restarted with the same config is picked up
/// under access control: it dials the others again, asks the selector for
/// the active goal and the newest lock state (query and reply allowed each
/// way), resumes the goal and continues the horizon ids. (A restarted
/// selector is not, in lockstep: see deploy/README.md, "Secure deployment".)
#[test]
fn restarted_planner_is_picked_up_under_access_control() {
    restart_under_access_control("planner");
}

#[test]
fn restarted_selector_is_picked_up_under_access_control() {
    restart_under_access_control("selector");
}

/// Lockstep under `--secure`: `peer` killed at t = 3 s and restarted; the
/// run completes without a reference jump.
fn restart_under_access_control(peer: &str) {
    let _turn = one_at_a_time();
    use dtp::up::secure::SecureRun;
    use dtp::up::{free_ports, Launch, PEERS};
    use dtp_peer::observe::{wait_then_announce, Observer};

    let dir = harness::scratch(&format!("secure-restart-{peer}"));
    let mut sc = dtp_scenario::Scenario::builtin("free").unwrap();
    sc.run_time = 13.0;
    let params = sc.params();
    let params_path = dir.join("params.json");
    std::fs::write(&params_path, serde_json::to_string(&params).unwrap()).unwrap();
    let ports = free_ports(5);
    let keys = Keys::default();
    let launch = Launch {
        exe: harness::dtp_exe(),
        ports: ports.clone(),
        params: params_path,
        lockstep: true,
        epoch: 0.0,
        until: sc.run_time,
        prefix: "dtp".into(),
        robot: "arm6".into(),
        log_dir: dir.clone(),
        sim_program: None,
    };
    let port_of = |n: &str| launch.port_of(PEERS.iter().position(|p| *p == n).unwrap());
    let secure = SecureRun::prepare(&dir, &keys, port_of, None).unwrap();
    let session = zenoh::open(zenoh::Config::from_file(&secure.observer).unwrap())
        .wait()
        .unwrap();
    let observer = Observer::new(&session, &keys).unwrap();
    let spawn = |name: &str| {
        let i = PEERS.iter().position(|p| *p == name).unwrap();
        launch
            .spawn_with_config(i, Some(secure.peers[name].as_path()))
            .unwrap()
    };
    let mut procs: BTreeMap<String, dtp::up::PeerProc> =
        PEERS.iter().map(|p| (p.to_string(), spawn(p))).collect();
    let _token = wait_then_announce(
        &session,
        &keys,
        &PEERS,
        "up",
        Duration::from_secs(60),
        || true,
    )
    .expect("peers ready");
    let last_t = || observer.last_t();
    let until = |t: f64, procs: &mut BTreeMap<String, dtp::up::PeerProc>| {
        wait_for(
            &format!("simulated time {t} s"),
            Duration::from_secs(120),
            || {
                for p in procs.values_mut() {
                    if let Some(s) = p.exited() {
                        panic!("{} exited with {s}:\n{}", p.name, p.log_tail(20));
                    }
                }
                (last_t() >= t).then_some(())
            },
        )
    };
    until(3.0, &mut procs);
    let mut p = procs.remove(peer).unwrap();
    let _ = p.child.kill();
    let _ = p.child.wait();
    procs.insert(peer.into(), spawn(peer));
    until(sc.run_time, &mut procs);
    let sched = dtp_interfaces::Schedule::new(&params.timing);
    wait_for("the last messages", Duration::from_secs(10), || {
        observer
            .recording
            .lock()
            .unwrap()
            .complete_until(&sched, sc.run_time)
            .then_some(())
    });
    for p in procs.values_mut() {
        p.stop(Duration::from_secs(3));
    }
    let rec = observer.snapshot();
    let mut ids: Vec<u64> = rec.horizons.iter().map(|h| h.id).collect();
    ids.dedup();
    assert!(ids.windows(2).all(|w| w[0] < w[1]), "horizon ids {ids:?}");
    let tr = dtp_scenario::trace_from_lockstep(&sc, dtp_scenario::PlantKind::Arm, &sched, &rec)
        .expect("trace");
    let last = tr.rows.last().expect("rows");
    let err: f64 = (0..3)
        .map(|i| (last.p[i] - tr.target[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 1e-3, "final error {err} m");
    for w in tr.rows.windows(2) {
        let d: f64 = (0..3)
            .map(|i| (w[1].ref_p[i] - w[0].ref_p[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(d < 5e-3, "reference jump {d} m at t = {}", w[1].t);
    }
}

/// The hand-written single-host deployment: the templates of
/// `deploy/zenoh/secure/single-host/` (on free ports instead of 7447–7450)
/// filled in by `make-credentials.sh`: the lockstep run ends in the same
/// state as without access control, the observer's config sees the traffic,
/// and a wrong password is refused.
#[test]
fn by_hand_single_host_configs_work() {
    let _turn = one_at_a_time();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = harness::scratch("secure-by-hand");
    let ports = dtp::up::free_ports(4);
    let templates = dir.join("templates");
    std::fs::create_dir_all(&templates).unwrap();
    for name in [
        "planner",
        "selector",
        "controller",
        "sim",
        "observer",
        "operator",
    ] {
        let mut text = std::fs::read_to_string(
            repo.join(format!("deploy/zenoh/secure/single-host/{name}.json5")),
        )
        .unwrap();
        for (i, p) in ports.iter().enumerate() {
            text = text.replace(
                &format!("127.0.0.1:{}", 7447 + i),
                &format!("127.0.0.1:{p}"),
            );
        }
        std::fs::write(templates.join(format!("{name}.json5")), text).unwrap();
    }
    let cfg_dir = dir.join("credentials");
    let out = Command::new("bash")
        .arg(repo.join("deploy/zenoh/secure/make-credentials.sh"))
        .arg("-o")
        .arg(&cfg_dir)
        .arg("-t")
        .arg(&templates)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut sc = dtp_scenario::Scenario::builtin("interrupted").unwrap();
    sc.run_time = 3.0;
    let params = dir.join("params.json");
    std::fs::write(&params, serde_json::to_string(&sc.params()).unwrap()).unwrap();

    let observer = zenoh::open(zenoh::Config::from_file(cfg_dir.join("observer.json5")).unwrap())
        .wait()
        .unwrap();
    let (seen, _sub) = watch(&observer);
    let mut procs: Vec<(&str, Child)> = Vec::new();
    for name in ["planner", "selector", "controller", "sim"] {
        let log = std::fs::File::create(dir.join(format!("{name}.log"))).unwrap();
        let mut cmd = Command::new(harness::dtp_exe());
        cmd.arg(name)
            .arg("--config")
            .arg(cfg_dir.join(format!("{name}.json5")))
            .args(["--time", "sim", "--params"])
            .arg(&params)
            .stdin(Stdio::piped())
            .stderr(Stdio::from(log.try_clone().unwrap()));
        if name == "sim" {
            cmd.args(["--until", "3", "--exit-at-until"])
                .stdout(Stdio::piped());
        } else {
            cmd.arg("--exit-on-stdin-close").stdout(Stdio::from(log));
        }
        procs.push((name, cmd.spawn().unwrap()));
    }
    // A wrong password is refused (a client must connect to open).
    let mut wrong = zenoh::Config::from_file(cfg_dir.join("operator.json5")).unwrap();
    set(&mut wrong, "mode", "\"client\"");
    set(
        &mut wrong,
        "transport/auth/usrpwd/password",
        "\"not-the-password\"",
    );
    set(
        &mut wrong,
        "connect/endpoints",
        &format!("[\"tcp/127.0.0.1:{}\"]", ports[0]),
    );
    wait_for("the planner to listen", Duration::from_secs(30), || {
        std::net::TcpStream::connect(("127.0.0.1", ports[0])).ok()
    });
    assert!(
        zenoh::open(wrong).wait().is_err(),
        "a wrong password was accepted"
    );

    let sim = wait_for("the sim to finish", Duration::from_secs(120), || {
        for (name, c) in &mut procs[..3] {
            if let Some(s) = c.try_wait().unwrap() {
                let log = std::fs::read_to_string(dir.join(format!("{name}.log"))).unwrap();
                panic!("{name} exited with {s}:\n{log}");
            }
        }
        procs[3].1.try_wait().unwrap()
    });
    let (_, sim_child) = procs.pop().unwrap();
    let out = sim_child.wait_with_output().unwrap();
    assert!(sim.success());
    let last: dtp_interfaces::JointState =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(last.seq, 3000);
    for (_, mut c) in procs {
        drop(c.stdin.take());
        let _ = c.wait();
    }
    assert_observer_saw(&seen.lock().unwrap(), &MAIN_KEYS);

    // The same run without --secure ends in the same state.
    let ldir = harness::scratch("secure-by-hand-plain");
    let mut run = harness::Run::new(&sc, &ldir);
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    run.wait_until(3.0, Duration::from_secs(120));
    let rec = run.finish_at(3.0);
    let here = rec.joints.get(&3000).expect("joint state 3000");
    assert_eq!(here.q, last.q);
    assert_eq!(here.qd, last.qd);
}
