//! The selector machine driven with message sequences, no zenoh: which
//! ticks run when, what they wait for, and what they publish.

use super::*;
use crate::SelectorConfig;
use dtp_interfaces::{Action, HorizonKind, RunStatus, STATE_DIM};

/// The paper's rates with a 15 ms modelled planner latency.
fn timing() -> Timing {
    Timing {
        planner_latency: 0.015,
        ..Timing::default()
    }
}

fn machine(mode: TimeMode) -> SelectorMachine {
    let core = Selector::new(&SelectorConfig::default(), 12).expect("selector");
    SelectorMachine::new(core, &timing(), mode, &SelectorSafety::default())
}

fn ee(k: u64) -> EeState {
    EeState::at_rest(k as f64 * 1e-3, [0.0; 3])
}

/// A horizon moving along x from 0 to 0.1 m over 1 s from `t0`.
fn horizon(id: u64, t0: f64) -> Horizon {
    let t: Vec<f64> = (0..12).map(|i| t0 + i as f64 / 11.0).collect();
    let x = t
        .iter()
        .map(|ti| {
            let mut s = [0.0; STATE_DIM];
            s[0] = 0.1 * (ti - t0);
            s[1] = 0.1;
            s
        })
        .collect();
    Horizon {
        id,
        goal_id: 1,
        kind: HorizonKind::Plan,
        t,
        x,
        rotation: None,
    }
}

fn status(t: f64, horizon_id: u64) -> PlannerStatus {
    PlannerStatus {
        t,
        goal_id: 1,
        horizon_id,
        status: if horizon_id == 0 {
            RunStatus::NoGoal
        } else {
            RunStatus::Solved
        },
        locked: false,
        estimated_ct: 0.03,
        computation_time: 0.015,
        t_cum_used: 0.0,
    }
}

fn feed(m: &mut SelectorMachine, msg: Msg) -> Vec<Msg> {
    feed_at(m, 0.0, msg)
}

fn feed_at(m: &mut SelectorMachine, now: f64, msg: Msg) -> Vec<Msg> {
    let mut out = Vec::new();
    m.handle(now, Event::Message(msg), &mut out);
    out.iter().filter_map(|a| a.published().cloned()).collect()
}

fn tick(m: &mut SelectorMachine, now: f64) -> Vec<Msg> {
    let mut out = Vec::new();
    m.handle(now, Event::Tick, &mut out);
    out.iter().filter_map(|a| a.published().cloned()).collect()
}

fn health(out: &[Msg]) -> Option<dtp_interfaces::Health> {
    out.iter().find_map(|m| match m {
        Msg::Health(h) => Some(h.clone()),
        _ => None,
    })
}

fn refs(out: &[Msg]) -> Vec<Reference> {
    out.iter()
        .filter_map(|m| match m {
            Msg::Reference(r) => Some(*r),
            _ => None,
        })
        .collect()
}

#[test]
fn each_tick_publishes_the_lock_state_then_the_reference() {
    let mut m = machine(TimeMode::Sim);
    let out = feed(&mut m, Msg::EeState(ee(0)));
    assert!(
        matches!(out.as_slice(), [Msg::Lock(l), Msg::Reference(r)] if l.t == 0.0 && r.t == 0.0),
        "{out:?}"
    );
    // Windows 1 and 2 hold no tick (3125 µs is in window 3).
    assert!(feed(&mut m, Msg::EeState(ee(1))).is_empty());
    assert!(feed(&mut m, Msg::EeState(ee(2))).is_empty());
    let r = refs(&feed(&mut m, Msg::EeState(ee(3))));
    assert_eq!(r.len(), 1);
    assert!((r[0].t - 0.003125).abs() < 1e-12);
}

/// The tick at 15.625 ms is the first that must see the run at 0 (released
/// at 15 ms): it waits for that run's status and horizon, in either order.
#[test]
fn a_tick_waits_for_the_planner_outcome_it_must_see_in_any_order() {
    for status_first in [true, false] {
        let mut m = machine(TimeMode::Sim);
        for k in 0..15 {
            feed(&mut m, Msg::EeState(ee(k)));
        }
        assert!(feed(&mut m, Msg::EeState(ee(15))).is_empty(), "must wait");
        let h = horizon(1, 0.03);
        let (a, b) = if status_first {
            (Msg::PlannerStatus(status(0.0, 1)), Msg::Horizon(h))
        } else {
            (Msg::Horizon(h), Msg::PlannerStatus(status(0.0, 1)))
        };
        assert!(
            feed(&mut m, a).is_empty(),
            "status and horizon are both needed"
        );
        let r = refs(&feed(&mut m, b));
        assert_eq!(r.len(), 1, "the tick ran");
        assert_eq!(r[0].horizon_id, 1, "with the horizon adopted");
        // A copy of the horizon (a re-send, a duplicate delivery) changes
        // nothing and is no drop.
        assert!(feed(&mut m, Msg::Horizon(horizon(1, 0.03))).is_empty());
        assert_eq!(m.health.report(0.0).dropped.total(), 0);
        // An EE state of a later window while nothing is missing: runs.
        assert!(feed(&mut m, Msg::EeState(ee(16))).is_empty());
        assert!(feed(&mut m, Msg::EeState(ee(17))).is_empty());
        assert_eq!(refs(&feed(&mut m, Msg::EeState(ee(18)))).len(), 1);
    }
}

#[test]
fn a_run_without_horizon_releases_the_tick_and_a_repeat_is_answered_again() {
    let mut m = machine(TimeMode::Sim);
    for k in 0..15 {
        feed(&mut m, Msg::EeState(ee(k)));
    }
    feed(&mut m, Msg::EeState(ee(15)));
    let out = feed(&mut m, Msg::PlannerStatus(status(0.0, 0)));
    assert_eq!(refs(&out).len(), 1);
    assert_eq!(refs(&out)[0].horizon_id, 0, "no horizon yet: holding");
    // The chain repeats step 15: the same lock state and reference again.
    assert_eq!(feed(&mut m, Msg::EeState(ee(15))), out);
    // An older window is not answered.
    assert!(feed(&mut m, Msg::EeState(ee(3))).is_empty());
}

#[test]
fn a_selector_that_joins_late_does_not_wait_for_runs_before_it() {
    let mut m = machine(TimeMode::Sim);
    // First EE state at 1.015 s: the tick at 1.015625 s needs the run at
    // 1.0 s, released 15 ms later — from before we joined.
    let out = feed(&mut m, Msg::EeState(ee(1015)));
    assert_eq!(refs(&out).len(), 1, "{out:?}");
}

#[test]
fn it_answers_lock_and_active_goal_queries_and_adopts_the_horizon_it_picked_up() {
    let mut m = machine(TimeMode::Sim);
    let mut out = Vec::new();
    m.handle(0.0, Event::Start, &mut out);
    assert_eq!(out, vec![Action::Ask(Service::NewestHorizon)]);
    out.clear();
    m.handle(
        0.0,
        Event::Answer(Reply::Horizon(horizon(7, 0.0))),
        &mut out,
    );
    out.clear();
    m.handle(
        0.0,
        Event::Query {
            id: 3,
            query: Query::ActiveGoal,
        },
        &mut out,
    );
    assert_eq!(out, vec![Action::Reply { to: 3, reply: None }]);
    let g = ActiveGoal {
        goal_id: 2,
        goal: dtp_interfaces::Goal::at([0.1, 0.0, 0.0], 1.0),
        t_accepted: 0.0,
    };
    feed(&mut m, Msg::GoalActive(g));
    out.clear();
    m.handle(
        0.0,
        Event::Query {
            id: 4,
            query: Query::ActiveGoal,
        },
        &mut out,
    );
    assert_eq!(
        out,
        vec![Action::Reply {
            to: 4,
            reply: Some(Reply::ActiveGoal(g))
        }]
    );
    out.clear();
    m.handle(
        0.0,
        Event::Query {
            id: 5,
            query: Query::NewestLock,
        },
        &mut out,
    );
    match out.as_slice() {
        [Action::Reply {
            to: 5,
            reply: Some(Reply::Lock(l)),
        }] => assert_eq!(l.horizon_id, 7),
        other => panic!("{other:?}"),
    }
    let r = refs(&feed(&mut m, Msg::EeState(ee(0))));
    assert_eq!(r[0].horizon_id, 7);
}

#[test]
fn wall_clock_ticks_on_the_newest_state_and_adopts_horizons_on_arrival() {
    let mut m = machine(TimeMode::Wall);
    assert!(
        refs(&tick(&mut m, 5.0)).is_empty(),
        "no EE state yet: nothing to do"
    );
    feed_at(&mut m, 5.39, Msg::EeState(ee(5390)));
    feed_at(&mut m, 5.39, Msg::Horizon(horizon(1, 5.0)));
    let r = refs(&tick(&mut m, 5.4));
    assert_eq!(r.len(), 1);
    assert_eq!((r[0].t, r[0].horizon_id), (5.4, 1));
    assert!(
        (r[0].position[0] - 0.04).abs() < 1e-12,
        "{:?}",
        r[0].position
    );
}

fn sim_health(t: f64, state: PeerState) -> Msg {
    Msg::Health(dtp_interfaces::Health {
        t,
        peer: "sim".into(),
        state,
        last_fault: None,
        faults: 1,
        dropped: Default::default(),
        deadlines_missed: 0,
    })
}

/// A protective stop of the sim holds the reference (locked, counted), and
/// so do the `resume_hold` seconds after the sim resumes, while it blends
/// its brake into the commands; then the reference moves on from where it
/// waited.
#[test]
fn a_stopped_sim_holds_the_reference_until_its_resume_blend_is_over() {
    let mut m = machine(TimeMode::Wall);
    let hold = SelectorSafety::default().resume_hold;
    assert_eq!(hold, 0.5);
    feed_at(&mut m, 5.0, Msg::Horizon(horizon(1, 5.0)));
    let run = |m: &mut SelectorMachine, from: f64, to: f64| -> Vec<(f64, Reference)> {
        let mut out = Vec::new();
        let mut t = from;
        while t < to - 1e-9 {
            feed_at(m, t, Msg::EeState(ee((t * 1e3).round() as u64)));
            out.extend(refs(&tick(m, t)).into_iter().map(|r| (t, r)));
            t += 0.01;
        }
        out
    };
    let moving = run(&mut m, 5.0, 5.2);
    assert!(moving.iter().all(|(_, r)| !r.locked));
    let mut stop = sim_health(5.2, PeerState::Stopped);
    if let Msg::Health(h) = &mut stop {
        h.last_fault = Some(dtp_interfaces::Fault {
            kind: FaultKind::TorqueTimeout,
            t: 5.2,
            detail: "holding until the first torque command".into(),
        });
    }
    feed_at(&mut m, 5.2, stop);
    let stopped = run(&mut m, 5.2, 5.6);
    assert_eq!(
        m.health.report(0.0).last_fault.expect("a fault").detail,
        "the sim is stopped (holding until the first torque command): holding the reference until 0.5 s after it resumes"
    );
    feed_at(&mut m, 5.6, sim_health(5.6, PeerState::Ok));
    let blending = run(&mut m, 5.6, 5.6 + hold);
    assert_eq!(m.state(), PeerState::Holding);
    let after = run(&mut m, 5.6 + hold, 6.3);
    let held: Vec<&Reference> = stopped.iter().chain(&blending).map(|(_, r)| r).collect();
    let at = held[0].position;
    assert!(held
        .iter()
        .all(|r| r.locked && r.position == at && r.velocity == [0.0; 3]));
    assert!(
        held.last().expect("held references").t_cum >= 0.4 + hold - 0.02,
        "locked time counted"
    );
    assert!(
        after.iter().all(|(_, r)| !r.locked),
        "moves on after the blend"
    );
    assert!(after.last().expect("references").1.position[0] > at[0]);
    assert_eq!(m.state(), PeerState::Ok);
}

/// A stale EE state (the controller is gone): the reference stops where it
/// is, the time counts as locked, and the health says why; fresh again, it
/// moves on from where it waited.
#[test]
fn a_stale_ee_state_holds_the_reference() {
    let mut m = machine(TimeMode::Wall);
    feed_at(&mut m, 5.0, Msg::Horizon(horizon(1, 5.0)));
    feed_at(
        &mut m,
        5.1,
        Msg::EeState(EeState {
            position: [0.01, 0.0, 0.0],
            ..ee(5100)
        }),
    );
    let moving = refs(&tick(&mut m, 5.1))[0];
    assert!(!moving.locked);
    // 0.3 s without EE state: held at the last reference, locked.
    let mut held = Vec::new();
    for k in 1..30 {
        let out = tick(&mut m, 5.1 + 0.01 * k as f64);
        held.extend(refs(&out));
        if let Some(h) = health(&out) {
            if k > 5 {
                assert_eq!(h.state, PeerState::Holding);
                assert_eq!(h.last_fault.map(|f| f.kind), Some(FaultKind::EeStale));
            }
        }
    }
    let last = held.last().copied().expect("references");
    assert!(last.locked && last.velocity == [0.0; 3]);
    // It followed the horizon until the state was 50 ms old (5.15 s), then
    // stood still there.
    assert!(
        (last.position[0] - 0.015).abs() < 1.5e-3,
        "{:?}",
        last.position
    );
    assert!(held[6..].iter().all(|r| r.position == last.position));
    assert!(last.t_cum > 0.2, "locked time counted: {}", last.t_cum);
    assert_eq!(m.state(), PeerState::Holding);
    // Fresh again: ok, and the reference continues from where it waited.
    feed_at(
        &mut m,
        5.41,
        Msg::EeState(EeState {
            position: last.position,
            ..ee(5410)
        }),
    );
    let r = refs(&tick(&mut m, 5.41))[0];
    assert!(
        !r.locked && (r.position[0] - last.position[0]).abs() <= 0.1 * 0.02 + 1e-9,
        "{r:?}"
    );
    assert_eq!(m.state(), PeerState::Ok);
}

#[test]
fn wall_clock_refuses_horizons_for_another_goal_from_the_future_or_out_of_order() {
    let mut m = machine(TimeMode::Wall);
    let g = ActiveGoal {
        goal_id: 2,
        goal: dtp_interfaces::Goal::at([0.1, 0.0, 0.0], 1.0),
        t_accepted: 5.0,
    };
    feed_at(&mut m, 5.0, Msg::GoalActive(g));
    feed_at(&mut m, 5.0, Msg::EeState(ee(5000)));
    let other_goal = Horizon {
        goal_id: 1,
        ..horizon(9, 5.0)
    };
    let future = Horizon {
        goal_id: 2,
        ..horizon(10, 50.0)
    };
    for h in [other_goal, future] {
        feed_at(&mut m, 5.0, Msg::Horizon(h));
    }
    assert_eq!(refs(&tick(&mut m, 5.01))[0].horizon_id, 0, "none adopted");
    let good = Horizon {
        goal_id: 2,
        ..horizon(3, 5.0)
    };
    feed_at(&mut m, 5.0, Msg::Horizon(good.clone()));
    let older = Horizon {
        goal_id: 2,
        ..horizon(4, 4.9)
    };
    feed_at(&mut m, 5.0, Msg::Horizon(older));
    assert_eq!(refs(&tick(&mut m, 5.02))[0].horizon_id, 3);
    let mut out = Vec::new();
    m.handle(
        5.02,
        Event::Query {
            id: 1,
            query: Query::NewestLock,
        },
        &mut out,
    );
    let h = m.health.report(5.02);
    assert_eq!(h.dropped.refused, 2);
    assert_eq!(h.dropped.out_of_order, 1);
}

#[test]
fn a_silent_planner_is_reported_while_the_last_horizon_is_followed() {
    let mut m = machine(TimeMode::Wall);
    feed_at(&mut m, 5.0, Msg::Horizon(horizon(1, 5.0)));
    feed_at(&mut m, 5.0, Msg::PlannerStatus(status(5.0, 1)));
    let mut last = None;
    for k in 0..150 {
        let now = 5.0 + 0.01 * k as f64;
        feed_at(
            &mut m,
            now,
            Msg::EeState(EeState {
                position: [0.1 * (now - 5.0), 0.0, 0.0],
                ..ee((now * 1e3) as u64)
            }),
        );
        let out = tick(&mut m, now);
        if let Some(h) = health(&out) {
            last = Some(h);
        }
    }
    let h = last.expect("health reports");
    assert_eq!(h.state, PeerState::Ok, "following the last horizon");
    assert_eq!(h.last_fault.map(|f| f.kind), Some(FaultKind::PlannerSilent));
}

/// One hostile-but-well-formed message: an EE state stamped far ahead, or
/// off the step grid, a status off the MPC grid or far ahead — dropped and
/// counted, never waited for; the run goes on as without it.
#[test]
fn lockstep_drops_messages_that_cannot_belong_to_the_current_step() {
    let run = |hostile: Option<Msg>| {
        let mut m = machine(TimeMode::Sim);
        let mut all = Vec::new();
        for k in 0..40 {
            if k == 10 {
                if let Some(h) = &hostile {
                    all.extend(feed(&mut m, h.clone()));
                }
            }
            if k == 15 {
                all.extend(feed(&mut m, Msg::PlannerStatus(status(0.0, 0))));
            }
            all.extend(feed(&mut m, Msg::EeState(ee(k))));
        }
        (all, m.health.report(0.0).dropped)
    };
    let (clean, _) = run(None);
    assert!(refs(&clean).len() > 10);
    for hostile in [
        Msg::EeState(ee(1_000_000_000)),
        Msg::EeState(EeState {
            t: 0.0105,
            ..ee(10)
        }),
        Msg::EeState(ee(5)),
        Msg::PlannerStatus(status(1e6, 0)),
        Msg::PlannerStatus(status(0.1234, 0)),
    ] {
        let (got, drops) = run(Some(hostile.clone()));
        assert_eq!(got, clean, "{hostile:?}");
        assert_eq!(drops.total(), 1, "{hostile:?}: {drops:?}");
    }
}
