//! Issue 12 in closed loop on the arm: the controller's momentum observer
//! against the simulator's true interaction force, the plant-mismatch
//! scenarios, and the contact trigger against the distance one in `bump`.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_interfaces::{EeState, JointState, Schedule};
use dtp_scenario::runner::{scenario_machines, Bus};
use dtp_scenario::{summarize, trace_from_lockstep, PlantKind, Scenario, Summary, Trace};
use dtp_selector::Trigger;

const K: f64 = 900.0;
const D_MAX: f64 = 0.05;
/// The observer's gain K_O (default), 1/s.
const K_O: f64 = 50.0;

struct Run {
    summary: Summary,
    trace: Trace,
    /// Per sim step k: the sim's state k and the EE state the controller
    /// published for it.
    steps: Vec<(JointState, EeState)>,
}

fn run(sc: &Scenario) -> Run {
    sc.validate().unwrap();
    let mut bus = Bus::new(scenario_machines(sc, PlantKind::Arm).unwrap());
    bus.run(|_| {});
    let sched = Schedule::new(&sc.params().timing);
    let trace = trace_from_lockstep(sc, PlantKind::Arm, &sched, &bus.recording).unwrap();
    let rec = bus.recording;
    let steps = rec
        .ee
        .iter()
        .filter_map(|e| {
            let k = sched.step_of(e.t);
            rec.joints.get(&k).map(|j| (j.clone(), *e))
        })
        .collect();
    Run {
        summary: summarize(&trace),
        trace,
        steps,
    }
}

fn scenario(name: &str, trigger: Trigger, f_contact: Option<f64>) -> Scenario {
    let mut sc = Scenario::builtin(name).unwrap();
    sc.selector.trigger = trigger;
    if let Some(f) = f_contact {
        sc.selector.f_contact = f;
        sc.selector.f_release = None;
    }
    sc
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]])
}

/// How the estimate compares with the sim's true force:
/// - `raw`: the largest |F̂ − F|;
/// - `lagged`: the largest |F̂ − F_lag|, F_lag the true force through the
///   observer's ideal response, a first-order lag of 1/K_O (trapezoid rule,
///   computed here from the truth alone), leaving out the 50 ms after each
///   scripted release (the force jumps to zero within a step, where the
///   samples cannot say what the integral was);
/// - `delay_ms`: the shift d (0…60 ms) that makes F(t − d) closest to F̂ (RMS).
struct Accuracy {
    raw: f64,
    lagged: f64,
    delay_ms: usize,
    peak_true: f64,
}

fn accuracy(sc: &Scenario, steps: &[(JointState, EeState)]) -> Accuracy {
    let dt = steps[1].0.t - steps[0].0.t;
    let a = 0.5 * K_O * dt;
    let mut lag = [0.0; 3];
    let mut prev = [0.0; 3];
    let (mut raw, mut lagged, mut peak_true) = (0.0f64, 0.0f64, 0.0f64);
    let est: Vec<[f64; 3]> = steps
        .iter()
        .map(|(_, e)| {
            e.estimated_force
                .expect("the controller publishes an estimate")
        })
        .collect();
    for (i, (js, _)) in steps.iter().enumerate() {
        let f = js.interaction_force;
        for c in 0..3 {
            lag[c] = ((1.0 - a) * lag[c] + a * (f[c] + prev[c])) / (1.0 + a);
        }
        prev = f;
        raw = raw.max(dist(est[i], f));
        let after_release = sc
            .disturbances
            .iter()
            .any(|d| js.t >= d.t_end - 1e-9 && js.t < d.t_end + 0.05);
        if !after_release {
            lagged = lagged.max(dist(est[i], lag));
        }
        peak_true = peak_true.max(norm(f));
    }
    let rms = |d: usize| {
        let s: f64 = (d..steps.len())
            .map(|i| dist(est[i], steps[i - d].0.interaction_force).powi(2))
            .sum();
        (s / (steps.len() - d) as f64).sqrt()
    };
    let delay_ms = (0..=60).min_by(|a, b| rms(*a).total_cmp(&rms(*b))).unwrap();
    Accuracy {
        raw,
        lagged,
        delay_ms,
        peak_true,
    }
}

/// The time after which the arm stays within 1 mm of where it ends, s.
fn settled_s(tr: &Trace) -> f64 {
    let end = tr.rows.last().unwrap().p;
    let k = tr.rows.iter().rposition(|r| dist(r.p, end) > 1e-3).unwrap();
    tr.rows[k + 1].t
}

/// The final reference's distance to the target, m.
fn final_reference_error(tr: &Trace) -> f64 {
    dist(tr.rows.last().unwrap().ref_p, tr.target)
}

/// The static offset a payload m the model lacks gives an impedance
/// controller without integral action: its weight over the stiffness, m.
fn payload_offset() -> f64 {
    0.5 * 9.81 / K
}

/// The observer on the exact model against the sim's true force, through a
/// hold (interrupted) and a ramped push followed by a hold (bump); on the
/// mismatched plant the model error adds a false force.
#[test]
fn the_observer_estimate_follows_the_sims_true_force_with_its_lag() {
    for name in ["interrupted", "bump"] {
        let sc = scenario(name, Trigger::Distance, None);
        let r = run(&sc);
        let a = accuracy(&sc, &r.steps);
        eprintln!(
            "{name}: peak true force {:.1} N; |F̂ − F| ≤ {:.2} N raw, ≤ {:.3} N against F through the 1/K_O lag; best delay {} ms",
            a.peak_true, a.raw, a.lagged, a.delay_ms
        );
        assert!(a.peak_true > 20.0, "{name}: a real force to estimate");
        assert!(a.lagged < 0.01 * a.peak_true, "{name}: {} N", a.lagged);
        assert!((12..=22).contains(&a.delay_ms), "{name}: {} ms", a.delay_ms);
    }
    let sc = scenario("interrupted-mismatch", Trigger::Distance, None);
    let r = run(&sc);
    let a = accuracy(&sc, &r.steps);
    eprintln!(
        "interrupted-mismatch: peak true force {:.1} N; |F̂ − F| ≤ {:.2} N raw, ≤ {:.2} N against the lagged force; best delay {} ms",
        a.peak_true, a.raw, a.lagged, a.delay_ms
    );
    assert!(a.lagged > 1.0, "the mismatch is visible");
}

/// The paper's free motion on a plant with a payload and friction the
/// model lacks: the tracking error grows but stays well below d_max, so the
/// distance rule never locks; the arm comes to rest the payload's weight
/// over K below the target (no integral action); the interrupted motion
/// still completes the same way.
#[test]
fn mismatch_grows_the_tracking_error_but_never_locks_spuriously() {
    let exact = run(&scenario("free", Trigger::Distance, None));
    let r = run(&scenario("free-mismatch", Trigger::Distance, None));
    let (e, s) = (&exact.summary, &r.summary);
    eprintln!(
        "tracking error: free {:.2} mm, free-mismatch {:.2} mm (d_max {} mm); final error {:.3} / {:.3} mm (m g / K = {:.3} mm); settled {:.2} / {:.2} s; max |F̂| {:?} / {:?} N",
        e.max_tracking_error_m * 1e3,
        s.max_tracking_error_m * 1e3,
        D_MAX * 1e3,
        e.final_position_error_m * 1e3,
        s.final_position_error_m * 1e3,
        payload_offset() * 1e3,
        settled_s(&exact.trace),
        settled_s(&r.trace),
        e.max_estimated_force_n,
        s.max_estimated_force_n,
    );
    assert!(s.max_tracking_error_m > 2.0 * e.max_tracking_error_m);
    assert!(s.max_tracking_error_m < 0.5 * D_MAX);
    assert_eq!((s.locked_runs, s.locked_time_s), (0, 0.0));
    assert!(final_reference_error(&r.trace) < 1e-9);
    assert!((s.final_position_error_m - payload_offset()).abs() < 1e-4);
    assert!(settled_s(&r.trace) < 10.5);
    let r = run(&scenario("interrupted-mismatch", Trigger::Distance, None));
    let s = &r.summary;
    eprintln!(
        "interrupted-mismatch: settled {:.2} s, last t_N {:?} s, peak force {:.1} N, locked {:.2} s, final error {:.3} mm",
        settled_s(&r.trace),
        s.last_planned_tn_s,
        s.max_interaction_force_n,
        s.locked_time_s,
        s.final_position_error_m * 1e3
    );
    assert!(final_reference_error(&r.trace) < 1e-9);
    assert!((s.final_position_error_m - payload_offset()).abs() < 1e-4);
    let t_n = s.last_planned_tn_s.unwrap();
    assert!(t_n > 15.0 && settled_s(&r.trace) <= t_n + 0.5);
    let f = s.max_interaction_force_n;
    assert!(f > 0.8 * K * D_MAX && f < 1.25 * K * D_MAX, "{f} N");
}

/// `bump` with each trigger: the contact trigger locks as the push builds
/// up, before the arm is d_max away, and the person feels less.
#[test]
fn bump_the_contact_trigger_locks_earlier_and_the_person_feels_less() {
    let mut rows = Vec::new();
    for trigger in [Trigger::Distance, Trigger::Contact, Trigger::Either] {
        let s = run(&scenario("bump", trigger, None)).summary;
        eprintln!(
            "bump {trigger:?}: first locked {:?} s, locked {:.2} s, peak force {:.1} N, completion {:?} s, locked runs {}",
            s.first_locked_s, s.locked_time_s, s.max_interaction_force_n, s.completion_time_s, s.locked_runs
        );
        assert!(
            s.reached,
            "{trigger:?}: final error {}",
            s.final_position_error_m
        );
        assert_eq!(s.infeasible_runs, 0);
        rows.push(s);
    }
    let (d, c, e) = (&rows[0], &rows[1], &rows[2]);
    // The 20 N push never takes the arm d_max away (20 N / 900 N/m + lag):
    // the distance rule first locks during the hold; contact during the push.
    let push_end = 3.5;
    assert!(d.first_locked_s.unwrap() > 5.0);
    assert!(c.first_locked_s.unwrap() < push_end);
    // Distance: about K·d_max on the holder; contact: about f_contact, and
    // never more than the push itself plus the grip's damper.
    assert!(d.max_interaction_force_n > 0.9 * K * D_MAX);
    assert!(c.max_interaction_force_n < 0.5 * d.max_interaction_force_n);
    // What it costs: longer locked, later done.
    assert!(c.locked_time_s > d.locked_time_s);
    assert!(c.completion_time_s.unwrap() > d.completion_time_s.unwrap());
    // Either locks no later than contact.
    assert!(e.first_locked_s.unwrap() <= c.first_locked_s.unwrap() + 1e-9);
}

/// False alarms under mismatch: the largest estimate in free-mismatch is
/// the false force a threshold must clear. At the default f_contact the
/// contact trigger never locks and the run is the distance rule's exactly;
/// below the false force it locks in free motion, and since the payload's
/// weight (4.9 N) stays above f_release the lock never ends: the motion
/// stops short.
#[test]
fn the_contact_threshold_must_clear_the_false_force_of_the_mismatch() {
    let base = run(&scenario("free-mismatch", Trigger::Distance, None));
    let f_false = base.summary.max_estimated_force_n.unwrap();
    let ok = run(&scenario("free-mismatch", Trigger::Contact, None));
    let low = run(&scenario(
        "free-mismatch",
        Trigger::Contact,
        Some(0.8 * f_false),
    ));
    eprintln!(
        "false force {f_false:.2} N; f_contact {} N: locked {:.2} s; f_contact {:.2} N: first locked {:?} s, locked {:.2} s, reference {:.1} mm short of the target at the end",
        dtp_selector::DEFAULT_F_CONTACT,
        ok.summary.locked_time_s,
        0.8 * f_false,
        low.summary.first_locked_s,
        low.summary.locked_time_s,
        final_reference_error(&low.trace) * 1e3,
    );
    assert!(
        f_false > payload_offset() * K,
        "at least the payload's weight"
    );
    assert!(f_false < 0.5 * dtp_selector::DEFAULT_F_CONTACT);
    assert_eq!(ok.summary, base.summary);
    assert!(low.summary.locked_time_s > 5.0);
    assert!(final_reference_error(&low.trace) > 0.05);
}
