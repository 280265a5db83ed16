//! The standard benchmark problems of the horizon QP, one set per kind of
//! active bound, for the benches, the tests and comparisons with other
//! solvers (plain data: limits and [`HorizonProblem`]s, N = [`N`], default
//! [`Weights`]).
//!
//! Every set starts from the paper's motion (Sec. V: +0.2, −0.2, +0.05 m from
//! rest at the origin in 10 s, v_max 0.2 m/s, a_max 5 m/s², j_max 100 m/s³)
//! and follows the planner as it runs with locking inactive: one horizon
//! every [`PERIOD`] from `t̄_k + T_CT` to the fixed final time, each starting
//! from the previous horizon interpolated at its `t_0` (eq. 16), until the
//! horizon would be shorter than one period (the stop rule) or a horizon is
//! infeasible. The sequences are generated with Clarabel at reference accuracy
//! ([`HorizonSolver::set_reference_accuracy`]), so they do not depend on the
//! methods under test.
//! One limit per set is tightened so that it binds on most of its horizons
//! (horizons from 10 s down to 0.4 s; a test checks the activity):
//!
//! | set | limits | horizons | bound active in |
//! |---|---|---|---|
//! | `free` | the paper's | 49 | none |
//! | `velocity_limited` | v_max 0.024 m/s | 49 | 31 (v on X and Y) |
//! | `acceleration_limited` | a_max 0.012 m/s² | 49 | 49 (a on X and Y) |
//! | `jerk_limited` | j_max 0.03 m/s³ | 46 | 46 (u on X and Y) |
//! | `position_limited` | s_max 0.25 m | 49 | 48 (p on every axis) |
//!
//! `jerk_limited` stops at a 1 s horizon: the next re-plan is infeasible under
//! so tight a jerk limit (every method agrees; the planner would keep its last
//! horizon).
//!
//! `position_limited` is a disturbance: each horizon of `free`, moved so that
//! the arm starts 5 mm inside the workspace limit behind it (the box
//! |p| ≤ s_max) and pushed toward that limit at [`PUSH`], so that its plan must
//! brake within the limit before heading for the target.

use dtp_interfaces::interpolate;
use serde::Serialize;

use crate::qp::{
    HorizonProblem, HorizonSolver, Limits, Methods, SolveMethod, SolveStatus, Weights,
};

/// Intervals per horizon (the paper's N).
pub const N: usize = 11;
/// MPC period, s.
pub const PERIOD: f64 = 0.2;
/// Computation time added to each horizon's start (the simulated planner's
/// fixed delay), s.
pub const T_CT: f64 = 0.015;
/// Motion duration, s.
pub const DURATION: f64 = 10.0;
/// Target offsets, m.
pub const MOTION: [f64; 3] = [0.2, -0.2, 0.05];
/// Speed of the push in `position_limited`, m/s.
pub const PUSH: f64 = 0.05;

/// One named set of horizon problems with the limits they are solved under.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseSet {
    pub name: &'static str,
    pub limits: Limits,
    pub problems: Vec<HorizonProblem>,
}

/// Names of the sets, in the order of [`all`].
pub const NAMES: [&str; 5] = [
    "free",
    "velocity_limited",
    "acceleration_limited",
    "jerk_limited",
    "position_limited",
];

/// Every set, in the order of [`NAMES`].
pub fn all() -> Vec<CaseSet> {
    NAMES.iter().filter_map(|n| case_set(n)).collect()
}

/// The set called `name`, if there is one.
pub fn case_set(name: &str) -> Option<CaseSet> {
    let paper = Limits::default();
    let set = |name, limits| CaseSet {
        name,
        limits,
        problems: replan_sequence(&limits),
    };
    Some(match name {
        "free" => set("free", paper),
        "velocity_limited" => set(
            "velocity_limited",
            Limits {
                v_max: [0.024; 3],
                ..paper
            },
        ),
        "acceleration_limited" => set(
            "acceleration_limited",
            Limits {
                a_max: [0.012; 3],
                ..paper
            },
        ),
        "jerk_limited" => set(
            "jerk_limited",
            Limits {
                j_max: [0.03; 3],
                ..paper
            },
        ),
        "position_limited" => {
            let s = 0.25;
            let margin = 0.005;
            let problems = replan_sequence(&paper)
                .into_iter()
                .map(|mut pb| {
                    for ax in 0..3 {
                        // Direction of the motion; the limit behind it is at −dir·s.
                        let dir = MOTION[ax].signum();
                        let shift = -dir * (s - margin) - pb.x0[3 * ax];
                        pb.x0[3 * ax] += shift;
                        pb.target[ax] += shift;
                        pb.x0[3 * ax + 1] -= dir * PUSH;
                    }
                    pb
                })
                .collect();
            CaseSet {
                name: "position_limited",
                limits: Limits {
                    s_max: Some([s; 3]),
                    ..paper
                },
                problems,
            }
        }
        _ => return None,
    })
}

/// The horizons of one run of the paper's motion under `limits` with locking
/// inactive (see the module docs); stops early if a horizon cannot be solved.
fn replan_sequence(limits: &Limits) -> Vec<HorizonProblem> {
    let mut out = Vec::new();
    let Ok(mut solver) = HorizonSolver::new(N, Weights::default(), *limits) else {
        return out;
    };
    solver.set_methods(Methods::only(SolveMethod::Clarabel));
    solver.set_reference_accuracy(true);
    let mut pb = HorizonProblem {
        x0: [0.0; 9],
        t0: T_CT,
        t_n: DURATION,
        target: MOTION,
    };
    for k in 1.. {
        match solver.solve(&pb) {
            Ok(r) if r.status == SolveStatus::Solved => out.push(pb),
            _ => break,
        }
        let t0 = k as f64 * PERIOD + T_CT;
        if DURATION - t0 < PERIOD {
            break;
        }
        pb.x0 = interpolate(solver.times(), solver.states(), t0);
        pb.t0 = t0;
    }
    out
}
