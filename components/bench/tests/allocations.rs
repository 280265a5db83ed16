//! Allocations on the 1 kHz path: decoding (and cloning) a joint state or a
//! torque command of up to 8 joints allocates nothing, an EE state neither.
//! Counted by `dtp-bench`'s counting allocator, installed in this test
//! binary (one test: no other thread allocates meanwhile).

use dtp_bench::alloc::{count, Counting};
use dtp_interfaces::{codec, EeState, JointState, JointVec, TorqueCommand};

#[global_allocator]
static ALLOC: Counting = Counting;

fn joints(n: usize, scale: f64) -> JointVec {
    (0..n).map(|i| scale * (i as f64 + 0.5)).collect()
}

fn joint_state(n: usize) -> JointState {
    JointState {
        t: 1.234,
        seq: 1234,
        q: joints(n, 0.1),
        qd: joints(n, -0.01),
        tau: joints(n, 3.0),
        interaction_force: [1.0, -2.0, 3.0],
        interaction_torque: [0.0; 3],
    }
}

#[test]
fn the_1khz_messages_decode_without_allocating_up_to_8_joints() {
    for n in [6, 8] {
        let js = joint_state(n);
        let bytes = codec::encode(&js).expect("encode");
        let (back, allocs) = count(|| codec::decode::<JointState>(&bytes).expect("decode"));
        assert_eq!(back, js);
        assert_eq!(allocs, 0, "JointState of {n} joints");
        let (copy, allocs) = count(|| back.clone());
        assert_eq!((copy == js, allocs), (true, 0), "clone of {n} joints");

        let cmd = TorqueCommand {
            t: 1.234,
            seq: 1234,
            tau: joints(n, 7.0),
        };
        let bytes = codec::encode(&cmd).expect("encode");
        let (back, allocs) = count(|| codec::decode::<TorqueCommand>(&bytes).expect("decode"));
        assert_eq!(back, cmd);
        assert_eq!(allocs, 0, "TorqueCommand of {n} joints");
    }
    let ee = EeState {
        t: 1.234,
        position: [0.1, 0.2, 0.3],
        velocity: [0.0; 3],
        acceleration: [0.0; 3],
        quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
        angular_velocity: [0.0; 3],
        angular_acceleration: [0.0; 3],
        estimated_force: Some([1.0, 2.0, 3.0]),
    };
    let bytes = codec::encode(&ee).expect("encode");
    let (back, allocs) = count(|| codec::decode::<EeState>(&bytes).expect("decode"));
    assert_eq!((back, allocs), (ee, 0));
    // The counter counts: 9 joints no longer fit inline.
    let js = joint_state(9);
    let bytes = codec::encode(&js).expect("encode");
    let (back, allocs) = count(|| codec::decode::<JointState>(&bytes).expect("decode"));
    assert_eq!(back, js);
    assert!(allocs >= 3, "9 joints: {allocs} allocations");
}
