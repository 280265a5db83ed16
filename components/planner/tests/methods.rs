//! The three methods of the horizon QP (equality KKT, active set, Clarabel)
//! against each other and against the independent certificate of
//! `support::certify` (exact integration, dense KKT solve in physical units):
//! on the benchmark catalogue, on fixed-seed random problems with every kind
//! of bound active (alone and together, exactly touched, at 0.05 s and 10 s),
//! on infeasible problems, and on hostile input.

#![allow(clippy::unwrap_used)]
// tests: a panic is the failure report
// Index loops mirror the equations (x_i[c], axis ax), as in the crate.
#![allow(clippy::needless_range_loop)]

mod support;

use dtp_planner::cases::{self, CaseSet};
use dtp_planner::{
    HorizonProblem, HorizonSolver, Limits, Methods, SolveMethod, SolveReport, SolveStatus, Weights,
};
use proptest::prelude::*;
use support::{certify, feasible, propagate, N};

/// Jerks `[sample][axis]` and report of one solve.
type Answer = (SolveReport, Vec<[f64; 3]>);

fn solver(limits: Limits, methods: Methods) -> HorizonSolver {
    let mut s = HorizonSolver::new(N, Weights::default(), limits).unwrap();
    s.set_methods(methods);
    s
}

/// Clarabel alone at reference accuracy: the answer the others must match.
fn reference(limits: Limits) -> HorizonSolver {
    let mut s = solver(limits, Methods::only(SolveMethod::Clarabel));
    s.set_reference_accuracy(true);
    s
}

fn answer(s: &mut HorizonSolver, pb: &HorizonProblem) -> Answer {
    let r = s.solve(pb).unwrap();
    (r, s.inputs().to_vec())
}

/// Largest jerk difference over the largest jerk, per axis (an axis that
/// barely moves is compared with the others' scale).
fn jerk_rel_diff(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let all = b.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut worst = 0.0f64;
    for ax in 0..3 {
        let scale = b
            .iter()
            .fold(0.0f64, |m, v| m.max(v[ax].abs()))
            .max(1e-6 * all)
            .max(1e-300);
        for (x, y) in a.iter().zip(b) {
            worst = worst.max((x[ax] - y[ax]).abs() / scale);
        }
    }
    worst
}

/// `got` is the optimum Clarabel's `want` approximates: it passes the
/// independent certificate with jerks to 1e-6 (if `certified` and no axis of
/// it came from Clarabel; else it is only [`feasible`]), has the same cost to
/// 1e-6 relative, and the same jerks as Clarabel to `u_rel` unless it is
/// cheaper. Clarabel's interior point stops at its tolerance: on degenerate
/// or flat problems its jerks can be 1e-6…1e-3 away from the optimum with the
/// cost within 1e-7 (and ~1e-10 outside a touched bound).
fn check_against(
    pb: &HorizonProblem,
    limits: &Limits,
    got: &Answer,
    want: &Answer,
    u_rel: f64,
    certified: bool,
) -> Result<(), String> {
    let (rg, ug) = got;
    let (rw, uw) = want;
    if rg.status != SolveStatus::Solved {
        return Err(format!("status {:?} where Clarabel solved", rg.status));
    }
    let certified = certified && !rg.axis_methods.contains(&Some(SolveMethod::Clarabel));
    if certified {
        certify(pb, limits, ug, 1e-6)?;
    } else {
        feasible(pb, limits, ug)?;
    }
    let cost_rel = (rg.cost - rw.cost) / rw.cost.abs().max(1e-300);
    if cost_rel.abs() > 1e-6 {
        return Err(format!(
            "cost {} vs Clarabel {} ({cost_rel:.1e})",
            rg.cost, rw.cost
        ));
    }
    let du = jerk_rel_diff(ug, uw);
    // Both costs come from the same physical-unit evaluation (rounding
    // ~1e-15): a lower one is a better point.
    if du > u_rel && cost_rel > -1e-13 {
        return Err(format!(
            "jerks differ from Clarabel's by {du:.1e} relative at the same cost ({cost_rel:.1e})"
        ));
    }
    Ok(())
}

#[test]
fn each_catalogue_set_activates_its_bound_and_only_it() {
    // Component of the state (3: jerk) each set is about.
    let kind = |name: &str| match name {
        "free" => None,
        "velocity_limited" => Some(1),
        "acceleration_limited" => Some(2),
        "jerk_limited" => Some(3),
        "position_limited" => Some(0),
        _ => unreachable!(),
    };
    let sets = cases::all();
    assert_eq!(
        sets.iter().map(|s| s.name).collect::<Vec<_>>(),
        cases::NAMES.to_vec()
    );
    for set in &sets {
        assert!(
            set.problems.len() >= 40,
            "{}: {} problems",
            set.name,
            set.problems.len()
        );
        let mut s = reference(set.limits);
        let mut active_in = [0usize; 4];
        for pb in &set.problems {
            let (r, u) = answer(&mut s, pb);
            assert_eq!(r.status, SolveStatus::Solved, "{}", set.name);
            let h = (pb.t_n - pb.t0) / N as f64;
            let mut any = [false; 4];
            for ax in 0..3 {
                let ua: Vec<f64> = u.iter().map(|v| v[ax]).collect();
                let x0 = [pb.x0[3 * ax], pb.x0[3 * ax + 1], pb.x0[3 * ax + 2]];
                for (_, c, _, _) in support::active_rows(x0, h, &ua, &set.limits, ax, 1e-6) {
                    any[c] = true;
                }
            }
            for c in 0..4 {
                active_in[c] += usize::from(any[c]);
            }
        }
        let n = set.problems.len();
        match kind(set.name) {
            None => assert_eq!(active_in, [0; 4], "free: {active_in:?}"),
            Some(c) => {
                assert!(
                    active_in[c] * 10 >= 6 * n,
                    "{}: bound active in {} of {n} problems",
                    set.name,
                    active_in[c]
                );
                for (k, &m) in active_in.iter().enumerate() {
                    if k != c {
                        assert_eq!(m, 0, "{}: component {k} active too", set.name);
                    }
                }
            }
        }
    }
}

/// Solves a set in order with one solver (warm) or a fresh one per problem
/// (cold).
fn run(set: &CaseSet, methods: Methods, warm: bool) -> Vec<Answer> {
    let mut s = solver(set.limits, methods);
    set.problems
        .iter()
        .map(|pb| {
            if warm {
                answer(&mut s, pb)
            } else {
                answer(&mut solver(set.limits, methods), pb)
            }
        })
        .collect()
}

#[test]
fn on_the_catalogue_every_method_finds_clarabels_optimum_and_the_active_set_answers_every_bound_active_axis(
) {
    for set in cases::all() {
        let want = run_reference(&set);
        for (label, methods, warm) in [
            ("default warm", Methods::default(), true),
            ("default cold", Methods::default(), false),
            (
                "active set alone, warm",
                Methods::only(SolveMethod::ActiveSet),
                true,
            ),
            (
                "active set alone, cold",
                Methods::only(SolveMethod::ActiveSet),
                false,
            ),
            ("Clarabel", Methods::only(SolveMethod::Clarabel), true),
        ] {
            let got = run(&set, methods, warm);
            // Clarabel at its default tolerances: only the cost is checked
            // (its jerks are ~1e-5 accurate).
            let dense = label != "Clarabel";
            let u_rel = if dense { 1e-5 } else { f64::INFINITY };
            for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                let pb = &set.problems[k];
                if let Err(e) = check_against(pb, &set.limits, g, w, u_rel, dense) {
                    panic!("{} #{k} ({label}): {e}", set.name);
                }
                if label.starts_with("default") {
                    // The dense methods answer every axis of the catalogue.
                    assert!(
                        !g.0.axis_methods.contains(&Some(SolveMethod::Clarabel)),
                        "{} #{k} ({label}): {:?}",
                        set.name,
                        g.0.axis_methods
                    );
                }
            }
        }
    }
}

fn run_reference(set: &CaseSet) -> Vec<Answer> {
    let mut s = reference(set.limits);
    set.problems.iter().map(|pb| answer(&mut s, pb)).collect()
}

#[test]
fn warm_starts_give_the_cold_answer_bit_for_bit() {
    // Warm from the next horizon of the sequence (the catalogue in reverse
    // order): a stale active set, and free axes after bound-active ones.
    for set in cases::all() {
        let cold = run(&set, Methods::default(), false);
        let mut s = solver(set.limits, Methods::default());
        for (k, pb) in set.problems.iter().enumerate().rev() {
            let got = answer(&mut s, pb);
            assert_eq!(got.0.status, SolveStatus::Solved);
            assert_eq!(
                got.0.axis_methods, cold[k].0.axis_methods,
                "{} #{k}",
                set.name
            );
            assert!(
                got.1 == cold[k].1,
                "{} #{k}: warm and cold differ by {:.1e}",
                set.name,
                jerk_rel_diff(&got.1, &cold[k].1)
            );
        }
    }
}

#[test]
fn a_new_motion_after_the_last_horizon_costs_a_cold_solve() {
    // After a set's last horizon, its first (as after a new goal: another
    // motion's active set is the guess). Where every guessed row has the
    // wrong sign the method starts from the equalities: the cold answer bit
    // for bit, in the cold steps plus at most one restart per axis. (Dropping
    // the rows one at a time took 19 steps on jerk_limited, 10 on
    // acceleration_limited, against 4 cold.)
    for set in cases::all() {
        let cold = answer(
            &mut solver(set.limits, Methods::default()),
            &set.problems[0],
        );
        let mut s = solver(set.limits, Methods::default());
        for pb in &set.problems {
            answer(&mut s, pb);
        }
        let again = answer(&mut s, &set.problems[0]);
        assert_eq!(again.0.status, SolveStatus::Solved);
        assert!(again.1 == cold.1, "{}: not the cold answer", set.name);
        let (warm_steps, cold_steps) = (again.0.active_set_steps, cold.0.active_set_steps);
        assert!(
            warm_steps <= cold_steps + 3,
            "{}: {warm_steps} steps against {cold_steps} cold",
            set.name
        );
    }
}

/// Peak |p|, |v|, |a| over i = 1…N−1 and |u| of each axis at the optimum
/// without bounds.
fn natural_peaks(pb: &HorizonProblem) -> [[f64; 4]; 3] {
    let loose = Limits {
        v_max: [1e9; 3],
        a_max: [1e9; 3],
        j_max: [1e12; 3],
        s_max: None,
    };
    let mut s = solver(loose, Methods::only(SolveMethod::EqualityKkt));
    let (r, u) = answer(&mut s, pb);
    assert_eq!(r.status, SolveStatus::Solved);
    let h = (pb.t_n - pb.t0) / N as f64;
    let mut peaks = [[0.0f64; 4]; 3];
    for ax in 0..3 {
        let ua: Vec<f64> = u.iter().map(|v| v[ax]).collect();
        let xs = propagate(
            [pb.x0[3 * ax], pb.x0[3 * ax + 1], pb.x0[3 * ax + 2]],
            &ua,
            h,
        );
        for x in &xs[1..N] {
            for c in 0..3 {
                peaks[ax][c] = peaks[ax][c].max(x[c].abs());
            }
        }
        peaks[ax][3] = ua.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    }
    peaks
}

/// Limits at `f[c]` times each natural peak (f ≥ 1: inactive), floored so
/// that a still axis keeps positive limits; `f[0] = None`: no position limit.
fn limits_from(peaks: &[[f64; 4]; 3], f: [Option<f64>; 4]) -> Limits {
    let lim = |c: usize, floor: f64| -> [f64; 3] {
        std::array::from_fn(|ax| (peaks[ax][c] * f[c].unwrap_or(10.0)).max(floor))
    };
    Limits {
        v_max: lim(1, 1e-6),
        a_max: lim(2, 1e-6),
        j_max: lim(3, 1e-6),
        s_max: f[0].map(|_| lim(0, 1e-6)),
    }
}

/// What [`compare_all`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    /// Feasible; whether the active set alone answered.
    Feasible {
        active_set: bool,
    },
    Infeasible,
    /// Clarabel at reference accuracy says infeasible, another answer
    /// satisfies every bound (and the certificate if a dense method gave it),
    /// and Clarabel solves the problem with every limit relaxed by 1e-6:
    /// feasible within tolerance.
    Borderline,
    /// Clarabel failed: nothing to compare with.
    Unknown,
}

/// One comparison of all methods on `pb` under `limits`.
fn compare_all(pb: &HorizonProblem, limits: Limits) -> Result<Verdict, String> {
    let want = answer(&mut reference(limits), pb);
    let default = answer(&mut solver(limits, Methods::default()), pb);
    let alone = answer(
        &mut solver(limits, Methods::only(SolveMethod::ActiveSet)),
        pb,
    );
    match want.0.status {
        SolveStatus::Solved => {
            check_against(pb, &limits, &default, &want, 1e-5, true)
                .map_err(|e| format!("default: {e}"))?;
            if alone.0.status == SolveStatus::Solved {
                check_against(pb, &limits, &alone, &want, 1e-5, true)
                    .map_err(|e| format!("active set: {e}"))?;
            }
            Ok(Verdict::Feasible {
                active_set: alone.0.status == SolveStatus::Solved,
            })
        }
        SolveStatus::Infeasible => {
            let solved: Vec<&Answer> = [&default, &alone]
                .into_iter()
                .filter(|a| a.0.status == SolveStatus::Solved)
                .collect();
            if solved.is_empty() {
                return if default.0.status == SolveStatus::Infeasible {
                    Ok(Verdict::Infeasible)
                } else {
                    Err(format!(
                        "infeasible, but the default reports {:?}",
                        default.0.status
                    ))
                };
            }
            let relax = |v: [f64; 3]| v.map(|x| x * (1.0 + 1e-6));
            let relaxed = Limits {
                v_max: relax(limits.v_max),
                a_max: relax(limits.a_max),
                j_max: relax(limits.j_max),
                s_max: limits.s_max.map(relax),
            };
            if answer(&mut reference(relaxed), pb).0.status != SolveStatus::Solved {
                return Err("infeasible even with relaxed limits, but solved".into());
            }
            for a in solved {
                // Clarabel at default tolerance may call it almost solved.
                if a.0.axis_methods.contains(&Some(SolveMethod::Clarabel)) {
                    feasible(pb, &limits, &a.1)
                } else {
                    certify(pb, &limits, &a.1, 1e-6).map(|_| ())
                }
                .map_err(|e| format!("borderline: {e}"))?;
            }
            Ok(Verdict::Borderline)
        }
        SolveStatus::NumericalFailure => Ok(Verdict::Unknown),
    }
}

fn problem(t: f64, d: [f64; 3], v0: [f64; 3], a0: [f64; 3]) -> HorizonProblem {
    let mut x0 = [0.0; 9];
    let mut target = [0.0; 3];
    for ax in 0..3 {
        x0[3 * ax] = 0.1 * (ax as f64 - 1.0);
        x0[3 * ax + 1] = v0[ax];
        x0[3 * ax + 2] = a0[ax];
        target[ax] = x0[3 * ax] + d[ax];
    }
    HorizonProblem {
        x0,
        t0: 3.0,
        t_n: 3.0 + t,
        target,
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 400,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0xa5e7),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Random horizons from 0.05 s to 10 s with random moving starts; each
    /// limit at 0.65–1.6 times its natural peak, so that any combination of
    /// bounds is active, some problems are infeasible and some free.
    #[test]
    fn random_problems_agree_with_clarabel_and_the_certificate(
        log_t in (0.05f64).ln()..(10.0f64).ln(),
        d in proptest::array::uniform3(-0.3f64..0.3),
        v0 in proptest::array::uniform3(-1.0f64..1.0),
        a0 in proptest::array::uniform3(-1.0f64..1.0),
        f in proptest::array::uniform4(0.65f64..1.6),
        pos in any::<bool>(),
    ) {
        let t = log_t.exp();
        // Initial motion on the scale of what the horizon can reach.
        let pb = problem(
            t,
            d,
            std::array::from_fn(|ax| v0[ax] * d[ax].abs().max(0.01) / t),
            std::array::from_fn(|ax| a0[ax] * d[ax].abs().max(0.01) / (t * t)),
        );
        let peaks = natural_peaks(&pb);
        let limits = limits_from(&peaks, [pos.then_some(f[0]), Some(f[1]), Some(f[2]), Some(f[3])]);
        if let Err(e) = compare_all(&pb, limits) {
            prop_assert!(false, "T = {t}, limits {limits:?}: {e}");
        }
    }

    /// Hostile but valid input: any status, never a panic; a solved horizon
    /// has finite numbers.
    #[test]
    fn extreme_problems_never_panic(
        log_t in -12.0f64..12.0,
        scale in -6.0f64..6.0,
        x in proptest::array::uniform9(-1.0f64..1.0),
        lim in proptest::array::uniform3(-9.0f64..9.0),
    ) {
        let s = 10f64.powf(scale);
        let mut x0 = [0.0; 9];
        for k in 0..9 {
            x0[k] = x[k] * s;
        }
        let pb = HorizonProblem {
            x0,
            t0: 1.0,
            t_n: 1.0 + log_t.exp(),
            target: [x[0] * s * 2.0, x[3], -x[6] * s],
        };
        let limits = Limits {
            v_max: [10f64.powf(lim[0]); 3],
            a_max: [10f64.powf(lim[1]); 3],
            j_max: [10f64.powf(lim[2]); 3],
            s_max: Some([10f64.powf(scale + 1.0); 3]),
        };
        for methods in [Methods::default(), Methods::only(SolveMethod::ActiveSet)] {
            let mut sv = solver(limits, methods);
            let r = sv.solve(&pb).unwrap();
            if r.status == SolveStatus::Solved {
                prop_assert!(r.cost.is_finite());
                prop_assert!(sv.inputs().iter().flatten().all(|v| v.is_finite()));
                prop_assert!(r.max_violation <= 1e-6);
            }
        }
    }
}

#[test]
fn the_active_set_alone_answers_nearly_every_feasible_random_problem() {
    // The same family as the property test, on a fixed grid: the fallback to
    // Clarabel must stay the exception.
    let mut answered = 0;
    let mut feasible = 0;
    let mut seed = 0x5eed_u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..300 {
        let t = (0.05f64.ln() + rnd() * (200.0f64).ln()).exp();
        let d = [0.6 * rnd() - 0.3, 0.6 * rnd() - 0.3, 0.6 * rnd() - 0.3];
        let pb = problem(t, d, [0.0; 3], [0.0; 3]);
        let peaks = natural_peaks(&pb);
        let f = |r: f64| Some(0.65 + r);
        let limits = limits_from(&peaks, [None, f(rnd()), f(rnd()), f(rnd())]);
        match compare_all(&pb, limits) {
            Ok(Verdict::Feasible { active_set }) => {
                feasible += 1;
                answered += usize::from(active_set);
            }
            Ok(_) => {}
            Err(e) => panic!("T = {t}: {e}\n{pb:?}\n{limits:?}"),
        }
    }
    assert!(feasible >= 100, "{feasible} feasible problems");
    assert!(
        answered * 100 >= 98 * feasible,
        "the active set answered {answered} of {feasible}"
    );
}

#[test]
fn bounds_exactly_touched_and_several_at_once() {
    // The paper's 10 s motion and a 0.05 s end-of-motion horizon; each limit
    // at its natural peak (touched, multiplier zero) or a hair below or above.
    let pbs = [
        problem(10.0, [0.2, -0.2, 0.05], [0.0; 3], [0.0; 3]),
        problem(
            0.05,
            [1e-4, -2e-4, 5e-5],
            [1e-3, 0.0, -2e-3],
            [0.0, 0.01, 0.0],
        ),
        problem(2.0, [0.1, 0.0, -0.3], [0.05, 0.02, 0.0], [0.1, 0.0, 0.0]),
    ];
    let factors = [1.0, 1.0 - 1e-12, 1.0 - 1e-9, 1.0 - 1e-6, 1.0 + 1e-9, 0.9];
    let mut solved = 0;
    for pb in &pbs {
        let peaks = natural_peaks(pb);
        for &fv in &factors {
            for &fa in &factors {
                for (fj, fs) in [(10.0, None), (fv, None), (10.0, Some(fa)), (fa, Some(fv))] {
                    let limits = limits_from(&peaks, [fs, Some(fv), Some(fa), Some(fj)]);
                    match compare_all(pb, limits) {
                        Ok(Verdict::Feasible { active_set: true }) => solved += 1,
                        Ok(_) => {}
                        Err(e) => panic!(
                            "T = {}, factors v {fv} a {fa} j {fj} s {fs:?}: {e}",
                            pb.t_n - pb.t0
                        ),
                    }
                }
            }
        }
    }
    assert!(
        solved >= 300,
        "the active set answered {solved} touched cases"
    );
}

#[test]
fn infeasible_problems_are_reported_infeasible_by_clarabel() {
    // 0.2 m at 0.2 m/s in 0.5 s; a position limit in the way; a jerk limit
    // too small to stop.
    let mut moving = [0.0; 9];
    moving[1] = 0.2;
    let cases = [
        (
            HorizonProblem {
                x0: [0.0; 9],
                t0: 0.0,
                t_n: 0.5,
                target: [0.2, 0.0, 0.0],
            },
            Limits::default(),
        ),
        (
            HorizonProblem {
                x0: moving,
                t0: 0.0,
                t_n: 2.0,
                target: [0.0; 3],
            },
            Limits {
                s_max: Some([0.001, 1.0, 1.0]),
                ..Limits::default()
            },
        ),
        (
            HorizonProblem {
                x0: moving,
                t0: 0.0,
                t_n: 0.3,
                target: [0.03, 0.0, 0.0],
            },
            Limits {
                j_max: [1.0; 3],
                ..Limits::default()
            },
        ),
    ];
    for (pb, limits) in cases {
        let r = solver(limits, Methods::default()).solve(&pb).unwrap();
        assert_eq!(r.status, SolveStatus::Infeasible, "{pb:?}");
        assert!(r.iterations > 0, "Clarabel decided");
        assert!(r.cost.is_nan());
        // The active set alone cannot prove it: no answer, not a wrong one.
        let r = solver(limits, Methods::only(SolveMethod::ActiveSet))
            .solve(&pb)
            .unwrap();
        assert_eq!(r.status, SolveStatus::NumericalFailure);
        assert_eq!(r.iterations, 0);
        assert!(r.axis_methods.iter().any(Option::is_none));
    }
}

#[test]
fn the_report_names_the_method_of_each_axis() {
    let set = cases::case_set("velocity_limited").unwrap();
    let pb = set
        .problems
        .iter()
        .find(|pb| pb.t_n - pb.t0 > 5.0 && pb.t_n - pb.t0 < 8.0)
        .unwrap();
    let mut s = solver(set.limits, Methods::default());
    let r = s.solve(pb).unwrap();
    // X and Y travel 0.2 m (v-limited), Z 0.05 m (free).
    assert_eq!(
        r.axis_methods,
        [
            Some(SolveMethod::ActiveSet),
            Some(SolveMethod::ActiveSet),
            Some(SolveMethod::EqualityKkt)
        ]
    );
    assert_eq!(r.method, SolveMethod::ActiveSet);
    assert!(r.active_set_steps > 0);
    assert_eq!(r.iterations, 0);
    for (m, name) in [
        (SolveMethod::EqualityKkt, "\"equality_kkt\""),
        (SolveMethod::ActiveSet, "\"active_set\""),
        (SolveMethod::Clarabel, "\"clarabel\""),
    ] {
        assert_eq!(serde_json::to_string(&m).unwrap(), name);
    }
    // Each method alone: the fast path cannot answer the limited axes.
    let r = solver(set.limits, Methods::only(SolveMethod::EqualityKkt))
        .solve(pb)
        .unwrap();
    assert_eq!(r.status, SolveStatus::NumericalFailure);
    assert_eq!(r.axis_methods, [None, None, Some(SolveMethod::EqualityKkt)]);
    let r = solver(set.limits, Methods::only(SolveMethod::Clarabel))
        .solve(pb)
        .unwrap();
    assert_eq!(r.axis_methods, [Some(SolveMethod::Clarabel); 3]);
}
