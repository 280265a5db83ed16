//! Tests of the shortest-final-time search (unwrap: a test fails by panicking).
#![allow(clippy::unwrap_used)]

use super::*;
use crate::model::Foh;

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*seed >> 11) as f64 / (1u64 << 53) as f64
}

/// Uniform in [lo, hi].
fn uni(seed: &mut u64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * lcg(seed)
}

/// Largest |p|, |v|, |a| per axis over a horizon by dense sampling: the state
/// `s` into interval i comes from the FOH matrices of [`crate::model`] with
/// period s and the jerk interpolated at s (independent of the polynomials
/// the check uses).
fn dense_max(t: &[f64], x: &[CartState], u: &[[f64; 3]], per_interval: usize) -> [[f64; 3]; 3] {
    let mut m = [[0.0f64; 3]; 3];
    for i in 0..t.len() - 1 {
        let h = t[i + 1] - t[i];
        for k in 0..=per_interval {
            let s = h * k as f64 / per_interval as f64;
            for ax in 0..3 {
                let xi = [x[i][3 * ax], x[i][3 * ax + 1], x[i][3 * ax + 2]];
                let us = u[i][ax] + (u[i + 1][ax] - u[i][ax]) * s / h;
                let xs = if k == 0 {
                    xi
                } else {
                    Foh::new(s).step(xi, u[i][ax], us)
                };
                for c in 0..3 {
                    m[ax][c] = m[ax][c].max(xs[c].abs());
                }
            }
        }
    }
    m
}

/// A random horizon of N = 11 intervals: random start and jerks, propagated.
fn random_horizon(seed: &mut u64) -> (Vec<f64>, Vec<CartState>, Vec<[f64; 3]>) {
    let n = 11;
    let h = uni(seed, 0.01, 0.5);
    let t: Vec<f64> = (0..=n).map(|i| 3.0 + h * i as f64).collect();
    let u: Vec<[f64; 3]> = (0..=n)
        .map(|_| [0, 1, 2].map(|_| uni(seed, -50.0, 50.0)))
        .collect();
    let foh = Foh::new(h);
    let mut x = vec![[0.0; 9]; n + 1];
    for ax in 0..3 {
        let mut xs = [
            uni(seed, -0.5, 0.5),
            uni(seed, -0.5, 0.5),
            uni(seed, -3.0, 3.0),
        ];
        for i in 0..=n {
            x[i][3 * ax..3 * ax + 3].copy_from_slice(&xs);
            if i < n {
                xs = foh.step(xs, u[i][ax], u[i + 1][ax]);
            }
        }
    }
    (t, x, u)
}

#[test]
fn between_sample_check_finds_the_dense_maximum() {
    let mut seed = 3;
    for case in 0..200 {
        let (t, x, u) = random_horizon(&mut seed);
        let m = dense_max(&t, &x, &u, 2000);
        // Limits 1 % under the dense maximum of one quantity on one axis
        // (everything else far away): the check must find it, and its value
        // must be at least the dense maximum and barely above it.
        let ax = case % 3;
        let c = (case / 3) % 3;
        let mut lim = Limits {
            v_max: [1e3; 3],
            a_max: [1e3; 3],
            j_max: [1e3; 3],
            s_max: Some([1e3; 3]),
        };
        let bound = 0.99 * m[ax][c];
        match c {
            0 => {
                lim.s_max = Some([bound; 3]).map(|mut s| {
                    s[(ax + 1) % 3] = 1e3;
                    s[(ax + 2) % 3] = 1e3;
                    s
                })
            }
            1 => lim.v_max[ax] = bound,
            _ => lim.a_max[ax] = bound,
        }
        let v = between_sample_violation(&lim, &t, &x, &u).expect("violation found");
        assert_eq!((v.axis, v.quantity as usize), (ax, c), "case {case}: {v:?}");
        let exact = v.value.abs();
        assert!(
            exact >= m[ax][c] * (1.0 - 1e-12),
            "case {case}: {exact} < {}",
            m[ax][c]
        );
        assert!(
            exact <= m[ax][c] * (1.0 + 1e-5),
            "case {case}: {exact} ≫ {}",
            m[ax][c]
        );
        assert!((v.limit - bound).abs() < 1e-15);
        // 0.1 % over the dense maximum: nothing to report.
        let ok = Limits {
            v_max: [0, 1, 2].map(|a| m[a][1] * 1.001),
            a_max: [0, 1, 2].map(|a| m[a][2] * 1.001),
            j_max: [1e3; 3],
            s_max: Some([0, 1, 2].map(|a| m[a][0] * 1.001)),
        };
        assert_eq!(
            between_sample_violation(&ok, &t, &x, &u),
            None,
            "case {case}"
        );
    }
}

/// One interval of length 1 from rest with jerk u0 → u1, end state by the model.
fn one_interval(u0: f64, u1: f64) -> ([f64; 2], [CartState; 2], [[f64; 3]; 2]) {
    let mut end = [0.0; 9];
    end[..3].copy_from_slice(&Foh::new(1.0).step([0.0; 3], u0, u1));
    (
        [0.0, 1.0],
        [[0.0; 9], end],
        [[u0, 0.0, 0.0], [u1, 0.0, 0.0]],
    )
}

#[test]
fn between_sample_check_sees_an_overshoot_the_samples_miss() {
    // u = 6 − 18s: a = 6s − 9s², v = 3s² − 3s³, zero at both ends, peak 4/9
    // at s = 2/3 (where a = 0).
    let (t, x, u) = one_interval(6.0, -12.0);
    assert!(x[1][1].abs() < 1e-14);
    let lim = Limits {
        v_max: [0.4, 1.0, 1.0],
        a_max: [10.0; 3],
        j_max: [20.0; 3],
        s_max: None,
    };
    let v = between_sample_violation(&lim, &t, &x, &u).unwrap();
    assert_eq!(v.quantity, Quantity::Velocity);
    assert!((v.time - 2.0 / 3.0).abs() < 1e-12);
    assert!((v.value - 4.0 / 9.0).abs() < 1e-12);
    assert!((v.relative - (4.0 / 9.0 - 0.4) / 0.4).abs() < 1e-6);
    // u = 6 − 12s: a = 6s − 6s², zero at both ends, peak 1.5 at s = 1/2.
    let (t, x, u) = one_interval(6.0, -6.0);
    assert!(x[1][2].abs() < 1e-14);
    let lim = Limits {
        v_max: [2.0; 3],
        a_max: [1.4, 10.0, 10.0],
        ..lim
    };
    let v = between_sample_violation(&lim, &t, &x, &u).unwrap();
    assert_eq!(v.quantity, Quantity::Acceleration);
    assert!((v.time - 0.5).abs() < 1e-12);
    assert!((v.value - 1.5).abs() < 1e-12);
    // p = s³ − 3s⁴/4 rises (v ≥ 0) to 1/4 at s = 1: a position limit of 0.2
    // is broken at the interval's end.
    let (t, x, u) = one_interval(6.0, -12.0);
    let lim = Limits {
        v_max: [1.0; 3],
        a_max: [10.0; 3],
        j_max: [20.0; 3],
        s_max: Some([0.2, 1.0, 1.0]),
    };
    let v = between_sample_violation(&lim, &t, &x, &u).unwrap();
    assert_eq!(v.quantity, Quantity::Position);
    assert!((v.value - 0.25).abs() < 1e-12);
}

#[test]
fn quadratic_roots_are_stable() {
    let (r, n) = quadratic_roots(1.0, -3.0, 2.0);
    assert_eq!(n, 2);
    let mut r = r;
    r.sort_by(f64::total_cmp);
    assert!((r[0] - 1.0).abs() < 1e-15 && (r[1] - 2.0).abs() < 1e-15);
    // Tiny leading coefficient: the small root stays accurate.
    let (r, n) = quadratic_roots(1e-14, 1.0, -0.5);
    assert_eq!(n, 2);
    assert!(r.iter().any(|x| (x - 0.5).abs() < 1e-12), "{r:?}");
    assert_eq!(quadratic_roots(0.0, 2.0, -1.0), ([0.5, 0.0], 1));
    assert_eq!(quadratic_roots(0.0, 0.0, 1.0).1, 0);
    assert_eq!(quadratic_roots(1.0, 0.0, 1.0).1, 0);
    assert_eq!(quadratic_roots(1.0, 0.0, 0.0), ([0.0, 0.0], 1));
}

#[test]
fn double_integrator_times_by_hand() {
    // Triangle: 1 m at a = 1, no velocity limit reached: 2 s.
    assert!((double_integrator_time(1.0, 0.0, 1.0, 1.0) - 2.0).abs() < 1e-15);
    // Cruise at 0.5 m/s: 0.5 s up, 0.5 s down (0.25 m), 1.5 s cruise.
    assert!((double_integrator_time(1.0, 0.0, 0.5, 1.0) - 2.5).abs() < 1e-15);
    // Moving at 1 m/s, target where we are: brake 1 s (overshoot 0.5 m), come
    // back 0.5 m in 2·√0.5 s.
    let t = double_integrator_time(0.0, 1.0, 2.0, 1.0);
    assert!((t - (1.0 + 2.0 * 0.5f64.sqrt())).abs() < 1e-12);
    // Mirror symmetry.
    assert_eq!(
        double_integrator_time(-0.3, 0.2, 1.0, 2.0),
        double_integrator_time(0.3, -0.2, 1.0, 2.0)
    );
}

#[test]
fn rest_to_rest_times_by_hand() {
    // Paper limits, 0.2 m: a_max not reached (√(v j) = 4.47 < 5), cruise at
    // 0.2 m/s; ramp 2√(v/j) each way.
    let ramp = 2.0 * (0.2f64 / 100.0).sqrt();
    let expect = 2.0 * ramp + (0.2 - 0.2 * ramp) / 0.2;
    assert!((rest_to_rest_time(0.2, 0.2, 5.0, 100.0) - expect).abs() < 1e-14);
    // Pure jerk (no v, a limit reached): d = 2 j τ³ over 4τ.
    let tau: f64 = 0.1;
    let d = 2.0 * 100.0 * tau.powi(3);
    assert!((rest_to_rest_time(d, 10.0, 100.0, 100.0) - 4.0 * tau).abs() < 1e-12);
    // a_max reached, no cruise: vp (vp/a + a/j) = d.
    let (a, j, vp): (f64, f64, f64) = (1.0, 100.0, 0.5);
    let d = vp * (vp / a + a / j);
    assert!((rest_to_rest_time(d, 10.0, a, j) - 2.0 * (vp / a + a / j)).abs() < 1e-12);
    assert_eq!(rest_to_rest_time(0.0, 1.0, 1.0, 1.0), 0.0);
}

fn paper_solver() -> MinTimeSolver {
    MinTimeSolver::new(&MinTimeConfig::default()).unwrap()
}

/// Feasible in the search's sense at duration d (a fresh solver).
fn feasible(cfg: &MinTimeConfig, x0: &CartState, t0: f64, target: [f64; 3], d: f64) -> bool {
    let mut m = MinTimeSolver::new(cfg).unwrap();
    m.solve_at(x0, t0, target, d).unwrap().is_some()
}

/// Checks one search result in full: feasible, within tolerance of an
/// infeasible duration, above the lower bound, horizon consistent.
fn check_answer(m: &MinTimeSolver, r: &MinTimeReport, x0: &CartState, t0: f64, target: [f64; 3]) {
    let cfg = *m.config();
    assert!(r.duration >= r.lower_bound, "{r:?}");
    assert!((r.t_n - (t0 + r.duration)).abs() < 1e-9 * (1.0 + t0.abs()));
    assert_eq!(m.times().len(), cfg.n + 1);
    assert_eq!(m.times()[0], t0);
    assert_eq!(r.answer.status, SolveStatus::Solved);
    assert_eq!(
        between_sample_violation(&cfg.limits, m.times(), m.states(), m.inputs()),
        None
    );
    let xn = m.states()[cfg.n];
    for ax in 0..3 {
        assert!((xn[3 * ax] - target[ax]).abs() < 1e-6, "{xn:?}");
        assert!(xn[3 * ax + 1].abs() < 1e-6 && xn[3 * ax + 2].abs() < 1e-5);
    }
    assert!(feasible(&cfg, x0, t0, target, r.duration));
    if r.infeasible_below > r.lower_bound || r.duration > r.lower_bound.max(cfg.min_duration) {
        assert!(!feasible(&cfg, x0, t0, target, r.infeasible_below));
        assert!(r.duration - r.infeasible_below <= (cfg.rel_tol * r.duration).max(cfg.abs_tol));
    }
}

#[test]
fn paper_problem_from_rest() {
    let mut m = paper_solver();
    let x0 = [0.0; 9];
    let target = [0.2, -0.2, 0.05];
    let r = m.solve(&x0, 0.03, target).unwrap();
    check_answer(&m, &r, &x0, 0.03, target);
    // 0.2 m at 0.2 m/s: a little over 1 s (the S-curve needs 1.089 s).
    assert!((r.lower_bound - 1.0894).abs() < 1e-3, "{r:?}");
    // Ruckig's time-optimal duration is the S-curve's; 11 knots cost ~6 %.
    assert!(r.duration < 1.1 * r.lower_bound, "{r:?}");
    assert!(r.solves < 80, "{r:?}");
}

/// Random limits and a start from rest or moving (within what the limits
/// can still brake: |v0 + a0|a0|/(2j)| ≤ v_max).
fn random_case(seed: &mut u64, moving: bool) -> (Limits, CartState, [f64; 3]) {
    let lim = Limits {
        v_max: [0, 1, 2].map(|_| uni(seed, 0.1, 1.0)),
        a_max: [0, 1, 2].map(|_| uni(seed, 0.5, 10.0)),
        j_max: [0, 1, 2].map(|_| uni(seed, 5.0, 200.0)),
        s_max: None,
    };
    let mut x0 = [0.0; 9];
    let mut target = [0.0; 3];
    for ax in 0..3 {
        x0[3 * ax] = uni(seed, -0.5, 0.5);
        target[ax] = uni(seed, -0.5, 0.5);
        if moving {
            loop {
                let v = uni(seed, -0.9, 0.9) * lim.v_max[ax];
                let a = uni(seed, -0.9, 0.9) * lim.a_max[ax];
                if (v + a * a.abs() / (2.0 * lim.j_max[ax])).abs() <= 0.95 * lim.v_max[ax] {
                    x0[3 * ax + 1] = v;
                    x0[3 * ax + 2] = a;
                    break;
                }
            }
        }
    }
    (lim, x0, target)
}

#[test]
fn random_cases_are_shortest_on_a_fine_grid() {
    // Every search answer is checked. For the first cases, 80 durations
    // between the lower bound and the infeasible end of the bracket are tried
    // too: a feasible one is an island the scan stepped over. Islands exist
    // (feasibility is not monotone), so this bounds how much they cost.
    let mut seed = 42;
    let (mut worst_solves, mut infeasible, mut islands) = (0, 0, 0);
    let mut worst_miss: f64 = 0.0;
    for case in 0..24 {
        let moving = case % 2 == 1;
        let (limits, x0, target) = random_case(&mut seed, moving);
        let cfg = MinTimeConfig {
            limits,
            ..MinTimeConfig::default()
        };
        let mut m = MinTimeSolver::new(&cfg).unwrap();
        let r = match m.solve(&x0, 1.0, target) {
            Ok(r) => r,
            Err(MinTimeError::NoFeasibleTime { .. }) if moving => {
                // A moving start on a long horizon (see the module docs).
                infeasible += 1;
                continue;
            }
            Err(e) => panic!("case {case}: {e}"),
        };
        check_answer(&m, &r, &x0, 1.0, target);
        worst_solves = worst_solves.max(r.solves);
        if case < 12 {
            let lo = r.lower_bound.max(cfg.min_duration);
            let shortest = (0..80)
                .map(|k| lo + (r.infeasible_below - lo) * k as f64 / 80.0)
                .find(|&d| feasible(&cfg, &x0, 1.0, target, d));
            if let Some(d) = shortest {
                islands += 1;
                worst_miss = worst_miss.max(1.0 - d / r.duration);
            }
        }
    }
    println!(
        "{infeasible} infeasible, {islands} islands (worst {worst_miss}), ≤ {worst_solves} solves"
    );
    assert!(
        infeasible <= 3,
        "{infeasible} of 12 moving starts infeasible"
    );
    assert!(
        islands <= 3 && worst_miss < 0.05,
        "{islands} islands, {worst_miss}"
    );
    assert!(worst_solves < 150, "{worst_solves}");
}

#[test]
fn between_sample_limits_bind_near_the_minimum() {
    // Somewhere in the random cases the QP alone would accept a shorter time
    // than the continuous check: the check is not idle.
    let mut seed = 42;
    let mut rejected = 0;
    for case in 0..12 {
        let (limits, x0, target) = random_case(&mut seed, case % 2 == 1);
        let cfg = MinTimeConfig {
            limits,
            ..MinTimeConfig::default()
        };
        let mut m = MinTimeSolver::new(&cfg).unwrap();
        if let Ok(r) = m.solve(&x0, 0.0, target) {
            rejected += r.between_sample_rejections;
        }
    }
    assert!(rejected > 0);
}

#[test]
fn position_limit_holds_between_samples() {
    // Moving fast toward the workspace edge with the target on it.
    let cfg = MinTimeConfig {
        limits: Limits {
            s_max: Some([0.3, 1.0, 1.0]),
            ..Limits::default()
        },
        ..MinTimeConfig::default()
    };
    let mut m = MinTimeSolver::new(&cfg).unwrap();
    let mut x0 = [0.0; 9];
    x0[0] = 0.2;
    x0[1] = 0.19;
    x0[2] = 1.0;
    let target = [0.3, 0.0, 0.0];
    let r = m.solve(&x0, 0.0, target).unwrap();
    check_answer(&m, &r, &x0, 0.0, target);
    let dm = dense_max(m.times(), m.states(), m.inputs(), 2000);
    assert!(dm[0][0] <= 0.3 * (1.0 + 1e-6) + 1e-9, "{}", dm[0][0]);
    assert!(dm[0][1] <= 0.2 * (1.0 + 1e-6) + 1e-9, "{}", dm[0][1]);
}

#[test]
fn no_feasible_time_up_to_the_bound_is_a_typed_error() {
    let cfg = MinTimeConfig {
        max_duration: 0.5,
        ..MinTimeConfig::default()
    };
    let mut m = MinTimeSolver::new(&cfg).unwrap();
    // 0.2 m at 0.2 m/s needs over 1 s: the lower bound is already above.
    match m.solve(&[0.0; 9], 0.0, [0.2, 0.0, 0.0]) {
        Err(MinTimeError::NoFeasibleTime { solves: 0, .. }) => {}
        other => panic!("{other:?}"),
    }
    // 0.09 m: the bound (0.54 s) ... no, 0.08 m: bound 0.49 s < 0.5, but the
    // 11-knot trajectory needs longer, so the scan runs into the bound.
    let cfg = MinTimeConfig {
        max_duration: 0.5,
        ..MinTimeConfig::default()
    };
    let mut m = MinTimeSolver::new(&cfg).unwrap();
    match m.solve(&[0.0; 9], 0.0, [0.08, 0.0, 0.0]) {
        Err(
            e @ MinTimeError::NoFeasibleTime {
                solves,
                lower_bound,
                ..
            },
        ) => {
            assert!(solves >= 1 && lower_bound < 0.5, "{e}");
            assert!(e.to_string().contains("up to 0.5 s"), "{e}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn starts_and_targets_outside_the_limits_are_refused() {
    let mut m = paper_solver();
    let mut x0 = [0.0; 9];
    x0[4] = 0.3;
    match m.solve(&x0, 0.0, [0.1; 3]) {
        Err(MinTimeError::StartOutsideLimits {
            axis: 1,
            quantity: "v0",
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
    // Within v and a, but a drives v over the limit before it can be removed.
    let mut x0 = [0.0; 9];
    x0[7] = 0.15;
    x0[8] = -4.0; // 0.15 + 16/200 = 0.23 in magnitude, wrong sign: fine
    assert!(m.solve(&x0, 0.0, [0.1; 3]).is_ok());
    x0[8] = 4.0;
    match m.solve(&x0, 0.0, [0.1; 3]) {
        Err(e @ MinTimeError::StartOutsideLimits { axis: 2, .. }) => {
            assert!(e.to_string().contains("j_max"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    let cfg = MinTimeConfig {
        limits: Limits {
            s_max: Some([0.5; 3]),
            ..Limits::default()
        },
        ..MinTimeConfig::default()
    };
    let mut m = MinTimeSolver::new(&cfg).unwrap();
    match m.solve(&[0.0; 9], 0.0, [0.0, 0.6, 0.0]) {
        Err(MinTimeError::TargetOutsideLimits { axis: 1, .. }) => {}
        other => panic!("{other:?}"),
    }
    let mut x0 = [0.0; 9];
    x0[0] = -0.7;
    assert!(matches!(
        m.solve(&x0, 0.0, [0.0; 3]),
        Err(MinTimeError::StartOutsideLimits {
            axis: 0,
            quantity: "p0",
            ..
        })
    ));
    let mut x0 = [0.0; 9];
    x0[5] = f64::NAN;
    assert!(matches!(
        m.solve(&x0, 0.0, [0.0; 3]),
        Err(MinTimeError::Qp(QpError::NotFinite { field: "x0" }))
    ));
}

#[test]
fn already_at_the_target_answers_the_shortest_duration_searched() {
    let mut m = paper_solver();
    let mut x0 = [0.0; 9];
    x0[0] = 0.1;
    let r = m.solve(&x0, 2.0, [0.1, 0.0, 0.0]).unwrap();
    assert_eq!(r.duration, m.config().min_duration);
    // One per axis (each by the fast path), one for the final check.
    assert_eq!(r.solves, 4);
    assert_eq!(r.answer.method, crate::qp::SolveMethod::EqualityKkt);
}

#[test]
fn config_errors_name_the_field() {
    for (cfg, field) in [
        (
            MinTimeConfig {
                max_duration: -1.0,
                ..MinTimeConfig::default()
            },
            "max_duration",
        ),
        (
            MinTimeConfig {
                rel_tol: 0.0,
                ..MinTimeConfig::default()
            },
            "rel_tol",
        ),
        (
            MinTimeConfig {
                step_growth: 0.5,
                ..MinTimeConfig::default()
            },
            "step_growth",
        ),
        (
            MinTimeConfig {
                min_duration: 100.0,
                ..MinTimeConfig::default()
            },
            "min_duration",
        ),
    ] {
        let e = MinTimeSolver::new(&cfg).unwrap_err();
        assert!(e.to_string().contains(field), "{e}");
    }
    assert!(matches!(
        MinTimeSolver::new(&MinTimeConfig {
            n: 1,
            ..MinTimeConfig::default()
        }),
        Err(MinTimeError::Qp(QpError::HorizonTooShort(1)))
    ));
}
