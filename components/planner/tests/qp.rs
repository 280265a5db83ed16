//! The horizon QP against independent truth: a dense KKT solve built in
//! physical units straight from the exact integration of a piecewise-linear
//! jerk (no scaling, no Clarabel), an active-set KKT certificate when bounds
//! are active, and fixed-seed property tests of the constraints.

#![allow(clippy::unwrap_used)]
// tests: a panic is the failure report
// Index loops mirror the equations (x_i[c], axis ax), as in the crate.
#![allow(clippy::needless_range_loop)]

use dtp_planner::{
    HorizonProblem, HorizonSolver, Limits, Methods, SolveMethod, SolveStatus, Weights,
};
use proptest::prelude::*;

mod support;
use support::{active_rows, kkt_axis, propagate, N};

fn solve(pb: &HorizonProblem, limits: Limits) -> (SolveStatus, Vec<[f64; 3]>, Vec<[f64; 9]>) {
    let mut s = HorizonSolver::new(N, Weights::default(), limits).unwrap();
    let r = s.solve(pb).unwrap();
    (r.status, s.inputs().to_vec(), s.states().to_vec())
}

fn loose() -> Limits {
    Limits {
        v_max: [10.0; 3],
        a_max: [100.0; 3],
        j_max: [1e4; 3],
        s_max: None,
    }
}

#[test]
fn without_active_bounds_the_qp_matches_a_direct_kkt_solve_in_physical_units() {
    // From 0.05 s (the end of a motion) to 10 s horizons, with moving starts.
    let cases = [
        (0.0, 10.0, [0.0; 9], [0.2, -0.2, 0.05]),
        (
            3.0,
            7.5,
            [0.01, 0.02, -0.1, 0.0, 0.01, 0.0, 0.3, 0.0, 0.0],
            [0.25, 0.1, 0.31],
        ),
        (
            9.95,
            10.0,
            [0.1999, 0.002, 0.0, -0.2, 0.0, 0.0, 0.05, -0.001, 0.01],
            [0.2, -0.2, 0.05],
        ),
        (100.0, 100.05, [0.0; 9], [1e-4, -2e-4, 5e-5]),
    ];
    for (t0, t_n, x0v, target) in cases {
        let mut x0 = [0.0; 9];
        for (k, v) in x0v.iter().enumerate() {
            x0[k] = *v;
        }
        let pb = HorizonProblem {
            x0,
            t0,
            t_n,
            target,
        };
        let (status, u, x) = solve(&pb, loose());
        assert_eq!(status, SolveStatus::Solved, "T = {}", t_n - t0);
        let h = (t_n - t0) / N as f64;
        for ax in 0..3 {
            let xa = [x0[3 * ax], x0[3 * ax + 1], x0[3 * ax + 2]];
            let (u_ref, _) = kkt_axis(xa, target[ax], h, &Weights::default(), &[]).unwrap();
            let scale = u_ref.amax().max(1e-12);
            for j in 0..=N {
                assert!(
                    (u[j][ax] - u_ref[j]).abs() <= 1e-6 * scale,
                    "T={} axis {ax} u[{j}] = {} vs KKT {}",
                    t_n - t0,
                    u[j][ax],
                    u_ref[j]
                );
            }
            // States are what exact integration of those jerks gives.
            let ua: Vec<f64> = u.iter().map(|v| v[ax]).collect();
            let xs = propagate(xa, &ua, h);
            for i in 0..=N {
                for c in 0..3 {
                    assert!((x[i][3 * ax + c] - xs[i][c]).abs() <= 1e-9 * (1.0 + xs[i][c].abs()));
                }
            }
        }
    }
}

#[test]
fn with_active_bounds_the_solution_satisfies_an_independent_active_set_kkt_certificate() {
    // Velocity-limited (0.2 m in 1.3 s at 0.2 m/s), acceleration- and
    // jerk-limited cases, at long and short horizons.
    let paper = Limits::default();
    let cases = [
        (1.3, [0.2, -0.2, 0.05], paper),
        (
            0.6,
            [0.05, 0.0, -0.05],
            Limits {
                a_max: [0.8; 3],
                ..paper
            },
        ),
        (
            0.08,
            [2e-4, 0.0, 0.0],
            Limits {
                j_max: [3000.0; 3],
                ..paper
            },
        ),
    ];
    let mut saw_active = 0;
    for (big_t, target, limits) in cases {
        let pb = HorizonProblem {
            x0: [0.0; 9],
            t0: 5.0,
            t_n: 5.0 + big_t,
            target,
        };
        let (status, u, _) = solve(&pb, limits);
        assert_eq!(status, SolveStatus::Solved, "T = {big_t}");
        let h = big_t / N as f64;
        for ax in 0..3 {
            let ua: Vec<f64> = u.iter().map(|v| v[ax]).collect();
            let active = active_rows([0.0; 3], h, &ua, &limits, ax, 1e-5);
            saw_active += active.len();
            let (u_kkt, lambda) =
                kkt_axis([0.0; 3], target[ax], h, &Weights::default(), &active).unwrap();
            let scale = u_kkt.amax().max(1e-12);
            for j in 0..=N {
                assert!(
                    (ua[j] - u_kkt[j]).abs() <= 1e-4 * scale,
                    "T={big_t} axis {ax} u[{j}] {} vs {}",
                    ua[j],
                    u_kkt[j]
                );
            }
            // Optimality: the KKT system solved is H u + g + Eᵀλ = 0, i.e. the
            // Lagrangian f + λᵀ(Eu − r); an active row sign·x ≤ b is optimal
            // only with λ ≥ 0.
            for (k, l) in lambda.iter().enumerate() {
                assert!(
                    *l >= -1e-6 * (1.0 + lambda.amax()),
                    "row {:?}: λ = {l}",
                    active[k]
                );
            }
            // And the equality-constrained optimum respects every other bound.
            let xk = propagate([0.0; 3], u_kkt.as_slice(), h);
            for i in 1..N {
                assert!(xk[i][1].abs() <= limits.v_max[ax] * (1.0 + 1e-5));
                assert!(xk[i][2].abs() <= limits.a_max[ax] * (1.0 + 1e-5));
            }
        }
    }
    assert!(
        saw_active >= 6,
        "the cases must actually activate bounds ({saw_active})"
    );
}

#[test]
fn too_short_a_horizon_is_reported_infeasible() {
    // 0.2 m at 0.2 m/s cannot be done in 0.5 s.
    let pb = HorizonProblem {
        x0: [0.0; 9],
        t0: 0.0,
        t_n: 0.5,
        target: [0.2, 0.0, 0.0],
    };
    assert_eq!(solve(&pb, Limits::default()).0, SolveStatus::Infeasible);
    // Just long enough is feasible.
    let pb = HorizonProblem { t_n: 1.6, ..pb };
    assert_eq!(solve(&pb, Limits::default()).0, SolveStatus::Solved);
    // A position limit in the way.
    let pb = HorizonProblem {
        x0: [0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        t0: 0.0,
        t_n: 2.0,
        target: [0.0, 0.0, 0.0],
    };
    let lim = Limits {
        s_max: Some([0.001, 1.0, 1.0]),
        ..Limits::default()
    };
    assert_eq!(solve(&pb, lim).0, SolveStatus::Infeasible);
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let mut s = HorizonSolver::new(N, Weights::default(), Limits::default()).unwrap();
    let ok = HorizonProblem {
        x0: [0.0; 9],
        t0: 0.0,
        t_n: 2.0,
        target: [0.1, 0.0, 0.0],
    };
    assert!(s.solve(&HorizonProblem { t_n: 0.0, ..ok }).is_err());
    assert!(s
        .solve(&HorizonProblem {
            t_n: f64::NAN,
            ..ok
        })
        .is_err());
    let mut x0 = [0.0; 9];
    x0[4] = f64::INFINITY;
    assert!(s.solve(&HorizonProblem { x0, ..ok }).is_err());
    assert!(HorizonSolver::new(1, Weights::default(), Limits::default()).is_err());
    let neg = Limits {
        a_max: [5.0, -1.0, 5.0],
        ..Limits::default()
    };
    assert!(HorizonSolver::new(N, Weights::default(), neg)
        .unwrap_err()
        .to_string()
        .contains("a_max"));
    // The solver still works after refusing input.
    assert_eq!(s.solve(&ok).unwrap().status, SolveStatus::Solved);
}

#[test]
fn a_measured_initial_state_beyond_the_limits_is_not_constrained() {
    // z_0 is data: a start faster than v_max must still be solvable.
    let mut x0 = [0.0; 9];
    x0[1] = 0.3;
    let pb = HorizonProblem {
        x0,
        t0: 0.0,
        t_n: 4.0,
        target: [0.4, 0.0, 0.0],
    };
    assert_eq!(solve(&pb, Limits::default()).0, SolveStatus::Solved);
}

#[test]
fn reusing_the_solver_gives_the_same_answer_as_a_fresh_one() {
    let mut s = HorizonSolver::new(N, Weights::default(), Limits::default()).unwrap();
    let a = HorizonProblem {
        x0: [0.0; 9],
        t0: 0.0,
        t_n: 10.0,
        target: [0.2, -0.2, 0.05],
    };
    let b = HorizonProblem { t0: 9.9, ..a };
    s.solve(&a).unwrap();
    s.solve(&b).unwrap();
    s.solve(&a).unwrap();
    let warm = s.inputs().to_vec();
    let (_, cold, _) = solve(&a, Limits::default());
    assert_eq!(warm, cold);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, rng_seed: proptest::test_runner::RngSeed::Fixed(0xd7b), ..ProptestConfig::default() })]

    /// Random feasible problems: every bound and the terminal state hold,
    /// checked by exact re-integration of the returned jerks.
    #[test]
    fn feasible_problems_respect_every_bound(
        d in proptest::array::uniform3(-0.3f64..0.3),
        v0 in proptest::array::uniform3(-0.1f64..0.1),
        a0 in proptest::array::uniform3(-1.0f64..1.0),
        slack in 1.3f64..4.0,
        t0 in 0.0f64..100.0,
    ) {
        let limits = Limits::default();
        // Minimum time: stop, travel at v_max; `slack` ≥ 1.3 keeps it feasible.
        let dist = d.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let big_t = slack * (dist / 0.2 + 0.5) + 0.3;
        let mut x0 = [0.0; 9];
        for ax in 0..3 {
            x0[3 * ax] = 0.5;
            x0[3 * ax + 1] = v0[ax];
            x0[3 * ax + 2] = a0[ax];
        }
        let target = [0.5 + d[0], 0.5 + d[1], 0.5 + d[2]];
        let pb = HorizonProblem { x0, t0, t_n: t0 + big_t, target };
        let (status, u, _) = solve(&pb, limits);
        prop_assert_eq!(status, SolveStatus::Solved);
        let h = big_t / N as f64;
        for ax in 0..3 {
            let ua: Vec<f64> = u.iter().map(|v| v[ax]).collect();
            let xs = propagate([x0[3 * ax], x0[3 * ax + 1], x0[3 * ax + 2]], &ua, h);
            for i in 1..N {
                prop_assert!(xs[i][1].abs() <= 0.2 * (1.0 + 1e-6) + 1e-9);
                prop_assert!(xs[i][2].abs() <= 5.0 * (1.0 + 1e-6) + 1e-9);
            }
            for uj in &ua {
                prop_assert!(uj.abs() <= 100.0 * (1.0 + 1e-6) + 1e-9);
                prop_assert!(uj.is_finite());
            }
            prop_assert!((xs[N][0] - target[ax]).abs() < 1e-6);
            prop_assert!(xs[N][1].abs() < 1e-6);
            prop_assert!(xs[N][2].abs() < 1e-5);
        }
    }
}

#[test]
fn the_equality_kkt_fast_path_and_clarabel_agree_and_active_bounds_go_past_the_fast_path() {
    let free = [
        HorizonProblem {
            x0: [0.0; 9],
            t0: 0.03,
            t_n: 10.0,
            target: [0.2, -0.2, 0.05],
        },
        HorizonProblem {
            x0: [0.19, 0.01, 0.02, -0.19, -0.01, 0.0, 0.049, 0.001, 0.0],
            t0: 9.5,
            t_n: 10.0,
            target: [0.2, -0.2, 0.05],
        },
    ];
    for pb in free {
        let mut fast = HorizonSolver::new(N, Weights::default(), Limits::default()).unwrap();
        let mut ipm = HorizonSolver::new(N, Weights::default(), Limits::default()).unwrap();
        ipm.set_fast_path(false);
        let rf = fast.solve(&pb).unwrap();
        let ri = ipm.solve(&pb).unwrap();
        assert_eq!(rf.method, SolveMethod::EqualityKkt);
        assert_eq!(ri.method, SolveMethod::Clarabel);
        assert!(ri.iterations > 0);
        assert_eq!(
            (rf.status, ri.status),
            (SolveStatus::Solved, SolveStatus::Solved)
        );
        let scale = fast
            .inputs()
            .iter()
            .flatten()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        for (a, b) in fast
            .inputs()
            .iter()
            .flatten()
            .zip(ipm.inputs().iter().flatten())
        {
            assert!((a - b).abs() <= 1e-6 * scale, "{a} vs {b}");
        }
        assert!((rf.cost - ri.cost).abs() <= 1e-6 * rf.cost);
    }
    // A velocity-limited horizon cannot take the fast path: the active set
    // answers its X and Y axes, or Clarabel without it.
    let pb = HorizonProblem {
        x0: [0.0; 9],
        t0: 0.0,
        t_n: 1.3,
        target: [0.2, -0.2, 0.05],
    };
    let mut s = HorizonSolver::new(N, Weights::default(), Limits::default()).unwrap();
    let r = s.solve(&pb).unwrap();
    assert_eq!(
        (r.status, r.method),
        (SolveStatus::Solved, SolveMethod::ActiveSet)
    );
    assert_eq!(
        r.axis_methods,
        [
            Some(SolveMethod::ActiveSet),
            Some(SolveMethod::ActiveSet),
            Some(SolveMethod::EqualityKkt)
        ]
    );
    s.set_methods(Methods {
        active_set: false,
        ..Methods::default()
    });
    let r = s.solve(&pb).unwrap();
    assert_eq!(
        (r.status, r.method),
        (SolveStatus::Solved, SolveMethod::Clarabel)
    );
    // Without the active set, a free horizon after a bound-active one still
    // takes the fast path.
    let r = s.solve(&free[0]).unwrap();
    assert_eq!(r.axis_methods, [Some(SolveMethod::EqualityKkt); 3]);
}
