//! Controller step (FK, J, M, Λ⁻¹, double diagonalisation, h(q, q̇)) and
//! measurement alone, on the shipped arm moving near home.
use criterion::{criterion_group, criterion_main, Criterion};
use dtp_controller::{Controller, ControllerConfig, MomentumObserver, ObserverConfig};
use dtp_interfaces::{JointState, Reference};
use dtp_robot::{arm6, RobotModel};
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

/// The next millisecond's joint state: the arm moves at `qd` and turns back
/// every second, so the forward kinematics (cached for the same q) and the
/// damping's warm-started decomposition see a moving arm, as in a run.
fn advance(js: &mut JointState) {
    js.t += 0.001;
    js.seq += 1;
    if js.seq.is_multiple_of(1000) {
        for v in js.qd.iter_mut() {
            *v = -*v;
        }
    }
    for (q, v) in js.q.iter_mut().zip(&js.qd) {
        *q += v * 0.001;
    }
}

const ARM_URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/dtp_arm6.urdf");

fn bench(c: &mut Criterion) {
    let model = RobotModel::from_urdf_file(ARM_URDF, arm6::BASE_LINK, arm6::TIP_LINK).expect("arm");
    let mut ctl = Controller::new(&ControllerConfig::default(), model.clone()).expect("ctl");
    let mut js = JointState {
        t: 0.0,
        seq: 0,
        q: arm6::HOME_Q.to_vec().into(),
        qd: vec![0.1, -0.2, 0.3, 0.1, 0.2, -0.1].into(),
        tau: vec![0.0; 6].into(),
        interaction_force: [0.0; 3],
        interaction_torque: [0.0; 3],
    };
    let ee = ctl.measure(&js).expect("measure");
    let reference = Reference {
        t: 0.0,
        horizon_id: 1,
        position: [ee.position[0] + 0.01, ee.position[1], ee.position[2] - 0.01],
        velocity: [0.05, 0.0, 0.0],
        acceleration: [0.0; 3],
        quaternion_xyzw: ee.quaternion_xyzw,
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        locked: false,
        t_cum: 0.0,
    };
    let mut tau = [0.0; 6];
    c.bench_function("controller_step", |b| {
        b.iter(|| {
            advance(&mut js);
            ctl.step(black_box(&js), black_box(&reference), &mut tau)
                .map(|e| e.position[0])
                .ok()
        })
    });
    latency_report("controller_step", || {
        advance(&mut js);
        black_box(
            ctl.step(black_box(&js), black_box(&reference), &mut tau)
                .ok(),
        );
    });
    c.bench_function("controller_measure", |b| {
        b.iter(|| {
            advance(&mut js);
            ctl.measure(black_box(&js)).map(|e| e.position[0]).ok()
        })
    });

    // The same step with the reference feed-forward (an accelerating reference).
    let cfg = ControllerConfig {
        feed_forward: true,
        ..ControllerConfig::default()
    };
    let mut ctl_ff = Controller::new(&cfg, model.clone()).expect("ctl");
    let moving = Reference {
        acceleration: [0.5, -0.2, 0.3],
        ..reference
    };
    c.bench_function("controller_step_feed_forward", |b| {
        b.iter(|| {
            advance(&mut js);
            ctl_ff
                .step(black_box(&js), black_box(&moving), &mut tau)
                .map(|e| e.position[0])
                .ok()
        })
    });
    latency_report("controller_step_feed_forward", || {
        advance(&mut js);
        black_box(
            ctl_ff
                .step(black_box(&js), black_box(&moving), &mut tau)
                .ok(),
        );
    });

    // Momentum observer update (one momentum_terms pass, J, the 3 × 3 solve).
    let mut obs = MomentumObserver::new(&ObserverConfig::default(), model).expect("observer");
    obs.update(&js, &tau, 0.001).expect("init");
    c.bench_function("observer_update", |b| {
        b.iter(|| obs.update(black_box(&js), black_box(&tau), 0.001).ok())
    });
    latency_report("observer_update", || {
        black_box(obs.update(black_box(&js), black_box(&tau), 0.001).ok());
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
