//! `timing.ee_state = when_used`: the controller publishes only the EE
//! states the selector and the planner act on, and the lockstep run is the
//! default one bit for bit (the plant, every reference, lock, horizon and
//! planner status, the trace), with 320 EE states per simulated second
//! instead of 1000.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_interfaces::Recording;
use dtp_interfaces::{EeStateRate, Schedule};
use dtp_scenario::runner::{scenario_machines, Bus};
use dtp_scenario::{trace_from_lockstep, PlantKind, Scenario};

fn run(planner_hz: f64, goal_time: f64, ee_state: EeStateRate) -> (Scenario, Recording) {
    let mut sc = Scenario::builtin("interrupted").unwrap();
    sc.rates.mpc_hz = planner_hz;
    sc.goal_time = goal_time;
    sc.rates.ee_state = ee_state;
    sc.validate().unwrap();
    let mut bus = Bus::new(scenario_machines(&sc, PlantKind::Arm).unwrap());
    bus.run(|_| {});
    (sc, bus.recording)
}

#[test]
fn ee_states_when_used_leave_the_lockstep_run_unchanged_bit_for_bit() {
    // 5 Hz: every MPC instant is a selector tick; 50 Hz: most are not. The
    // goal at 1.5 ms falls in a window whose EE state is not published
    // (ticks at 0 and 3.125 ms): the planner still takes it at its instant.
    for (planner_hz, goal_time) in [(5.0, 0.0), (50.0, 0.0), (5.0, 0.0015)] {
        let (sc, every) = run(planner_hz, goal_time, EeStateRate::EveryStep);
        let (sc_used, used) = run(planner_hz, goal_time, EeStateRate::WhenUsed);
        let what = format!("interrupted at {planner_hz} Hz, goal at {goal_time} s");
        assert_eq!(used.joints, every.joints, "{what}: the plant");
        assert_eq!(used.references, every.references, "{what}: references");
        assert_eq!(used.locks, every.locks, "{what}: lock states");
        assert_eq!(used.horizons, every.horizons, "{what}: horizons");
        assert_eq!(used.statuses, every.statuses, "{what}: planner statuses");
        let sched = Schedule::new(&sc.params().timing);
        let sched_used = Schedule::new(&sc_used.params().timing);
        assert_eq!(
            trace_from_lockstep(&sc_used, PlantKind::Arm, &sched_used, &used).unwrap(),
            trace_from_lockstep(&sc, PlantKind::Arm, &sched, &every).unwrap(),
            "{what}: trace"
        );
        // The EE states published are those of the default run the
        // schedule names, unchanged, and no other.
        let steps = every.joints.len();
        assert!(steps >= 25_000, "{what}: {steps} steps");
        assert_eq!(every.ee.len(), steps, "{what}: one EE state per step");
        let named: Vec<_> = every
            .ee
            .iter()
            .filter(|e| sched_used.publishes_step(sched.step_of(e.t)))
            .copied()
            .collect();
        assert_eq!(used.ee, named, "{what}: the EE states when used");
        let per_second = used.ee.len() as f64 / sc.run_time;
        let expected = if planner_hz == 5.0 { 320.0 } else { 350.0 };
        assert!(
            (per_second - expected).abs() < 1.0,
            "{what}: {per_second} EE states per second"
        );
    }
}
