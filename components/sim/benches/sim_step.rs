//! Simulator step on the shipped arm (held at home by gravity compensation,
//! so the state stays representative), with and without an active hold.
use criterion::{criterion_group, criterion_main, Criterion};
use dtp_interfaces::{Disturbance, DisturbanceKind};
use dtp_robot::{arm6, RobotModel};
use dtp_sim::{Integrator, Sim, SimConfig};
use std::hint::black_box;
use std::time::Instant;

/// Per-call latency distribution (criterion reports means of batches; this
/// gives the median and the tail of single calls, timer overhead included).
fn latency_report(name: &str, mut f: impl FnMut()) {
    let n = 200_000;
    let mut ns = Vec::with_capacity(n);
    for _ in 0..n {
        let t0 = Instant::now();
        f();
        ns.push(t0.elapsed().as_nanos() as u64);
    }
    ns.sort_unstable();
    eprintln!(
        "{name}: per-call median {:.2} µs, p99 {:.2} µs, max {:.2} µs ({n} calls)",
        ns[n / 2] as f64 / 1e3,
        ns[n * 99 / 100] as f64 / 1e3,
        ns[n - 1] as f64 / 1e3
    );
}

const ARM_URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/dtp_arm6.urdf");

fn bench(c: &mut Criterion) {
    let model = RobotModel::from_urdf_file(ARM_URDF, arm6::BASE_LINK, arm6::TIP_LINK).expect("arm");
    let mut d = model.new_data();
    let g: Vec<f64> = model
        .gravity_torques(&mut d, &arm6::HOME_Q)
        .expect("g")
        .iter()
        .copied()
        .collect();
    let q = arm6::HOME_Q;
    let qd = [0.1, -0.2, 0.3, 0.1, 0.2, -0.1];
    c.bench_function("robot_mass_matrix", |b| {
        b.iter(|| {
            model
                .mass_matrix(&mut d, black_box(&q))
                .map(|m| m[(0, 0)])
                .ok()
        })
    });
    c.bench_function("robot_nonlinear_effects", |b| {
        b.iter(|| {
            model
                .nonlinear_effects(&mut d, black_box(&q), black_box(&qd))
                .map(|m| m[0])
                .ok()
        })
    });
    c.bench_function("robot_tip_pose", |b| {
        b.iter(|| model.tip_pose(&mut d, black_box(&q)).ok())
    });
    c.bench_function("robot_tip_jacobian", |b| {
        b.iter(|| {
            model
                .tip_jacobian(&mut d, black_box(&q))
                .map(|m| m[(0, 0)])
                .ok()
        })
    });

    let mut sim = Sim::new(&SimConfig::with_q0(&arm6::HOME_Q), model.clone()).expect("sim");
    c.bench_function("sim_step_free", |b| {
        b.iter(|| sim.step(black_box(&g)).map(|s| s.q[0]).ok())
    });
    latency_report("sim_step_free (rk4)", || {
        black_box(sim.step(black_box(&g)).map(|s| s.q[0]).ok());
    });

    let cfg = SimConfig {
        integrator: Integrator::SemiImplicitEuler,
        ..SimConfig::with_q0(&arm6::HOME_Q)
    };
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    c.bench_function("sim_step_free_semi_implicit", |b| {
        b.iter(|| sim.step(black_box(&g)).map(|s| s.q[0]).ok())
    });
    latency_report("sim_step_free (semi-implicit Euler)", || {
        black_box(sim.step(black_box(&g)).map(|s| s.q[0]).ok());
    });

    // Every mismatch on: payload and scales are baked into the plant model;
    // Coulomb friction adds a tanh per joint and stage.
    let cfg = SimConfig {
        payload: dtp_robot::Inertial {
            mass: 0.8,
            com: [0.01, -0.02, 0.05],
            inertia: [0.002, 0.0001, 0.0, 0.003, -0.0002, 0.0015],
        },
        link_mass_scale: vec![1.0, 1.1, 0.9, 1.2, 1.0, 0.8],
        link_inertia_scale: vec![1.0, 1.2, 0.9, 1.0, 1.1, 1.0],
        coulomb_friction: vec![1.0, 1.5, 0.8, 0.1, 0.1, 0.03],
        ..SimConfig::with_q0(&arm6::HOME_Q)
    };
    let mut sim = Sim::new(&cfg, model.clone()).expect("sim");
    let plant = sim.model().clone();
    let mut dp = plant.new_data();
    let gp: Vec<f64> = plant
        .gravity_torques(&mut dp, &arm6::HOME_Q)
        .expect("g")
        .iter()
        .copied()
        .collect();
    c.bench_function("sim_step_mismatch", |b| {
        b.iter(|| sim.step(black_box(&gp)).map(|s| s.q[0]).ok())
    });
    latency_report("sim_step_mismatch (rk4)", || {
        black_box(sim.step(black_box(&gp)).map(|s| s.q[0]).ok());
    });

    let mut sim = Sim::new(&SimConfig::with_q0(&arm6::HOME_Q), model).expect("sim");
    sim.set_disturbances(&[Disturbance {
        t_start: 0.0,
        t_end: 1e9,
        kind: DisturbanceKind::hold(2e4, 300.0),
    }])
    .expect("script");
    c.bench_function("sim_step_hold", |b| {
        b.iter(|| sim.step(black_box(&g)).map(|s| s.q[0]).ok())
    });
    latency_report("sim_step_hold (rk4)", || {
        black_box(sim.step(black_box(&g)).map(|s| s.q[0]).ok());
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
