//! The shared-host profile (`Params::shared_host`, `dtp up --shared-host`)
//! on the virtual wall clock (`dtp_scenario::wall`): a host that stalls one
//! process at a time for up to 45 ms, a few times a second (what a CI VM
//! does to the 1 kHz loop). With the default watchdogs, which are for a
//! real-time host, the sim stops the arm for it; with the profile the
//! motion runs through without a stop. And the profile still stops the arm
//! when the controller is silent for longer than its 60 ms.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_scenario::wall::{self, Conditions};
use dtp_scenario::{summarize, Scenario};

/// Stalls of one machine at a time (drawn at random), `rate` per second,
/// each up to `longest` s; 50–500 µs per delivery.
fn stalling(seed: u64, rate: f64, longest: f64) -> Conditions {
    Conditions {
        seed,
        latency: [50e-6, 500e-6],
        stall_rate: rate,
        stall_max: longest,
        planner_compute: 2e-3,
        ..Conditions::default()
    }
}

/// The sim's protective stops, whether the motion completed, and the
/// longest stall of the controller (s).
fn outcome(shared: bool, cond: Conditions) -> (u64, bool, f64) {
    let sc = Scenario::builtin("free").unwrap();
    let mut p = sc.params();
    if shared {
        p = p.shared_host();
    }
    p.validate().unwrap();
    let (tr, w) = wall::run_with(&sc, &p, cond).unwrap();
    let s = summarize(&tr);
    let stops = s.faults.get("sim").map_or(0, |h| h.faults);
    let controller = w
        .stalls_applied
        .iter()
        .filter(|(who, _, _)| *who == Some("controller"))
        .map(|(_, from, to)| to - from)
        .fold(0.0, f64::max);
    (stops, s.reached, controller)
}

#[test]
fn the_defaults_stop_on_a_stalling_host_and_the_shared_host_profile_rides_through() {
    for seed in 1..=3 {
        let cond = stalling(seed, 4.0, 0.045);
        let (stops, _, longest) = outcome(false, cond);
        // The host did stall the controller past the default 20 ms.
        assert!(
            longest > 0.025,
            "seed {seed}: longest controller stall {longest} s"
        );
        assert!(
            stops >= 1,
            "seed {seed}: the defaults never stopped ({longest} s stalls)"
        );
        eprintln!("seed {seed}: defaults {stops} stops (controller stalls up to {longest:.3} s)");
        let (stops, reached, _) = outcome(true, cond);
        assert_eq!(stops, 0, "seed {seed}: the profile stopped the arm");
        assert!(reached, "seed {seed}: the motion did not complete");
    }
}

#[test]
fn the_shared_host_profile_still_stops_a_controller_silent_past_its_timeout() {
    // Stalls up to 0.4 s: some of the controller's last longer than 60 ms.
    let mut seen = 0;
    for seed in 1..=3 {
        let (stops, _, longest) = outcome(true, stalling(seed, 1.0, 0.4));
        eprintln!("seed {seed}: profile, controller stalls up to {longest:.3} s: {stops} stops");
        if longest > 0.08 {
            seen += 1;
            assert!(
                stops >= 1,
                "seed {seed}: a {longest} s silence went unstopped"
            );
        }
    }
    assert!(
        seen >= 2,
        "only {seen} runs stalled the controller past 80 ms"
    );
}
