//! One horizon solve (N = 11, three axes) with the paper's limits.
//! `cold`: build the QP structure and solve; `warm`: reuse the solver, update
//! data in place and solve. On a long (10 s) and a short (0.3 s) horizon with
//! no bound active (equality-KKT fast path, and forced through Clarabel), and
//! on a velocity-limited one (1.3 s for 0.2 m: Clarabel).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dtp_planner::{HorizonProblem, HorizonSolver, Limits, Weights};

fn problems() -> [(&'static str, HorizonProblem); 3] {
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
    let limited = HorizonProblem {
        x0: [0.0; 9],
        t0: 0.0,
        t_n: 1.3,
        target: [0.2, -0.2, 0.05],
    };
    [("10s", long), ("0.3s", short), ("1.3s_vlimited", limited)]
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
        let mut s = HorizonSolver::new(11, Weights::default(), Limits::default()).unwrap();
        s.set_fast_path(false);
        g.bench_function(format!("warm_clarabel_only_{name}"), |b| {
            b.iter(|| black_box(s.solve(black_box(&pb)).unwrap()))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
