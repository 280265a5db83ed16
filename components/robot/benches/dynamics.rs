//! Dynamics and kinematics of the shipped 6-DoF arm (`urdf/dtp_arm6.urdf`).
//! Run: `cargo bench -p dtp-robot --bench dynamics`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dtp_robot::arm6;

fn bench(c: &mut Criterion) {
    let m = arm6::load().expect("shipped arm");
    let mut d = m.new_data();
    let q = [0.3, -1.2, 1.7, -2.0, -1.4, 0.5];
    let qd = [0.4, -0.3, 0.5, 0.8, -0.6, 1.0];
    let qdd = [1.0, -2.0, 0.5, 3.0, -1.0, 2.0];
    let tau = [5.0, -20.0, -8.0, 1.0, 0.5, -0.2];
    c.bench_function("forward_dynamics (ABA)", |b| {
        b.iter(|| {
            let r = m.forward_dynamics(&mut d, black_box(&q), black_box(&qd), black_box(&tau));
            black_box(r.map(|x| x[0]).ok());
        })
    });
    c.bench_function("rnea", |b| {
        b.iter(|| {
            let r = m.rnea(&mut d, black_box(&q), black_box(&qd), black_box(&qdd));
            black_box(r.map(|x| x[0]).ok());
        })
    });
    c.bench_function("mass_matrix (CRBA)", |b| {
        b.iter(|| {
            let r = m.mass_matrix(&mut d, black_box(&q));
            black_box(r.map(|x| x[(0, 0)]).ok());
        })
    });
    c.bench_function("mass_matrix_and_nle", |b| {
        b.iter(|| {
            let r = m.mass_matrix_and_nle(&mut d, black_box(&q), black_box(&qd));
            black_box(r.map(|(x, h)| x[(0, 0)] + h[0]).ok());
        })
    });
    c.bench_function("tip_jacobian", |b| {
        b.iter(|| {
            let r = m.tip_jacobian(&mut d, black_box(&q));
            black_box(r.map(|x| x[(0, 0)]).ok());
        })
    });
    c.bench_function("tip_pose", |b| {
        b.iter(|| black_box(m.tip_pose(&mut d, black_box(&q)).ok()))
    });
    c.bench_function("tip_jdot_qdot", |b| {
        b.iter(|| black_box(m.tip_jdot_qdot(&mut d, black_box(&q), black_box(&qd)).ok()))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
