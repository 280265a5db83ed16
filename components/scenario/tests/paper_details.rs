//! The paper's details in closed loop on the arm: the impedance
//! feed-forward in `free`, the controller at 320 Hz in `interrupted`, and a
//! seeded random computation time that the planner's moving average follows
//! (Fig. 7).
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_interfaces::schedule::ComputationTime;
use dtp_scenario::{run, summarize, PlantKind, Scenario, Summary, Trace};

fn go(sc: &Scenario) -> (Trace, Summary) {
    let tr = run(sc, PlantKind::Arm, |_| {}).unwrap();
    let s = summarize(&tr);
    // For the README's figures: DTP_PAPER_DETAILS_OUT=dir writes each run.
    if let Ok(dir) = std::env::var("DTP_PAPER_DETAILS_OUT") {
        let hz = sc
            .rates
            .controller_hz
            .map_or(String::new(), |h| format!("-{h}hz"));
        let ff = if sc.feed_forward { "-ff" } else { "" };
        let ct = match sc.computation_time {
            ComputationTime::Fixed => String::new(),
            ComputationTime::Random { seed, .. } => format!("-random{seed}"),
        };
        let out = std::path::Path::new(&dir).join(format!("{}{hz}{ff}{ct}", sc.name));
        dtp_scenario::report(&out, &tr, true).unwrap();
    }
    (tr, s)
}

fn builtin(name: &str) -> Scenario {
    Scenario::builtin(name).unwrap()
}

/// Feed-forward of the reference acceleration (and the task-space Coriolis
/// force of the reference velocity) in the paper's free motion: the exact
/// model, so what is left without it is the lag of a spring-damper pulled
/// along the reference, and with it (nearly) nothing.
#[test]
fn feed_forward_reduces_the_tracking_error_of_the_free_motion() {
    let (_, without) = go(&builtin("free"));
    let (_, with) = go(&Scenario {
        feed_forward: true,
        ..builtin("free")
    });
    eprintln!(
        "free: max tracking error {:.3} mm without feed-forward, {:.3} mm with; completion {:?} / {:?} s",
        without.max_tracking_error_m * 1e3,
        with.max_tracking_error_m * 1e3,
        without.completion_time_s,
        with.completion_time_s
    );
    // Defaults: the paper's 1.06 mm (README), unchanged.
    assert!((without.max_tracking_error_m - 1.06e-3).abs() < 0.01e-3);
    // It reduces the error, but only by a few per cent: what is left is not
    // the controller's lag but the reference's own inconsistency (its
    // velocity, interpolated between the horizon's samples, eq. 11, is not
    // the derivative of its position, linear between them), which the
    // damper pulls towards; the unit test of the core, on a consistent
    // reference, shows the feed-forward removing ~98 % of the error.
    assert!(
        with.max_tracking_error_m < without.max_tracking_error_m - 0.01e-3,
        "{} vs {}",
        with.max_tracking_error_m,
        without.max_tracking_error_m
    );
    assert!(with.max_tracking_error_m > 0.9 * without.max_tracking_error_m);
    assert!(with.reached && without.reached);
    assert_eq!(with.locked_runs, 0);
}

/// The controller at the paper's 320 Hz on the 1 kHz plant (the torque
/// held between its ticks). With Table I's rotational stiffness (150
/// N·m/rad) the shipped arm's light wrist (the tool axis has 2.6e-4 kg·m²)
/// has modes too fast for a torque held 3–4 ms: the loop diverges. With 50
/// N·m/rad it is stable at 320 Hz and `interrupted` completes within the
/// paper's bounds.
#[test]
fn interrupted_at_320_hz_completes_once_the_wrist_modes_fit_the_rate() {
    let at = |name: &str, hz: Option<f64>, rot: f64| {
        let mut sc = builtin(name);
        sc.rates.controller_hz = hz;
        let mut p = sc.params();
        p.controller.stiffness[3..].fill(rot);
        go_with(&sc, &p)
    };
    let diverges = at("free", Some(320.0), 150.0);
    let (base, slow) = (
        at("interrupted", None, 50.0),
        at("interrupted", Some(320.0), 50.0),
    );
    let (free, free_slow) = (at("free", None, 50.0), at("free", Some(320.0), 50.0));
    eprintln!(
        "controller 320 Hz, K_rot 150: free max tracking error {:.1} mm, reached {}; \
         K_rot 50, 1000 / 320 Hz: interrupted completion {:?} / {:?} s, peak force {:.2} / {:.2} N, \
         max tracking error {:.2} / {:.2} mm, locked runs {} / {}, locked time {:.3} / {:.3} s, \
         max tip speed {:.3} / {:.3} m/s; free max tracking error {:.3} / {:.3} mm, completion {:?} / {:?} s",
        diverges.max_tracking_error_m * 1e3,
        diverges.reached,
        base.completion_time_s,
        slow.completion_time_s,
        base.max_interaction_force_n,
        slow.max_interaction_force_n,
        base.max_tracking_error_m * 1e3,
        slow.max_tracking_error_m * 1e3,
        base.locked_runs,
        slow.locked_runs,
        base.locked_time_s,
        slow.locked_time_s,
        base.max_tip_speed_mps,
        slow.max_tip_speed_mps,
        free.max_tracking_error_m * 1e3,
        free_slow.max_tracking_error_m * 1e3,
        free.completion_time_s,
        free_slow.completion_time_s,
    );
    // Diverged: never reached, locked from the first ticks on, and 10× the
    // stable loop's ~1 mm of tracking error (17.6 mm measured; 63 mm while
    // locked re-plans started from the measured acceleration).
    assert!(!diverges.reached && diverges.max_tracking_error_m > 0.01);
    assert!(diverges.locked_runs > 10, "{}", diverges.locked_runs);
    assert!(slow.reached && free_slow.reached && base.reached);
    assert!(slow.locked_runs > 0);
    // The lock still bounds the force near K d_max = 45 N.
    assert!(
        slow.max_interaction_force_n < 55.0,
        "{}",
        slow.max_interaction_force_n
    );
    // A different run (the torque is held), close to the 1 kHz one.
    assert_ne!(slow.max_tracking_error_m, base.max_tracking_error_m);
    assert!(
        free_slow.max_tracking_error_m < 2e-3,
        "{}",
        free_slow.max_tracking_error_m
    );
    let dc = slow.completion_time_s.unwrap() - base.completion_time_s.unwrap();
    assert!(dc.abs() < 0.5, "{dc}");
}

fn random(seed: u64) -> ComputationTime {
    ComputationTime::Random {
        seed,
        min: 0.004,
        max: 0.02,
        trend_runs: 25,
    }
}

/// With a seeded random computation time the planner's estimate (the
/// moving average of the last 10 measurements, eq. 15) differs from each
/// measurement and follows its trend: its error is below the spread of the
/// measurements. The same seed gives the same run bit for bit.
#[test]
fn random_computation_time_is_reproducible_and_the_estimate_follows_it() {
    let sc = Scenario {
        computation_time: random(1),
        ..builtin("interrupted")
    };
    let (a, sa) = go(&sc);
    let (b, _) = go(&sc);
    assert!(a == b, "the same seed gives the same run");
    let (c, _) = go(&Scenario {
        computation_time: random(2),
        ..sc.clone()
    });
    assert!(a != c, "another seed, another run");
    let runs: Vec<(f64, f64)> = a
        .runs
        .iter()
        .filter_map(|r| r.measured_ct.map(|m| (r.estimated_ct, m)))
        .collect();
    // The first 10 runs fill the window (the first estimate is ct_initial).
    let tail = &runs[10..];
    let n = tail.len() as f64;
    let mean = tail.iter().map(|r| r.1).sum::<f64>() / n;
    let spread = (tail.iter().map(|r| (r.1 - mean).powi(2)).sum::<f64>() / n).sqrt();
    let err = (tail.iter().map(|r| (r.0 - r.1).powi(2)).sum::<f64>() / n).sqrt();
    let differ = tail.iter().filter(|r| (r.0 - r.1).abs() > 1e-4).count();
    let (lo, hi) = tail
        .iter()
        .fold((f64::MAX, 0.0f64), |(l, h), r| (l.min(r.1), h.max(r.1)));
    eprintln!(
        "random computation time (seed 1, 4–20 ms): {} runs, measured {:.1}–{:.1} ms, mean {:.2} ms, \
         spread (std) {:.2} ms; estimate error (RMS) {:.2} ms; estimate ≠ measurement in {differ} runs; \
         completion {:?} s, peak force {:.2} N",
        runs.len(),
        lo * 1e3,
        hi * 1e3,
        mean * 1e3,
        spread * 1e3,
        err * 1e3,
        sa.completion_time_s,
        sa.max_interaction_force_n
    );
    assert!(runs.len() > 50);
    assert!(tail.iter().all(|r| (0.004..=0.02).contains(&r.1)));
    assert!(
        differ as f64 > 0.9 * n,
        "the estimate is not the measurement"
    );
    assert!(spread > 1e-3, "the sequence varies: {spread}");
    // The spread is the RMS error of the best constant estimate (the mean,
    // known in hindsight); the moving average beats it by following the
    // trend (independent draws, trend_runs = 1, would not: ~1.05 × spread).
    assert!(
        err < 0.8 * spread,
        "the estimate follows: {err} vs {spread}"
    );
    assert!(sa.reached);
    assert!(sa.max_interaction_force_n < 55.0);
}

/// The machines of `sc` built from `p` (the scenario's own parameters,
/// changed), run in process; as `dtp_scenario::runner::scenario_machines`.
fn go_with(sc: &Scenario, p: &dtp_params::Params) -> Summary {
    use dtp_interfaces::TimeMode;
    use dtp_params::machines;
    let mode = TimeMode::Sim;
    let nodes: Vec<Box<dyn dtp_interfaces::Machine>> = vec![
        Box::new(machines::planner(p, mode).unwrap()),
        Box::new(machines::selector(p, mode).unwrap()),
        Box::new(machines::controller(p, mode).unwrap()),
        Box::new(
            machines::sim(
                p,
                dtp_sim::peer::SimPeerConfig {
                    mode,
                    until: sc.run_time,
                    ..Default::default()
                },
            )
            .unwrap(),
        ),
    ];
    let mut bus = dtp_scenario::runner::Bus::new(nodes);
    bus.run(|_| {});
    let sched = dtp_interfaces::Schedule::new(&p.timing);
    let tr = dtp_scenario::trace_from_lockstep(sc, PlantKind::Arm, &sched, &bus.recording).unwrap();
    summarize(&tr)
}

/// The new scenario fields are validated, the error naming the field.
#[test]
fn bad_rates_and_computation_times_are_refused_naming_the_field() {
    let field = |text: &str| match Scenario::parse(text, "json5").unwrap().validate() {
        Err(dtp_scenario::ScenarioError::Invalid { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    let base = "name: 'x', target_offset: [0.1, 0, 0], run_time: 1";
    assert_eq!(
        field(&format!("{{{base}, rates: {{controller_hz: 300}}}}")),
        "rates.controller_hz"
    );
    assert_eq!(
        field(&format!("{{{base}, rates: {{controller_hz: 2000}}}}")),
        "rates.controller_hz"
    );
    assert_eq!(
        field(&format!(
            "{{{base}, computation_time: {{kind: 'random', seed: 1, min: 0.01, max: 0.3}}}}"
        )),
        "computation_time"
    );
    assert_eq!(
        field(&format!(
            "{{{base}, computation_time: {{kind: 'random', seed: 1, min: 0.02, max: 0.01}}}}"
        )),
        "computation_time"
    );
    let ok = Scenario::parse(
        &format!("{{{base}, feed_forward: true, rates: {{controller_hz: 320}}, computation_time: {{kind: 'random', seed: 1, min: 0.004, max: 0.02}}}}"),
        "json5",
    )
    .unwrap();
    ok.validate().unwrap();
    assert!(ok.params().controller.feed_forward);
    assert_eq!(ok.params().timing.controller_hz, Some(320.0));
}
