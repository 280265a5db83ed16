//! The sim machine driven with message sequences and timer ticks, no zenoh.

use super::*;
use crate::SimConfig;
use dtp_interfaces::{
    Action, DisturbanceKind, Event, FaultKind, Machine, Msg, PeerState, TimeMode,
};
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
        safety: SimSafety::default(),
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
        tau: vec![tau; 6].into(),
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
    // A copy of the answer to step 0 (a re-send, a duplicate delivery):
    // ignored and no drop; another answer to step 0 or one to a future
    // step: ignored and counted.
    let drops = |m: &SimMachine| m.health.report(0.0).dropped;
    assert!(joints(&handle(&mut m, 0.0, Event::Message(torque(0, 1.0)))).is_empty());
    assert_eq!(drops(&m).total(), 0);
    assert!(joints(&handle(&mut m, 0.0, Event::Message(torque(0, 2.0)))).is_empty());
    assert!(joints(&handle(&mut m, 0.0, Event::Message(torque(7, 1.0)))).is_empty());
    assert_eq!((drops(&m).out_of_order, drops(&m).out_of_step), (1, 1));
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
    let line = out.iter().find_map(|a| match a {
        Action::Exit {
            code: 0,
            output: Some(line),
        } => Some(line.clone()),
        _ => None,
    });
    let js: JointState = serde_json::from_str(&line.expect("exit")).expect("json");
    assert_eq!(js.seq, 2);
}

/// A wall-clock rig: the machine, its clock, the newest joint state it
/// published, and a model to compute gravity torques for the commands.
struct Rig {
    m: SimMachine,
    now: f64,
    js: JointState,
    model: dtp_robot::RobotModel,
    data: dtp_robot::RobotData,
}

impl Rig {
    fn new(disturbances: &[Disturbance]) -> Rig {
        let mut m = machine(TimeMode::Wall, f64::INFINITY, disturbances);
        handle(&mut m, 100.0, Event::Start);
        let model = arm6::load().expect("arm");
        Rig {
            js: m.core().state().clone(),
            data: model.new_data(),
            model,
            m,
            now: 100.0,
        }
    }

    /// One wall-clock step.
    fn tick(&mut self) -> Vec<Action> {
        self.now += 1e-3;
        let out = handle(&mut self.m, self.now, Event::Tick);
        if let Some(js) = joints(&out).pop() {
            self.js = js;
        }
        out
    }

    /// Gravity compensation plus `extra` on joint 0, for the newest state.
    fn command(&mut self, extra: f64) -> Vec<f64> {
        let g = self
            .model
            .gravity_torques(&mut self.data, &self.js.q)
            .expect("gravity");
        let mut tau: Vec<f64> = g.iter().copied().collect();
        tau[0] += extra;
        tau
    }

    /// Answers the newest joint state (on time) with `tau`.
    fn answer(&mut self, tau: Vec<f64>) -> Vec<Action> {
        let js = self.js.clone();
        self.answer_state(&js, tau)
    }

    /// Answers joint state `js` now with `tau`.
    fn answer_state(&mut self, js: &JointState, tau: Vec<f64>) -> Vec<Action> {
        let cmd = TorqueCommand {
            t: js.t,
            seq: js.seq,
            tau: tau.into(),
        };
        handle(&mut self.m, self.now, Event::Message(Msg::Torque(cmd)))
    }

    /// Steps `n` times answering each state with gravity + `extra`.
    fn run_answered(&mut self, n: usize, extra: f64) {
        for _ in 0..n {
            self.tick();
            let tau = self.command(extra);
            self.answer(tau);
        }
    }
}

#[test]
fn wall_clock_holds_braked_until_an_on_time_stream_begins_then_follows_it() {
    let mut r = Rig::new(&[]);
    assert_eq!(r.m.state(), PeerState::Stopped, "holding from the start");
    let q0 = r.js.q.clone();
    for _ in 0..200 {
        r.tick();
    }
    // Stamped on the active clock; held against gravity without commands.
    assert!((r.js.t - 100.2).abs() < 1e-6, "{}", r.js.t);
    for (a, b) in r.js.q.iter().zip(&q0) {
        assert!((a - b).abs() < 1e-4, "drifted while held: {a} vs {b}");
    }
    // An on-time stream: still stopped until resume_after - resume_max_late
    // (98) of the last 100 steps had an on-time command, then ok.
    r.run_answered(97, 0.0);
    assert_eq!(r.m.state(), PeerState::Stopped);
    r.run_answered(2, 0.0);
    assert_eq!(r.m.state(), PeerState::Ok);
    // The commands take over gradually (the resume ramp, 0.5 s): a push on
    // joint 0 moves it, more and more.
    r.run_answered(100, 3.0);
    let early = r.js.qd[0];
    r.run_answered(500, 3.0);
    assert!(
        r.js.qd[0] > 0.05 && early < 0.5 * r.js.qd[0],
        "qd0 {early} then {}",
        r.js.qd[0]
    );
}

/// Joint speed under which the arm counts as at rest, rad/s.
const REST: f64 = 5e-3;

/// The controller dies mid-motion: after `torque_timeout` without a
/// command the arm brakes to rest within the brake time and stays there.
#[test]
fn a_silent_controller_gets_a_protective_stop_at_rest_within_50_ms() {
    let mut r = Rig::new(&[]);
    r.run_answered(700, 0.0);
    assert_eq!(r.m.state(), PeerState::Ok);
    // Joint 0 at about 0.3 rad/s.
    for _ in 0..400 {
        r.tick();
        let e = 20.0 * (0.3 - r.js.qd[0]);
        let tau = r.command(e);
        r.answer(tau);
    }
    assert!((r.js.qd[0] - 0.3).abs() < 0.05, "qd0 = {}", r.js.qd[0]);
    let q_kill = r.js.q.clone();
    let t_kill = r.js.t;
    // Silence. The stop comes torque_timeout later.
    let mut stopped_at = None;
    let mut speeds = Vec::new();
    for _ in 0..1000 {
        let out = r.tick();
        if stopped_at.is_none() && r.m.state() == PeerState::Stopped {
            stopped_at = Some(r.js.t);
            let h = out.iter().find_map(|a| match a.published() {
                Some(Msg::Health(h)) => Some(h.clone()),
                _ => None,
            });
            let h = h.expect("a change of state is reported at once");
            assert_eq!(h.last_fault.map(|f| f.kind), Some(FaultKind::TorqueTimeout));
        }
        let speed = r.js.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        speeds.push((r.js.t, speed));
    }
    let stopped_at = stopped_at.expect("protective stop");
    assert!(
        (stopped_at - t_kill - 0.02).abs() <= 2.5e-3,
        "stop {} ms after the last command",
        (stopped_at - t_kill) * 1e3
    );
    // At rest (every joint below REST) from then on.
    let rest_at = speeds
        .iter()
        .rposition(|&(_, v)| v >= REST)
        .map_or(t_kill, |i| speeds[i].0);
    assert!(
        rest_at - stopped_at <= 0.05,
        "at rest {} ms after the stop",
        (rest_at - stopped_at) * 1e3
    );
    for (i, (a, b)) in r.js.q.iter().zip(&q_kill).enumerate() {
        assert!(
            (a - b).abs() <= 0.02,
            "joint {i} drifted {} rad",
            (a - b).abs()
        );
    }
}

/// An unstable loop: on-time commands that spin the wrist up. The sim stops
/// as the wrist passes its URDF velocity limit, brakes to rest within 50 ms
/// and waits for a stream begun after the stop.
#[test]
fn a_joint_past_its_velocity_limit_gets_a_protective_stop() {
    let mut r = Rig::new(&[]);
    r.run_answered(700, 0.0);
    assert_eq!(r.m.state(), PeerState::Ok);
    let limit = r.model.joints()[5].velocity_limit;
    assert!((limit - std::f64::consts::PI).abs() < 1e-6, "{limit}");
    let spin = |r: &mut Rig| {
        let mut tau = r.command(0.0);
        // Against the wrist's viscous friction (0.05 N·m·s/rad) a terminal
        // speed of 3.4 rad/s, just past the limit: caught as it crosses.
        tau[5] += 0.17;
        r.answer(tau);
    };
    let mut fastest = 0.0f64;
    let mut stopped_at = None;
    for _ in 0..500 {
        let out = r.tick();
        fastest = fastest.max(r.js.qd[5].abs());
        if r.m.state() == PeerState::Stopped {
            let h = out.iter().find_map(|a| match a.published() {
                Some(Msg::Health(h)) => Some(h.clone()),
                _ => None,
            });
            let f = h.and_then(|h| h.last_fault).expect("reported at once");
            assert_eq!(f.kind, FaultKind::JointSpeed);
            assert_eq!(f.detail, "joint 5 faster than its limit: protective stop");
            stopped_at = Some(r.js.t);
            break;
        }
        spin(&mut r);
    }
    let stopped_at = stopped_at.expect("protective stop");
    assert!(
        fastest > limit && fastest < 1.05 * limit,
        "caught at {fastest} rad/s"
    );
    // The commands go on spinning the wrist; the brake holds regardless:
    // from the limit at the bounded deceleration (50 rad/s², so 63 ms), at
    // rest (< 0.05 rad/s: the light wrist lags its profile by a few tens of
    // mrad/s) 20 ms after that, and no resume on the stream from before.
    let brake = limit / StopConfig::default().max_deceleration;
    let mut rest_at = stopped_at;
    for _ in 0..95 {
        spin(&mut r);
        r.tick();
        assert_eq!(
            r.m.state(),
            PeerState::Stopped,
            "no resume on the old stream"
        );
        if r.js.qd.iter().any(|v| v.abs() >= 0.05) {
            rest_at = r.js.t;
        }
    }
    assert!(
        rest_at - stopped_at <= brake + 0.02,
        "at rest {} ms after the stop",
        (rest_at - stopped_at) * 1e3
    );
    // A stream begun after the stop (98 of 100 on time) resumes the arm.
    for _ in 0..10 {
        spin(&mut r);
        r.tick();
    }
    assert_eq!(r.m.state(), PeerState::Ok);
}

/// Commands that keep arriving late (an overloaded host) stop the arm too,
/// and they are not used; an on-time stream resumes it.
#[test]
fn late_commands_are_refused_and_stop_the_arm_after_the_deadline_window() {
    let mut r = Rig::new(&[]);
    r.run_answered(150, 0.0);
    assert_eq!(r.m.state(), PeerState::Ok);
    // Every command now answers the state of 5 steps ago (5 ms > 3 ms).
    let mut history: Vec<JointState> = Vec::new();
    let mut stopped_after = None;
    for k in 0..50 {
        r.tick();
        history.push(r.js.clone());
        if history.len() > 5 {
            let old = history[history.len() - 6].clone();
            let tau = r.command(0.0);
            let cmd = TorqueCommand {
                t: old.t,
                seq: old.seq,
                tau: tau.into(),
            };
            handle(&mut r.m, r.now, Event::Message(Msg::Torque(cmd)));
        }
        if stopped_after.is_none() && r.m.state() == PeerState::Stopped {
            stopped_after = Some(k);
        }
    }
    let k = stopped_after.expect("a protective stop");
    // Late answers begin at step 5 (a gap is only known once a command
    // arrives); max_late of them stop the arm.
    assert!(
        (14..=16).contains(&k),
        "stopped after {k} steps (max_late 10)"
    );
    let h = r.m.health.report(r.now);
    assert_eq!(
        h.last_fault.as_ref().map(|f| f.kind),
        Some(FaultKind::DeadlineMissed)
    );
    assert!(
        h.deadlines_missed >= 10 && h.dropped.out_of_order >= 40,
        "{h:?}"
    );
    r.run_answered(101, 0.0);
    assert_eq!(r.m.state(), PeerState::Ok, "an on-time stream resumes it");
}

/// Commands that each arrive on time but bunched — two in one step, none
/// in the next (a busy receiver, a Python runtime) — are no deadline miss:
/// the monitor counts by joint state, not by the step they arrive in.
#[test]
fn on_time_commands_arriving_bunched_are_no_miss() {
    let mut r = Rig::new(&[]);
    r.run_answered(150, 0.0);
    assert_eq!(r.m.state(), PeerState::Ok);
    let before = r.m.health.report(r.now).deadlines_missed;
    for _ in 0..300 {
        r.tick();
        let first = r.js.clone();
        r.tick();
        // Both answered now: the first 1 ms after it was published (< 3 ms).
        for js in [first, r.js.clone()] {
            let tau = r.command(0.0);
            r.answer_state(&js, tau);
        }
    }
    let h = r.m.health.report(r.now);
    assert_eq!(r.m.state(), PeerState::Ok, "{h:?}");
    assert_eq!(h.deadlines_missed, before, "{h:?}");
    // A state overtaken by the next one's answer is missed once, and its
    // own late answer is dropped.
    r.tick();
    let skipped = r.js.clone();
    r.tick();
    let tau = r.command(0.0);
    r.answer(tau.clone());
    r.answer_state(&skipped, tau);
    let h2 = r.m.health.report(r.now);
    assert_eq!(h2.deadlines_missed, before + 1, "{h2:?}");
    assert_eq!(
        h2.dropped.out_of_order,
        h.dropped.out_of_order + 1,
        "{h2:?}"
    );
}

/// A command that answers no joint state of ours (a stranger's, or one with
/// the wrong time) is refused: the arm is as without it.
#[test]
fn a_strangers_torque_is_refused() {
    let run = |hostile: bool| {
        let mut r = Rig::new(&[]);
        r.run_answered(150, 0.0);
        for k in 0..50 {
            r.tick();
            if hostile && k == 10 {
                for cmd in [
                    TorqueCommand {
                        t: r.js.t,
                        seq: r.js.seq + 7,
                        tau: vec![40.0; 6].into(),
                    },
                    TorqueCommand {
                        t: r.js.t + 0.5,
                        seq: r.js.seq,
                        tau: vec![40.0; 6].into(),
                    },
                ] {
                    handle(&mut r.m, r.now, Event::Message(Msg::Torque(cmd)));
                }
            }
            let tau = r.command(0.0);
            r.answer(tau);
        }
        (r.js.q.clone(), r.m.health.report(0.0).dropped.refused)
    };
    let (clean, _) = run(false);
    let (got, refused) = run(true);
    assert_eq!(got, clean);
    assert_eq!(refused, 2);
}

#[test]
fn wall_clock_disturbances_are_on_the_active_clock() {
    let push = Disturbance {
        t_start: 100.210,
        t_end: 100.220,
        kind: DisturbanceKind::Push {
            force: [5.0, 0.0, 0.0],
            ramp: 0.0,
        },
    };
    let mut r = Rig::new(&[push]);
    for _ in 0..230 {
        r.tick();
        let t = r.js.t;
        let f = r.js.interaction_force[0];
        let on = (100.210 - 1e-6..100.220 - 1e-6).contains(&t);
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

#[test]
fn on_the_wall_clock_a_congested_link_drops_publications_instead_of_stalling_the_arm() {
    // A cut link fills zenoh's queue: blocking there would freeze the sim's
    // steps, clock and protective stop until the link heals
    // (tests/net_faults.rs measured 0.5 s); lockstep must never lose a step.
    assert!(machine(TimeMode::Wall, f64::INFINITY, &[]).drop_when_congested());
    assert!(!machine(TimeMode::Sim, f64::INFINITY, &[]).drop_when_congested());
}

/// Health published in `out`, if any.
fn health_in(out: &[Action]) -> Option<dtp_interfaces::Health> {
    out.iter().rev().find_map(|a| match a.published() {
        Some(Msg::Health(h)) => Some(h.clone()),
        _ => None,
    })
}

/// A loop that keeps going unstable: on-time commands spin the wrist past
/// its limit, the arm stops, a stream begun after the stop resumes it, the
/// wrist spins up again. The third joint-speed stop within `latch_window`
/// latches: no stream resumes the arm, only a pause of `latch_silence` in
/// the commands (a controller restart) and an on-time stream after it.
#[test]
fn repeated_joint_speed_stops_latch_until_the_commands_pause() {
    let mut r = Rig::new(&[]);
    let cfg = SimSafety::default();
    r.run_answered(700, 0.0);
    let spin = |r: &mut Rig| {
        let mut tau = r.command(0.0);
        tau[5] += 0.17; // a terminal 3.4 rad/s, past the 3.14 rad/s limit
        r.answer(tau);
    };
    let mut last = None;
    for stop in 0..cfg.latch_after {
        // Spin until the stop...
        let mut stopped = false;
        for _ in 0..3000 {
            let out = r.tick();
            last = health_in(&out).or(last);
            if r.m.state() == PeerState::Stopped {
                stopped = true;
                break;
            }
            spin(&mut r);
        }
        assert!(stopped, "stop {stop}: no joint-speed stop");
        // ...and go on: a stream begun after the stop resumes the arm, the
        // first two times.
        for _ in 0..120 {
            spin(&mut r);
            let out = r.tick();
            last = health_in(&out).or(last);
        }
        let resumed = r.m.state() == PeerState::Ok;
        assert_eq!(resumed, stop + 1 < cfg.latch_after, "after stop {stop}");
    }
    assert!(r.js.t - 100.7 < cfg.latch_window, "{} s", r.js.t - 100.7);
    let f = last.expect("health").last_fault.expect("a fault");
    assert_eq!(f.kind, FaultKind::Latched);
    assert!(
        f.detail
            .starts_with("3 joint-speed stops within 10 s (joint 5; an unstable loop): latched"),
        "{}",
        f.detail
    );
    // Latched: two seconds of a steady stream do not resume it, and the arm
    // is held at rest.
    let q_latched = r.js.q.clone();
    for _ in 0..2000 {
        r.tick();
        let tau = r.command(0.0);
        r.answer(tau);
        assert_eq!(r.m.state(), PeerState::Stopped);
    }
    assert!(r.js.qd.iter().all(|v| v.abs() < REST), "{:?}", r.js.qd);
    for (a, b) in r.js.q.iter().zip(&q_latched) {
        assert!((a - b).abs() < 0.05, "moved while latched: {a} vs {b}");
    }
    // A pause shorter than latch_silence does not clear it...
    for _ in 0..(0.8 * cfg.latch_silence / 1e-3) as usize {
        r.tick();
    }
    r.run_answered(200, 0.0);
    assert_eq!(r.m.state(), PeerState::Stopped, "a short pause");
    // ...one as long does; then an on-time stream resumes the arm.
    for _ in 0..=((cfg.latch_silence / 1e-3) as usize) {
        r.tick();
    }
    assert_eq!(r.m.state(), PeerState::Stopped);
    r.run_answered(100, 0.0);
    assert_eq!(r.m.state(), PeerState::Ok, "resumed after the pause");
}

/// Stops for silence are a link's or a host's, which recover: however
/// many, each is followed by a resume on the next on-time stream.
#[test]
fn repeated_stops_for_silence_never_latch() {
    let mut r = Rig::new(&[]);
    for cycle in 0..20 {
        r.run_answered(100, 0.0);
        assert_eq!(r.m.state(), PeerState::Ok, "cycle {cycle}: resumed");
        for _ in 0..25 {
            r.tick();
        }
        assert_eq!(r.m.state(), PeerState::Stopped, "cycle {cycle}: stopped");
    }
}
