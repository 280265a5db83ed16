#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use super::*;

fn ee_at(t: f64, p: [f64; 3], v: [f64; 3], a: [f64; 3]) -> EeState {
    EeState {
        t,
        position: p,
        velocity: v,
        acceleration: a,
        quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
    }
}

fn rest(t: f64, p: [f64; 3]) -> EeState {
    ee_at(t, p, [0.0; 3], [0.0; 3])
}

fn paper_goal() -> Goal {
    Goal {
        target: [0.2, -0.2, 0.05],
        duration: 10.0,
    }
}

fn unlocked(horizon_id: u64, t_cum: f64) -> LockState {
    LockState {
        t: 0.0,
        horizon_id,
        locked: false,
        t_cum,
    }
}

/// Planner with one horizon planned from rest at the origin at t = 0.
fn started() -> (Planner, Horizon) {
    let mut p = Planner::new(&PlannerConfig::default()).unwrap();
    p.set_goal(0.0, &paper_goal(), &rest(0.0, [0.0; 3]))
        .unwrap();
    let s = p.plan(0.0, &rest(0.0, [0.0; 3]), &LockState::default());
    assert_eq!(s.status, PlanStatus::Solved);
    let h = s.horizon.unwrap();
    // Eq. (15) and (18).
    assert!((h.t[0] - 0.03).abs() < 1e-15);
    assert!((h.t[11] - 10.0).abs() < 1e-12);
    (p, h)
}

#[test]
fn inactive_locking_shifts_by_locked_time_eq_16_17() {
    let (mut p, h1) = started();
    p.record_computation_time(0.01);
    let t_bar = 0.2;
    let t_cum = 0.3;
    // The end-effector is somewhere else entirely: unlocked, it must not be used.
    let ee = rest(t_bar, [0.05, 0.0, 0.0]);
    let s = p.plan(t_bar, &ee, &unlocked(h1.id, t_cum));
    assert_eq!(s.status, PlanStatus::Solved);
    assert!(!s.locked);
    let h2 = s.horizon.unwrap();
    assert!(h2.id > h1.id);
    let t0 = t_bar + 0.01; // the estimate is now the one measurement
    assert!((h2.t[0] - t0).abs() < 1e-15);
    let expect_x0 = interpolate(&h1.t, &h1.x, t0 - t_cum);
    assert_eq!(h2.x[0], expect_x0);
    assert!((h2.t[11] - (h1.t[11] + t_cum)).abs() < 1e-12);
    assert_eq!(s.t_cum_used, t_cum);
}

#[test]
fn locked_time_of_another_horizon_is_not_counted() {
    let (mut p, h1) = started();
    let s = p.plan(0.2, &rest(0.2, [0.0; 3]), &unlocked(h1.id + 7, 0.5));
    let h2 = s.horizon.unwrap();
    assert!((h2.t[11] - h1.t[11]).abs() < 1e-12);
}

#[test]
fn active_locking_restarts_from_measured_state_with_eq_20() {
    let (mut p, h1) = started();
    let ee = ee_at(3.0, [0.01, -0.01, 0.0], [0.01, 0.0, 0.0], [0.1, 0.0, 0.0]);
    let lock = LockState {
        t: 3.0,
        horizon_id: h1.id,
        locked: true,
        t_cum: 0.7,
    };
    let s = p.plan(3.0, &ee, &lock);
    assert_eq!(s.status, PlanStatus::Solved);
    assert!(s.locked);
    let h = s.horizon.unwrap();
    assert_eq!(h.x[0], ee.cart_state());
    let t0 = 3.0 + 0.03;
    let d0 = (0.2f64 * 0.2 + 0.2 * 0.2 + 0.05 * 0.05).sqrt();
    let d = ((0.19f64).powi(2) + (0.19f64).powi(2) + 0.05f64.powi(2)).sqrt();
    let rate = (10.0 / d0).max(1.3 / 0.2);
    assert!((h.t[11] - (t0 + rate * d)).abs() < 1e-9);
}

#[test]
fn infeasible_while_locked_holds_the_measured_position_and_waits() {
    let (mut p, h1) = started();
    // Moving fast away from the target: no horizon of length (20) can bring it back.
    let ee = ee_at(2.0, [-0.1, 0.1, 0.0], [-3.0, 3.0, 0.0], [-4.0, 4.0, 0.0]);
    let lock = LockState {
        t: 2.0,
        horizon_id: h1.id,
        locked: true,
        t_cum: 0.1,
    };
    let s = p.plan(2.0, &ee, &lock);
    assert_eq!(s.status, PlanStatus::InfeasibleHold);
    let h = s.horizon.unwrap();
    assert_eq!(h.kind, HorizonKind::Hold);
    assert_eq!([h.x[0][0], h.x[0][3], h.x[0][6]], [-0.1, 0.1, 0.0]);
    assert_eq!([h.x[0][1], h.x[0][2]], [0.0, 0.0]);
    // Waits for a new target.
    let s = p.plan(2.2, &rest(2.2, [-0.1, 0.1, 0.0]), &unlocked(h.id, 0.0));
    assert_eq!(s.status, PlanStatus::Idle);
    assert!(s.horizon.is_none());
    assert!(p
        .set_goal(2.4, &paper_goal(), &rest(2.4, [-0.1, 0.1, 0.0]))
        .is_ok());
    let s = p.plan(2.4, &rest(2.4, [-0.1, 0.1, 0.0]), &unlocked(h.id, 0.0));
    assert_eq!(s.status, PlanStatus::Solved);
}

#[test]
fn infeasible_while_unlocked_keeps_the_last_horizon() {
    let cfg = PlannerConfig {
        scheme: Scheme::Baseline,
        ..PlannerConfig::default()
    };
    let mut p = Planner::new(&cfg).unwrap();
    p.set_goal(0.0, &paper_goal(), &rest(0.0, [0.0; 3]))
        .unwrap();
    let s = p.plan(0.0, &rest(0.0, [0.0; 3]), &LockState::default());
    let h1 = s.horizon.unwrap();
    // Still at the start 9 s later: 0.2 m cannot be covered at 0.2 m/s in 1 s.
    let lock = LockState {
        locked: true,
        ..unlocked(h1.id, 0.0)
    };
    let s = p.plan(9.0, &rest(9.0, [0.0; 3]), &lock);
    assert_eq!(s.status, PlanStatus::InfeasibleKept);
    assert!(s.horizon.is_none());
    assert!(!s.locked, "the baseline never reacts to locking");
    assert_eq!(p.last_horizon().unwrap().id, h1.id);
}

#[test]
fn baseline_restarts_from_the_measured_state_with_the_fixed_final_time() {
    let cfg = PlannerConfig {
        scheme: Scheme::Baseline,
        ..PlannerConfig::default()
    };
    let mut p = Planner::new(&cfg).unwrap();
    p.set_goal(0.0, &paper_goal(), &rest(0.0, [0.0; 3]))
        .unwrap();
    let h1 = p
        .plan(0.0, &rest(0.0, [0.0; 3]), &LockState::default())
        .horizon
        .unwrap();
    let ee = ee_at(1.0, [0.01, -0.01, 0.002], [0.02, -0.02, 0.0], [0.0; 3]);
    let h2 = p.plan(1.0, &ee, &unlocked(h1.id, 0.4)).horizon.unwrap();
    assert_eq!(h2.x[0], ee.cart_state());
    assert!((h2.t[11] - 10.0).abs() < 1e-12);
}

#[test]
fn stop_rule_stops_re_planning_near_the_end_then_goes_idle() {
    let (mut p, h1) = started();
    let s = p.plan(9.85, &rest(9.85, [0.2, -0.2, 0.05]), &unlocked(h1.id, 0.0));
    assert_eq!(s.status, PlanStatus::Finishing);
    assert!(s.horizon.is_none());
    let s = p.plan(
        10.05,
        &rest(10.05, [0.2, -0.2, 0.05]),
        &unlocked(h1.id, 0.0),
    );
    assert_eq!(s.status, PlanStatus::Idle);
}

#[test]
fn computation_time_estimator_starts_at_the_initial_guess_and_averages() {
    let mut e = ComputationTimeEstimator::new(0.03, 3);
    assert_eq!(e.estimate(), 0.03);
    e.record(0.01);
    assert_eq!(e.estimate(), 0.01);
    e.record(0.02);
    e.record(0.03);
    assert!((e.estimate() - 0.02).abs() < 1e-15);
    e.record(0.07); // window of 3: 0.02, 0.03, 0.07
    assert!((e.estimate() - 0.04).abs() < 1e-15);
    e.record(f64::NAN);
    e.record(-1.0);
    assert!((e.estimate() - 0.04).abs() < 1e-15);
}

#[test]
fn goals_that_cannot_be_met_are_rejected_with_a_reason() {
    let cfg = PlannerConfig {
        limits: Limits {
            s_max: Some([1.0; 3]),
            ..Limits::default()
        },
        ..PlannerConfig::default()
    };
    let mut p = Planner::new(&cfg).unwrap();
    let here = rest(0.0, [0.0; 3]);
    for (target, duration, reason) in [
        ([0.2, 0.0, 0.0], 0.5, "unreachable"),
        ([2.0, 0.0, 0.0], 30.0, "workspace"),
        ([f64::NAN, 0.0, 0.0], 3.0, "malformed"),
        ([0.1, 0.0, 0.0], -1.0, "malformed"),
    ] {
        let r = p.set_goal(0.0, &Goal { target, duration }, &here);
        let e = r.expect_err("the goal must be refused");
        assert!(e.to_string().contains(reason), "{reason}: {e}");
    }
    // Nothing was accepted: the planner is idle.
    let s = p.plan(0.0, &here, &LockState::default());
    assert_eq!(s.status, PlanStatus::Idle);
    assert!(p
        .set_goal(
            0.0,
            &Goal {
                target: [0.2, 0.0, 0.0],
                duration: 3.0
            },
            &here
        )
        .is_ok());
}

#[test]
fn bad_configs_are_refused_naming_the_field() {
    let c = PlannerConfig {
        eta: -1.0,
        ..PlannerConfig::default()
    };
    assert!(Planner::new(&c).unwrap_err().to_string().contains("eta"));
    let mut c = PlannerConfig::default();
    c.limits.v_max[1] = 0.0;
    assert!(Planner::new(&c).unwrap_err().to_string().contains("v_max"));
    let c = PlannerConfig {
        n: 1,
        ..PlannerConfig::default()
    };
    assert!(Planner::new(&c).is_err());
}
