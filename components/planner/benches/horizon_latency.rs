//! Latency distribution of one horizon solve: p50 / p99 / max over many
//! solves, for the cases of `horizon.rs`, and over the horizons of a whole
//! `interrupted` run (re-solved from a recording of their problems).
//! Run: `cargo bench -p dtp-planner --bench horizon_latency`.

use std::time::Instant;

use dtp_planner::{HorizonProblem, HorizonSolver, Limits, SolveMethod, Weights};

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
    let mut x0 = [0.0; 9];
    x0[0] = 0.195;
    x0[1] = 0.02;
    x0[3] = -0.196;
    x0[4] = -0.015;
    x0[6] = 0.049;
    let cases = [
        (
            "10 s, from rest",
            HorizonProblem {
                x0: [0.0; 9],
                t0: 0.03,
                t_n: 10.0,
                target: [0.2, -0.2, 0.05],
            },
        ),
        (
            "0.3 s, end of a motion",
            HorizonProblem {
                x0,
                t0: 9.7,
                t_n: 10.0,
                target: [0.2, -0.2, 0.05],
            },
        ),
        (
            "1.3 s, velocity-limited",
            HorizonProblem {
                x0: [0.0; 9],
                t0: 0.0,
                t_n: 1.3,
                target: [0.2, -0.2, 0.05],
            },
        ),
    ];
    let reps = 3000;
    for (name, pb) in &cases {
        for cold in [true, false] {
            measure(name, pb, true, cold, reps);
        }
        measure(&format!("{name} (Clarabel only)"), pb, false, false, reps);
    }
}
