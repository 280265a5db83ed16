//! A lockstep recording cut short (a recorder killed mid-run): the newest
//! instant up to which it is whole, and the trace up to there equal to the
//! head of the whole run's.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_interfaces::schedule::us;
use dtp_interfaces::Recording;
use dtp_interfaces::Schedule;
use dtp_scenario::recording::lockstep_complete_until;
use dtp_scenario::runner::{scenario_machines, Bus};
use dtp_scenario::{trace_from_lockstep, PlantKind, Scenario, TraceError};

fn whole(run_time: f64) -> (Scenario, Schedule, Recording) {
    let mut sc = Scenario::builtin("interrupted").unwrap();
    sc.run_time = run_time;
    let mut bus = Bus::new(scenario_machines(&sc, PlantKind::Arm).unwrap());
    bus.run(|_| {});
    let sched = Schedule::new(&sc.params().timing);
    (sc, sched, bus.recording)
}

/// Everything received up to `t` (µs), as a recorder killed then would
/// have kept (EE states and joint states by their own time stamps).
fn cut(rec: &Recording, t_us: u64) -> Recording {
    let mut r = rec.clone();
    r.joints.retain(|_, j| us(j.t) <= t_us);
    r.ee.retain(|e| us(e.t) <= t_us);
    r.references.retain(|x| us(x.t) <= t_us);
    r.locks.retain(|x| us(x.t) <= t_us);
    r.statuses.retain(|x| us(x.t) <= t_us);
    r
}

#[test]
fn a_cut_recording_is_reported_up_to_its_last_whole_tick() {
    let (sc, sched, rec) = whole(3.0);
    let limit = us(sc.run_time);
    let full = trace_from_lockstep(&sc, PlantKind::Arm, &sched, &rec).unwrap();
    let last = us(full.rows.last().unwrap().t);
    // A whole recording is whole up to its last tick.
    assert_eq!(lockstep_complete_until(&sched, &rec, limit), Some(last));

    // Cut at 2 s, where the reference of the tick came in before the EE
    // state it was computed from (different peers, any order).
    let t_cut = 2_000_000;
    let mut r = cut(&rec, t_cut);
    let tick = sched.last_selector_tick(t_cut);
    let k = sched.window_of(tick);
    r.ee.retain(|e| sched.step_of(e.t) != k);
    let mut short = sc.clone();
    short.run_time = 2.0;
    assert_eq!(
        trace_from_lockstep(&short, PlantKind::Arm, &sched, &r).map(|_| ()),
        Err(TraceError::MissingEe { k, tick_us: tick })
    );
    let end = lockstep_complete_until(&sched, &r, limit).unwrap();
    let before = full
        .rows
        .iter()
        .rev()
        .map(|x| us(x.t))
        .find(|&s| s < tick)
        .unwrap();
    assert_eq!(end, before, "the tick before the broken one");
    short.run_time = end as f64 * 1e-6;
    let head = trace_from_lockstep(&short, PlantKind::Arm, &sched, &r).unwrap();
    assert_eq!(
        head.rows.len(),
        full.rows.iter().filter(|x| us(x.t) <= end).count()
    );
    for (a, b) in head.rows.iter().zip(&full.rows) {
        assert_eq!(a.t.to_bits(), b.t.to_bits());
        assert_eq!(a.ref_p, b.ref_p);
        assert_eq!(a.p, b.p);
    }

    // A horizon lost in the cut: whole only up to before its release.
    let mut r = cut(&rec, t_cut);
    let st = r
        .statuses
        .iter()
        .rev()
        .find(|s| s.horizon_id != 0 && sched.release_us(us(s.t)) + 100_000 <= t_cut)
        .unwrap()
        .clone();
    r.horizons.retain(|h| h.id != st.horizon_id);
    let release = sched.release_us(us(st.t));
    let end = lockstep_complete_until(&sched, &r, limit).unwrap();
    assert!(end < release, "{end} vs release {release}");
    assert!(end + sched.sel_us >= release, "{end}: more cut than needed");

    // Nothing at t = 0: no trace at all.
    let mut r = rec.clone();
    r.ee.clear();
    assert_eq!(lockstep_complete_until(&sched, &r, limit), None);
}
