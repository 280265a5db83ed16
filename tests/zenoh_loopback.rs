//! `dtp up` (four peer processes, real zenoh sessions on tcp/127.0.0.1,
//! scouting off) runs the interrupted scenario with the outcome of the
//! in-process runner (`dtp scenario interrupted --plant arm`).
//!
//! Tolerance: completion time within one selector period (3.125 ms), final
//! position error within 1 µm, peak interaction force within 1e-6 relative.
//! Lockstep makes the run deterministic, so in fact the whole summary and
//! every trace row must be identical; that is checked too.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::process::Command;
use std::time::Duration;

use dtp_scenario::{run, summarize, PlantKind, Scenario, Summary};

fn in_process(sc: &Scenario) -> (Summary, dtp_scenario::Trace) {
    let tr = run(sc, PlantKind::Arm, |_| {}).expect("in-process run");
    (summarize(&tr), tr)
}

#[test]
fn up_matches_in_process_interrupted() {
    let dir = harness::scratch("up-interrupted");
    let up = harness::up(&["--scenario", "interrupted"], &dir);
    let file: Summary =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(up, file);

    let sc = Scenario::builtin("interrupted").unwrap();
    let (ip, _) = in_process(&sc);
    assert!(ip.reached && up.reached, "in-process {ip:?}\nup {up:?}");
    let (a, b) = (ip.completion_time_s.unwrap(), up.completion_time_s.unwrap());
    assert!((a - b).abs() <= 0.003125, "completion {a} vs {b}");
    assert!((ip.final_position_error_m - up.final_position_error_m).abs() <= 1e-6);
    let (fa, fb) = (ip.max_interaction_force_n, up.max_interaction_force_n);
    assert!(fa > 1.0, "the hold must push back: {fa} N");
    assert!((fa - fb).abs() <= 1e-6 * fa, "peak force {fa} vs {fb}");
    // Deterministic lockstep: identical outcome.
    assert_eq!(ip, up);
}

#[test]
fn peers_report_bad_input_with_exit_code_2() {
    let exe = harness::dtp_exe();
    for (args, field) in [
        (vec!["planner", "--robot", "a/*"], "robot"),
        (vec!["sim", "--prefix", ""], "prefix"),
        (vec!["up", "--scenario", "nope"], "--scenario"),
        (
            vec!["goal", "0.1", "0.2", "0.3", "--duration", "-1"],
            "--duration",
        ),
        (
            vec!["goal", "0.1", "0.2", "0.3", "--quat", "0", "0", "0", "2"],
            "--quat",
        ),
        (
            vec!["scenario", "interrupted", "--planner-hz", "320"],
            "--planner-delay",
        ),
        (
            vec!["scenario", "interrupted", "--planner-hz", "400"],
            "mpc_hz",
        ),
    ] {
        let out = Command::new(&exe).args(&args).output().expect("run");
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(field), "{args:?}: {err}");
    }
}

/// A goal sent by query is answered accepted or rejected with a reason; a
/// malformed payload is answered, not fatal.
#[test]
fn goal_queries_are_answered() {
    let dir = harness::scratch("goal-query");
    let mut sc = Scenario::builtin("free").unwrap();
    sc.run_time = 0.5;
    let mut run = harness::Run::new(&sc, &dir);
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    // Garbage on every key the peers subscribe to: dropped, nobody dies.
    {
        use dtp_peer::zenoh::Wait;
        let k = dtp_interfaces::Keys::default();
        for key in [
            k.joint_state(),
            k.torque(),
            k.ee_state(),
            k.reference(),
            k.lock(),
            k.horizon(),
            k.planner_status(),
            k.disturbance(),
        ] {
            for bad in [
                &b"garbage"[..],
                b"{\"schema\": 2, \"t\": NaN}",
                b"{\"schema\": 3}",
                b"[]",
                b"{\"schema\": 2, \"t\": null, \"seq\": 0}",
            ] {
                run.session.put(key.clone(), bad).wait().expect("put");
            }
        }
    }
    run.wait_until(0.5, Duration::from_secs(60));
    let port = run.launch.ports[0];
    let z = dtp_peer::session::ZenohArgs::loopback(None, &[port]);
    let session = z.open().expect("session");
    let keys = dtp_interfaces::Keys::default();
    let t = Duration::from_secs(5);
    // Active goal (the scenario's).
    let r = dtp::goal::send(&session, &keys, None, t).expect("reply");
    assert!(r.accepted && r.goal_id == 1, "{r:?}");
    // Too far for 0.3 s.
    let far = dtp_interfaces::Goal::at([0.0, 0.3, 0.6], 0.3);
    let r = dtp::goal::send(&session, &keys, Some(&far), t).expect("reply");
    assert!(!r.accepted && r.reason.contains("unreachable"), "{r:?}");
    // A reachable one.
    let ok = dtp_interfaces::Goal::at([-0.45, -0.15, 0.3], 5.0);
    let r = dtp::goal::send(&session, &keys, Some(&ok), t).expect("reply");
    assert!(r.accepted && r.goal_id == 2, "{r:?}");
    // Garbage on the goal key: answered as malformed, the planner lives on.
    let replies = dtp_peer::link::query::<dtp_interfaces::Clock, dtp_interfaces::GoalReply>(
        &session,
        &keys.goal(),
        Some(&dtp_interfaces::Clock { t: 1.0 }),
        t,
    )
    .expect("reply");
    assert!(
        replies
            .iter()
            .any(|r| !r.accepted && r.reason.starts_with("malformed")),
        "{replies:?}"
    );
    let r = dtp::goal::send(&session, &keys, None, t).expect("reply");
    assert!(r.accepted && r.goal_id == 2, "{r:?}");
    // Without a duration: accepted with the duration the planner chose
    // (the shortest the limits allow, from the next MPC instant on).
    let fastest = dtp_interfaces::Goal {
        duration: None,
        ..dtp_interfaces::Goal::at([-0.45, -0.15, 0.3], 1.0)
    };
    let r = dtp::goal::send(&session, &keys, Some(&fastest), t).expect("reply");
    let d = r.goal.and_then(|g| g.duration).expect("a duration");
    assert!(r.accepted && r.goal_id == 3 && d > 0.2 && d < 5.0, "{r:?}");
    // `dtp goal` itself: no --duration, an orientation (90° about base z),
    // the JSON reply.
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let out = Command::new(harness::dtp_exe())
        .args(["goal", "-0.4", "-0.2", "0.3", "--quat", "0", "0"])
        .arg(h.to_string())
        .arg(h.to_string())
        .args(["--json", "--no-multicast-scouting", "--connect"])
        .arg(format!("tcp/127.0.0.1:{port}"))
        .output()
        .expect("dtp goal");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let r: dtp_interfaces::GoalReply = serde_json::from_slice(&out.stdout).expect("JSON reply");
    let g = r.goal.expect("the goal");
    assert!(r.accepted && r.goal_id == 4, "{r:?}");
    assert!(g.duration.is_some_and(|d| d > 0.0));
    let q = g.orientation.expect("orientation");
    assert!(
        (q[2] - h).abs() < 1e-12 && (q[3] - h).abs() < 1e-12,
        "{q:?}"
    );
    let r = dtp::goal::send(&session, &keys, None, t).expect("reply");
    assert!(r.accepted && r.goal_id == 4 && r.goal == Some(g), "{r:?}");
    run.finish_at(sc.run_time);
}

/// The future-work scenarios and other MPC rates go through zenoh bit for
/// bit too: the time-optimal `fastest`, `reorient` (orientation planned,
/// held in position and orientation), and `interrupted` with the planner at
/// 50 Hz (its instants off the selector's ticks) and at the selector's
/// 320 Hz. Summary and every trace row (`trace.csv`) are identical.
#[test]
fn up_matches_in_process_future_work_scenarios_and_planner_rates() {
    for (name, rate) in [
        ("fastest", None),
        ("reorient", None),
        ("interrupted", Some((50.0, 0.015))),
        ("interrupted", Some((320.0, 0.002))),
    ] {
        let tag = rate.map_or(String::new(), |(hz, _)| format!("-{hz}hz"));
        let dir = harness::scratch(&format!("up-{name}{tag}"));
        let mut cmd = Command::new(harness::dtp_exe());
        cmd.args(["up", "--scenario", name, "--quiet", "--no-plots"]);
        let mut sc = Scenario::builtin(name).unwrap();
        if let Some((hz, delay)) = rate {
            cmd.args(["--planner-hz", &hz.to_string()])
                .args(["--planner-delay", &delay.to_string()]);
            sc.rates.mpc_hz = hz;
            sc.planner_delay = delay;
        }
        let out = cmd
            .args(["--stall-timeout", "60", "--out"])
            .arg(&dir)
            .output()
            .expect("run dtp up");
        assert!(
            out.status.success(),
            "{name}{tag}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let up: Summary = serde_json::from_slice(&out.stdout).expect("summary");
        matches_in_process(&sc, &up, &dir, &format!("{name}{tag}"));
    }
}

/// How many messages a recording holds on `dtp/arm6/<key>`.
fn on_wire(rec: &dtp_record::Loaded, key: &str) -> u64 {
    rec.counts
        .get(&format!("dtp/arm6/{key}"))
        .copied()
        .unwrap_or(0)
}

/// `up` (and `dir/trace.csv`) is the in-process run of `sc` bit for bit.
fn matches_in_process(sc: &Scenario, up: &Summary, dir: &std::path::Path, what: &str) {
    let (ip, tr) = in_process(sc);
    assert!(ip.reached, "{what}: {ip:?}");
    assert_eq!(&ip, up, "{what}");
    let ip_dir = dir.join("in-process");
    dtp_scenario::report(&ip_dir, &tr, false).expect("report");
    let a = std::fs::read(ip_dir.join("trace.csv")).unwrap();
    let b = std::fs::read(dir.join("trace.csv")).unwrap();
    assert!(a == b, "{what}: trace.csv differs");
}

/// 4 s of the free motion on the wall clock, on a shared host.
const FREE_REALTIME: [&str; 6] = [
    "--scenario",
    "free",
    "--realtime",
    "--shared-host",
    "--until",
    "4",
];

/// Real-time mode (`dtp up --realtime`): the peers pace themselves on the
/// wall clock; the planner solves in its own thread. The arm moves toward the
/// goal and the planner reports measured computation times. (No timing is
/// asserted: only that the loop closes and makes progress.) The wall-clock
/// runs here use `--shared-host`: a CI VM's stalls must not stop the arm
/// for good.
#[test]
fn realtime_peers_close_the_loop() {
    let dir = harness::scratch("up-realtime");
    let s = harness::up(&FREE_REALTIME, &dir);
    assert_loop_closed(&s);
    assert!(s.horizons > 3, "{s:?}");
    assert!(s.mean_measured_ct_s.is_some_and(|ct| ct > 0.0), "{s:?}");
}

/// A wall-clock run closed the loop: the selector ticked, the planner ran,
/// and the arm got closer to the target.
fn assert_loop_closed(s: &Summary) {
    let d0: f64 = (0..3)
        .map(|i| (s.target[i] - s.start[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(s.selector_ticks > 100 && s.mpc_runs > 3, "{s:?}");
    assert!(
        s.final_position_error_m < d0,
        "no progress: {} of {d0} m left",
        s.final_position_error_m
    );
}

/// `dtp up --ee-state when-used` (the controller publishes only the EE
/// states the selector and the planner act on): in lockstep the four
/// processes give the default in-process run bit for bit with 320 EE states
/// per simulated second on the wire (counted in the recording); on the wall
/// clock the loop closes as well, on about a third of the EE states.
#[test]
fn up_with_ee_states_when_used() {
    let up = |name: &str, extra: &[&str]| {
        let dir = harness::scratch(name);
        let mut args = vec!["--ee-state", "when-used", "--record"];
        args.extend(extra);
        let s = harness::up(&args, &dir);
        let rec = dtp_record::read(&dir.join("run.mcap")).unwrap();
        let n = |k: &str| on_wire(&rec, k);
        let times: std::collections::BTreeSet<u64> = rec
            .recording
            .ee
            .iter()
            .map(|e| dtp_interfaces::schedule::us(e.t))
            .collect();
        (s, n("ee_state"), n("torque"), times)
    };
    let (s, ee, torques, times) = up("up-ee-when-used", &["--scenario", "interrupted"]);
    let sc = Scenario::builtin("interrupted").unwrap();
    let (ip, _) = in_process(&sc);
    assert_eq!(ip, s, "lockstep, EE states when used");
    // 25 s: EE state 0, then one per selector tick (every MPC instant is
    // one), exactly those; some are resent while the controller waits.
    let mut timing = sc.params().timing;
    timing.ee_state = dtp_interfaces::EeStateRate::WhenUsed;
    let sched = dtp_interfaces::Schedule::new(&timing);
    let want: std::collections::BTreeSet<u64> = (0..=25_000u64)
        .filter(|&k| sched.publishes_step(k))
        .map(|k| sched.window_start(k))
        .collect();
    assert_eq!(want.len(), 8_001);
    assert_eq!(times, want, "the EE states on the wire");
    assert!(
        torques >= 25_001 && ee < 10_000,
        "{ee} EE states, {torques} torques"
    );

    let (s, ee, torques, _) = up("up-ee-when-used-realtime", &FREE_REALTIME);
    assert_loop_closed(&s);
    // About 320 of every 1000 (more when steps come late under load: each
    // state then covers a longer interval).
    let share = ee as f64 / torques as f64;
    assert!(
        torques > 1000 && (0.2..0.7).contains(&share),
        "{ee} EE states for {torques} torques"
    );
}

/// The other branches of the strategy go through zenoh unchanged too: the
/// quicker motion and the baseline scheme (which hits infeasible horizons).
#[test]
fn up_matches_in_process_quicker_and_baseline() {
    for (name, scheme) in [("quicker", "proposed"), ("interrupted", "baseline")] {
        let dir = harness::scratch(&format!("up-{name}-{scheme}"));
        let up = harness::up(&["--scenario", name, "--scheme", scheme], &dir);
        let mut sc = Scenario::builtin(name).unwrap();
        if scheme == "baseline" {
            sc.scheme = dtp_planner::Scheme::Baseline;
        }
        let (ip, _) = in_process(&sc);
        if scheme == "baseline" {
            assert!(ip.infeasible_runs > 0, "{ip:?}");
        }
        assert_eq!(ip, up, "{name} {scheme}");
    }
}

/// `dtp up --sim python`: the Python (Pinocchio) simulator in place of the
/// Rust one, same keys and codec. Different integrator code, so the outcome
/// matches within tolerance rather than bit for bit: completion time within
/// one selector period, final error within 1 µm, peak force within 1e-6
/// relative. The .venv with dtp_pysim is made by tests/run_all.sh.
#[test]
fn up_with_the_python_sim_matches_within_tolerance() {
    let py = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    let ok = py.exists()
        && Command::new(&py)
            .args(["-c", "import dtp_pysim"])
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} with dtp_pysim not found: tests/run_all.sh installs it",
        py.display()
    );
    let dir = harness::scratch("up-python-sim");
    let out = Command::new(harness::dtp_exe())
        .args(["up", "--sim", "python", "--python"])
        .arg(&py)
        .args(["--quiet", "--no-plots", "--stall-timeout", "60", "--out"])
        .arg(&dir)
        .output()
        .expect("run dtp up");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let up: Summary = serde_json::from_slice(&out.stdout).expect("summary");
    let (ip, _) = in_process(&Scenario::builtin("interrupted").unwrap());
    assert!(up.reached);
    let (a, b) = (ip.completion_time_s.unwrap(), up.completion_time_s.unwrap());
    assert!((a - b).abs() <= 0.003125, "completion {a} vs {b}");
    assert!((ip.final_position_error_m - up.final_position_error_m).abs() <= 1e-6);
    let (fa, fb) = (ip.max_interaction_force_n, up.max_interaction_force_n);
    assert!((fa - fb).abs() <= 1e-6 * fa, "peak force {fa} vs {fb}");
}

/// `dtp up --one-process`: the four peers in one `dtp arm` process, on one
/// zenoh session, handing messages to each other inside the publisher's
/// `put`. In lockstep the outcome is the in-process run's bit for bit (the
/// summary and every trace row), and the traffic is still on the wire: the
/// observer's recording holds every joint state and torque. On the wall
/// clock the loop closes. The flag refuses what one session cannot be.
#[test]
fn up_in_one_process() {
    let dir = harness::scratch("up-one-process");
    let up = harness::up(
        &["--scenario", "interrupted", "--one-process", "--record"],
        &dir,
    );
    let sc = Scenario::builtin("interrupted").unwrap();
    matches_in_process(&sc, &up, &dir, "one process, lockstep");
    let rec = dtp_record::read(&dir.join("run.mcap")).unwrap();
    let n = |k: &str| on_wire(&rec, k);
    assert!(
        n("joint_state") >= 25_001 && n("torque") >= 25_001 && n("ee_state") >= 25_001,
        "on the wire: {:?}",
        rec.counts
    );
    assert!(dir.join("arm.log").exists(), "its log is arm.log");

    let dir = harness::scratch("up-one-process-realtime");
    let s = harness::up(&[&FREE_REALTIME[..], &["--one-process"]].concat(), &dir);
    assert_loop_closed(&s);
    assert!(s.mean_measured_ct_s.is_some_and(|ct| ct > 0.0), "{s:?}");

    for other in [&["--secure"][..], &["--sim", "python"]] {
        let out = Command::new(harness::dtp_exe())
            .args(["up", "--one-process"])
            .args(other)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "--one-process {other:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--one-process"), "{other:?}: {err}");
    }
}

/// `dtp up --realtime --watch status`: the observer takes only the
/// planner's status and horizons and the peers' health, and the run is still
/// the held motion: the plant steps through it, the planner locks during
/// the hold, and the holds shift the final time by
/// most of the hold's 8.5 s or more (8.20 s in lockstep; less on the wall
/// clock's later start, whose arm is slower when the hold comes and locks
/// later; more with protective stops on a loaded host).
/// It ends at the target: the controller's last EE position, asked twice a
/// second, within 1 mm of the scenario's target (the in-process run's), the
/// distance it reports being that one. The summary's trace needs the 1 kHz
/// streams, so `status.json` replaces it; lockstep and `--record` are
/// refused.
#[test]
fn up_watching_only_the_status() {
    let dir = harness::scratch("up-watch-status");
    let out = Command::new(harness::dtp_exe())
        .args(["up", "--realtime", "--shared-host", "--watch", "status"])
        .args(["--until", "30"])
        .args(["--quiet", "--no-plots", "--stall-timeout", "60", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("status.json")).unwrap()).unwrap();
    assert_eq!(s, file, "printed and written");
    assert!(!dir.join("trace.csv").exists() && !dir.join("summary.json").exists());
    let f = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
    assert!(f("sim_t") >= 29.5, "{s}");
    assert!(f("mpc_runs") >= 40.0 && f("locked_runs") >= 1.0, "{s}");
    let (want, _) = in_process(&Scenario::builtin("interrupted").unwrap());
    let at: Vec<f64> = serde_json::from_value(s["final_position"].clone()).unwrap();
    let err = (0..3)
        .map(|i| (at[i] - want.target[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        err <= 1e-3 && s["reached"] == true,
        "{err} m from the target: {s}"
    );
    assert!((f("final_position_error_m") - err).abs() <= 1e-9, "{s}");
    assert_eq!(f("infeasible_runs"), 0.0, "{s}");
    // At least most of the hold; more when a loaded host adds protective
    // stops, which hold the reference too (10.0 s seen with five).
    let shift = f("last_planned_tN_s") - f("first_planned_tN_s");
    assert!(shift >= 5.0, "t_N shifted {shift} s: {s}");
    for p in ["planner", "selector", "controller", "sim"] {
        assert!(s["health"][p]["t"].as_f64().is_some(), "{p}'s health: {s}");
    }
    for other in [
        &["--watch", "status"][..],
        &["--watch", "status", "--realtime", "--record"],
    ] {
        let out = Command::new(harness::dtp_exe())
            .arg("up")
            .args(other)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{other:?}");
    }
}

/// `dtp arm --peers planner,selector,controller` next to a separate
/// `dtp sim --wait-for planner+selector+controller` (one session, one
/// link; as next to a robot's own driver) runs the lockstep motion to
/// the very joint state that all four in one `dtp arm` reach (the final
/// state each prints at `--until`, byte for byte; `up_in_one_process` holds
/// the full arm to the in-process run).
#[test]
fn arm_split_across_processes_matches_the_whole_arm() {
    let params =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/params/interrupted.json");
    let ports = dtp::up::free_ports(2);
    let endpoint = |p: u16| format!("tcp/127.0.0.1:{p}");
    let common = |cmd: &mut Command| {
        cmd.arg("--params")
            .arg(&params)
            .args(["--time", "sim", "--no-multicast-scouting"]);
    };
    let mut whole = Command::new(harness::dtp_exe());
    whole.args(["arm", "--listen", &endpoint(ports[0])]);
    common(&mut whole);
    let out = whole
        .args(["--until", "25", "--exit-at-until"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The final joint state's line (zenoh's own log lines go to stdout too).
    let state = |out: Vec<u8>| {
        String::from_utf8(out)
            .unwrap()
            .lines()
            .find(|l| l.starts_with("{\"t\":"))
            .map(str::to_string)
            .unwrap_or_default()
    };
    let whole = state(out.stdout);

    let mut three = Command::new(harness::dtp_exe());
    three
        .args(["arm", "--peers", "planner,selector,controller"])
        .args([
            "--listen",
            &endpoint(ports[0]),
            "--connect",
            &endpoint(ports[1]),
        ]);
    common(&mut three);
    let mut three = three
        .stdin(std::process::Stdio::piped())
        .arg("--exit-on-stdin-close")
        .spawn()
        .unwrap();
    let mut sim = Command::new(harness::dtp_exe());
    sim.args([
        "sim",
        "--listen",
        &endpoint(ports[1]),
        "--connect",
        &endpoint(ports[0]),
    ])
    .args(["--wait-for", "planner+selector+controller"]);
    common(&mut sim);
    let out = sim
        .args(["--until", "25", "--exit-at-until"])
        .output()
        .unwrap();
    drop(three.stdin.take());
    let status = three.wait().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(status.success(), "the three peers' process: {status}");
    let split = state(out.stdout);
    assert!(whole.contains("\"t\":25.0"), "{whole}");
    assert_eq!(whole, split);
}
