//! Latency distribution of one horizon solve (N = 11, three axes): p50 / p99 /
//! max per case set of [`dtp_planner::cases`], and which method answered the
//! axes.
//! - `warm`: one solver re-planning the set's horizons in order (as the MPC
//!   does), cycling through the set;
//! - `cold`: a new solver for every horizon (construction included, no warm
//!   start);
//! - `clarabel`: warm, every axis through Clarabel (the previous scheme).
//!
//! Run: `cargo bench -p dtp-planner --bench horizon_latency` (pass a set name
//! to run only that set).

use std::time::Instant;

use dtp_planner::cases::{self, CaseSet, N};
use dtp_planner::{HorizonSolver, Methods, SolveMethod, SolveStatus, Weights};

fn percentiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    let at = |q: f64| v[((v.len() as f64 - 1.0) * q).round() as usize];
    (at(0.5), at(0.99), v[v.len() - 1])
}

#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Warm,
    Cold,
    Clarabel,
}

fn solver(set: &CaseSet, mode: Mode) -> HorizonSolver {
    let mut s =
        HorizonSolver::new(N, Weights::default(), set.limits).expect("catalogue limits are valid");
    if mode == Mode::Clarabel {
        s.set_methods(Methods::only(SolveMethod::Clarabel));
    }
    s
}

fn measure(set: &CaseSet, mode: Mode, solves: usize) {
    let mut s = solver(set, mode);
    let mut times = Vec::with_capacity(solves);
    // Axes answered per method (equality KKT, active set, Clarabel), failures.
    let mut share = [0usize; 3];
    let mut unsolved = 0;
    let mut steps = 0u64;
    for k in 0..solves {
        let pb = &set.problems[k % set.problems.len()];
        let t = Instant::now();
        let r = if mode == Mode::Cold {
            let mut c = solver(set, mode);
            std::hint::black_box(c.solve(std::hint::black_box(pb)))
        } else {
            std::hint::black_box(s.solve(std::hint::black_box(pb)))
        };
        times.push(t.elapsed().as_secs_f64() * 1e6);
        match r {
            Ok(r) if r.status == SolveStatus::Solved => {
                steps += u64::from(r.active_set_steps);
                for m in r.axis_methods.iter().flatten() {
                    share[*m as usize] += 1;
                }
            }
            _ => unsolved += 1,
        }
    }
    let (p50, p99, max) = percentiles(times);
    let axes = (3 * solves) as f64;
    let pct = |n: usize| 100.0 * n as f64 / axes;
    println!(
        "{:<21} {:<8} p50 {p50:6.1} µs  p99 {p99:6.1} µs  max {max:7.1} µs  axes: kkt {:5.1} %  active set {:5.1} %  clarabel {:5.1} %  ({:.1} active-set steps/solve){}",
        set.name,
        match mode {
            Mode::Warm => "warm",
            Mode::Cold => "cold",
            Mode::Clarabel => "clarabel",
        },
        pct(share[0]),
        pct(share[1]),
        pct(share[2]),
        steps as f64 / solves as f64,
        if unsolved > 0 {
            format!("  ({unsolved} not solved)")
        } else {
            String::new()
        }
    );
}

fn main() {
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let solves = 5000;
    for set in cases::all() {
        if !only.is_empty() && !only.iter().any(|o| o == set.name) {
            continue;
        }
        println!(
            "{} ({} horizons, {} solves each)",
            set.name,
            set.problems.len(),
            solves
        );
        measure(&set, Mode::Warm, solves);
        measure(&set, Mode::Cold, solves);
        measure(&set, Mode::Clarabel, solves / 5);
    }
}
