//! Hostile-but-well-formed messages, and a flood of malformed ones, on every
//! key while the four peers run — in lockstep (what the arm did stays bit
//! for bit the in-process run's) and on the wall clock (no crash, no stall, the
//! motion completes, every torque finite and within the effort limits).
//! Real peer processes on loopback; the stranger is another zenoh session.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::sync::Mutex;
use std::time::Duration;

use dtp_interfaces::{
    EeState, Goal, Health, Horizon, HorizonKind, JointState, Keys, LockState, Msg, PlannerStatus,
    Reference, RunStatus, Topic, TorqueCommand,
};
use dtp_peer::zenoh::Wait;
use dtp_scenario::{PlantKind, Scenario};
use harness::{Run, Stream};

static SERIAL: Mutex<()> = Mutex::new(());

/// Well-formed messages that cannot belong to a run at `t` (s) — ahead of
/// the clock, behind the window, off the schedule's grid, of another goal,
/// duplicates — one or a few per key.
fn hostile(t: f64) -> Vec<Msg> {
    let home = [-0.4956, -0.1333, 0.2603];
    let ee = |t: f64| EeState::at_rest(t, home);
    let js = |t: f64, seq: u64| JointState {
        t,
        seq,
        q: dtp_robot::arm6::HOME_Q.to_vec().into(),
        qd: vec![0.0; 6].into(),
        tau: vec![0.0; 6].into(),
        interaction_force: [0.0; 3],
        interaction_torque: [0.0; 3],
    };
    let far = Reference {
        position: [home[0] + 0.5, home[1], home[2]],
        horizon_id: 1,
        ..Reference::holding(&ee(t))
    };
    let horizon = |id: u64, goal_id: u64| Horizon {
        id,
        goal_id,
        kind: HorizonKind::Plan,
        t: vec![t, t + 1.0],
        x: vec![[0.0; 9]; 2],
        rotation: None,
    };
    let status = |t: f64| PlannerStatus {
        t,
        goal_id: 1,
        horizon_id: 0,
        status: RunStatus::NoGoal,
        locked: false,
        estimated_ct: 0.03,
        computation_time: 0.0,
        t_cum_used: 0.0,
    };
    let lock = |t: f64| LockState {
        t,
        horizon_id: 1,
        locked: true,
        t_cum: 5.0,
    };
    let k = (t * 1e3).round() as u64;
    vec![
        Msg::JointState(js(1e6, 1_000_000_000)),
        Msg::JointState(js(0.005, 5)),
        Msg::JointState(js(t + 0.0005, k + 1)),
        Msg::Torque(TorqueCommand {
            t: 1e6,
            seq: 1_000_000_000,
            tau: vec![40.0; 6].into(),
        }),
        Msg::Torque(TorqueCommand {
            t: 0.0,
            seq: 0,
            tau: vec![40.0; 6].into(),
        }),
        Msg::EeState(ee(1e6)),
        Msg::EeState(ee(0.0005)),
        Msg::EeState(ee(0.001)),
        Msg::Reference(Reference { t: 1e6, ..far }),
        Msg::Reference(Reference { t: 0.001, ..far }),
        Msg::Reference(Reference { t: 0.003125, ..far }),
        Msg::Lock(lock(1e6)),
        Msg::Lock(lock(0.0001)),
        Msg::Horizon(horizon(3, 99)),
        Msg::Horizon(horizon(1, 1)),
        Msg::PlannerStatus(status(1e6)),
        Msg::PlannerStatus(status(0.0001)),
        Msg::PlannerStatus(status(0.2)),
    ]
}

/// Not one of these decodes.
const MALFORMED: [&[u8]; 10] = [
    b"garbage",
    b"{\"schema\": 2, \"t\": NaN}",
    b"{\"schema\": 3}",
    b"[]",
    b"{\"schema\": 2, \"t\": null, \"seq\": 0}",
    b"{\"schema\": 2, \"t\": 0, \"seq\": 0, \"tau\": [1e999]}",
    b"{\"schema\": 2, \"t\": 0, \"seq\": -1, \"tau\": [0,0,0,0,0,0]}",
    b"",
    b"{\"schema\": 2, \"t\": 0, \"position\": [0, 0], \"velocity\": [0,0,0], \"acceleration\": [0,0,0], \"quaternion_xyzw\": [0,0,0,1]}",
    b"\xff\xfe",
];

/// Puts every hostile message once and `per_key` malformed payloads on
/// every key of a topic; returns how many malformed were sent.
fn attack(session: &dtp_peer::zenoh::Session, t: f64, per_key: usize) -> usize {
    let keys = Keys::default();
    // A fresh session routes a put only once it knows the subscribers: wait
    // until every attacked key has one (all but the clock's).
    for topic in Topic::ALL {
        if matches!(topic, Topic::Disturbance | Topic::Clock) {
            continue;
        }
        let p = session
            .declare_publisher(topic.key_of(&keys, "sim"))
            .wait()
            .unwrap();
        let start = std::time::Instant::now();
        while !p.matching_status().wait().unwrap().matching() {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "no subscriber for {topic:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    for m in hostile(t) {
        let key = m.topic().key_of(&keys, "sim");
        session.put(key, m.encode().unwrap()).wait().unwrap();
    }
    let mut n = 0;
    for topic in Topic::ALL {
        if topic == Topic::Disturbance {
            continue; // the operator's key: a disturbance acts by design
        }
        let key = topic.key_of(&keys, "sim");
        for i in 0..per_key {
            // Blocking, not dropped on a full queue (a put's default): every
            // one must reach the peers to be counted, also when one link
            // carries them all (the four peers in one process).
            session
                .put(key.clone(), MALFORMED[i % MALFORMED.len()])
                .congestion_control(dtp_peer::zenoh::qos::CongestionControl::Block)
                .wait()
                .unwrap();
            n += 1;
        }
    }
    n
}

fn final_health(msgs: &[(std::time::Instant, Msg)]) -> std::collections::BTreeMap<String, Health> {
    let mut h = std::collections::BTreeMap::new();
    for (_, m) in msgs {
        if let Msg::Health(x) = m {
            h.insert(x.peer.clone(), x.clone());
        }
    }
    h
}

#[test]
fn lockstep_outcome_is_unchanged_by_hostile_and_malformed_messages() {
    lockstep_under_attack("hostile-lockstep", false);
}

/// The same with the four peers in one `dtp arm` process on one session
/// (`dtp up --one-process`), where they also hear each other locally.
#[test]
fn lockstep_outcome_in_one_process_is_unchanged_by_hostile_and_malformed_messages() {
    lockstep_under_attack("hostile-lockstep-one-process", true);
}

fn lockstep_under_attack(name: &str, one_process: bool) {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = harness::scratch(name);
    let mut sc = Scenario::builtin("interrupted").unwrap();
    sc.run_time = 3.0;
    let mut run = Run::new(&sc, &dir);
    let stream = Stream::new(&run.session, &[Topic::Health]);
    if one_process {
        run.start_arm();
    } else {
        for p in ["planner", "selector", "controller", "sim"] {
            run.start(p);
        }
    }
    run.observe();
    run.wait_until(1.0, Duration::from_secs(120));
    let stranger = dtp_peer::session::ZenohArgs::loopback(None, &[run.launch.ports[3]])
        .open()
        .unwrap();
    let t_attack = run.last_t();
    let sent = attack(&stranger, t_attack, 1000);
    assert!(sent >= 10_000);
    run.wait_until(sc.run_time, Duration::from_secs(120));
    // Health reports come every 0.5 s: wait until they show the drops.
    let counted = |h: &std::collections::BTreeMap<String, Health>| {
        let malformed: u64 = h.values().map(|x| x.dropped.malformed).sum();
        let other: u64 = h
            .values()
            .map(|x| x.dropped.total() - x.dropped.malformed)
            .sum();
        (malformed, other)
    };
    let start = std::time::Instant::now();
    while counted(&final_health(&stream.snapshot())).0 < sent as u64
        && start.elapsed() < Duration::from_secs(10)
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let rec = run.finish_at(sc.run_time);
    // What the peers did: the simulator's joint states, bit for bit those of
    // the same machines wired in one process (the observer also recorded the
    // stranger's forged joint states: their seqs are skipped).
    let mut bus = dtp_scenario::runner::Bus::new(
        dtp_scenario::runner::scenario_machines(&sc, PlantKind::Arm).unwrap(),
    );
    bus.run(|_| {});
    let want = &bus.recording.joints;
    let k = (t_attack * 1e3).round() as u64;
    let forged = [5, 1_000_000_000, k + 1];
    let end = (sc.run_time * 1e3).round() as u64;
    let mut compared = 0;
    for (seq, js) in want.range(..=end) {
        if forged.contains(seq) {
            continue;
        }
        let got = rec
            .joints
            .get(seq)
            .unwrap_or_else(|| panic!("joint state {seq} missing"));
        assert_eq!((&got.q, &got.qd), (&js.q, &js.qd), "joint state {seq}");
        compared += 1;
    }
    assert!(compared as u64 >= end - 3);
    // Every peer dropped and counted what it got.
    let h = final_health(&stream.snapshot());
    let (malformed, other) = counted(&h);
    eprintln!(
        "drops by peer: {:?}",
        h.iter().map(|(p, x)| (p, x.dropped)).collect::<Vec<_>>()
    );
    // Each malformed payload reaches every subscriber of its key (more
    // than one for some keys); each is dropped.
    assert!(
        malformed >= sent as u64,
        "malformed drops counted: {malformed} of {sent} sent"
    );
    assert!(other >= 10, "hostile drops counted: {other}");
}

#[test]
fn wall_clock_survives_hostile_and_malformed_messages_and_keeps_torques_in_limits() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = harness::scratch("hostile-wall");
    let mut sc = Scenario::builtin("free").unwrap();
    sc.run_time = 60.0;
    let mut run = Run::new_wall(&sc, sc.params(), &dir);
    let stream = Stream::new(
        &run.session,
        &[
            Topic::Torque,
            Topic::JointState,
            Topic::EeState,
            Topic::Health,
        ],
    );
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    stream.wait_joint_t(3.0, Duration::from_secs(60));
    let stranger = dtp_peer::session::ZenohArgs::loopback(None, &[run.launch.ports[3]])
        .open()
        .unwrap();
    let t = stream.last_joint_t();
    attack(&stranger, t, 1000);
    // Goal queries with garbage: answered, not fatal.
    let replies: Vec<dtp_interfaces::GoalReply> = dtp_peer::link::query(
        &stranger,
        &Keys::default().goal(),
        Some(&dtp_interfaces::Clock { t: 1.0 }),
        Duration::from_secs(5),
    )
    .unwrap();
    assert!(replies
        .iter()
        .any(|r| !r.accepted && r.reason.starts_with("malformed")));
    let far: Vec<dtp_interfaces::GoalReply> = dtp_peer::link::query(
        &stranger,
        &Keys::default().goal(),
        Some(&Goal::at([0.0, 0.3, 0.6], 0.3)),
        Duration::from_secs(5),
    )
    .unwrap();
    assert!(far.iter().all(|r| !r.accepted));
    // The motion completes (later than 10 s if the load made the sim stop).
    stream.wait_reached(sc.target_offset, 1e-3, Duration::from_secs(60));
    for p in run.procs.values_mut() {
        assert!(p.exited().is_none(), "{} died", p.name);
    }
    let msgs = stream.snapshot();
    stream.dump();
    run.stop_all();
    let effort: Vec<f64> = dtp_robot::arm6::load()
        .unwrap()
        .joints()
        .iter()
        .map(|j| j.effort_limit)
        .collect();
    let mut worst: f64 = 0.0;
    for (_, m) in &msgs {
        let tau = match m {
            Msg::Torque(t) if t.seq < 1_000_000 && t.tau[..] != [40.0; 6] => &t.tau,
            Msg::JointState(j) => &j.tau,
            _ => continue,
        };
        for (i, v) in tau.iter().enumerate() {
            assert!(v.is_finite(), "non-finite torque");
            worst = worst.max(v.abs() / effort[i]);
        }
    }
    assert!(
        worst <= 1.0 + 1e-12,
        "torque at {worst} of its effort limit"
    );
    // The motion completed.
    let ee: Vec<EeState> = msgs
        .iter()
        .filter_map(|(_, m)| match m {
            Msg::EeState(e) => Some(*e),
            _ => None,
        })
        .collect();
    let start = ee.first().unwrap().position;
    let last = ee.last().unwrap().position;
    let err: f64 = (0..3)
        .map(|i| (last[i] - start[i] - sc.target_offset[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 1e-3, "final error {err} m");
    let h = final_health(&msgs);
    eprintln!(
        "drops by peer: {:?}",
        h.iter().map(|(p, x)| (p, x.dropped)).collect::<Vec<_>>()
    );
    assert!(h.values().map(|x| x.dropped.malformed).sum::<u64>() >= 8_000);
}
