//! The sim machine driven with message sequences and timer ticks, no zenoh.

use super::*;
use crate::SimConfig;
use dtp_interfaces::{Action, DisturbanceKind, Event, Machine, Msg, TimeMode};
use dtp_robot::arm6;

fn core() -> Sim {
    Sim::new(
        &SimConfig::with_q0(&arm6::HOME_Q),
        arm6::load().expect("arm"),
    )
    .expect("sim")
}

fn machine(mode: TimeMode, until: f64, disturbances: &[Disturbance]) -> SimMachine {
    let cfg = SimPeerConfig {
        mode,
        until,
        exit_at_until: true,
        resend: 0.5,
    };
    SimMachine::new(core(), cfg, disturbances)
}

fn handle(m: &mut SimMachine, now: f64, ev: Event) -> Vec<Action> {
    let mut out = Vec::new();
    m.handle(now, ev, &mut out);
    out
}

fn joints(out: &[Action]) -> Vec<JointState> {
    out.iter()
        .filter_map(|a| match a.published() {
            Some(Msg::JointState(j)) => Some(j.clone()),
            _ => None,
        })
        .collect()
}

fn torque(seq: u64, tau: f64) -> Msg {
    Msg::Torque(TorqueCommand {
        t: seq as f64 * 1e-3,
        seq,
        tau: vec![tau; 6],
    })
}

#[test]
fn lockstep_publishes_state_zero_then_steps_on_each_answer_only() {
    let mut m = machine(TimeMode::Sim, f64::INFINITY, &[]);
    // Before the start nothing is stepped.
    assert!(joints(&handle(&mut m, 0.0, Event::Message(torque(0, 1.0)))).is_empty());
    let out = handle(&mut m, 0.0, Event::Start);
    assert!(matches!(
        out.iter().filter_map(Action::published).collect::<Vec<_>>().as_slice(),
        [Msg::Clock(c), Msg::JointState(j)] if c.t == 0.0 && j.seq == 0
    ));
    let js = joints(&handle(&mut m, 0.0, Event::Message(torque(0, 1.0))));
    let mut truth = core();
    let want = truth.step(&[1.0; 6]).expect("step").clone();
    assert_eq!(js, vec![want]);
    // A duplicate answer to step 0, or an answer to a future step: ignored.
    assert!(joints(&handle(&mut m, 0.0, Event::Message(torque(0, 1.0)))).is_empty());
    assert!(joints(&handle(&mut m, 0.0, Event::Message(torque(7, 1.0)))).is_empty());
    assert_eq!(m.core().state().seq, 1);
}

#[test]
fn lockstep_resends_the_current_state_after_the_resend_time() {
    let mut m = machine(TimeMode::Sim, f64::INFINITY, &[]);
    handle(&mut m, 10.0, Event::Start);
    assert!(joints(&handle(&mut m, 10.3, Event::Tick)).is_empty());
    let again = joints(&handle(&mut m, 10.5, Event::Tick));
    assert_eq!(again.len(), 1);
    assert_eq!(again[0].seq, 0);
    // The resend restarts the wait.
    assert!(joints(&handle(&mut m, 10.9, Event::Tick)).is_empty());
    assert_eq!(joints(&handle(&mut m, 11.0, Event::Tick)).len(), 1);
}

#[test]
fn it_stops_stepping_at_until_and_exits_with_the_final_state() {
    let mut m = machine(TimeMode::Sim, 0.002, &[]);
    handle(&mut m, 0.0, Event::Start);
    assert_eq!(
        joints(&handle(&mut m, 0.0, Event::Message(torque(0, 0.0)))).len(),
        1
    );
    assert_eq!(
        joints(&handle(&mut m, 0.0, Event::Message(torque(1, 0.0)))).len(),
        1
    );
    // At until: no more steps, and the next tick exits with the state.
    assert!(joints(&handle(&mut m, 0.0, Event::Message(torque(2, 0.0)))).is_empty());
    let out = handle(&mut m, 0.0, Event::Tick);
    match out.as_slice() {
        [Action::Exit {
            code: 0,
            output: Some(line),
        }] => {
            let js: JointState = serde_json::from_str(line).expect("json");
            assert_eq!(js.seq, 2);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn wall_clock_steps_on_ticks_with_the_newest_valid_torque_on_the_active_clock() {
    let push = Disturbance {
        t_start: 100.010,
        t_end: 100.020,
        kind: DisturbanceKind::Push {
            force: [5.0, 0.0, 0.0],
            ramp: 0.0,
        },
    };
    let mut m = machine(TimeMode::Wall, f64::INFINITY, &[push]);
    handle(&mut m, 100.0, Event::Start);
    // Stamped on the active clock from the start on.
    let js = joints(&handle(&mut m, 100.001, Event::Tick));
    assert!((js[0].t - 100.001).abs() < 1e-9, "{}", js[0].t);
    // A bad torque keeps the previous one (zero), a good one is used.
    let out = handle(&mut m, 100.001, Event::Message(torque(0, f64::NAN)));
    assert!(out.iter().any(|a| matches!(a, Action::Log { .. })));
    let mut short = TorqueCommand {
        t: 0.0,
        seq: 0,
        tau: vec![1.0; 5],
    };
    handle(&mut m, 100.001, Event::Message(Msg::Torque(short.clone())));
    short.tau.push(1.0);
    handle(&mut m, 100.001, Event::Message(Msg::Torque(short)));
    let mut truth = core();
    truth.step(&[0.0; 6]).expect("step");
    let want = truth.step(&[1.0; 6]).expect("step").clone();
    let js = joints(&handle(&mut m, 100.002, Event::Tick));
    assert_eq!(js[0].q, want.q);
    // The scripted push acts from 10 ms after the start (active 100.010).
    let mut forces = Vec::new();
    for k in 3..25 {
        let js = joints(&handle(&mut m, 100.0 + k as f64 * 1e-3, Event::Tick));
        forces.push((js[0].t, js[0].interaction_force[0]));
    }
    for (t, f) in forces {
        let on = (100.010 - 1e-9..100.020 - 1e-9).contains(&t);
        assert_eq!(f, if on { 5.0 } else { 0.0 }, "t = {t}");
    }
}

#[test]
fn a_bad_disturbance_is_refused_and_a_good_one_added_on_the_active_clock() {
    let mut m = machine(TimeMode::Sim, f64::INFINITY, &[]);
    handle(&mut m, 0.0, Event::Start);
    let bad = Disturbance {
        t_start: 1.0,
        t_end: 0.5,
        kind: DisturbanceKind::Push {
            force: [1.0; 3],
            ramp: 0.0,
        },
    };
    let out = handle(&mut m, 0.0, Event::Message(Msg::Disturbance(bad)));
    assert!(out
        .iter()
        .any(|a| matches!(a, Action::Log { text, .. } if text.contains("refused"))));
    let good = Disturbance {
        t_start: 0.0,
        t_end: 1.0,
        ..bad
    };
    handle(&mut m, 0.0, Event::Message(Msg::Disturbance(good)));
    let js = joints(&handle(&mut m, 0.0, Event::Message(torque(0, 0.0))));
    assert_eq!(js[0].interaction_force, [1.0; 3]);
}
