//! Cost of the codec per message on the 1 kHz path (joint state, EE state,
//! torque, reference) and for a horizon (N = 11), encode and decode.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dtp_interfaces::*;

fn bench(c: &mut Criterion) {
    let js = JointState {
        t: 12.345,
        seq: 12345,
        q: vec![0.1, -1.4, 2.0, -2.17, -1.57, 0.02].into(),
        qd: vec![0.01, -0.02, 0.03, 0.004, -0.005, 0.006].into(),
        tau: vec![0.5, -24.1, -17.0, -1.8, 0.01, 0.0].into(),
        interaction_force: [1.0, -2.0, 3.0],
        interaction_torque: [0.0; 3],
    };
    let ee = EeState {
        t: 12.345,
        position: [-0.49, -0.13, 0.26],
        velocity: [0.01, 0.02, 0.03],
        acceleration: [0.1, 0.2, 0.3],
        quaternion_xyzw: [0.6, 0.8, 0.0, 0.0],
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        estimated_force: None,
    };
    let tc = TorqueCommand {
        t: 12.345,
        seq: 12345,
        tau: js.tau.clone(),
    };
    let r = Reference {
        t: 12.346875,
        horizon_id: 42,
        position: [-0.4, -0.2, 0.3],
        velocity: [0.01, -0.01, 0.002],
        acceleration: [0.0, 0.0, 0.0],
        quaternion_xyzw: [0.6, 0.8, 0.0, 0.0],
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        locked: false,
        t_cum: 0.0,
    };
    let h = Horizon {
        id: 42,
        goal_id: 1,
        kind: HorizonKind::Plan,
        t: (0..12).map(|i| 6.0 + 0.4 * i as f64).collect(),
        x: (0..12).map(|i| [0.1 * i as f64; STATE_DIM]).collect(),
        rotation: None,
    };
    fn pair<M: Message>(c: &mut Criterion, name: &str, m: &M) {
        let bytes = encode(m).expect("encode");
        c.bench_function(&format!("encode {name} ({} B)", bytes.len()), |b| {
            b.iter(|| encode(black_box(m)).expect("encode"))
        });
        c.bench_function(&format!("decode {name}"), |b| {
            b.iter(|| decode::<M>(black_box(&bytes)).expect("decode"))
        });
    }
    pair(c, "JointState", &js);
    pair(c, "EeState", &ee);
    pair(c, "TorqueCommand", &tc);
    pair(c, "Reference", &r);
    pair(c, "Horizon", &h);
}

criterion_group!(benches, bench);
criterion_main!(benches);
