#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use super::*;
use crate::qp::{HorizonProblem, HorizonSolver, Limits, SolveStatus, Weights};
use crate::tmin::{MinTimeConfig, MinTimeSolver};

fn ee_at(t: f64, p: [f64; 3], v: [f64; 3], a: [f64; 3]) -> EeState {
    EeState {
        t,
        position: p,
        velocity: v,
        acceleration: a,
        quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        estimated_force: None,
    }
}

fn rest(t: f64, p: [f64; 3]) -> EeState {
    ee_at(t, p, [0.0; 3], [0.0; 3])
}

fn paper_goal() -> Goal {
    Goal::at([0.2, -0.2, 0.05], 10.0)
}

fn locked(t: f64, horizon_id: u64, t_cum: f64) -> LockState {
    LockState {
        t,
        horizon_id,
        locked: true,
        t_cum,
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
    let (p, h) = started_with(PlannerConfig::default());
    // Eq. (15) and (18).
    assert!((h.t[0] - 0.03).abs() < 1e-15);
    assert!((h.t[11] - 10.0).abs() < 1e-12);
    (p, h)
}

/// The same with another configuration.
fn started_with(cfg: PlannerConfig) -> (Planner, Horizon) {
    let mut p = Planner::new(&cfg).unwrap();
    p.set_goal(0.0, &paper_goal(), &rest(0.0, [0.0; 3]))
        .unwrap();
    let s = p.plan(0.0, &rest(0.0, [0.0; 3]), &LockState::default());
    assert_eq!(s.status, PlanStatus::Solved);
    (p, s.horizon.unwrap())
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
    let lock = locked(3.0, h1.id, 0.7);
    let s = p.plan(3.0, &ee, &lock);
    assert_eq!(s.status, PlanStatus::Solved);
    assert!(s.locked);
    let h = s.horizon.unwrap();
    let m = ee.cart_state();
    assert_eq!(
        [h.x[0][0], h.x[0][1]],
        [m[0], m[1]],
        "eq. (19): measured position and velocity"
    );
    assert_eq!(h.x[0][2], 0.0, "a measured start is at zero acceleration");
    let t0 = 3.0 + 0.03;
    let d0 = (0.2f64 * 0.2 + 0.2 * 0.2 + 0.05 * 0.05).sqrt();
    let d = ((0.19f64).powi(2) + (0.19f64).powi(2) + 0.05f64.powi(2)).sqrt();
    let rate = (10.0 / d0).max(1.3 / 0.2);
    assert!((h.t[11] - (t0 + rate * d)).abs() < 1e-9);
}

#[test]
fn infeasible_while_locked_holds_the_measured_position_and_waits() {
    let (mut p, h1) = started_with(PlannerConfig {
        limits: Limits {
            s_max: Some([0.3; 3]),
            ..Limits::default()
        },
        ..PlannerConfig::default()
    });
    // Dragged out of the workspace and moving away: no horizon of length
    // (20) brings it back inside by its first sample.
    let out = [-2.5, 0.1, 0.0];
    let ee = ee_at(2.0, out, [-3.0, 3.0, 0.0], [-4.0, 4.0, 0.0]);
    let lock = locked(2.0, h1.id, 0.1);
    let s = p.plan(2.0, &ee, &lock);
    assert_eq!(s.status, PlanStatus::InfeasibleHold);
    let h = s.horizon.unwrap();
    assert_eq!(h.kind, HorizonKind::Hold);
    assert_eq!([h.x[0][0], h.x[0][3], h.x[0][6]], out);
    assert_eq!([h.x[0][1], h.x[0][2]], [0.0, 0.0]);
    // Waits for a new target.
    let s = p.plan(2.2, &rest(2.2, out), &unlocked(h.id, 0.0));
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
    let (mut p, h1) = started_with(PlannerConfig {
        scheme: Scheme::Baseline,
        ..PlannerConfig::default()
    });
    // Still at the start 9 s later: 0.2 m cannot be covered at 0.2 m/s in 1 s.
    let lock = locked(0.0, h1.id, 0.0);
    let s = p.plan(9.0, &rest(9.0, [0.0; 3]), &lock);
    assert_eq!(s.status, PlanStatus::InfeasibleKept);
    assert!(s.horizon.is_none());
    assert!(!s.locked, "the baseline never reacts to locking");
    assert_eq!(p.last_horizon().unwrap().id, h1.id);
}

#[test]
fn baseline_restarts_from_the_measured_state_with_the_fixed_final_time() {
    let (mut p, h1) = started_with(PlannerConfig {
        scheme: Scheme::Baseline,
        ..PlannerConfig::default()
    });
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
        let r = p.set_goal(0.0, &Goal::at(target, duration), &here);
        let e = r.expect_err("the goal must be refused");
        assert!(e.to_string().contains(reason), "{reason}: {e}");
    }
    // Nothing was accepted: the planner is idle.
    let s = p.plan(0.0, &here, &LockState::default());
    assert_eq!(s.status, PlanStatus::Idle);
    assert!(p
        .set_goal(0.0, &Goal::at([0.2, 0.0, 0.0], 3.0), &here)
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

// ------------------------------------------------ time-optimal goals

/// The paper's motion without a duration: the final time is the shortest
/// (`dtp_planner::tmin`'s answer from the same state, from `t + t_ct`), and
/// the first horizon runs to it.
#[test]
fn a_goal_without_duration_gets_the_shortest_final_time() {
    let mut p = Planner::new(&PlannerConfig::default()).unwrap();
    let goal = Goal {
        duration: None,
        ..paper_goal()
    };
    let a = p.set_goal(1.0, &goal, &rest(1.0, [0.0; 3])).unwrap();
    let mut m = MinTimeSolver::new(&MinTimeConfig::default()).unwrap();
    let want = m.solve(&[0.0; 9], 1.0 + 0.03, goal.target).unwrap();
    let d = a.goal.duration.unwrap();
    assert!(
        (d - (0.03 + want.duration)).abs() < 1e-12,
        "{d} vs {want:?}"
    );
    assert!(d < 2.0, "0.2 m at 0.2 m/s and 5 m/s²: about 1.3 s, got {d}");
    let s = p.plan(1.0, &rest(1.0, [0.0; 3]), &LockState::default());
    assert_eq!(s.status, PlanStatus::Solved);
    let h = s.horizon.unwrap();
    assert!((h.t[11] - (1.0 + d)).abs() < 1e-12);
    // From then on as a goal with that duration: a shorter one is refused.
    let short = Goal::at(goal.target, 0.95 * d);
    let e = p.set_goal(1.0, &short, &rest(1.0, [0.0; 3])).unwrap_err();
    assert!(e.to_string().contains("unreachable"), "{e}");
    // With the first run expected later, the final time counts from it.
    let a2 = p
        .set_goal_before(1.0, &goal, &rest(1.0, [0.0; 3]), 1.2)
        .unwrap();
    assert!((a2.goal.duration.unwrap() - (0.2 + d)).abs() < 1e-9);
}

/// A first run later than expected cannot make a time-optimal goal
/// unreachable: the final time moves out by what the plan needs.
#[test]
fn a_late_first_run_moves_a_time_optimal_final_time_out() {
    let mut p = Planner::new(&PlannerConfig::default()).unwrap();
    let goal = Goal {
        duration: None,
        ..paper_goal()
    };
    let a = p.set_goal(0.0, &goal, &rest(0.0, [0.0; 3])).unwrap();
    let d = a.goal.duration.unwrap();
    let s = p.plan(0.5, &rest(0.5, [0.0; 3]), &LockState::default());
    assert_eq!(s.status, PlanStatus::Solved);
    let t_n = *s.horizon.unwrap().t.last().unwrap();
    assert!((t_n - (0.5 + d)).abs() < 1e-9, "t_N {t_n}, d {d}");
}

// ------------------------------------------------ orientation

use dtp_interfaces::rotation::{angle_between, exp, log, mul};

fn ee_q(t: f64, p: [f64; 3], q: [f64; 4], w: [f64; 3]) -> EeState {
    EeState {
        quaternion_xyzw: q,
        angular_velocity: w,
        ..rest(t, p)
    }
}

/// A start orientation, and 90° about its tool (local z) axis.
fn tool_turn() -> ([f64; 4], [f64; 4]) {
    let q0 = exp(&[0.4, -1.1, 0.3]);
    let turn = exp(&[0.0, 0.0, std::f64::consts::FRAC_PI_2]);
    (q0, mul(&q0, &turn))
}

/// A planner with the paper's goal and a 90° turn about the tool axis,
/// started at rest: its first horizon, the start and goal orientations.
fn turning(cfg: PlannerConfig) -> (Planner, Horizon, [f64; 4], [f64; 4]) {
    let (q0, qf) = tool_turn();
    let mut p = Planner::new(&cfg).unwrap();
    let goal = Goal {
        orientation: Some(qf),
        ..paper_goal()
    };
    let here = ee_q(0.0, [0.0; 3], q0, [0.0; 3]);
    p.set_goal(0.0, &goal, &here).unwrap();
    let h = p.plan(0.0, &here, &LockState::default()).horizon.unwrap();
    (p, h, q0, qf)
}

/// The rotation vector of a horizon at sample `i`, and its orientation.
fn orientation_at(h: &Horizon, i: usize) -> [f64; 4] {
    let r = h.rotation.as_ref().unwrap();
    mul(&exp(&[r.x[i][0], r.x[i][3], r.x[i][6]]), &r.origin_xyzw)
}

/// About one axis the plan is a slerp from the start to the goal
/// orientation with the time law of a scalar rest-to-rest motion on the same
/// samples (a one-axis QP with the angular limits, solved separately), and
/// it ends at the goal at rest.
#[test]
fn a_rotation_about_one_axis_is_a_slerp_with_the_planned_time_law() {
    use nalgebra::{Quaternion, UnitQuaternion};
    let (_, h, q0, qf) = turning(PlannerConfig::default());
    let r = h.rotation.as_ref().unwrap();
    assert_eq!(r.origin_xyzw, q0);
    assert_eq!(r.x.len(), h.t.len());
    // Ends at the goal orientation, at rest.
    assert!(angle_between(&orientation_at(&h, 11), &qf) < 1e-9);
    let last = r.x[11];
    assert!([1, 2, 4, 5, 7, 8].iter().all(|&c| last[c].abs() < 1e-9));
    // The time law s(t): 0 -> 1 on the same times, one axis, the limits
    // scaled by the angle (a rotation about a fixed axis u: φ = s·θ·u).
    let phi_f = log(&mul(&qf, &rotation::conj(&q0)));
    let theta = norm3(&phi_f);
    let lim = AngularLimits::default().as_limits();
    let scaled = |v: [f64; 3]| [v[0] / theta; 3];
    let mut s = HorizonSolver::new(
        11,
        Weights::default(),
        Limits {
            v_max: scaled(lim.v_max),
            a_max: scaled(lim.a_max),
            j_max: scaled(lim.j_max),
            s_max: None,
        },
    )
    .unwrap();
    let law = s
        .solve(&HorizonProblem {
            x0: [0.0; 9],
            t0: h.t[0],
            t_n: h.t[11],
            target: [1.0, 1.0, 1.0],
        })
        .unwrap();
    assert_eq!(law.status, SolveStatus::Solved);
    let uq = |q: [f64; 4]| UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
    for i in 0..=11 {
        let si = s.states()[i][0];
        let want = uq(q0).slerp(&uq(qf), si);
        let got = uq(orientation_at(&h, i));
        assert!(
            got.angle_to(&want) < 1e-9,
            "sample {i}: {} rad off the slerp",
            got.angle_to(&want)
        );
    }
}

/// Integrating `q̇ = ½ ω ⊗ q` with the planned angular velocity
/// `ω = J_l(φ) φ̇` along the continuous rotation plan (jerk linear between
/// samples) gives back the planned orientation `exp(φ) ⊗ q_0` everywhere —
/// for a rotation whose axes are not proportional (velocity limit active on
/// one, a moving start).
#[test]
fn integrating_the_planned_angular_velocity_gives_the_planned_orientation() {
    let q0 = exp(&[0.2, 0.5, -0.3]);
    let qf = mul(&exp(&[2.2, -0.6, 0.9]), &q0);
    let cfg = PlannerConfig::default();
    let mut p = Planner::new(&cfg).unwrap();
    let goal = Goal {
        target: [0.05, 0.0, 0.0],
        duration: Some(6.0),
        orientation: Some(qf),
    };
    let here = ee_q(0.0, [0.0; 3], q0, [0.05, -0.1, 0.02]);
    p.set_goal(0.0, &goal, &here).unwrap();
    let h = p.plan(0.0, &here, &LockState::default()).horizon.unwrap();
    let r = h.rotation.clone().unwrap();
    assert_eq!([r.x[0][1], r.x[0][4], r.x[0][7]], [0.05, -0.1, 0.02]);
    // The same rotation QP again, for its jerks.
    let mut s = HorizonSolver::new(cfg.n, cfg.weights, cfg.angular_limits.as_limits()).unwrap();
    let phi_f = log(&mul(&qf, &rotation::conj(&q0)));
    s.solve(&HorizonProblem {
        x0: r.x[0],
        t0: h.t[0],
        t_n: h.t[11],
        target: phi_f,
    })
    .unwrap();
    assert_eq!(s.states(), &r.x[..], "the planner's rotation QP");
    let peak = s.states().iter().map(|x| x[1].abs()).fold(0.0, f64::max);
    assert!(
        peak > 0.49,
        "the X axis must run at its velocity limit ({peak})"
    );
    // Continuous φ(t) on each interval from x_i and the linear jerk.
    let state = |t: f64| -> ([f64; 3], [f64; 3]) {
        let i = (0..11).rev().find(|&i| h.t[i] <= t).unwrap_or(0);
        let (hh, tau) = (h.t[i + 1] - h.t[i], t - h.t[i]);
        let mut phi = [0.0; 3];
        let mut dphi = [0.0; 3];
        for ax in 0..3 {
            let [p, v, a] = [r.x[i][3 * ax], r.x[i][3 * ax + 1], r.x[i][3 * ax + 2]];
            let j0 = s.inputs()[i][ax];
            let dj = (s.inputs()[i + 1][ax] - j0) / hh;
            phi[ax] = p
                + v * tau
                + a * tau * tau / 2.0
                + j0 * tau.powi(3) / 6.0
                + dj * tau.powi(4) / 24.0;
            dphi[ax] = v + a * tau + j0 * tau * tau / 2.0 + dj * tau.powi(3) / 6.0;
        }
        (phi, dphi)
    };
    let omega = |t: f64| {
        let (phi, dphi) = state(t);
        dtp_interfaces::rotation::left_jacobian_mul(&phi, &dphi)
    };
    let qdot = |q: [f64; 4], w: [f64; 3]| {
        let d = mul(&[w[0], w[1], w[2], 0.0], &q);
        d.map(|v| 0.5 * v)
    };
    let (t0, t_n) = (h.t[0], h.t[11]);
    let steps = 20_000;
    let dt = (t_n - t0) / steps as f64;
    let mut q = q0;
    let mut worst: f64 = 0.0;
    for k in 0..steps {
        let t = t0 + k as f64 * dt;
        let add = |q: [f64; 4], d: [f64; 4], c: f64| [0, 1, 2, 3].map(|i| q[i] + c * d[i]);
        let k1 = qdot(q, omega(t));
        let k2 = qdot(add(q, k1, dt / 2.0), omega(t + dt / 2.0));
        let k3 = qdot(add(q, k2, dt / 2.0), omega(t + dt / 2.0));
        let k4 = qdot(add(q, k3, dt), omega(t + dt));
        q = [0, 1, 2, 3].map(|i| q[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        let (phi, _) = state(t + dt);
        worst = worst.max(angle_between(
            &rotation::normalize(&q),
            &mul(&exp(&phi), &q0),
        ));
    }
    assert!(
        worst < 1e-9,
        "integrated orientation {worst} rad off the plan"
    );
    assert!(angle_between(&rotation::normalize(&q), &qf) < 1e-8);
}

/// Locked, the rotation restarts from the measured orientation and rate
/// (eq. 19), and eq. (20) gives the rotation the time its remaining angle
/// needs when that is longer than the position's.
#[test]
fn a_locked_replan_restarts_the_rotation_from_the_measured_orientation() {
    let (q0, qf) = tool_turn();
    let mut p = Planner::new(&PlannerConfig::default()).unwrap();
    let goal = Goal {
        target: [0.01, 0.0, 0.0],
        duration: Some(10.0),
        orientation: Some(qf),
    };
    let here = ee_q(0.0, [0.0; 3], q0, [0.0; 3]);
    p.set_goal(0.0, &goal, &here).unwrap();
    let h1 = p.plan(0.0, &here, &LockState::default()).horizon.unwrap();
    // Held at 2 s, twisted back 0.05 rad about base x, turning slowly.
    let q = mul(&exp(&[-0.05, 0.0, 0.0]), &q0);
    let ee = ee_q(2.0, [0.01, 0.0, 0.0], q, [0.01, 0.0, 0.0]);
    let lock = locked(2.0, h1.id, 0.4);
    let s = p.plan(2.0, &ee, &lock);
    assert_eq!(s.status, PlanStatus::Solved);
    let h = s.horizon.unwrap();
    let r = h.rotation.as_ref().unwrap();
    assert!(angle_between(&orientation_at(&h, 0), &q) < 1e-12);
    assert!((r.x[0][1] - 0.01).abs() < 1e-4, "{:?}", r.x[0]);
    // Eq. (20) on the rotation vector (φ_f − φ, as for positions): the
    // position is already there.
    let phi_f = log(&mul(&qf, &rotation::conj(&q0)));
    let left = norm3(&[phi_f[0] + 0.05, phi_f[1], phi_f[2]]);
    let rate = (10.0 / std::f64::consts::FRAC_PI_2).max(1.3 / 0.5);
    assert!((h.t[11] - (2.03 + rate * left)).abs() < 1e-9, "{}", h.t[11]);
    assert!(angle_between(&orientation_at(&h, 11), &qf) < 1e-9);
}

/// Without a duration, the final time is the larger of what the position
/// and the rotation need.
#[test]
fn a_time_optimal_goal_with_a_rotation_takes_the_longer_of_the_two() {
    let (q0, qf) = tool_turn();
    let cfg = PlannerConfig::default();
    let mut p = Planner::new(&cfg).unwrap();
    let goal = Goal {
        target: [0.2, -0.2, 0.05],
        duration: None,
        orientation: Some(qf),
    };
    let here = ee_q(0.0, [0.0; 3], q0, [0.0; 3]);
    let a = p.set_goal(0.0, &goal, &here).unwrap();
    let rot_cfg = MinTimeConfig {
        limits: cfg.angular_limits.as_limits(),
        ..MinTimeConfig::default()
    };
    let phi_f = log(&mul(&qf, &rotation::conj(&q0)));
    let rot = MinTimeSolver::new(&rot_cfg)
        .unwrap()
        .solve(&[0.0; 9], 0.03, phi_f)
        .unwrap()
        .duration;
    let pos = MinTimeSolver::new(&MinTimeConfig::default())
        .unwrap()
        .solve(&[0.0; 9], 0.03, goal.target)
        .unwrap()
        .duration;
    assert!(
        rot > pos,
        "90° at 0.5 rad/s ({rot} s) outlasts 0.2 m at 0.2 m/s ({pos} s)"
    );
    let d = a.goal.duration.unwrap() - 0.03;
    assert!(d >= rot && d <= rot * 1.01f64.powi(3), "{d} vs {rot}");
    let h = p.plan(0.0, &here, &LockState::default()).horizon.unwrap();
    assert!(angle_between(&orientation_at(&h, 11), &qf) < 1e-9);
    // Bad orientations are refused as malformed.
    let bad = Goal {
        orientation: Some([0.0, 0.0, 0.0, 0.5]),
        ..goal
    };
    let e = p.set_goal(0.0, &bad, &here).unwrap_err();
    assert!(e.to_string().starts_with("malformed"), "{e}");
}

/// A grip ringing on the tool's small inertia: a measured angular
/// acceleration far beyond the limits would make every re-plan from the
/// measured state infeasible. The proposed scheme's locked re-plan starts
/// at zero angular acceleration; the baseline's saturates the rates to what
/// the limits can bring back.
#[test]
fn a_ringing_angular_acceleration_does_not_make_the_replan_infeasible() {
    let lim = AngularLimits::default();
    for scheme in [Scheme::Proposed, Scheme::Baseline] {
        let (mut p, h1, q0, _) = turning(PlannerConfig {
            scheme,
            ..PlannerConfig::default()
        });
        let ee = EeState {
            angular_acceleration: [40.0, -60.0, 30.0],
            ..ee_q(3.0, [0.01, -0.01, 0.0], q0, [0.45, -0.7, 0.1])
        };
        let lock = match scheme {
            Scheme::Proposed => locked(3.0, h1.id, 0.5),
            Scheme::Baseline => LockState::default(),
        };
        let s = p.plan(3.0, &ee, &lock);
        assert_eq!(s.status, PlanStatus::Solved, "{scheme:?}");
        let x = s.horizon.unwrap().rotation.unwrap().x[0];
        for ax in 0..3 {
            let (v, a) = (x[3 * ax + 1], x[3 * ax + 2]);
            assert!(v.abs() <= lim.omega_max[ax] && a.abs() <= lim.alpha_max[ax]);
            assert!(
                (v + a * a.abs() / (2.0 * lim.jerk_max[ax])).abs() <= lim.omega_max[ax] + 1e-12
            );
            if scheme == Scheme::Proposed {
                assert_eq!(a, 0.0, "axis {ax}");
            }
        }
        assert!(
            (x[1] - 0.45).abs() < 0.05,
            "{scheme:?}: a rate within the limits is kept: {x:?}"
        );
    }
}

/// A holder letting go: the tip springs back faster than v_max and
/// accelerates at about F/m, far beyond a_max (18 m/s² after 47 N). The
/// re-plan from the measured state while locked (eq. 19) keeps its position,
/// clamps its velocity to v_max and starts at zero acceleration; the
/// baseline keeps the velocity and saturates the acceleration to a_max.
#[test]
fn a_spring_back_transient_is_not_carried_into_the_plan() {
    let (mut p, h1) = started();
    let lim = PlannerConfig::default().limits;
    let ee = ee_at(
        3.0,
        [0.01, -0.01, 0.0],
        [0.05, -0.31, 0.0],
        [5.7, -18.2, 0.1 * lim.a_max[2]],
    );
    let s = p.plan(3.0, &ee, &locked(3.0, h1.id, 0.7));
    assert_eq!(s.status, PlanStatus::Solved);
    assert!(s.locked);
    let x0 = s.horizon.unwrap().x[0];
    let m = ee.cart_state();
    for ax in 0..3 {
        assert_eq!(x0[3 * ax], m[3 * ax], "position, axis {ax}");
        assert_eq!(x0[3 * ax + 2], 0.0, "acceleration, axis {ax}");
    }
    assert_eq!(
        [x0[1], x0[4], x0[7]],
        [0.05, -lim.v_max[1], 0.0],
        "velocity"
    );

    let (mut b, _) = started_with(PlannerConfig {
        scheme: Scheme::Baseline,
        ..PlannerConfig::default()
    });
    let ee = ee_at(3.0, [0.01, -0.01, 0.0], [0.05, -0.02, 0.0], ee.acceleration);
    let x0 = b.plan(3.0, &ee, &LockState::default()).horizon.unwrap().x[0];
    assert_eq!(
        [x0[1], x0[4], x0[7]],
        [0.05, -0.02, 0.0],
        "baseline velocity"
    );
    assert_eq!(
        [x0[2], x0[5], x0[8]],
        [lim.a_max[0], -lim.a_max[1], 0.1 * lim.a_max[2]]
    );
}

/// The reference the selector interpolates from a horizon (eq. 11) moves
/// its position linearly between samples, so its speed there is the sample
/// spacing over the sample interval. A locked re-plan (eq. 19) from a holder
/// springing back — still accelerating at the limit, faster than v_max —
/// must not make that speed larger than the limits allow: with N = 11
/// samples over several seconds, a start accelerating at a_max swings the
/// plan far between its samples (0.75 m past the target and a 0.6 m/s
/// reference were seen in a virtual overload run, `wall_overload.rs`).
#[test]
fn a_locked_replan_from_a_spring_back_keeps_the_reference_within_the_velocity_limit() {
    let lim = PlannerConfig::default().limits;
    for (v, a) in [
        (0.3, 5.0),
        (0.19, 5.0),
        (-0.3, -5.0),
        (0.3, -5.0),
        (0.1, 18.0),
    ] {
        let (mut p, h1) = started();
        let ee = ee_at(3.0, [0.05, -0.05, 0.01], [v, -v, 0.0], [a, -a, 0.0]);
        let s = p.plan(3.0, &ee, &locked(3.0, h1.id, 0.7));
        assert_eq!(s.status, PlanStatus::Solved, "v {v} a {a}");
        let h = s.horizon.unwrap();
        assert!(h.t[11] - h.t[0] > 3.0, "a long horizon: {:?}", h.t);
        for j in 0..11 {
            let dt = h.t[j + 1] - h.t[j];
            for ax in 0..3 {
                let speed = (h.x[j + 1][3 * ax] - h.x[j][3 * ax]).abs() / dt;
                assert!(
                    speed <= 1.05 * lim.v_max[ax],
                    "v {v} a {a}: the reference moves at {speed:.3} m/s on axis {ax} \
                     between samples {j} and {}",
                    j + 1
                );
            }
        }
        let target = paper_goal().target;
        for x in &h.x {
            for ax in 0..3 {
                let past = (x[3 * ax] - target[ax]) * (target[ax] - 0.0).signum();
                assert!(
                    past < 0.05,
                    "v {v} a {a}: {past:.3} m past the target on axis {ax}"
                );
            }
        }
    }
}
