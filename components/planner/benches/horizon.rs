//! One horizon solve (N = 11, three axes) per case set of
//! [`dtp_planner::cases`], one criterion sample being a pass over the set.
//! `warm`: one solver re-planning the set in order; `cold`: a new solver per
//! horizon; `warm_clarabel_only`: every axis through Clarabel.
//! Percentiles: see `horizon_latency.rs`.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dtp_planner::cases::{self, N};
use dtp_planner::{HorizonSolver, Methods, SolveMethod, Weights};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("horizon_pass");
    for set in cases::all() {
        let new = || HorizonSolver::new(N, Weights::default(), set.limits).expect("valid limits");
        g.bench_function(format!("cold {}", set.name), |b| {
            b.iter(|| {
                for pb in &set.problems {
                    black_box(new().solve(black_box(pb)).ok());
                }
            })
        });
        for clarabel in [false, true] {
            let mut s = new();
            if clarabel {
                s.set_methods(Methods::only(SolveMethod::Clarabel));
            }
            let label = if clarabel {
                "warm_clarabel_only"
            } else {
                "warm"
            };
            g.bench_function(format!("{label} {}", set.name), |b| {
                b.iter(|| {
                    for pb in &set.problems {
                        black_box(s.solve(black_box(pb)).ok());
                    }
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
