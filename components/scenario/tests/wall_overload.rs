//! The held motion (`interrupted`: a person holds the arm from 2 s to
//! 10.5 s) on the four wall-clock machines, in virtual time, on an
//! overloaded host: late deliveries, stalls of one machine and of the whole
//! host, dropped messages (`dtp_scenario::wall`). The same bounds as the
//! real overload test (`tests/safety_overload.rs`): every run completes or
//! stops safely, pushes the holder with at most 60 N, and moves the tip at
//! most 0.25 m/s, except in the 0.5 s after the release (≤ 0.35 m/s: the
//! impedance's spring-back over up to d_max of tracking error).
//!
//! The runs are deterministic: a seed that broke a bound is a fixed case
//! here. The first three are the runs, out of 1200 swept, in which the
//! planner's locked re-plan started from the release's measured
//! acceleration and the tip ran at 0.5–0.6 m/s past t = 11 s (the real
//! overload test can meet the same: 0.69 m/s).

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_interfaces::PeerState;
use dtp_scenario::wall::{self, Conditions};
use dtp_scenario::{summarize, Scenario, Trace};

/// End of the hold in `interrupted`, s.
const RELEASE: f64 = 10.5;

/// A loaded host: 50–500 µs per delivery, 2 ms per MPC run, and the given
/// stalls (per second, longest in s) and drop probability.
fn loaded(seed: u64, stalls: (f64, f64), host_stalls: (f64, f64), drop: f64) -> Conditions {
    Conditions {
        seed,
        latency: [50e-6, 500e-6],
        stall_rate: stalls.0,
        stall_max: stalls.1,
        host_stall_rate: host_stalls.0,
        host_stall_max: host_stalls.1,
        planner_compute: 2e-3,
        drop,
        link: None,
    }
}

/// Peak tip speed outside and within the 0.5 s after the release, and the
/// time of the first.
fn tip_speeds(tr: &Trace) -> (f64, f64, f64) {
    let (mut free, mut at, mut release) = (0.0f64, 0.0, 0.0f64);
    for r in &tr.rows {
        let v = (r.v[0] * r.v[0] + r.v[1] * r.v[1] + r.v[2] * r.v[2]).sqrt();
        if (RELEASE..RELEASE + 0.5).contains(&r.t) {
            release = release.max(v);
        } else if v > free {
            (free, at) = (v, r.t);
        }
    }
    (free, at, release)
}

/// Runs `interrupted` under `cond` and checks the bounds; returns the
/// number of stalls the host applied (so a sweep can show it was loaded).
fn gentle_under(cond: Conditions) -> usize {
    let sc = Scenario::builtin("interrupted").unwrap();
    let (tr, w) = wall::run(&sc, cond).unwrap();
    let s = summarize(&tr);
    let sim = s.faults.get("sim");
    let stopped = sim.is_some_and(|h| h.faults > 0 || h.state == PeerState::Stopped);
    let (free, at, release) = tip_speeds(&tr);
    let what = format!(
        "{cond:?}: reached {}, peak force {:.1} N, tip {free:.3} m/s at {at:.3} s, \
         {release:.3} m/s after the release, {} stops, {} stalls",
        s.reached,
        s.max_interaction_force_n,
        sim.map_or(0, |h| h.faults),
        w.stalls_applied.len()
    );
    assert!(
        s.reached || stopped,
        "neither completed nor stopped: {what}"
    );
    assert!(s.max_interaction_force_n <= 60.0, "{what}");
    assert!(free <= 0.25, "{what}");
    assert!(release <= 0.35, "{what}");
    assert!(s.max_tip_speed_mps > 0.01, "never moved: {what}");
    w.stalls_applied.len()
}

#[test]
fn the_runs_that_carried_the_release_into_the_reference_stay_gentle() {
    // Stalls and drops; stalls only (no message lost); a heavier stall mix.
    gentle_under(loaded(86, (2.0, 0.02), (0.5, 0.02), 0.01));
    gentle_under(loaded(193, (3.0, 0.03), (0.5, 0.03), 0.0));
    gentle_under(loaded(56, (1.0, 0.05), (0.2, 0.05), 0.005));
}

#[test]
fn an_unloaded_host_runs_the_held_motion_gently() {
    gentle_under(Conditions::default());
}

#[test]
fn a_sweep_of_loaded_hosts_stays_gentle() {
    let mut stalls = 0;
    for seed in 0..30 {
        stalls += gentle_under(loaded(seed, (5.0, 0.04), (1.0, 0.03), 0.01));
        stalls += gentle_under(loaded(1000 + seed, (2.0, 0.02), (0.5, 0.02), 0.0));
    }
    assert!(
        stalls > 30 * 25 * 4,
        "the host was hardly loaded: {stalls} stalls"
    );
}
