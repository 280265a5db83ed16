//! Latency distribution of one horizon solve: p50 / p99 / max over many
//! solves, for the cases of `common.rs`.
//! Run: `cargo bench -p dtp-planner --bench horizon_latency`.

#![allow(clippy::unwrap_used)] // benches: a panic is the failure report

use std::time::Instant;

use dtp_planner::{HorizonProblem, HorizonSolver, Limits, SolveMethod, Weights};

mod common;

fn percentiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    let at = |q: f64| v[((v.len() as f64 - 1.0) * q).round() as usize];
    (at(0.5), at(0.99), v[v.len() - 1])
}

fn measure(name: &str, pb: &HorizonProblem, fast: bool, cold: bool, reps: usize) {
    let mut s = HorizonSolver::new(11, Weights::default(), Limits::default()).unwrap();
    s.set_fast_path(fast);
    let mut times = Vec::with_capacity(reps);
    let mut method = SolveMethod::Clarabel;
    for _ in 0..reps {
        let t = Instant::now();
        if cold {
            let mut c = HorizonSolver::new(11, Weights::default(), Limits::default()).unwrap();
            c.set_fast_path(fast);
            method = std::hint::black_box(c.solve(pb).unwrap()).method;
        } else {
            method = std::hint::black_box(s.solve(pb).unwrap()).method;
        }
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let (p50, p99, max) = percentiles(times);
    println!(
        "{name:<34} {:<5} {method:<12?} p50 {p50:8.1} µs  p99 {p99:8.1} µs  max {max:8.1} µs",
        if cold { "cold" } else { "warm" }
    );
}

fn main() {
    let reps = 3000;
    for (name, pb) in &common::problems() {
        for cold in [true, false] {
            measure(name, pb, true, cold, reps);
        }
        measure(&format!("{name} (Clarabel only)"), pb, false, false, reps);
    }
}
