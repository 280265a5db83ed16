//! Start order does not matter, and a peer restarted mid-run is picked up.
//! Real peer processes and zenoh sessions on tcp/127.0.0.1, scouting off.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::time::Duration;

use dtp_interfaces::Recording;
use dtp_interfaces::Schedule;
use dtp_scenario::{trace_from_lockstep, PlantKind, Scenario, Trace};

fn trace(sc: &Scenario, rec: &Recording) -> Trace {
    trace_from_lockstep(sc, PlantKind::Arm, &Schedule::new(&sc.params().timing), rec)
        .expect("trace")
}

const T: Duration = Duration::from_secs(120);

/// Peers started in reverse order, with pauses: the lockstep run is still
/// the in-process run, row for row.
#[test]
fn reverse_start_order_gives_the_same_run() {
    let dir = harness::scratch("reverse-order");
    let mut sc = Scenario::builtin("free").unwrap();
    sc.run_time = 3.0;
    let mut run = harness::Run::new(&sc, &dir);
    for p in ["sim", "controller", "selector", "planner"] {
        run.start(p);
        std::thread::sleep(Duration::from_millis(400));
    }
    run.observe();
    run.wait_until(sc.run_time, T);
    let rec = run.finish_at(sc.run_time);
    let got = trace(&sc, &rec);
    let want = dtp_scenario::run(&sc, PlantKind::Arm, |_| {}).expect("in-process");
    assert_eq!(got.rows.len(), want.rows.len());
    assert_eq!(got.rows, want.rows);
    assert_eq!(got.runs, want.runs);
}

/// The selector crashes mid-motion and comes back: it picks up the newest
/// horizon from the planner's queryable, the sim re-sends the step nobody
/// answered, and the motion completes at the target.
#[test]
fn restarted_selector_is_picked_up() {
    let dir = harness::scratch("restart-selector");
    let mut sc = Scenario::builtin("free").unwrap();
    sc.run_time = 12.0;
    let mut run = harness::Run::new(&sc, &dir);
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    run.wait_until(3.0, T);
    run.kill("selector");
    let stalled_at = run.last_t();
    std::thread::sleep(Duration::from_millis(800));
    // Without a selector the loop cannot advance past the next tick.
    assert!(
        run.last_t() - stalled_at < 0.01,
        "{} -> {}",
        stalled_at,
        run.last_t()
    );
    run.start("selector");
    run.wait_until(sc.run_time, T);
    let rec = run.finish_at(sc.run_time);
    let tr = trace(&sc, &rec);
    let last = tr.rows.last().expect("rows");
    let err: f64 = (0..3)
        .map(|i| (last.p[i] - tr.target[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 1e-3, "final error {err} m");
    // References stayed continuous across the restart (no jump > 5 mm).
    for w in tr.rows.windows(2) {
        let d: f64 = (0..3)
            .map(|i| (w[1].ref_p[i] - w[0].ref_p[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(d < 5e-3, "reference jump {d} m at t = {}", w[1].t);
    }
}

/// The planner crashes mid-motion and comes back: it asks the selector for
/// the active goal and the newest horizon id, resumes the goal with its
/// final time, continues the horizon ids, and the motion completes.
#[test]
fn restarted_planner_resumes_the_goal() {
    let dir = harness::scratch("restart-planner");
    let mut sc = Scenario::builtin("free").unwrap();
    sc.run_time = 13.0;
    let mut run = harness::Run::new(&sc, &dir);
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    run.wait_until(3.0, T);
    run.kill("planner");
    std::thread::sleep(Duration::from_millis(500));
    run.start("planner");
    run.wait_until(sc.run_time, T);
    let rec = run.finish_at(sc.run_time);
    // Horizon ids keep increasing across the restart.
    let mut ids: Vec<u64> = rec.horizons.iter().map(|h| h.id).collect();
    let n = ids.len();
    ids.dedup();
    assert!(ids.windows(2).all(|w| w[0] < w[1]), "ids {ids:?}");
    assert!(n > 20);
    let tr = trace(&sc, &rec);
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
