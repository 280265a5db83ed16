//! Recording to MCAP, reading back, reporting and replaying, with real peer
//! processes on tcp/127.0.0.1 (scouting off) and lockstep runs, so the
//! traffic is deterministic and can be compared with the in-process run.
//!
//! - `dtp up --record`: its report is made from the file; `dtp report` on
//!   that file writes byte-equal `summary.json`, `trace.csv`, `mpc_runs.csv`
//!   and `horizons.json`, and equal to `dtp up` without `--record`; the file's
//!   messages per key are those the in-process run publishes.
//! - `dtp record` (a separate process, announced so the sim waits for it)
//!   records every message of the run: the same counts again.
//! - A recorder killed with SIGKILL leaves a file readable up to its last
//!   chunk: contiguous joint states from step 0, every message decodes.
//! - `dtp replay` republishes under `replay/…` in order with the recorded
//!   spacing (within a tolerance) and holds back the actuation keys when
//!   replaying onto the recording's own namespace.
//!
//! Every wait has a timeout.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dtp_interfaces::Recording;
use dtp_interfaces::{Keys, Topic};
use dtp_peer::observe::wait_then_announce;
use dtp_peer::session::ZenohArgs;
use dtp_peer::zenoh::Wait;
use dtp_scenario::runner::{scenario_machines, Bus};
use dtp_scenario::{PlantKind, Scenario};

const T: Duration = Duration::from_secs(120);

/// Messages per topic the trace is rebuilt from: every message, and the
/// distinct ones (by `seq`, time or id). A lockstep sim re-publishes a step
/// nobody answered within 500 ms (a loaded machine), and the peers answer
/// again, so only the distinct messages are deterministic.
fn counts(r: &Recording) -> BTreeMap<&'static str, usize> {
    use std::collections::BTreeSet;
    let us = dtp_interfaces::schedule::us;
    let distinct = |ts: Vec<f64>| ts.into_iter().map(us).collect::<BTreeSet<u64>>().len();
    BTreeMap::from([
        ("joint_state (distinct seq)", r.joints.len()),
        (
            "ee_state (distinct t)",
            distinct(r.ee.iter().map(|e| e.t).collect()),
        ),
        (
            "reference (distinct t)",
            distinct(r.references.iter().map(|e| e.t).collect()),
        ),
        (
            "lock (distinct t)",
            distinct(r.locks.iter().map(|e| e.t).collect()),
        ),
        (
            "horizon (distinct id)",
            r.horizons
                .iter()
                .map(|h| h.id)
                .collect::<BTreeSet<_>>()
                .len(),
        ),
        (
            "planner_status (distinct t)",
            distinct(r.statuses.iter().map(|e| e.t).collect()),
        ),
    ])
}

/// Every message of each topic, resends included.
fn raw_counts(r: &Recording) -> [usize; 5] {
    [
        r.ee.len(),
        r.references.len(),
        r.locks.len(),
        r.horizons.len(),
        r.statuses.len(),
    ]
}

/// What the in-process run (the same machines) publishes.
fn in_process(sc: &Scenario) -> Recording {
    let mut bus = Bus::new(scenario_machines(sc, PlantKind::Arm).unwrap());
    bus.run(|_| {});
    bus.recording
}

fn scenario(run_time: f64) -> Scenario {
    let mut sc = Scenario::builtin("interrupted").unwrap();
    sc.run_time = run_time;
    sc
}

fn dtp(args: &[&str], dir: &Path) -> std::process::Output {
    let out = Command::new(harness::dtp_exe())
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run dtp");
    assert!(
        out.status.success(),
        "dtp {args:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn up_record_is_reported_from_the_file_and_dtp_report_equals_it() {
    let dir = harness::scratch("record-up");
    let (a, b, c) = (dir.join("rec"), dir.join("report"), dir.join("plain"));
    let common = [
        "up",
        "--until",
        "4",
        "--quiet",
        "--no-plots",
        "--stall-timeout",
        "60",
    ];
    let up = dtp(
        &[&common[..], &["--record", "--out", a.to_str().unwrap()]].concat(),
        &dir,
    );
    let file = a.join("run.mcap");
    let rep = dtp(
        &[
            "report",
            file.to_str().unwrap(),
            "--out",
            b.to_str().unwrap(),
            "--no-plots",
            "--quiet",
        ],
        &dir,
    );
    let plain = dtp(
        &[&common[..], &["--out", c.to_str().unwrap()]].concat(),
        &dir,
    );
    assert_eq!(up.stdout, rep.stdout, "summary printed");
    assert_eq!(up.stdout, plain.stdout, "with and without --record");
    for f in ["summary.json", "trace.csv", "mpc_runs.csv", "horizons.json"] {
        let x = std::fs::read(a.join(f)).unwrap();
        assert_eq!(x, std::fs::read(b.join(f)).unwrap(), "{f}: dtp report");
        assert_eq!(
            x,
            std::fs::read(c.join(f)).unwrap(),
            "{f}: dtp up without --record"
        );
    }
    let loaded = dtp_record::read(&file).unwrap();
    assert!(loaded.truncated.is_none());
    assert_eq!(loaded.scenario.as_ref().unwrap().run_time, 4.0);
    assert_eq!(loaded.run["time"], "sim");
    assert!(loaded.urdf.as_ref().unwrap().contains("<robot"));
    let stats = loaded.stats.as_ref().unwrap();
    assert_eq!(stats["dropped"], "0");
    assert_eq!(stats["malformed"], "0");
    assert_eq!(
        counts(&loaded.recording),
        counts(&in_process(&scenario(4.0)))
    );
}

/// `dtp record` as its own process, connected to every peer's endpoint.
fn spawn_recorder(ports: &[u16], name: &str, out: &Path, extra: &[&str]) -> Child {
    let mut cmd = Command::new(harness::dtp_exe());
    cmd.arg("record");
    for p in ports {
        cmd.args(["--connect", &format!("tcp/127.0.0.1:{p}")]);
    }
    cmd.args([
        "--mode",
        "peer",
        "--no-multicast-scouting",
        "--announce",
        name,
    ])
    .args(["--scenario", "interrupted", "--out"])
    .arg(out)
    .args(extra)
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .expect("start dtp record")
}

/// Starts the four peers and one recorder per `(name, flags)` (file
/// `<name>.mcap`), and lets the sim start once the recorders are subscribed
/// too.
fn run_with_recorders(
    sc: &Scenario,
    dir: &Path,
    recorders: &[(&'static str, &[&str])],
) -> (
    harness::Run,
    Vec<Child>,
    dtp_peer::zenoh::liveliness::LivelinessToken,
) {
    let mut run = harness::Run::new(sc, dir);
    for p in harness_peers() {
        run.start(p);
    }
    let recs = recorders
        .iter()
        .map(|(name, extra)| {
            let out = dir.join(format!("{name}.mcap"));
            spawn_recorder(&run.launch.ports, name, &out, extra)
        })
        .collect();
    let mut all: Vec<&str> = harness_peers().to_vec();
    all.extend(recorders.iter().map(|(n, _)| *n));
    let token = wait_then_announce(
        &run.session,
        &Keys::default(),
        &all,
        "up",
        Duration::from_secs(60),
        || true,
    )
    .expect("peers and recorders ready");
    (run, recs, token)
}

fn harness_peers() -> [&'static str; 4] {
    dtp::up::PEERS
}

fn wait_exit(child: &mut Child, timeout: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(start.elapsed() < timeout, "process did not exit");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends SIGINT to `child` (the `kill` command: no unsafe code here).
fn sigint(child: &Child) {
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

fn stdout_of(child: &mut Child) -> String {
    let mut s = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut s).unwrap();
    s
}

/// Two recorders on one run: one stops itself at `--until`, the other is
/// stopped with SIGINT; both files are complete and hold every message.
#[test]
fn dtp_record_keeps_every_message_of_a_lockstep_run() {
    let dir = harness::scratch("record-standalone");
    let sc = scenario(3.0);
    let (mut run, mut recs, _token) = run_with_recorders(
        &sc,
        &dir,
        &[("until", &["--until", "3"][..]), ("sigint", &[][..])],
    );
    run.wait_until(sc.run_time, T);
    let status = wait_exit(&mut recs[0], Duration::from_secs(30));
    let out_until = stdout_of(&mut recs[0]);
    assert!(
        status.success(),
        "dtp record --until: {status}\n{out_until}"
    );
    let observed = run.finish_at(sc.run_time);
    sigint(&recs[1]);
    let status = wait_exit(&mut recs[1], Duration::from_secs(30));
    let out_sigint = stdout_of(&mut recs[1]);
    assert!(
        status.success(),
        "dtp record after SIGINT: {status}\n{out_sigint}"
    );
    let want = counts(&in_process(&sc));
    assert_eq!(counts(&observed), want);
    let steps = (sc.run_time / sc.params().timing.dt).round() as u64 + 1;
    for (name, out) in [("until", out_until), ("sigint", out_sigint)] {
        let stats: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(stats["dropped"], 0, "{name}: {stats}");
        let loaded = dtp_record::read(&dir.join(format!("{name}.mcap"))).unwrap();
        assert!(loaded.truncated.is_none(), "{name}: closed cleanly");
        assert_eq!(loaded.stats.as_ref().unwrap()["dropped"], "0");
        assert_eq!(counts(&loaded.recording), want, "{name}");
        // The recorder kept exactly what the observer received, resends
        // included: one clock per joint state; an EE state with every
        // torque, and alone while the controller waits for a reference.
        assert_eq!(
            raw_counts(&loaded.recording),
            raw_counts(&observed),
            "{name}"
        );
        let n = |k: &str| loaded.counts[&format!("dtp/arm6/{k}")];
        assert!(n("joint_state") >= steps, "{name}");
        assert_eq!(n("clock"), n("joint_state"), "{name}");
        assert!(
            n("ee_state") >= n("torque") && n("torque") >= steps,
            "{name}"
        );
        assert_eq!(n("ee_state") as usize, loaded.recording.ee.len());
        // Scene: one frame per 20 ms of simulated time.
        assert_eq!(loaded.counts["/dtp/arm6/tf"], 151, "{name}");
        assert_eq!(loaded.counts["/dtp/arm6/scene"], 151, "{name}");
        // The trace from the file is the in-process trace.
        let tr = dtp_scenario::trace_from_lockstep(
            &sc,
            PlantKind::Arm,
            &dtp_interfaces::Schedule::new(&sc.params().timing),
            &loaded.recording,
        )
        .unwrap();
        let want = dtp_scenario::run(&sc, PlantKind::Arm, |_| {}).unwrap();
        assert_eq!(tr.rows, want.rows, "{name}");
    }
}

#[test]
fn bad_input_exits_2_naming_the_flag() {
    let exe = harness::dtp_exe();
    for (args, field) in [
        (vec!["record", "--robot", "a/*"], "robot"),
        (vec!["record", "--until", "inf"], "--until"),
        (vec!["report", "/nonexistent.mcap"], "/nonexistent.mcap"),
        (vec!["replay", "/nonexistent.mcap"], "/nonexistent.mcap"),
        (vec!["replay", "x.mcap", "--speed=-1"], "--speed"),
        (vec!["view", "--prefix", ""], "prefix"),
    ] {
        let out = Command::new(&exe).args(&args).output().expect("run");
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(field), "{args:?}: {err}");
    }
}

#[test]
fn a_recording_killed_with_sigkill_reads_up_to_its_last_chunk() {
    let dir = harness::scratch("record-sigkill");
    let sc = scenario(8.0);
    let (mut run, mut recs, _token) =
        run_with_recorders(&sc, &dir, &[("run", &["--flush-ms", "100"][..])]);
    run.wait_until(4.0, T);
    recs[0].kill().unwrap(); // SIGKILL
    recs[0].wait().unwrap();
    run.wait_until(sc.run_time, T);
    run.stop_all();
    let loaded = dtp_record::read(&dir.join("run.mcap")).unwrap();
    assert!(loaded.truncated.is_some(), "no footer after SIGKILL");
    assert!(loaded.stats.is_none());
    assert!(loaded.params.is_some() && loaded.scenario.is_some());
    let seqs: Vec<u64> = loaded.recording.joints.keys().copied().collect();
    assert!(seqs.len() > 1000, "only {} joint states kept", seqs.len());
    // Everything from step 0 to the cut, nothing missing in between.
    assert_eq!(seqs[0], 0);
    assert_eq!(*seqs.last().unwrap() as usize, seqs.len() - 1);
    for e in &loaded.entries {
        if let Some(t) = e.dtp {
            assert!(
                dtp_interfaces::Msg::decode(t, &e.data).is_ok(),
                "{}",
                e.topic
            );
        }
    }
    // dtp report still works on the part kept.
    let out = Command::new(harness::dtp_exe())
        .args([
            "report",
            "run.mcap",
            "--out",
            "rep",
            "--no-plots",
            "--quiet",
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("cut short"));
}

/// Ctrl-C on `dtp up --record` (SIGINT; the peers run in process groups
/// of their own, so a terminal's Ctrl-C reaches `dtp up` alone, as here):
/// it stops the peers, closes the recording (statistics and all) and says so.
#[test]
fn an_interrupted_up_record_closes_its_file() {
    let dir = harness::scratch("record-sigint-up");
    let mut up = Command::new(harness::dtp_exe())
        .args(["up", "--record", "--realtime", "--until", "60", "--quiet"])
        .args(["--no-plots", "--out", "up"])
        .current_dir(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let file = dir.join("up/run.mcap");
    let t0 = Instant::now();
    // Until the recording has begun, then a few seconds of the run.
    while !file.exists() {
        assert!(t0.elapsed() < T, "no recording");
        assert!(up.try_wait().unwrap().is_none(), "dtp up ended early");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(4));
    sigint(&up);
    let status = wait_exit(&mut up, Duration::from_secs(30));
    let mut err = String::new();
    std::io::Read::read_to_string(up.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(!status.success(), "an interrupted run is not a success");
    assert!(err.contains("interrupted at t ="), "{err}");
    let loaded = dtp_record::read(&file).unwrap();
    assert!(loaded.truncated.is_none(), "{:?}", loaded.truncated);
    let stats = loaded.stats.expect("dtp.recording statistics");
    assert_eq!(stats["dropped"], "0");
    let joints = loaded.recording.joints.len();
    assert!(joints > 1000, "only {joints} joint states recorded");
    // `dtp report` makes the report of what ran.
    dtp(
        &[
            "report",
            "up/run.mcap",
            "--out",
            "rep",
            "--no-plots",
            "--quiet",
        ],
        &dir,
    );
    assert!(dir.join("rep/summary.json").exists());
}

/// A subscriber on `expr` listening on a free port; collects (key,
/// arrival, payload).
type Seen = Arc<Mutex<Vec<(String, Instant, Vec<u8>)>>>;

fn listener(expr: &str) -> (dtp_peer::zenoh::Session, u16, Seen, impl Drop) {
    let port = dtp::up::free_ports(1)[0];
    let session = ZenohArgs::loopback(Some(port), &[]).open().unwrap();
    let seen: Seen = Arc::new(Mutex::new(Vec::new()));
    let s = seen.clone();
    let sub = session
        .declare_subscriber(expr.to_string())
        .callback(move |sample| {
            s.lock().unwrap().push((
                sample.key_expr().as_str().to_string(),
                Instant::now(),
                sample.payload().to_bytes().into_owned(),
            ));
        })
        .wait()
        .unwrap();
    (session, port, seen, sub)
}

fn replay(file: &Path, port: u16, extra: &[&str]) -> serde_json::Value {
    let out = Command::new(harness::dtp_exe())
        .arg("replay")
        .arg(file)
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--mode", "peer", "--no-multicast-scouting", "--delay", "1"])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn replay_keeps_order_and_spacing_and_never_actuates_the_recorded_robot() {
    let dir = harness::scratch("record-replay");
    let out = dir.join("rec");
    dtp(
        &[
            "up",
            "--until",
            "3",
            "--quiet",
            "--no-plots",
            "--record",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    let file = out.join("run.mcap");
    let loaded = dtp_record::read(&file).unwrap();

    // Onto replay/arm6 at half the speed (a lockstep recording runs ~4x
    // faster than real time): everything but the scene.
    let speed = 0.5;
    let (_s, port, seen, _sub) = listener("replay/arm6/**");
    let st = replay(&file, port, &["--speed", "0.5"]);
    std::thread::sleep(Duration::from_millis(300));
    let seen = seen.lock().unwrap().clone();
    let want: Vec<&dtp_record::Entry> = loaded
        .entries
        .iter()
        .filter(|e| !e.topic.starts_with('/'))
        .collect();
    assert_eq!(st["published"], want.len() as u64);
    assert_eq!(seen.len(), want.len(), "every message arrives");
    // In order per key, payloads unchanged.
    let mut by_key: BTreeMap<String, Vec<&[u8]>> = BTreeMap::new();
    for e in &want {
        let k = e.topic.replacen("dtp/", "replay/", 1);
        by_key.entry(k).or_default().push(&e.data);
    }
    let mut got: BTreeMap<String, Vec<&[u8]>> = BTreeMap::new();
    for (k, _, d) in &seen {
        got.entry(k.clone()).or_default().push(d);
    }
    assert_eq!(got, by_key);
    // Spacing: arrival offsets against recorded log-time offsets / speed. The
    // subscriber's clock is not the replayer's, so compare against the
    // first arrival; a loose bound (shared 2-core machine).
    let l0 = want[0].log_time;
    let a0 = seen[0].1;
    let mut errs: Vec<f64> = want
        .iter()
        .zip(&seen)
        .map(|(e, (_, at, _))| {
            let due = (e.log_time - l0) as f64 * 1e-9 / speed;
            (at.duration_since(a0).as_secs_f64() - due).abs()
        })
        .collect();
    errs.sort_by(f64::total_cmp);
    let p95 = errs[errs.len() * 95 / 100];
    let span = (want.last().unwrap().log_time - l0) as f64 * 1e-9 / speed;
    let took = seen.last().unwrap().1.duration_since(a0).as_secs_f64();
    assert!(
        p95 < 0.05,
        "95 % of arrivals within 50 ms of due, got {p95} s"
    );
    assert!(
        (took - span).abs() < 0.1 * span + 0.2,
        "replay took {took} s for {span} s of recording at {speed}x"
    );

    // Onto the recording's own namespace: no actuation key is sent.
    let (_s2, port2, seen2, _sub2) = listener("dtp/arm6/**");
    let st2 = replay(&file, port2, &["--prefix", "dtp", "--speed", "0"]);
    std::thread::sleep(Duration::from_millis(300));
    let seen2 = seen2.lock().unwrap().clone();
    let topics: std::collections::BTreeSet<Option<Topic>> = seen2
        .iter()
        .map(|(k, _, _)| dtp_record::topics::topic_of(&Keys::default(), k))
        .collect();
    for t in dtp_record::topics::ACTUATION {
        assert!(
            !topics.contains(&Some(t)),
            "{t:?} was replayed onto dtp/arm6"
        );
    }
    assert!(topics.contains(&Some(Topic::JointState)));
    assert!(st2["held_back"]["dtp/arm6/torque"].as_u64().unwrap() > 0);
}
