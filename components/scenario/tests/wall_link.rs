//! A slow or lossy link between the controller and the sim, on the four
//! wall-clock machines in virtual time (`dtp_scenario::wall`): one-way
//! delay and message loss swept over a 6 s free motion. Every point
//! completes or ends safe (stopped or at rest), moves the tip at most
//! 0.25 m/s, and applies finite torques; the clean link completes; with
//! the default watchdogs, 2 ms each way (a 4 ms round trip against the
//! 3 ms deadline) never lets the arm leave its start hold. The same sweep
//! on real processes and a real network (`tests/net_faults.rs`) keeps the
//! points only a real link shows: TCP under packet loss, and a proxy's delay.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_interfaces::PeerState;
use dtp_scenario::wall::{self, Conditions, Link};
use dtp_scenario::{summarize, Scenario};

/// Joint speed under which the arm is at rest, rad/s.
const REST: f64 = 5e-3;
const MAX_TIP_SPEED: f64 = 0.25;

struct Outcome {
    what: String,
    reached: bool,
    stops: u64,
    ends: PeerState,
    at_rest: bool,
    peak: f64,
    finite: bool,
}

/// The 6 s free motion and as long again, with `delay` s each way and a
/// `drop` probability on the controller–sim link.
fn point(delay: f64, drop: f64, defaults: bool) -> Outcome {
    let mut sc = Scenario::builtin("free").unwrap();
    sc.duration = Some(6.0);
    sc.run_time = 14.0;
    let params = if defaults {
        sc.params()
    } else {
        sc.params().shared_host()
    };
    let cond = Conditions {
        link: Some(Link {
            between: ["controller", "sim"],
            delay,
            drop,
        }),
        ..Conditions::default()
    };
    let (tr, w) = wall::run_with(&sc, &params, cond).unwrap();
    let s = summarize(&tr);
    let sim = w.recording.health.get("sim").cloned();
    let last = w.recording.joints.values().next_back().unwrap();
    Outcome {
        what: format!(
            "delay {:.0} ms, loss {:.1} %{}",
            delay * 1e3,
            drop * 100.0,
            if defaults { " (default watchdogs)" } else { "" }
        ),
        reached: s.reached,
        stops: sim.as_ref().map_or(0, |h| h.faults),
        ends: sim.as_ref().map_or(PeerState::Ok, |h| h.state),
        at_rest: last.qd.iter().all(|v| v.abs() < REST),
        peak: s.max_tip_speed_mps,
        finite: w
            .recording
            .joints
            .values()
            .all(|j| j.tau.iter().all(|v| v.is_finite())),
    }
}

#[test]
fn delay_and_loss_on_the_controller_sim_link_complete_or_end_safe() {
    let mut outcomes = Vec::new();
    for delay in [0.0, 1e-3, 2e-3, 5e-3] {
        outcomes.push(point(delay, 0.0, false));
    }
    for drop in [0.005, 0.01, 0.02] {
        outcomes.push(point(0.0, drop, false));
    }
    outcomes.push(point(1e-3, 0.0, true));
    for o in &outcomes {
        eprintln!(
            "{}: reached {}, {} stops, sim {:?}{}, tip {:.3} m/s",
            o.what,
            o.reached,
            o.stops,
            o.ends,
            if o.at_rest { " at rest" } else { "" },
            o.peak
        );
        assert!(o.finite, "{}: a non-finite torque", o.what);
        assert!(o.peak <= MAX_TIP_SPEED, "{}: tip at {} m/s", o.what, o.peak);
        assert!(
            o.reached || o.ends == PeerState::Stopped || o.at_rest,
            "{}: neither completed nor ended safe ({} stops)",
            o.what,
            o.stops
        );
    }
    assert!(outcomes[0].reached, "the clean link");
}

#[test]
fn with_the_default_watchdogs_a_4_ms_round_trip_keeps_the_arm_in_its_start_hold() {
    let o = point(2e-3, 0.0, true);
    assert!(
        !o.reached && o.ends == PeerState::Stopped && o.at_rest && o.stops == 0,
        "{}: reached {}, ends {:?}, at rest {}, {} stops",
        o.what,
        o.reached,
        o.ends,
        o.at_rest,
        o.stops
    );
}
