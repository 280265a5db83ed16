//! The controller machine driven with message sequences, no zenoh: which
//! torque answers which joint state, with which reference, and in which
//! order the outputs go out.

use super::*;
use dtp_interfaces::{
    Action, Event, FaultKind, Machine, Msg, PeerState, QueryId, TimeMode, Timing,
};
use dtp_robot::arm6;

fn machine(mode: TimeMode) -> ControllerMachine {
    let model = arm6::load().expect("arm");
    let core = Controller::new(&crate::ControllerConfig::default(), model).expect("core");
    ControllerMachine::new(
        core,
        &Timing::default(),
        mode,
        &ControllerSafety::default(),
        0.05,
    )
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
        q: q.into(),
        qd: vec![0.01; 6].into(),
        tau: vec![0.0; 6].into(),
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
            assert_eq!(t.tau[..], expected_tau(&[0], 0, &r0)[..]);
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
    for k in 1..4 {
        feed(&mut m, Msg::JointState(js(k)));
    }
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
            assert_eq!(t.tau[..], expected_tau(&[0, 0, 1, 2, 3], 4, &right)[..]);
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
    feed(&mut m, Msg::JointState(js(2)));
    feed(&mut m, Msg::JointState(js(3)));
    // Step 4 waits for tick 3125 µs; a repeat meanwhile re-sends the last
    // EE state only (a restarted selector may need it).
    assert!(published(&feed(&mut m, Msg::JointState(js(4)))).is_empty());
    let out = published(&feed(&mut m, Msg::JointState(js(4))));
    assert!(
        matches!(out.as_slice(), [Msg::EeState(e)] if e.t == js(3).t),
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
        [Msg::Torque(t), Msg::EeState(_)] => assert_eq!(t.tau[..], expected_tau(&[], 0, &hold)[..]),
        other => panic!("{other:?}"),
    }
    // A reference is followed; an older one (but for the initial hold) is not.
    let r = reference(10_000, 0.01);
    feed(&mut m, Msg::Reference(r));
    let older = reference(5_000, 0.05);
    feed(&mut m, Msg::Reference(older));
    let out = published(&feed(&mut m, Msg::JointState(js(1))));
    match out.as_slice() {
        [Msg::Torque(t), Msg::EeState(_)] => assert_eq!(t.tau[..], expected_tau(&[0], 1, &r)[..]),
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

fn feed_at(m: &mut ControllerMachine, now: f64, msg: Msg) -> Vec<Action> {
    let mut out = Vec::new();
    m.handle(now, Event::Message(msg), &mut out);
    out
}

fn torque_of(out: &[Action]) -> Vec<f64> {
    published(out)
        .into_iter()
        .find_map(|m| match m {
            Msg::Torque(t) => Some(t.tau.to_vec()),
            _ => None,
        })
        .expect("a torque")
}

/// Wall clock: at start the controller holds the measured pose; a fresh,
/// close reference is followed; a stale one (50 ms) or a far one (> 2 d_max)
/// makes it hold the pose measured when the hold began; it follows again
/// once a reference is fresh and close.
#[test]
fn wall_clock_holds_the_measured_pose_on_start_stale_and_far_references() {
    let mut m = machine(TimeMode::Wall);
    let hold0 = Reference::holding(&truth().measure(&js(0)).expect("measure"));
    let out = feed_at(&mut m, 1.0, Msg::JointState(js(0)));
    assert_eq!(torque_of(&out), expected_tau(&[], 0, &hold0));
    assert_eq!(m.state(), PeerState::Holding, "holding from the start");
    // A close reference (within rejoin_offset, 1 cm), fresh: followed.
    let near = reference(10_000, 0.005);
    feed_at(&mut m, 1.001, Msg::Reference(near));
    let out = feed_at(&mut m, 1.002, Msg::JointState(js(1)));
    assert_eq!(torque_of(&out), expected_tau(&[0], 1, &near));
    assert_eq!(m.state(), PeerState::Ok);
    // 60 ms later (no reference, and a gap in joint states too): the pose
    // measured then is held
    // (and kept, even as later joint states come).
    feed_at(&mut m, 1.062, Msg::JointState(js(2)));
    assert_eq!(m.state(), PeerState::Holding);
    let held = Reference::holding(&truth_measured(&[0, 1, 2]));
    let out = feed_at(&mut m, 1.063, Msg::JointState(js(3)));
    assert_eq!(torque_of(&out), expected_tau(&[0, 1, 2], 3, &held));
    // A fresh but far reference (0.2 m): still holding, the same pose.
    let far = reference(1_070_000, 0.2);
    feed_at(&mut m, 1.07, Msg::Reference(far));
    let out = feed_at(&mut m, 1.071, Msg::JointState(js(4)));
    assert_eq!(torque_of(&out), expected_tau(&[0, 1, 2, 3], 4, &held));
    let h = m.health.report(1.071);
    assert_eq!(h.last_fault.map(|f| f.kind), Some(FaultKind::ReferenceFar));
    assert_eq!(h.faults, 2, "stale, then far (the start is not a fault)");
    // Within max_reference_offset but not rejoin_offset: still holding
    // (hysteresis: a holding controller rejoins only a close reference).
    let nearish = reference(1_075_000, 0.03);
    feed_at(&mut m, 1.075, Msg::Reference(nearish));
    let out = feed_at(&mut m, 1.076, Msg::JointState(js(5)));
    assert_eq!(torque_of(&out), expected_tau(&[0, 1, 2, 3, 4], 5, &held));
    // Close and fresh again: followed — and then followed further out too.
    let back = reference(1_080_000, 0.005);
    feed_at(&mut m, 1.08, Msg::Reference(back));
    let out = feed_at(&mut m, 1.081, Msg::JointState(js(6)));
    assert_eq!(torque_of(&out), expected_tau(&[0, 1, 2, 3, 4, 5], 6, &back));
    assert_eq!(m.state(), PeerState::Ok);
    let out_there = reference(1_085_000, 0.06);
    feed_at(&mut m, 1.085, Msg::Reference(out_there));
    let out = feed_at(&mut m, 1.086, Msg::JointState(js(7)));
    assert_eq!(
        torque_of(&out),
        expected_tau(&[0, 1, 2, 3, 4, 5, 6], 7, &out_there)
    );
    // The sim reports a protective stop: hold the measured pose, and say
    // why the sim stopped.
    let stop = dtp_interfaces::Health {
        t: 1.09,
        peer: "sim".into(),
        state: PeerState::Stopped,
        last_fault: Some(dtp_interfaces::Fault {
            kind: FaultKind::TorqueTimeout,
            t: 1.08,
            detail: "no valid torque command for 20 ms: protective stop".into(),
        }),
        faults: 1,
        dropped: Default::default(),
        deadlines_missed: 0,
    };
    feed_at(&mut m, 1.09, Msg::Health(stop));
    feed_at(&mut m, 1.09, Msg::Reference(reference(1_090_000, 0.005)));
    feed_at(&mut m, 1.091, Msg::JointState(js(8)));
    assert_eq!(m.state(), PeerState::Holding);
    let fault = m.health.report(0.0).last_fault.expect("a fault");
    assert_eq!(fault.kind, FaultKind::ArmStopped);
    assert_eq!(
        fault.detail,
        "the sim is stopped (no valid torque command for 20 ms: protective stop): holding the measured pose"
    );
}

/// The EE state the core measures after the joint states `history`.
fn truth_measured(history: &[u64]) -> EeState {
    let mut c = truth();
    let mut ee = None;
    for &k in history {
        ee = Some(c.measure(&js(k)).expect("measure"));
    }
    ee.expect("a state")
}

#[test]
fn wall_clock_refuses_references_from_the_future_and_older_ones() {
    let mut m = machine(TimeMode::Wall);
    feed_at(&mut m, 1.0, Msg::JointState(js(0)));
    let r = reference(1_000_000, 0.01);
    feed_at(&mut m, 1.0, Msg::Reference(r));
    feed_at(&mut m, 1.0, Msg::Reference(reference(900_000, 0.02)));
    feed_at(&mut m, 1.0, Msg::Reference(reference(99_000_000, 0.02)));
    let out = feed_at(&mut m, 1.001, Msg::JointState(js(1)));
    assert_eq!(torque_of(&out), expected_tau(&[0], 1, &r));
    let d = m.health.report(0.0).dropped;
    assert_eq!((d.out_of_order, d.out_of_step), (1, 1));
}

/// Lockstep: a far reference for a tick does not displace a close one,
/// whichever comes first; joint states that are not the next step, or whose
/// time is not their step's, are dropped.
#[test]
fn lockstep_prefers_a_close_reference_and_drops_steps_out_of_sequence() {
    for far_first in [true, false] {
        let mut m = machine(TimeMode::Sim);
        feed(&mut m, Msg::JointState(js(0)));
        feed(&mut m, Msg::Reference(reference(0, 0.0)));
        for k in 1..4 {
            feed(&mut m, Msg::JointState(js(k)));
        }
        // Both references for tick 3125 µs arrive before step 4 does.
        let (near, far) = (reference(3125, 0.01), reference(3125, 0.3));
        let order = if far_first { [far, near] } else { [near, far] };
        for r in order {
            feed(&mut m, Msg::Reference(r));
        }
        let out = feed(&mut m, Msg::JointState(js(4)));
        assert_eq!(
            torque_of(&out),
            expected_tau(&[0, 0, 1, 2, 3], 4, &near),
            "far first: {far_first}"
        );
        assert_eq!(m.health.report(0.0).dropped.refused, 1);
    }
    let mut m = machine(TimeMode::Sim);
    feed(&mut m, Msg::JointState(js(0)));
    feed(&mut m, Msg::Reference(reference(0, 0.0)));
    let mut off = js(1);
    off.t = 0.0015;
    for bad in [js(7), off] {
        assert!(published(&feed(&mut m, Msg::JointState(bad))).is_empty());
    }
    assert!(!published(&feed(&mut m, Msg::JointState(js(1)))).is_empty());
    assert_eq!(m.health.report(0.0).dropped.out_of_step, 2);
    // A lone far reference: the step holds the measured pose instead.
    let mut m = machine(TimeMode::Sim);
    feed(&mut m, Msg::JointState(js(0)));
    let out = feed(&mut m, Msg::Reference(reference(0, 0.3)));
    let hold = Reference::holding(&truth().measure(&js(0)).expect("measure"));
    assert_eq!(torque_of(&out), expected_tau(&[0], 0, &hold));
    assert_eq!(m.state(), PeerState::Holding);
}

// ------------------------------------------------ the contact observer

fn observed_machine(mode: TimeMode) -> ControllerMachine {
    let model = arm6::load().expect("arm");
    let cfg = crate::ObserverConfig {
        viscous_friction: vec![dtp_sim::DEFAULT_VISCOUS_FRICTION; 6],
        ..crate::ObserverConfig::default()
    };
    let obs = MomentumObserver::new(&cfg, model).expect("observer");
    machine(mode).with_observer(obs)
}

fn ee_of(out: &[Action]) -> EeState {
    published(out)
        .into_iter()
        .find_map(|m| match m {
            Msg::EeState(e) => Some(e),
            _ => None,
        })
        .expect("an EE state")
}

/// Lockstep against the simulator: the machine's EE states carry the
/// estimate of an observer fed, for state k, the torque the machine
/// commanded for k − 1 (bit for bit), and that estimate follows the sim's
/// true push through the observer's lag.
#[test]
fn the_ee_state_carries_the_observer_estimate_of_the_sims_true_force() {
    let model = arm6::load().expect("arm");
    let mut sim =
        dtp_sim::Sim::new(&dtp_sim::SimConfig::with_q0(&arm6::HOME_Q), model.clone()).expect("sim");
    let push = [8.0, -6.0, 4.0];
    sim.set_disturbances(&[dtp_interfaces::Disturbance {
        t_start: 0.05,
        t_end: 1.0,
        kind: dtp_interfaces::DisturbanceKind::Push {
            force: push,
            ramp: 0.0,
        },
    }])
    .expect("push");
    let cfg = crate::ObserverConfig {
        viscous_friction: vec![dtp_sim::DEFAULT_VISCOUS_FRICTION; 6],
        ..crate::ObserverConfig::default()
    };
    let mut own = MomentumObserver::new(&cfg, model).expect("observer");
    let mut m = observed_machine(TimeMode::Sim);
    let hold = Reference::holding(&truth().measure(sim.state()).expect("measure"));
    let first = feed(&mut m, Msg::JointState(sim.state().clone()));
    assert_eq!(ee_of(&first).estimated_force, Some([0.0; 3]));
    // Every selector tick's reference up front (the arm is held in place).
    for tick in 0..=96u64 {
        let mut r = hold;
        r.t = tick as f64 * 3125e-6;
        feed(&mut m, Msg::Reference(r));
    }
    // Step 0 was released by the reference of tick 0.
    let mut tau = m.answered.as_ref().expect("torque 0").tau.to_vec();
    own.update(sim.state(), &tau, 1e-3).expect("init");
    let mut worst_settled: f64 = 0.0;
    let mut t_prev = 0.0;
    for k in 1..=300u64 {
        let js = sim.step(&tau).expect("sim").clone();
        assert_eq!(js.seq, k);
        let out = feed(&mut m, Msg::JointState(js.clone()));
        let ee = ee_of(&out);
        // Over the time between the two states, as stamped.
        own.update(&js, &tau, js.t - t_prev).expect("observer");
        t_prev = js.t;
        assert_eq!(ee.estimated_force, Some(own.external_force()), "step {k}");
        let f = ee.estimated_force.expect("estimate");
        let t_push = js.t - 0.05;
        if t_push > 0.2 {
            // Ten time constants after the step: settled on the true force.
            let e = (0..3)
                .map(|i| (f[i] - js.interaction_force[i]).powi(2))
                .sum::<f64>();
            worst_settled = worst_settled.max(e.sqrt());
        } else if t_push < -1e-9 {
            assert!(f.iter().all(|x| x.abs() < 1e-3), "before the push: {f:?}");
        }
        tau = torque_of(&out);
    }
    assert_eq!(sim.state().interaction_force, push);
    assert!(worst_settled < 0.05, "settled error {worst_settled} N");
}

/// A joint state after an outage restarts the observer from zero instead
/// of integrating the unknown torque of the gap; no observer, no field.
#[test]
fn an_outage_restarts_the_observer_and_without_one_there_is_no_estimate() {
    let mut m = observed_machine(TimeMode::Wall);
    let r = reference(0, 0.0);
    feed_at(&mut m, 0.0, Msg::JointState(js(0)));
    feed_at(&mut m, 0.0, Msg::Reference(r));
    let mut last = [0.0; 3];
    for k in 1..20 {
        let now = k as f64 * 1e-3;
        let mut r = r;
        r.t = now;
        feed_at(&mut m, now, Msg::Reference(r));
        last = ee_of(&feed_at(&mut m, now, Msg::JointState(js(k))))
            .estimated_force
            .expect("estimate");
    }
    // js(k) moves q without the velocity to match: a large false force.
    assert!(last.iter().any(|x| x.abs() > 1.0), "{last:?}");
    let mut late = js(200);
    late.t = 0.2;
    let mut r = r;
    r.t = 0.2;
    feed_at(&mut m, 0.2, Msg::Reference(r));
    let out = feed_at(&mut m, 0.2, Msg::JointState(late));
    assert_eq!(ee_of(&out).estimated_force, Some([0.0; 3]));
    let mut bare = machine(TimeMode::Sim);
    let out = feed(&mut bare, Msg::JointState(js(0)));
    assert_eq!(ee_of(&out).estimated_force, None);
}

fn machine_at(mode: TimeMode, controller_hz: f64) -> ControllerMachine {
    let model = arm6::load().expect("arm");
    let core = Controller::new(&crate::ControllerConfig::default(), model).expect("core");
    ControllerMachine::new(
        core,
        &Timing {
            controller_hz: Some(controller_hz),
            ..Timing::default()
        },
        mode,
        &ControllerSafety::default(),
        0.05,
    )
}

/// At 320 Hz every joint state is still answered (one torque per state,
/// with its seq) and followed by its EE state; the torque is computed at the
/// steps of the controller's ticks (0, 3, 6, 9, 12, …) with that step's
/// reference, and held, bit for bit, on the steps between.
#[test]
fn at_320_hz_every_joint_state_is_answered_and_the_torque_held_between_ticks() {
    for mode in [TimeMode::Sim, TimeMode::Wall] {
        let mut m = machine_at(mode, 320.0);
        let mut held: Option<Vec<f64>> = None;
        let mut computed = Vec::new();
        for k in 0..14u64 {
            let mut out = Vec::new();
            // The reference of the tick the step needs (lockstep), the
            // newest one (wall clock).
            let tick = k * 1000 / 3125 * 3125;
            let r = reference(tick, 0.01);
            m.handle(k as f64 * 1e-3, Event::Message(Msg::Reference(r)), &mut out);
            m.handle(
                k as f64 * 1e-3,
                Event::Message(Msg::JointState(js(k))),
                &mut out,
            );
            let msgs = published(&out);
            let torques: Vec<&TorqueCommand> = msgs
                .iter()
                .filter_map(|m| match m {
                    Msg::Torque(t) => Some(t),
                    _ => None,
                })
                .collect();
            assert_eq!(torques.len(), 1, "{mode:?} step {k}: {msgs:?}");
            assert_eq!(torques[0].seq, k);
            assert!(msgs
                .iter()
                .any(|m| matches!(m, Msg::EeState(e) if e.t == js(k).t)));
            let tau = torques[0].tau.to_vec();
            let computes = k == 0 || (k * 1000).div_ceil(3125) * 3125 < (k + 1) * 1000;
            if computes {
                assert_ne!(held.as_ref(), Some(&tau), "{mode:?} step {k} computes");
                computed.push(k);
            } else {
                assert_eq!(held.as_ref(), Some(&tau), "{mode:?} step {k} holds");
            }
            held = Some(tau);
        }
        assert_eq!(computed, vec![0, 3, 6, 9, 12], "{mode:?}");
    }
}

/// A query on the EE state key (the wall-clock planner's poll) is answered
/// with the newest EE state measured, also with `ee_state = when_used`
/// where that state was not published; before any, or once the joint
/// states stopped for `joint_state_timeout`, with nothing.
#[test]
fn a_query_for_the_ee_state_is_answered_with_the_newest_one_measured() {
    let timing = Timing {
        ee_state: dtp_interfaces::EeStateRate::WhenUsed,
        ..Timing::default()
    };
    let model = arm6::load().expect("arm");
    let core = Controller::new(&crate::ControllerConfig::default(), model).expect("core");
    let mut m = ControllerMachine::new(
        core,
        &timing,
        TimeMode::Wall,
        &ControllerSafety::default(),
        0.05,
    );
    assert_eq!(m.services(), [Service::NewestEe]);
    let ask = |m: &mut ControllerMachine, id: QueryId| {
        let mut out = Vec::new();
        m.handle(
            0.0,
            Event::Query {
                id,
                query: Query::NewestEe,
            },
            &mut out,
        );
        out
    };
    assert_eq!(ask(&mut m, 1), [Action::Reply { to: 1, reply: None }]);
    let mut truth = truth();
    feed_at(&mut m, 0.0, Msg::JointState(js(0)));
    // No selector tick (0, 3.125 ms, …) in (1, 2] ms: EE state 1 is not published.
    let out = published(&feed_at(&mut m, 1e-3, Msg::JointState(js(1))));
    assert!(
        !out.iter().any(|msg| matches!(msg, Msg::EeState(_))),
        "with when_used, EE state 1 is not published: {out:?}"
    );
    let newest = truth.measure(&js(1)).expect("measure");
    match ask(&mut m, 2).as_slice() {
        [Action::Reply {
            to: 2,
            reply: Some(Reply::Ee(e)),
        }] => {
            assert_eq!(
                (e.t, e.position, e.velocity),
                (newest.t, newest.position, newest.velocity)
            );
        }
        other => panic!("{other:?}"),
    }
    // On the wall clock, no joint state for longer than joint_state_timeout:
    // no answer (the arm is not being measured).
    let late = 1e-3 + ControllerSafety::default().joint_state_timeout + 1e-3;
    let mut out = Vec::new();
    m.handle(
        late,
        Event::Query {
            id: 3,
            query: Query::NewestEe,
        },
        &mut out,
    );
    assert_eq!(out, [Action::Reply { to: 3, reply: None }]);
}
