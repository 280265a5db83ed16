//! The paper's Sec. V scenarios, closed loop in simulated time, with the
//! planner, selector and plant cores stepped in one process.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use dtp_planner::Scheme;
use dtp_scenario::{run as run_scenario, summarize, PlantKind, Scenario, Summary};

/// Impedance stiffness (Table I) and the locking threshold of the scenarios.
const K: f64 = 900.0;
const D_MAX: f64 = 0.05;

fn run(name: &str, scheme: Scheme, plant: PlantKind) -> Summary {
    let mut sc = Scenario::builtin(name).expect("built-in scenario");
    sc.scheme = scheme;
    let trace = run_scenario(&sc, plant, |_| {}).expect("scenario runs");
    summarize(&trace)
}

fn check_proposed(s: &Summary, held: bool, t_f: f64) {
    let name = format!("{} on {:?}", s.scenario, s.plant);
    assert!(
        s.reached,
        "{name}: final error {}",
        s.final_position_error_m
    );
    assert_eq!(s.infeasible_runs, 0, "{name}");
    // The reference respects the planner's limits (v_max 0.2, a_max 5).
    assert!(s.max_reference_speed_mps <= 0.2 * (1.0 + 1e-6), "{name}");
    assert!(
        s.max_reference_acceleration_mps2 <= 5.0 * (1.0 + 1e-6),
        "{name}"
    );
    if held {
        // The arm pushes the holder with about K·d_max, never much more.
        let f = s.max_interaction_force_n;
        assert!(
            f > 0.8 * K * D_MAX && f < 1.25 * K * D_MAX,
            "{name}: peak force {f} N"
        );
        assert!(
            s.locked_runs >= 1,
            "{name}: locking must re-plan from the measured state"
        );
        // The final time was shifted by the interruption (8.5 s held).
        let t_n = s.last_planned_tn_s.expect("a plan");
        assert!(t_n > t_f + 5.0, "{name}: last t_N {t_n}");
        let done = s.completion_time_s.expect("completes");
        assert!(
            done > 10.5 && done <= t_n + 0.5,
            "{name}: completed at {done}"
        );
    } else {
        assert_eq!(s.locked_runs, 0, "{name}: free motion never locks");
        assert_eq!(s.max_interaction_force_n, 0.0);
        let done = s.completion_time_s.expect("completes");
        assert!(done <= t_f + 0.2, "{name}: completed at {done}");
        // Inactive locking keeps the reference continuous (eq. 16).
        assert!(
            s.max_reference_step_m < 2e-3,
            "{name}: step {}",
            s.max_reference_step_m
        );
    }
}

#[test]
fn proposed_scheme_completes_every_paper_scenario_on_the_point_mass() {
    check_proposed(
        &run("free", Scheme::Proposed, PlantKind::PointMass),
        false,
        10.0,
    );
    check_proposed(
        &run("interrupted", Scheme::Proposed, PlantKind::PointMass),
        true,
        10.0,
    );
    check_proposed(
        &run("quicker", Scheme::Proposed, PlantKind::PointMass),
        true,
        5.0,
    );
}

#[test]
fn proposed_scheme_completes_every_paper_scenario_on_the_arm() {
    check_proposed(&run("free", Scheme::Proposed, PlantKind::Arm), false, 10.0);
    check_proposed(
        &run("interrupted", Scheme::Proposed, PlantKind::Arm),
        true,
        10.0,
    );
    check_proposed(&run("quicker", Scheme::Proposed, PlantKind::Arm), true, 5.0);
}

#[test]
fn baseline_becomes_infeasible_when_interrupted_and_pushes_much_harder() {
    for plant in [PlantKind::PointMass, PlantKind::Arm] {
        for (name, t_f) in [("interrupted", 10.0), ("quicker", 5.0)] {
            let b = run(name, Scheme::Baseline, plant);
            let first = b
                .first_infeasible_s
                .unwrap_or_else(|| panic!("{name}: baseline stayed feasible"));
            assert!(
                first > 2.0 && first < t_f,
                "{name}: first infeasible at {first}"
            );
            assert_eq!(b.locked_runs, 0);
            let p = run(name, Scheme::Proposed, plant);
            assert!(
                b.max_interaction_force_n > 2.5 * p.max_interaction_force_n,
                "{name} {plant:?}: baseline {} N vs proposed {} N",
                b.max_interaction_force_n,
                p.max_interaction_force_n
            );
        }
        // Without disturbance the baseline works too (Sec. V-A).
        let f = run("free", Scheme::Baseline, plant);
        assert!(f.reached);
        assert_eq!(f.infeasible_runs, 0);
    }
}

#[test]
fn runs_are_reproducible_bit_for_bit() {
    let sc = Scenario::builtin("quicker").unwrap();
    let a = run_scenario(&sc, PlantKind::Arm, |_| {}).unwrap();
    let b = run_scenario(&sc, PlantKind::Arm, |_| {}).unwrap();
    assert_eq!(a, b);
}

#[test]
fn shipped_scenario_files_load_and_the_full_interrupted_file_matches_the_builtin() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/scenarios");
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        Scenario::load(p.to_str().unwrap()).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        n += 1;
    }
    assert!(n >= 2);
    let file = Scenario::load(&format!("{dir}/interrupted.json5")).unwrap();
    let builtin = Scenario::builtin("interrupted").unwrap();
    assert_eq!(
        Scenario {
            name: builtin.name.clone(),
            description: builtin.description.clone(),
            ..file
        },
        builtin
    );
}

#[test]
fn bad_scenario_files_are_refused_naming_the_field() {
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/scenarios/push.toml"
    ))
    .unwrap();
    let parse = |text: &str| Scenario::parse(text, "toml");
    // Unknown field.
    let e = parse(&format!("{base}\nspeed = 3\n")).unwrap_err();
    assert!(e.contains("speed"), "{e}");
    // Wrong type.
    let e = parse(&base.replace("duration = 10.0", "duration = \"long\"")).unwrap_err();
    assert!(e.contains("duration"), "{e}");
    // Parsed but invalid values.
    let sc = parse(&base.replace("duration = 10.0", "duration = -1.0")).unwrap();
    assert!(sc.validate().unwrap_err().to_string().contains("duration"));
    let sc = parse(&base.replace("t_end = 5.0", "t_end = 1.0")).unwrap();
    assert!(sc
        .validate()
        .unwrap_err()
        .to_string()
        .contains("disturbances[0]"));
    let sc = parse(&base.replace("d_max = 0.05", "d_max = 0.0")).unwrap();
    assert!(sc.validate().unwrap_err().to_string().contains("selector"));
    assert!(Scenario::load("no-such-scenario").is_err());
}

#[test]
fn a_short_hold_shifts_the_final_time_by_the_locked_time_without_a_locked_replan() {
    // A 0.23 s hold with d_max = 5 mm: the selector locks (from ~2.21 s) and
    // waits, but the end-effector has caught up again before the next MPC run
    // at 2.4 s, so the planner sees inactive locking with t_cum > 0 and
    // applies eqs. (16)-(17).
    let mut sc = Scenario::builtin("free").unwrap();
    sc.selector.d_max = Some(0.005);
    sc.disturbances = vec![dtp_interfaces::Disturbance {
        t_start: 2.07,
        t_end: 2.30,
        kind: dtp_scenario::spec::HOLD,
    }];
    let trace = run_scenario(&sc, PlantKind::PointMass, |_| {}).unwrap();
    let s = summarize(&trace);
    assert!(s.reached);
    assert_eq!(s.locked_runs, 0, "no MPC run saw the lock");
    assert!(
        s.locked_time_s > 0.05,
        "the reference waited {} s",
        s.locked_time_s
    );
    assert!(trace.runs.iter().any(|r| r.t_cum_used > 0.0));
    // Every second the reference waited was added to t_N.
    let shift = s.last_planned_tn_s.unwrap() - 10.0;
    assert!(
        (shift - s.locked_time_s).abs() < 2.0 / 320.0,
        "t_N shift {shift} vs locked {}",
        s.locked_time_s
    );
}

#[test]
fn a_run_writes_the_summary_the_trace_and_the_plots() {
    let sc = Scenario::builtin("free").unwrap();
    let trace = run_scenario(&sc, PlantKind::PointMass, |_| {}).unwrap();
    let dir = std::env::temp_dir().join(format!("dtp-report-{}", std::process::id()));
    let summary = dtp_scenario::report(&dir, &trace, true).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for field in [
        "scenario",
        "scheme",
        "plant",
        "reached",
        "final_position_error_m",
        "completion_time_s",
        "last_planned_tN_s",
        "mpc_runs",
        "locked_runs",
        "infeasible_runs",
        "first_infeasible_s",
        "max_reference_step_m",
        "max_interaction_force_n",
        "max_tracking_error_m",
    ] {
        assert!(json.get(field).is_some(), "summary.json lacks {field}");
    }
    assert_eq!(json["mpc_runs"], summary.mpc_runs);
    // One CSV row per selector tick, plus the header.
    let csv = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    assert_eq!(csv.lines().count(), trace.rows.len() + 1);
    assert_eq!(trace.rows.len(), (sc.run_time * 320.0) as usize + 1);
    for png in ["trajectory.png", "computation_time.png"] {
        let bytes = std::fs::read(dir.join(png)).unwrap();
        assert!(
            bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
            "{png}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A goal without a duration (`fastest`: the free motion, `duration`
/// omitted) reaches the target; its final time is the shortest final time
/// `dtp_planner::tmin` finds from the start at rest, counted from the first
/// horizon's `t_{0,0} = t_ct` (eq. 15).
#[test]
fn a_goal_without_duration_reaches_the_target_at_the_shortest_final_time() {
    let sc = Scenario::builtin("fastest").unwrap();
    assert_eq!(sc.duration, None);
    for plant in [PlantKind::Arm, PlantKind::PointMass] {
        let tr = run_scenario(&sc, plant, |_| {}).unwrap();
        let s = summarize(&tr);
        assert!(s.reached, "{plant:?}: {s:?}");
        assert_eq!(s.locked_runs, 0);
        let mut x0 = [0.0; 9];
        for ax in 0..3 {
            x0[3 * ax] = tr.start[ax];
        }
        let t0 = sc.planner.ct_initial;
        let want = dtp_planner::MinTimeSolver::new(&dtp_planner::MinTimeConfig::default())
            .unwrap()
            .solve(&x0, t0, tr.target)
            .unwrap();
        let t_n = s.last_planned_tn_s.unwrap();
        assert!(
            (t_n - want.t_n).abs() < 1e-9,
            "{plant:?}: t_f {t_n} vs the shortest {}",
            want.t_n
        );
        // Much sooner than the paper's 10 s, and within the limits.
        assert!(t_n < 1.3, "{t_n}");
        assert!(s.max_reference_speed_mps <= 0.2 * (1.0 + 1e-6));
        let done = s.completion_time_s.unwrap();
        assert!(done < t_n + 0.5, "{plant:?}: completed at {done}");
    }
}

/// The interrupted motion while turning the tool 90° about its own axis,
/// held (position and orientation) from 2 s to 6 s: the position and the
/// orientation are reached; the holder feels about K·d_max at most and a
/// moment of about K_rot·theta_max (150 N·m/rad × 0.1 rad), because the
/// selector also locks on the orientation error.
#[test]
fn reorient_reaches_position_and_orientation_with_bounded_force_and_torque() {
    let sc = Scenario::builtin("reorient").unwrap();
    let tr = run_scenario(&sc, PlantKind::Arm, |_| {}).unwrap();
    let s = summarize(&tr);
    assert!(s.reached, "{s:?}");
    assert!(
        s.final_orientation_error_rad < 1e-3,
        "{}",
        s.final_orientation_error_rad
    );
    assert_eq!(s.infeasible_runs, 0);
    assert!(s.locked_runs >= 1);
    let (f, m) = (s.max_interaction_force_n, s.max_interaction_torque_nm);
    assert!(f < 1.25 * K * D_MAX, "peak force {f} N");
    assert!(m > 0.8 * 15.0 && m < 1.25 * 15.0, "peak moment {m} N·m");
    let done = s.completion_time_s.unwrap();
    assert!(done > 6.0 && done <= s.last_planned_tn_s.unwrap() + 0.5);
    // Locked on the orientation alone: the position well within d_max, the
    // orientation at theta_max (the waiting reference is the tick's before
    // the one that reached it, so a little less).
    use dtp_interfaces::rotation::{angle_between, normalize};
    let by_angle = tr.rows.iter().filter(|r| {
        let d: f64 = (0..3)
            .map(|i| (r.ref_p[i] - r.p[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        r.locked && d < 0.9 * D_MAX && angle_between(&normalize(&r.ref_q), &normalize(&r.q)) > 0.095
    });
    assert!(by_angle.count() > 10);
    // The reference orientation never jumps by more than the angular speed
    // limit allows in a tick, except at locked re-plans from the measured one.
    let steps = tr
        .rows
        .windows(2)
        .map(|w| angle_between(&normalize(&w[0].ref_q), &normalize(&w[1].ref_q)))
        .filter(|a| *a > 0.5 * 3f64.sqrt() / 320.0 + 1e-9)
        .count();
    assert!(steps <= s.locked_runs, "{steps} orientation steps");
}

/// `selector.f_max` instead of `d_max` (eq. 22): with Table I's stiffness,
/// F_max = 27 N is d_max = 0.03 m, and the holder feels about F_max.
#[test]
fn f_max_sets_d_max_by_eq_22() {
    let mut sc = Scenario::builtin("interrupted").unwrap();
    sc.selector.d_max = None;
    sc.selector.f_max = Some(27.0);
    let tr = run_scenario(&sc, PlantKind::Arm, |_| {}).unwrap();
    let s = summarize(&tr);
    assert!(s.reached);
    let f = s.max_interaction_force_n;
    assert!(f > 0.8 * 27.0 && f < 1.25 * 27.0, "peak force {f} N");
    sc.selector.f_max = None;
    sc.selector.d_max = Some(0.03);
    let d = summarize(&run_scenario(&sc, PlantKind::Arm, |_| {}).unwrap());
    assert!((d.max_interaction_force_n - f).abs() < 1e-6 * f);
    assert_eq!(d.completion_time_s, s.completion_time_s);
    // Both given: refused, naming them.
    sc.selector.f_max = Some(27.0);
    let e = sc.validate().unwrap_err().to_string();
    assert!(e.contains("d_max and f_max are both given"), "{e}");
}

/// The planner at 50 Hz (instants off the selector's ticks) and at the
/// selector's 320 Hz: the scheme still completes the interrupted motion with
/// the force near K·d_max and the final time shifted, and the reference
/// waits less when locked the faster the planner runs.
#[test]
fn the_planner_runs_at_control_rate() {
    let mut runs = Vec::new();
    for hz in [5.0, 50.0, 320.0] {
        let mut sc = Scenario::builtin("interrupted").unwrap();
        sc.rates.mpc_hz = hz;
        sc.planner_delay = 0.002;
        sc.validate().unwrap();
        let tr = run_scenario(&sc, PlantKind::Arm, |_| {}).unwrap();
        check_proposed(&summarize(&tr), true, 10.0);
        runs.push((hz, tr));
    }
    let dir = std::env::temp_dir().join(format!("dtp-rates-{}", std::process::id()));
    let rows = dtp_scenario::compare::write(&dir, &runs, true).unwrap();
    assert!(rows[0].longest_lock_s > rows[1].longest_lock_s);
    assert!(rows[1].longest_lock_s > rows[2].longest_lock_s);
    assert!(rows[2].longest_lock_s <= 2.0 / 320.0 + 1e-9, "{rows:?}");
    assert!(rows[2].mpc_runs > 50 * rows[0].mpc_runs);
    let png = std::fs::read(dir.join("planner_rates.png")).unwrap();
    assert!(png.len() > 10_000 && png.starts_with(b"\x89PNG\r\n\x1a\n"));
    std::fs::remove_dir_all(&dir).unwrap();
    // More than one run in flight is refused, naming the field.
    let mut sc = Scenario::builtin("interrupted").unwrap();
    sc.rates.mpc_hz = 320.0;
    let e = sc.validate().unwrap_err().to_string();
    assert!(e.contains("planner_delay"), "{e}");
}
