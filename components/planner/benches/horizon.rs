//! One horizon solve (N = 11, three axes) with the paper's limits.
//! `cold`: build the QP structure and solve; `warm`: reuse the solver, update
//! data in place and solve. Both on a long (10 s) and a short (0.3 s) horizon.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dtp_planner::{HorizonProblem, HorizonSolver, Limits, Weights};

fn problems() -> [(&'static str, HorizonProblem); 2] {
    let long = HorizonProblem {
        x0: [0.0; 9],
        t0: 0.03,
        t_n: 10.0,
        target: [0.2, -0.2, 0.05],
    };
    let mut x0 = [0.0; 9];
    x0[0] = 0.195;
    x0[1] = 0.02;
    x0[3] = -0.196;
    x0[4] = -0.015;
    x0[6] = 0.049;
    let short = HorizonProblem {
        x0,
        t0: 9.7,
        t_n: 10.0,
        target: [0.2, -0.2, 0.05],
    };
    [("10s", long), ("0.3s", short)]
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("horizon_solve");
    for (name, pb) in problems() {
        g.bench_function(format!("cold_{name}"), |b| {
            b.iter(|| {
                let mut s = HorizonSolver::new(11, Weights::default(), Limits::default()).unwrap();
                black_box(s.solve(black_box(&pb)).unwrap())
            })
        });
        let mut s = HorizonSolver::new(11, Weights::default(), Limits::default()).unwrap();
        g.bench_function(format!("warm_{name}"), |b| {
            b.iter(|| black_box(s.solve(black_box(&pb)).unwrap()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
