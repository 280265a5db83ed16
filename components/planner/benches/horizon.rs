//! One horizon solve (N = 11, three axes) with the paper's limits.
//! `cold`: build the QP structure and solve; `warm`: reuse the solver, update
//! data in place and solve; `warm_clarabel_only`: with the fast path off.
//! Percentiles: see `horizon_latency.rs`.

#![allow(clippy::unwrap_used)] // benches: a panic is the failure report

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dtp_planner::{HorizonSolver, Limits, Weights};

mod common;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("horizon_solve");
    for (name, pb) in common::problems() {
        g.bench_function(format!("cold {name}"), |b| {
            b.iter(|| {
                let mut s = HorizonSolver::new(11, Weights::default(), Limits::default()).unwrap();
                black_box(s.solve(black_box(&pb)).unwrap())
            })
        });
        for fast in [true, false] {
            let mut s = HorizonSolver::new(11, Weights::default(), Limits::default()).unwrap();
            s.set_fast_path(fast);
            let label = if fast { "warm" } else { "warm_clarabel_only" };
            g.bench_function(format!("{label} {name}"), |b| {
                b.iter(|| black_box(s.solve(black_box(&pb)).unwrap()))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
