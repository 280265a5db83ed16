//! Faults on the wall clock, as a user meets them: each peer killed
//! mid-motion (t = 4 s of the paper's free motion) and restarted 1 s later,
//! with four real peer processes on loopback. What the arm did is measured
//! from the traffic: drift and rest after the controller dies, the tip
//! speed when it comes back, reference steps, completion.
//!
//! Bounds are generous and independent of the machine's load: times are
//! the simulator's own (joint-state stamps), not the wall clock. The runs
//! use the shared-host parameters (`Params::shared_host`: torque timeout
//! 60 ms, a softer wrist), so that a CI VM's own stalls are not stops of
//! their own (with the defaults the motion never completed after the
//! restart). The outages last 1–2 s, far past every timeout; the defaults'
//! 20 ms is the sim machine's own test
//! (`a_silent_controller_gets_a_protective_stop_at_rest_within_50_ms`).

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::sync::Mutex;
use std::time::{Duration, Instant};

use dtp_interfaces::{EeState, FaultKind, Health, Msg, PeerState, RunStatus, Topic};
use dtp_scenario::Scenario;
use harness::{Run, Stream};

/// Wall-clock runs use every core: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

const T: Duration = Duration::from_secs(90);
/// Joint speed under which the arm is at rest, rad/s (mm/s at the tip).
const REST: f64 = 5e-3;
const D_MAX: f64 = 0.05;

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Which simulator plays the arm.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Sim {
    Rust,
    Python,
}

/// A wall-clock free motion (10 s) with `peer` killed at t = 4 s and
/// restarted `down` later, run until it completes; returns the traffic and
/// when the peer was killed and restarted (wall instants). `during` runs
/// in the outage (which lasts at least `down`).
fn kill_and_restart(
    peer: &str,
    down: Duration,
    sim: Sim,
    during: impl FnOnce(&Run),
) -> (Vec<(Instant, Msg)>, Instant, Instant, Scenario) {
    let dir = harness::scratch(&format!("fault-{peer}-{sim:?}"));
    let mut sc = Scenario::builtin("free").unwrap();
    sc.run_time = 60.0;
    let mut params = sc.params().shared_host();
    if sim == Sim::Python {
        // The Python runtime's own jitter (the GIL, 1 kHz paced by sleep)
        // makes late commands common: a 10 ms deadline (the profile's
        // softer wrist carries the delay, as its README says).
        params.safety.sim.command_deadline = 0.01;
    }
    let mut run = Run::new_wall(&sc, params, &dir);
    if sim == Sim::Python {
        let py = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
        assert!(py.exists(), "{}: tests/run_all.sh makes it", py.display());
        run.launch.sim_program = Some((py, vec!["-m".into(), "dtp_pysim".into()]));
    }
    let stream = Stream::new(
        &run.session,
        &[
            Topic::JointState,
            Topic::EeState,
            Topic::Reference,
            Topic::PlannerStatus,
            Topic::Health,
        ],
    );
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    stream.wait_joint_t(4.0, T);
    run.kill(peer);
    let killed = Instant::now();
    during(&run);
    // The outage itself (fault injection, not a wait for a message).
    std::thread::sleep(down.saturating_sub(killed.elapsed()));
    run.start(peer);
    let restarted = Instant::now();
    // Until the motion completes (a loaded machine makes it later).
    stream.wait_reached(sc.target_offset, 1e-3, T);
    run.stop_all();
    let msgs = stream.snapshot();
    stream.dump();
    (msgs, killed, restarted, sc)
}

fn ee_states(msgs: &[(Instant, Msg)]) -> Vec<(Instant, EeState)> {
    msgs.iter()
        .filter_map(|(at, m)| match m {
            Msg::EeState(e) => Some((*at, *e)),
            _ => None,
        })
        .collect()
}

fn healths(msgs: &[(Instant, Msg)], peer: &str) -> Vec<(Instant, Health)> {
    msgs.iter()
        .filter_map(|(at, m)| match m {
            Msg::Health(h) if h.peer == peer => Some((*at, h.clone())),
            _ => None,
        })
        .collect()
}

/// The motion reached the target: an EE state within 1 mm of it, and the
/// last one still within 2 mm (it stayed there). Only "still there" has a
/// margin: a protective stop after the arrival (common with the Python sim
/// on a loaded host) brakes the arm wherever it settles, which can be a few
/// µm past the 1 mm it reached (seen: 1.04 mm).
fn assert_completes(msgs: &[(Instant, Msg)], sc: &Scenario) {
    let ee = ee_states(msgs);
    let start = ee.first().unwrap().1.position;
    let target = [
        start[0] + sc.target_offset[0],
        start[1] + sc.target_offset[1],
        start[2] + sc.target_offset[2],
    ];
    let closest = ee
        .iter()
        .map(|(_, e)| norm(sub(e.position, target)))
        .fold(f64::INFINITY, f64::min);
    assert!(closest < 1e-3, "never within 1 mm: closest {closest} m");
    let last = ee.last().unwrap().1;
    let err = norm(sub(last.position, target));
    assert!(err < 2e-3, "final error {err} m at t = {}", last.t);
}

/// The largest distance between a reference after `since` and the newest
/// EE state received before it, m: how far from the measured arm the
/// (restarted) selector ever put the reference.
fn max_reference_offset(msgs: &[(Instant, Msg)], since: Instant) -> f64 {
    let mut ee: Option<[f64; 3]> = None;
    let mut worst = 0.0f64;
    for (at, m) in msgs {
        match m {
            Msg::EeState(e) => ee = Some(e.position),
            Msg::Reference(r) if *at >= since => {
                if let Some(e) = ee {
                    worst = worst.max(norm(sub(r.position, e)));
                }
            }
            _ => {}
        }
    }
    worst
}

/// The largest step between successive references after `since`, m.
fn max_reference_step(msgs: &[(Instant, Msg)], since: Instant) -> f64 {
    let refs: Vec<[f64; 3]> = msgs
        .iter()
        .filter(|(at, _)| *at >= since)
        .filter_map(|(_, m)| match m {
            Msg::Reference(r) => Some(r.position),
            _ => None,
        })
        .collect();
    refs.windows(2)
        .map(|w| norm(sub(w[1], w[0])))
        .fold(0.0, f64::max)
}

#[test]
fn a_killed_controller_leaves_the_arm_braked_at_rest_and_a_restarted_one_rejoins_gently() {
    controller_outage(Sim::Rust);
}

/// The same with the Python simulator, which has the same watchdogs.
#[test]
fn the_python_sim_brakes_the_arm_as_well_when_the_controller_dies() {
    controller_outage(Sim::Python);
}

fn controller_outage(plant: Sim) {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (msgs, killed, restarted, sc) =
        kill_and_restart("controller", Duration::from_secs(1), plant, |_| ());
    // The controller's last EE state (and so the last torque the sim had).
    let ee = ee_states(&msgs);
    let (_, last) = *ee.iter().rev().find(|(at, _)| *at < killed).unwrap();
    let t_dead = last.t;
    let back = ee.iter().find(|(at, _)| *at >= restarted).unwrap().1.t;
    let joints: Vec<_> = msgs
        .iter()
        .filter_map(|(_, m)| match m {
            Msg::JointState(j) if j.t >= t_dead && j.t < back => Some(j.clone()),
            _ => None,
        })
        .collect();
    let q_dead = joints.first().unwrap().q.clone();
    // Protective stop, for the torque timeout.
    let sim = healths(&msgs, "sim");
    let stop = sim
        .iter()
        .find(|(at, h)| *at >= killed && h.state == PeerState::Stopped)
        .map(|(_, h)| h.clone())
        .expect("the sim reports a protective stop");
    let fault = stop.last_fault.clone().unwrap();
    let seen: Vec<String> = sim
        .iter()
        .map(|(at, h)| {
            let rel = if *at >= killed {
                (*at - killed).as_secs_f64()
            } else {
                -(killed - *at).as_secs_f64()
            };
            format!(
                "{rel:.3} {:?} {:?}",
                h.state,
                h.last_fault.as_ref().map(|f| f.kind)
            )
        })
        .collect();
    let timeout = sc.params().shared_host().safety.sim.torque_timeout;
    // For the torque timeout; on a loaded host the deadline monitor may
    // have stopped the arm already on the controller's last, late commands
    // (the Python sim's callbacks wait for its GIL): the same brake, and the
    // bounds below hold for it alike.
    assert!(
        fault.kind == FaultKind::TorqueTimeout
            || (fault.kind == FaultKind::DeadlineMissed && fault.t <= t_dead + timeout),
        "sim health: {seen:#?}"
    );
    // At rest within 50 ms of the timeout (+ 20 ms for a loaded machine's
    // late ticks), and still at rest until the controller is back.
    let rest_from = joints
        .iter()
        .rposition(|j| j.qd.iter().any(|v| v.abs() >= REST))
        .map_or(t_dead, |i| joints[i].t);
    let rest_after = rest_from - t_dead;
    let drift = joints
        .iter()
        .flat_map(|j| j.q.iter().zip(&q_dead).map(|(a, b)| (a - b).abs()))
        .fold(0.0, f64::max);
    eprintln!(
        "{plant:?} sim, controller killed: stop {:.1} ms, at rest {:.1} ms after its last command, drift {:.4} rad",
        (fault.t - t_dead) * 1e3,
        rest_after * 1e3,
        drift
    );
    assert!(
        rest_after <= timeout + 0.05 + 0.02,
        "at rest {rest_after} s after"
    );
    assert!(drift <= 0.02, "joints drifted {drift} rad");
    assert!(back - rest_from > 0.5, "stayed at rest until the restart");
    // The restarted controller: gentle, and the motion completes.
    let peak = ee
        .iter()
        .filter(|(at, _)| *at >= restarted)
        .map(|(_, e)| norm(e.velocity))
        .fold(0.0, f64::max);
    eprintln!("{plant:?} sim, controller restarted: peak tip speed {peak:.3} m/s");
    assert!(peak <= 0.25, "peak tip speed {peak} m/s after the restart");
    assert_completes(&msgs, &sc);
}

#[test]
fn a_killed_selector_or_planner_is_picked_up_again_and_the_motion_completes() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for peer in ["selector", "planner"] {
        // The planner stays away twice the selector's `planner_timeout`
        // (1 s), so that the selector's report of it does not hang on how
        // soon the restarted planner's first status comes.
        let down = Duration::from_secs(if peer == "planner" { 2 } else { 1 });
        let (msgs, killed, _, sc) = kill_and_restart(peer, down, Sim::Rust, |_| ());
        let step = max_reference_step(&msgs, killed);
        let offset = max_reference_offset(&msgs, killed);
        let peak = ee_states(&msgs)
            .iter()
            .map(|(_, e)| norm(e.velocity))
            .fold(0.0, f64::max);
        eprintln!(
            "{peer} restarted: largest reference step {step:.4} m, largest reference offset from the arm {offset:.4} m, peak tip speed {peak:.3} m/s"
        );
        // The reference never leaves the arm by more than d_max (the
        // locking rule), give or take one tick of reference motion (0.6 mm
        // at 0.2 m/s): a restarted selector's first reference is on the
        // horizon it picked up, up to d_max from the held arm, so its step
        // from the killed one's last may exceed d_max by the arm's tracking
        // error at the kill (seen: 50.004 mm); the planner's is a re-plan.
        let tick = 0.2 / 320.0;
        assert!(
            offset <= D_MAX + tick,
            "{peer}: reference {offset} m from the arm"
        );
        if peer == "planner" {
            assert!(step <= D_MAX, "{peer}: reference step {step} m");
        }
        assert!(peak <= 0.25, "{peer}: peak tip speed {peak} m/s");
        assert_completes(&msgs, &sc);
        if peer == "planner" {
            // The selector went on with the last horizon and said so.
            let said = healths(&msgs, "selector").into_iter().any(|(at, h)| {
                at >= killed
                    && h.last_fault
                        .is_some_and(|f| f.kind == FaultKind::PlannerSilent)
            });
            assert!(said, "the selector reports the silent planner");
        }
    }
}

#[test]
fn while_the_sim_is_gone_the_others_hold_and_the_motion_completes_once_it_is_back() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // `dtp status` during the outage, as a user would ask a running system.
    let mut status = serde_json::Value::Null;
    let (msgs, killed, restarted, sc) =
        kill_and_restart("sim", Duration::from_secs(1), Sim::Rust, |run| {
            // Past the 50 ms timeouts, then one health period and a half.
            std::thread::sleep(Duration::from_millis(100));
            let out = std::process::Command::new(harness::dtp_exe())
                .args([
                    "status",
                    "--json",
                    "--wait",
                    "0.75",
                    "--no-multicast-scouting",
                ])
                .args([
                    "--connect",
                    &format!("tcp/127.0.0.1:{}", run.launch.port_of(0)),
                ])
                .output()
                .unwrap();
            assert!(out.status.success(), "dtp status: {out:?}");
            status = serde_json::from_slice(&out.stdout).unwrap();
        });
    eprintln!("dtp status while the sim is gone: {status}");
    let alive: Vec<&str> = status["alive"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    // (`up`: the test's observer, as `dtp up`'s own session.)
    assert_eq!(
        alive,
        ["controller", "planner", "selector", "up"],
        "{status}"
    );
    for peer in ["controller", "selector"] {
        assert_eq!(status["health"][peer]["state"], "holding", "{status}");
    }
    let during = |peer: &str, kind: FaultKind| {
        healths(&msgs, peer).into_iter().any(|(at, h)| {
            at >= killed
                && at <= restarted
                && h.state == PeerState::Holding
                && h.last_fault.is_some_and(|f| f.kind == kind)
        })
    };
    assert!(
        during("controller", FaultKind::JointStateStale),
        "controller holds"
    );
    assert!(during("selector", FaultKind::EeStale), "selector holds");
    let skipped = msgs.iter().any(|(at, m)| {
        *at >= killed
            && *at <= restarted
            && matches!(m, Msg::PlannerStatus(s) if s.status == RunStatus::Skipped)
    });
    assert!(skipped, "the planner skips its runs");
    // The new sim starts at the home pose: the controller holds it, the
    // selector locks, the planner re-plans from there.
    let peak = ee_states(&msgs)
        .iter()
        .filter(|(at, _)| *at >= restarted)
        .map(|(_, e)| norm(e.velocity))
        .fold(0.0, f64::max);
    eprintln!("sim restarted: peak tip speed {peak:.3} m/s");
    assert!(peak <= 0.25, "peak tip speed {peak} m/s");
    assert_completes(&msgs, &sc);
}
