//! The planner machine driven with message sequences, no zenoh: goals,
//! lockstep windows and what they wait for, repeats, late joins, restarts,
//! and the wall-clock computation time.

use super::*;
use crate::PlannerConfig;
use dtp_interfaces::{FaultKind, PeerState};

fn timing() -> Timing {
    Timing {
        planner_latency: 0.015,
        ..Timing::default()
    }
}

const GOAL: ScheduledGoal = ScheduledGoal {
    t: 0.0,
    target: [0.2, -0.2, 0.05],
    duration: Some(10.0),
    orientation: None,
    relative: true,
};

fn machine(mode: TimeMode, goals: &[ScheduledGoal]) -> PlannerMachine {
    let core = Planner::new(&PlannerConfig::default()).expect("planner");
    PlannerMachine::new(core, &timing(), mode, goals, &PlannerSafety::default())
}

fn ee(k: u64) -> EeState {
    EeState::at_rest(k as f64 * 1e-3, [0.0; 3])
}

fn lock(t_us: u64, horizon_id: u64) -> LockState {
    LockState {
        t: secs(t_us),
        horizon_id,
        locked: false,
        t_cum: 0.0,
    }
}

fn handle(m: &mut PlannerMachine, now: f64, ev: Event) -> Vec<Action> {
    let mut out = Vec::new();
    m.handle(now, ev, &mut out);
    out
}

fn feed(m: &mut PlannerMachine, msg: Msg) -> Vec<Msg> {
    handle(m, 0.0, Event::Message(msg))
        .iter()
        .filter_map(|a| a.published().cloned())
        .collect()
}

fn statuses(out: &[Msg]) -> Vec<PlannerStatus> {
    out.iter()
        .filter_map(|m| match m {
            Msg::PlannerStatus(s) => Some(s.clone()),
            _ => None,
        })
        .collect()
}

fn horizons(out: &[Msg]) -> Vec<Horizon> {
    out.iter()
        .filter_map(|m| match m {
            Msg::Horizon(h) => Some(h.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn start_asks_the_selector_for_its_lock_state_and_the_active_goal() {
    let mut m = machine(TimeMode::Sim, &[]);
    let out = handle(&mut m, 0.0, Event::Start);
    assert_eq!(
        out,
        vec![
            Action::Ask(Service::NewestLock),
            Action::Ask(Service::ActiveGoal)
        ]
    );
}

#[test]
fn lockstep_reports_no_goal_at_every_instant_before_the_first_goal() {
    let mut m = machine(TimeMode::Sim, &[]);
    // The run at 0 waits for the lock state of tick 0.
    assert!(feed(&mut m, Msg::EeState(ee(0))).is_empty());
    let st = statuses(&feed(&mut m, Msg::Lock(lock(0, 0))));
    assert_eq!(st.len(), 1);
    assert_eq!((st[0].t, st[0].status), (0.0, RunStatus::NoGoal));
    // No instant in windows 1..199; the next at 0.2 s (window 199).
    for k in 1..199 {
        assert!(feed(&mut m, Msg::EeState(ee(k))).is_empty(), "window {k}");
    }
    feed(&mut m, Msg::Lock(lock(200_000, 0)));
    let st = statuses(&feed(&mut m, Msg::EeState(ee(199))));
    assert_eq!((us(st[0].t), st[0].status), (200_000, RunStatus::NoGoal));
}

#[test]
fn a_scripted_goal_is_adopted_and_planned_once_the_lock_state_is_here() {
    let mut m = machine(TimeMode::Sim, &[GOAL]);
    let out = feed(&mut m, Msg::EeState(ee(0)));
    // The goal is adopted at once (relative to the first position) ...
    match out.as_slice() {
        [Msg::GoalActive(a)] => {
            assert_eq!(a.goal_id, 1);
            assert_eq!(a.goal.target, GOAL.target);
        }
        other => panic!("{other:?}"),
    }
    // ... and the run at 0 goes out with the lock state of tick 0.
    let out = feed(&mut m, Msg::Lock(lock(0, 0)));
    let (h, st) = (horizons(&out), statuses(&out));
    assert_eq!(h.len(), 1);
    assert_eq!((h[0].id, h[0].goal_id), (1, 1));
    assert_eq!(st[0].status, RunStatus::Solved);
    assert_eq!(st[0].horizon_id, 1);
    assert_eq!(
        st[0].computation_time, 0.015,
        "lockstep: the modelled latency"
    );
    assert!(
        matches!(out.as_slice(), [Msg::Horizon(_), Msg::PlannerStatus(_)]),
        "the horizon goes out before its status"
    );
    // A repeat of window 0 gets the same outcome again; an older one nothing.
    assert_eq!(feed(&mut m, Msg::EeState(ee(0))), out);
}

#[test]
fn later_windows_wait_behind_a_run_and_are_processed_in_order() {
    let mut m = machine(TimeMode::Sim, &[GOAL]);
    feed(&mut m, Msg::EeState(ee(0)));
    // EE states of later windows arrive while the run at 0 waits.
    for k in 1..5 {
        assert!(feed(&mut m, Msg::EeState(ee(k))).is_empty());
    }
    let out = feed(&mut m, Msg::Lock(lock(0, 0)));
    assert_eq!(statuses(&out).len(), 1, "windows 1..4 hold no MPC instant");
    // Window 199 (holding the instant 0.2 s) runs with the tick at 0.2 s.
    for k in 5..199 {
        feed(&mut m, Msg::EeState(ee(k)));
    }
    assert!(feed(&mut m, Msg::EeState(ee(199))).is_empty());
    let out = feed(&mut m, Msg::Lock(lock(200_000, 1)));
    let st = statuses(&out);
    assert_eq!(
        (us(st[0].t), st[0].status, st[0].horizon_id),
        (200_000, RunStatus::Solved, 2)
    );
}

#[test]
fn a_planner_that_joins_late_reports_the_instants_it_missed() {
    // Every MPC instant gets exactly one status: joining with the EE state
    // of t = 1 s (whose window is (1, 1.001] s), the instants up to 1 s
    // inclusive are missed (the one at 1 s belongs to the window before),
    // the later ones run.
    for join in [1000, 1001] {
        let mut m = machine(TimeMode::Sim, &[]);
        let mut all = Vec::new();
        for k in join..=1250u64 {
            all.extend(feed(&mut m, Msg::EeState(ee(k))));
            let t_us = k * 1000;
            for tick in [t_us, t_us + 1000] {
                if tick % 3125 == 0 {
                    all.extend(feed(&mut m, Msg::Lock(lock(tick, 0))));
                }
            }
        }
        let got: Vec<(u64, RunStatus)> =
            statuses(&all).iter().map(|s| (us(s.t), s.status)).collect();
        let want: Vec<(u64, RunStatus)> = (0..=6u64)
            .map(|j| {
                let p = j * 200_000;
                (
                    p,
                    if p <= 1_000_000 {
                        RunStatus::Missed
                    } else {
                        RunStatus::NoGoal
                    },
                )
            })
            .collect();
        assert_eq!(got, want, "joined at EE state {join}");
    }
}

#[test]
fn a_restarted_planner_resumes_the_goal_and_continues_the_horizon_ids() {
    let mut m = machine(TimeMode::Sim, &[GOAL]);
    handle(&mut m, 0.0, Event::Start);
    handle(&mut m, 0.0, Event::Answer(Reply::Lock(lock(2_996_875, 14))));
    let active = ActiveGoal {
        goal_id: 3,
        goal: Goal::at([0.2, -0.2, 0.05], 10.0),
        t_accepted: 0.5,
    };
    handle(&mut m, 0.0, Event::Answer(Reply::ActiveGoal(active)));
    // Back in at 3 s: the goal is resumed (same id, same final time) and
    // the scripted goal from t = 0 is not adopted again.
    let out = feed(&mut m, Msg::EeState(ee(2999)));
    let goals: Vec<&Msg> = out
        .iter()
        .filter(|m| matches!(m, Msg::GoalActive(_)))
        .collect();
    assert_eq!(goals, vec![&Msg::GoalActive(active)]);
    let out = feed(&mut m, Msg::Lock(lock(3_000_000, 14)));
    let h = horizons(&out);
    assert_eq!((h[0].id, h[0].goal_id), (15, 3));
    assert!(
        (h[0].t.last().copied().unwrap_or(0.0) - 10.5).abs() < 1e-9,
        "t_f kept"
    );
}

#[test]
fn goal_queries_wait_for_a_state_and_are_answered_with_a_reason() {
    let mut m = machine(TimeMode::Sim, &[]);
    let goal = Goal::at([0.1, 0.0, 0.0], 5.0);
    let q = |id, g: Result<Goal, String>| Event::Query {
        id,
        query: Query::SubmitGoal(g),
    };
    let out = handle(&mut m, 0.0, q(1, Ok(goal)));
    assert!(out.is_empty(), "no EE state yet: the query waits");
    let out = handle(&mut m, 0.0, Event::Message(Msg::EeState(ee(0))));
    let reply = out.iter().find_map(|a| match a {
        Action::Reply {
            to: 1,
            reply: Some(Reply::Goal(r)),
        } => Some(r.clone()),
        _ => None,
    });
    assert!(reply.is_some_and(|r| r.accepted && r.goal_id == 1));
    let out = handle(&mut m, 0.0, q(2, Err("target: missing".into())));
    assert!(
        matches!(out.as_slice(), [Action::Reply { to: 2, reply: Some(Reply::Goal(r)) }]
        if !r.accepted && r.reason == "malformed: target: missing")
    );
    let far = Goal::at([1.0, 0.0, 0.0], 0.5);
    let out = handle(&mut m, 0.0, q(3, Ok(far)));
    let r = out.iter().find_map(|a| match a {
        Action::Reply {
            to: 3,
            reply: Some(Reply::Goal(r)),
        } => Some(r.clone()),
        _ => None,
    });
    assert!(r.is_some_and(|r| !r.accepted && r.reason.starts_with("unreachable in time")));
    let out = handle(
        &mut m,
        0.0,
        Event::Query {
            id: 4,
            query: Query::ShowGoal,
        },
    );
    assert!(
        matches!(out.as_slice(), [Action::Reply { to: 4, reply: Some(Reply::Goal(r)) }]
        if r.accepted && r.goal_id == 1 && r.goal == Some(goal))
    );
}

/// A goal without a duration: the reply and `goal/active` say the duration
/// chosen, counted from the next MPC instant, and the first horizon, planned
/// there, ends at the final time the reply promised.
#[test]
fn a_time_optimal_goal_is_answered_with_the_duration_chosen() {
    let mut m = machine(TimeMode::Sim, &[]);
    feed(&mut m, Msg::EeState(ee(0)));
    feed(&mut m, Msg::Lock(lock(0, 0)));
    let goal = Goal {
        duration: None,
        ..Goal::at([0.2, -0.2, 0.05], 1.0)
    };
    let out = handle(
        &mut m,
        0.0,
        Event::Query {
            id: 1,
            query: Query::SubmitGoal(Ok(goal)),
        },
    );
    let r = out
        .iter()
        .find_map(|a| match a {
            Action::Reply {
                to: 1,
                reply: Some(Reply::Goal(r)),
            } => Some(r.clone()),
            _ => None,
        })
        .expect("a reply");
    assert!(r.accepted, "{r:?}");
    let d = r
        .goal
        .and_then(|g| g.duration)
        .expect("the duration chosen");
    let mut tm = crate::MinTimeSolver::new(&crate::MinTimeConfig::default()).expect("tmin");
    // The next instant is 0.2 s; its horizon starts t_ct = 0.03 s later.
    let shortest = tm
        .solve(&[0.0; 9], 0.23, goal.target)
        .expect("shortest")
        .duration;
    assert!((d - (0.23 + shortest)).abs() < 1e-9, "{d} vs {shortest}");
    let active = out.iter().find_map(|a| match a.published() {
        Some(Msg::GoalActive(a)) => Some(*a),
        _ => None,
    });
    assert_eq!(active.map(|a| a.goal.duration), Some(Some(d)));
    for k in 1..200 {
        feed(&mut m, Msg::EeState(ee(k)));
    }
    let out = feed(&mut m, Msg::Lock(lock(200_000, 0)));
    let h = horizons(&out);
    assert_eq!(h.len(), 1);
    assert!((h[0].t[11] - d).abs() < 1e-12);
}

fn published(out: &[Action]) -> Vec<Msg> {
    out.iter().filter_map(|a| a.published().cloned()).collect()
}

/// Wall clock: the polls a tick at `now` sends (asserted: the EE state
/// and the lock state, each waiting as long as its state may be old).
fn tick_polls(m: &mut PlannerMachine, now: f64) -> Vec<Msg> {
    let out = handle(m, now, Event::Tick);
    let polls: Vec<&Action> = out
        .iter()
        .filter(|a| matches!(a, Action::Poll { .. }))
        .collect();
    let safety = PlannerSafety::default();
    assert_eq!(
        polls,
        [
            &Action::Poll {
                service: Service::NewestEe,
                timeout: safety.ee_timeout
            },
            &Action::Poll {
                service: Service::NewestLock,
                timeout: safety.lock_timeout
            }
        ]
    );
    published(&out)
}

/// Wall clock: the tick's polls answered (`None`: nobody answered) and over
/// at `done`; what that published (the run's horizon), then what
/// `after_tick` at `after` published (the run's status).
fn polls_over(
    m: &mut PlannerMachine,
    done: f64,
    ee: Option<EeState>,
    lock: Option<LockState>,
    after: f64,
) -> (Vec<Msg>, Vec<Msg>) {
    let mut out = Vec::new();
    if let Some(e) = ee {
        out.extend(handle(m, done, Event::Answer(Reply::Ee(e))));
    }
    out.extend(handle(m, done, Event::Polled(Service::NewestEe)));
    assert!(
        horizons(&published(&out)).is_empty(),
        "the run waits for both polls"
    );
    if let Some(l) = lock {
        out.extend(handle(m, done, Event::Answer(Reply::Lock(l))));
    }
    out.extend(handle(m, done, Event::Polled(Service::NewestLock)));
    let mut status = Vec::new();
    m.after_tick(after, &mut status);
    (published(&out), published(&status))
}

#[test]
fn wall_clock_polls_its_inputs_at_each_tick_and_measures_the_computation_time_from_tick_to_horizon()
{
    let mut m = machine(TimeMode::Wall, &[GOAL]);
    assert_eq!(m.tick_period(), Some(0.2));
    assert!(m.subscriptions().is_empty(), "woken by its ticks only");
    assert!(statuses(&tick_polls(&mut m, 0.1)).is_empty());
    // The polls come back 1 ms after the tick; the horizon is out at 4 ms.
    let (out, status) = polls_over(&mut m, 0.101, Some(ee(100)), Some(lock(98_000, 0)), 0.104);
    let h = horizons(&out);
    assert_eq!(
        h.len(),
        1,
        "the scripted goal, adopted at the first polled state, is planned at once"
    );
    assert!(
        statuses(&out).is_empty(),
        "the status waits for the computation time"
    );
    match status.as_slice() {
        [Msg::PlannerStatus(s)] => {
            assert_eq!(s.status, RunStatus::Solved);
            assert!((s.t - 0.1).abs() < 1e-12, "the run is the tick's");
            assert!(
                (s.computation_time - 0.004).abs() < 1e-9,
                "from the tick, polls included"
            );
            assert_eq!(s.estimated_ct, 0.03, "the run assumed the initial estimate");
        }
        other => panic!("{other:?}"),
    }
    tick_polls(&mut m, 0.3);
    let (_, status) = polls_over(&mut m, 0.3005, Some(ee(300)), Some(lock(298_000, 1)), 0.301);
    match status.as_slice() {
        [Msg::PlannerStatus(s)] => {
            assert!(
                (s.estimated_ct - 0.004).abs() < 1e-9,
                "the estimate learnt it"
            )
        }
        other => panic!("{other:?}"),
    }
    // A tick while the last tick's polls are out is skipped; the run, when
    // they are over, is the earlier tick's.
    tick_polls(&mut m, 0.5);
    let out = handle(&mut m, 0.7, Event::Tick);
    assert!(
        !out.iter().any(|a| matches!(a, Action::Poll { .. })),
        "{out:?}"
    );
    let (_, status) = polls_over(&mut m, 0.701, Some(ee(700)), Some(lock(698_000, 1)), 0.702);
    match status.as_slice() {
        [Msg::PlannerStatus(s)] => assert!((s.t - 0.5).abs() < 1e-12),
        other => panic!("{other:?}"),
    }
    // An answer with no poll of ours out is dropped and counted.
    let before = m.health.report(0.8).dropped.out_of_order;
    handle(&mut m, 0.8, Event::Answer(Reply::Ee(ee(800))));
    assert_eq!(m.health.report(0.8).dropped.out_of_order, before + 1);
}

/// The planner never plans from a stale EE or lock state: nobody answered
/// its poll (the controller answers only while its joint states are fresh).
/// The run is reported `skipped`, the health says why, and planning resumes
/// when the inputs are back. An answer's stamp does not make it stale (the
/// sim's time is its step count, behind the wall clock on a loaded host).
#[test]
fn wall_clock_skips_runs_on_stale_inputs() {
    let cases = [
        (None, Some(lock(200_000, 0)), FaultKind::EeStale),
        (Some(ee(200)), None, FaultKind::LockStale),
        (None, None, FaultKind::EeStale),
    ];
    for (i, (e, l, kind)) in cases.into_iter().enumerate() {
        let mut m = machine(TimeMode::Wall, &[GOAL]);
        tick_polls(&mut m, 0.0);
        let (out, _) = polls_over(&mut m, 0.001, Some(ee(0)), Some(lock(0, 0)), 0.002);
        assert_eq!(
            horizons(&out).len(),
            1,
            "case {i}: planned from fresh inputs"
        );
        tick_polls(&mut m, 0.2);
        let (out, status) = polls_over(&mut m, 0.25, e, l, 0.251);
        assert!(
            horizons(&out).is_empty(),
            "case {i}: no plan from a stale state"
        );
        let st = statuses(&status);
        assert_eq!(st[0].status, RunStatus::Skipped, "case {i}");
        assert_eq!(st[0].computation_time, 0.0);
        let h = m.health.report(0.25);
        assert_eq!(h.state, PeerState::Holding, "case {i}");
        assert_eq!(h.last_fault.map(|f| f.kind), Some(kind), "case {i}");
        // Back: it plans, from states stamped 0.1 s behind the clock too.
        tick_polls(&mut m, 0.4);
        let (out, _) = polls_over(&mut m, 0.401, Some(ee(300)), Some(lock(300_000, 0)), 0.402);
        assert_eq!(horizons(&out).len(), 1, "case {i}");
        assert_eq!(m.state(), PeerState::Ok);
    }
}

/// On the wall clock a goal query polls an EE state of its own and is
/// answered from it; if the controller does not answer, from the newest
/// state known, and with none known it waits for the next poll.
#[test]
fn wall_clock_goal_queries_are_answered_from_a_polled_state() {
    let goal = Goal {
        target: [0.1, 0.0, 0.0],
        duration: Some(5.0),
        orientation: None,
    };
    let submit = |m: &mut PlannerMachine, now: f64, id: QueryId| {
        let out = handle(
            m,
            now,
            Event::Query {
                id,
                query: Query::SubmitGoal(Ok(goal)),
            },
        );
        assert_eq!(
            out,
            [Action::Poll {
                service: Service::NewestEe,
                timeout: PlannerSafety::default().ee_timeout
            }],
            "no answer before a state is polled"
        );
    };
    let accepted = |out: &[Action], id: QueryId| {
        out.iter().any(|a| {
            matches!(a, Action::Reply { to, reply: Some(Reply::Goal(r)) } if *to == id && r.accepted)
        })
    };
    let mut m = machine(TimeMode::Wall, &[]);
    // Nobody answers and no state is known: it waits.
    submit(&mut m, 0.05, 1);
    let out = handle(&mut m, 0.1, Event::Polled(Service::NewestEe));
    assert!(
        !out.iter().any(|a| matches!(a, Action::Reply { .. })),
        "{out:?}"
    );
    // The next tick's poll brings one: answered, and that tick plans it.
    tick_polls(&mut m, 0.2);
    let mut out = handle(&mut m, 0.201, Event::Answer(Reply::Ee(ee(200))));
    assert!(accepted(&out, 1), "{out:?}");
    out.extend(handle(&mut m, 0.201, Event::Polled(Service::NewestEe)));
    out.extend(handle(
        &mut m,
        0.201,
        Event::Answer(Reply::Lock(lock(199_000, 0))),
    ));
    out.extend(handle(&mut m, 0.201, Event::Polled(Service::NewestLock)));
    assert_eq!(horizons(&published(&out)).len(), 1);
    // A state is known; the controller does not answer: answered from it.
    m.after_tick(0.202, &mut Vec::new());
    submit(&mut m, 0.25, 2);
    let out = handle(&mut m, 0.3, Event::Polled(Service::NewestEe));
    assert!(accepted(&out, 2), "{out:?}");
    // A tick during a goal query's poll takes it over: one run, with the
    // lock state polled as well.
    submit(&mut m, 0.35, 3);
    let out = handle(&mut m, 0.4, Event::Tick);
    assert_eq!(
        out.iter()
            .filter(|a| matches!(a, Action::Poll { .. }))
            .collect::<Vec<_>>(),
        [&Action::Poll {
            service: Service::NewestLock,
            timeout: PlannerSafety::default().lock_timeout
        }]
    );
    let (out, status) = polls_over(&mut m, 0.401, Some(ee(400)), Some(lock(399_000, 1)), 0.402);
    assert_eq!(horizons(&out).len(), 1);
    assert_eq!(statuses(&status)[0].t, 0.4);
}

/// Hostile-but-well-formed messages in lockstep (an EE state stamped far
/// ahead or off the grid, lock states far ahead or off the grid) are dropped
/// and counted; the run is as without them.
#[test]
fn lockstep_drops_messages_that_cannot_belong_to_the_current_step() {
    let run = |hostile: Option<Msg>| {
        let mut m = machine(TimeMode::Sim, &[GOAL]);
        let mut all = Vec::new();
        for k in 0..201 {
            if k == 100 {
                if let Some(h) = &hostile {
                    all.extend(feed(&mut m, h.clone()));
                }
            }
            all.extend(feed(&mut m, Msg::EeState(ee(k))));
            let t_us = k * 1000;
            if t_us % 3125 == 0 || k == 0 {
                all.extend(feed(&mut m, Msg::Lock(lock(t_us, 1))));
            }
        }
        // The tick at 0.2 s (on both grids).
        all.extend(feed(&mut m, Msg::Lock(lock(200_000, 1))));
        (all, m.health.report(0.0).dropped)
    };
    let (clean, _) = run(None);
    assert_eq!(horizons(&clean).len(), 2, "runs at 0 and 0.2 s");
    for hostile in [
        Msg::EeState(ee(1_000_000_000)),
        Msg::EeState(EeState {
            t: 0.1005,
            ..ee(100)
        }),
        Msg::Lock(lock(1_000_000_000, 1)),
        Msg::Lock(LockState {
            t: 0.1001,
            ..lock(0, 1)
        }),
    ] {
        let (got, drops) = run(Some(hostile.clone()));
        assert_eq!(got, clean, "{hostile:?}");
        assert_eq!(drops.total(), 1, "{hostile:?}");
    }
}

/// Lockstep EE states 0..=`last` but `lost`, with the selector's lock states
/// (320 Hz ticks and the instants), as the chain delivers them, state
/// `repeat` twice (a stalled chain repeating its step) and a stranger's
/// state `s` just before state `k` for each `(k, s)` of `strangers`: what
/// the planner published, and its drops.
fn lockstep_run(
    goals: &[ScheduledGoal],
    last: u64,
    lost: std::ops::Range<u64>,
    repeat: Option<u64>,
    strangers: &[(u64, u64)],
) -> (Vec<Msg>, dtp_interfaces::Drops) {
    let mut m = machine(TimeMode::Sim, goals);
    let mut all = Vec::new();
    for k in 0..=last {
        for (_, s) in strangers.iter().filter(|(at, _)| *at == k) {
            feed(&mut m, Msg::EeState(ee(*s)));
        }
        if !lost.contains(&k) {
            all.extend(feed(&mut m, Msg::EeState(ee(k))));
            if repeat == Some(k) {
                all.extend(feed(&mut m, Msg::EeState(ee(k))));
            }
        }
        let t_us = k * 1000;
        for tick in [t_us, t_us + 1000] {
            if tick % 3125 == 0 || tick % 200_000 == 0 {
                all.extend(feed(&mut m, Msg::Lock(lock(tick, 1))));
            }
        }
    }
    (all, m.health.report(0.0).dropped)
}

fn outcome_at(out: &[Msg], t_us: u64) -> Option<RunStatus> {
    statuses(out)
        .iter()
        .find(|s| us(s.t) == t_us)
        .map(|s| s.status)
}

#[test]
fn lockstep_bridges_lost_ee_states_once_the_chain_repeats_and_reports_the_instants_missed() {
    let (clean, drops) = lockstep_run(&[GOAL], 450, 0..0, None, &[]);
    assert_eq!(drops.total(), 0);
    assert_eq!(horizons(&clean).len(), 3, "runs at 0, 0.2 and 0.4 s");
    // States lost: the later ones are kept, not used (a state ahead of the
    // next window, seen once, may be a stranger's), so nothing more is
    // planned.
    let (got, _) = lockstep_run(&[GOAL], 450, 150..153, None, &[]);
    assert_eq!(horizons(&got).len(), 1);
    // The chain stalls where the selector waits on the planner (at the
    // instant 0.2 s plus the latency) and repeats its step: the lost windows
    // hold no instant, so the kept states give the very same run.
    let (got, drops) = lockstep_run(&[GOAL], 450, 150..153, Some(215), &[]);
    assert_eq!(got, clean);
    assert_eq!(drops.total(), 0);
    // The state of the window holding the instant 0.2 s lost too: that
    // instant is reported missed, the run goes on and plans at 0.4 s.
    let (got, drops) = lockstep_run(&[GOAL], 450, 150..200, Some(215), &[]);
    assert_eq!(outcome_at(&clean, 200_000), Some(RunStatus::Solved));
    assert_eq!(outcome_at(&got, 200_000), Some(RunStatus::Missed));
    assert_eq!(outcome_at(&got, 400_000), Some(RunStatus::Solved));
    assert_eq!(drops.total(), 0);
    // More than a second of states lost: refused however often seen (a
    // state from another run, not a gap).
    let (got, drops) = lockstep_run(&[GOAL], 1250, 100..1150, Some(1150), &[]);
    assert_eq!(outcome_at(&got, 200_000), None);
    assert!(drops.out_of_step >= 102, "{drops:?}");
    // A scripted goal falls in the lost windows: refused, not planned from
    // elsewhere.
    let late = ScheduledGoal { t: 0.151, ..GOAL };
    let (got, drops) = lockstep_run(&[late], 450, 150..153, Some(215), &[]);
    assert!(horizons(&got).is_empty());
    assert!(drops.out_of_step > 0);
    // A stranger's state ahead, seen once, then the chain's own: dropped and
    // counted, the same run.
    let (got, drops) = lockstep_run(&[GOAL], 450, 0..0, None, &[(100, 130)]);
    assert_eq!(got, clean);
    assert_eq!(drops.out_of_step, 1);
    // A stranger's state far ahead, then states lost and the chain stalled:
    // the chain's kept states replace the stranger's, and the run recovers.
    let (got, drops) = lockstep_run(&[GOAL], 450, 150..153, Some(215), &[(100, 600)]);
    assert_eq!(got, clean);
    assert_eq!(drops.out_of_step, 1);
}
