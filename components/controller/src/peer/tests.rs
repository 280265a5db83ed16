//! The controller machine driven with message sequences, no zenoh: which
//! torque answers which joint state, with which reference, and in which
//! order the outputs go out.

use super::*;
use dtp_interfaces::{Action, Event, Machine, Msg, TimeMode, Timing};
use dtp_robot::arm6;

fn machine(mode: TimeMode) -> ControllerMachine {
    let model = arm6::load().expect("arm");
    let core = Controller::new(&crate::ControllerConfig::default(), model).expect("core");
    ControllerMachine::new(core, &Timing::default(), mode)
}

/// A bare core with the same model, for the expected torques.
fn truth() -> Controller {
    Controller::new(
        &crate::ControllerConfig::default(),
        arm6::load().expect("arm"),
    )
    .expect("core")
}

fn js(seq: u64) -> JointState {
    let mut q = arm6::HOME_Q.to_vec();
    q[0] += 1e-3 * seq as f64; // a different state per step
    JointState {
        t: seq as f64 * 1e-3,
        seq,
        q,
        qd: vec![0.01; 6],
        tau: vec![0.0; 6],
        interaction_force: [0.0; 3],
        interaction_torque: [0.0; 3],
    }
}

fn reference(t_us: u64, dx: f64) -> Reference {
    let ee = truth().measure(&js(0)).expect("measure");
    let mut r = Reference::holding(&ee);
    r.t = t_us as f64 * 1e-6;
    r.horizon_id = 1;
    r.position[0] += dx;
    r
}

fn feed(m: &mut ControllerMachine, msg: Msg) -> Vec<Action> {
    let mut out = Vec::new();
    m.handle(0.0, Event::Message(msg), &mut out);
    out
}

fn published(out: &[Action]) -> Vec<Msg> {
    out.iter().filter_map(|a| a.published().cloned()).collect()
}

/// The torque the core computes for joint state `seq` and `r` (the core is
/// stepped through the same joint states first so its filters agree).
fn expected_tau(history: &[u64], seq: u64, r: &Reference) -> Vec<f64> {
    let mut c = truth();
    let mut tau = vec![0.0; 6];
    for &k in history {
        c.measure(&js(k)).expect("measure");
    }
    c.step(&js(seq), r, &mut tau).expect("step");
    tau
}

#[test]
fn lockstep_step_zero_publishes_the_ee_state_first_then_waits_for_its_reference() {
    let mut m = machine(TimeMode::Sim);
    let out = published(&feed(&mut m, Msg::JointState(js(0))));
    assert!(
        matches!(out.as_slice(), [Msg::EeState(e)] if e.t == 0.0),
        "{out:?}"
    );
    // The reference of tick 0 releases torque 0 (and no second EE state 0).
    let r0 = reference(0, 0.01);
    let out = published(&feed(&mut m, Msg::Reference(r0)));
    match out.as_slice() {
        [Msg::Torque(t)] => {
            assert_eq!(t.seq, 0);
            assert_eq!(t.tau, expected_tau(&[0], 0, &r0));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn lockstep_uses_the_reference_of_the_last_tick_at_or_before_the_step_whatever_the_order() {
    let mut m = machine(TimeMode::Sim);
    feed(&mut m, Msg::JointState(js(0)));
    let r0 = reference(0, 0.0);
    feed(&mut m, Msg::Reference(r0));
    // Step 4 (t = 4 ms) needs the tick at 3125 µs; a later tick's reference
    // arrives first and must not be used.
    let late = reference(6250, 0.03);
    assert!(published(&feed(&mut m, Msg::Reference(late))).is_empty());
    assert!(published(&feed(&mut m, Msg::JointState(js(4)))).is_empty());
    let right = reference(3125, 0.02);
    let out = published(&feed(&mut m, Msg::Reference(right)));
    match out.as_slice() {
        [Msg::Torque(t), Msg::EeState(e)] => {
            assert_eq!(t.seq, 4);
            assert_eq!(t.tau, expected_tau(&[0, 0], 4, &right));
            assert_eq!(e.t, js(4).t);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_repeated_joint_state_is_answered_again() {
    let mut m = machine(TimeMode::Sim);
    feed(&mut m, Msg::JointState(js(0)));
    feed(&mut m, Msg::Reference(reference(0, 0.0)));
    // Step 1 uses tick 0 too: answered at once.
    let answered = published(&feed(&mut m, Msg::JointState(js(1))));
    assert!(
        matches!(answered.as_slice(), [Msg::Torque(t), Msg::EeState(_)] if t.seq == 1),
        "{answered:?}"
    );
    let again = published(&feed(&mut m, Msg::JointState(js(1))));
    assert_eq!(answered, again, "a repeat gets the same answer");
    // Step 4 waits for tick 3125 µs; a repeat meanwhile re-sends the last
    // EE state only (a restarted selector may need it).
    assert!(published(&feed(&mut m, Msg::JointState(js(4)))).is_empty());
    let out = published(&feed(&mut m, Msg::JointState(js(4))));
    assert!(
        matches!(out.as_slice(), [Msg::EeState(e)] if e.t == js(1).t),
        "{out:?}"
    );
    let out = published(&feed(&mut m, Msg::Reference(reference(3125, 0.0))));
    assert!(
        matches!(out.as_slice(), [Msg::Torque(t), Msg::EeState(_)] if t.seq == 4),
        "{out:?}"
    );
}

#[test]
fn wall_clock_holds_the_measured_pose_until_a_reference_arrives() {
    let mut m = machine(TimeMode::Wall);
    let out = published(&feed(&mut m, Msg::JointState(js(0))));
    let hold = Reference::holding(&truth().measure(&js(0)).expect("measure"));
    match out.as_slice() {
        [Msg::Torque(t), Msg::EeState(_)] => assert_eq!(t.tau, expected_tau(&[], 0, &hold)),
        other => panic!("{other:?}"),
    }
    // A reference is followed; an older one (but for the initial hold) is not.
    let r = reference(10_000, 0.01);
    feed(&mut m, Msg::Reference(r));
    let older = reference(5_000, 0.05);
    feed(&mut m, Msg::Reference(older));
    let out = published(&feed(&mut m, Msg::JointState(js(1))));
    match out.as_slice() {
        [Msg::Torque(t), Msg::EeState(_)] => assert_eq!(t.tau, expected_tau(&[0], 1, &r)),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_joint_state_of_the_wrong_size_is_refused_not_fatal() {
    for mode in [TimeMode::Sim, TimeMode::Wall] {
        let mut m = machine(mode);
        let mut bad = js(0);
        bad.q.pop();
        bad.qd.pop();
        let out = feed(&mut m, Msg::JointState(bad));
        assert!(published(&out).is_empty(), "{out:?}");
        assert!(out.iter().any(|a| matches!(a, Action::Log { .. })));
        // Still works afterwards.
        assert!(!published(&feed(&mut m, Msg::JointState(js(0)))).is_empty());
    }
}
