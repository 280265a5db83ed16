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

/// What a run did: the sim's protective stops, whether the motion
/// completed, when on the (virtual) clock the sim stopped the arm for a
/// torque timeout, and the controller's stalls (from, to); times in s.
struct Outcome {
    stops: u64,
    reached: bool,
    torque_timeouts: Vec<f64>,
    controller_stalls: Vec<(f64, f64)>,
    sim_stalls: Vec<(f64, f64)>,
}

impl Outcome {
    /// How long the sim ran (was not stalled itself) from `from` to `to`, s:
    /// the silence it counts is in the steps it ran.
    fn sim_ran(&self, from: f64, to: f64) -> f64 {
        let stalled: f64 = self
            .sim_stalls
            .iter()
            .map(|&(a, b)| (b.min(to) - a.max(from)).max(0.0))
            .sum();
        to - from - stalled
    }

    /// The longest stall of the controller, s.
    fn longest(&self) -> f64 {
        self.controller_stalls
            .iter()
            .map(|(from, to)| to - from)
            .fold(0.0, f64::max)
    }
}

fn outcome(shared: bool, cond: Conditions) -> Outcome {
    let sc = Scenario::builtin("free").unwrap();
    let mut p = sc.params();
    if shared {
        p = p.shared_host();
    }
    p.validate().unwrap();
    let (tr, w) = wall::run_with(&sc, &p, cond).unwrap();
    let s = summarize(&tr);
    Outcome {
        stops: s.faults.get("sim").map_or(0, |h| h.faults),
        reached: s.reached,
        // The sim machine's own log line for the stop, at the clock time
        // it was taken (a health report's time is the sim's, which lags the
        // clock by the steps stalls skipped).
        torque_timeouts: w
            .log
            .iter()
            .filter(|(_, who, text)| *who == "sim" && text.starts_with("Stopped: TorqueTimeout"))
            .map(|(t, _, _)| *t)
            .collect(),
        controller_stalls: stalls_of(&w, "controller"),
        sim_stalls: stalls_of(&w, "sim"),
    }
}

/// The stalls of one machine (from, to; s).
fn stalls_of(w: &wall::VirtualWall, name: &str) -> Vec<(f64, f64)> {
    w.stalls_applied
        .iter()
        .filter(|(who, _, _)| *who == Some(name))
        .map(|&(_, from, to)| (from, to))
        .collect()
}

#[test]
fn the_defaults_stop_on_a_stalling_host_and_the_shared_host_profile_rides_through() {
    for seed in 1..=3 {
        let cond = stalling(seed, 4.0, 0.045);
        let defaults = outcome(false, cond);
        let (stops, longest) = (defaults.stops, defaults.longest());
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
        let shared = outcome(true, cond);
        assert_eq!(shared.stops, 0, "seed {seed}: the profile stopped the arm");
        assert!(shared.reached, "seed {seed}: the motion did not complete");
    }
}

/// The profile's torque timeout, s.
fn timeout() -> f64 {
    Scenario::builtin("free")
        .unwrap()
        .params()
        .shared_host()
        .safety
        .sim
        .torque_timeout
}

#[test]
fn the_shared_host_profile_still_stops_a_controller_silent_past_its_timeout() {
    // Stalls up to 0.4 s: some of the controller's last longer than 60 ms.
    let timeout = timeout();
    let mut seen = 0;
    for seed in 1..=3 {
        let o = outcome(true, stalling(seed, 1.0, 0.4));
        let longest = o.longest();
        eprintln!(
            "seed {seed}: profile, controller stalls up to {longest:.3} s: {} stops, torque timeouts at {:.3?}",
            o.stops, o.torque_timeouts
        );
        for &(from, to) in o
            .controller_stalls
            .iter()
            .filter(|(f, t)| t - f > timeout + 0.01)
        {
            seen += 1;
            // A torque timeout once the sim has run `timeout` since the
            // controller's last command (answering a state of at most a
            // step or two before the stall), within a few ticks.
            assert!(
                o.torque_timeouts.iter().any(|&at| {
                    at > from && (timeout - 0.001..=timeout + 0.005).contains(&o.sim_ran(from, at))
                }),
                "seed {seed}: no torque timeout {timeout} s into the controller's silence {from:.3}..{to:.3}: {:?}",
                o.torque_timeouts
            );
        }
    }
    assert!(
        seen >= 2,
        "only {seen} runs stalled the controller past 80 ms"
    );
}
