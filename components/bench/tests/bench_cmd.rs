//! `dtp-bench --quick` as a user runs it: the JSON it writes has the
//! documented structure, every row either has numbers or says why not, and
//! every ratio is finite. No timing is asserted: performance is measured by
//! the command, not timed by tests.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

#[test]
fn quick_bench_writes_a_complete_table() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let work = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bench-quick");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    let out = work.join("bench.json");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dtp-bench"));
    cmd.args(["--quick", "--out"])
        .arg(&out)
        .arg("--work")
        .arg(work.join("work"));
    // The repository's venv when it exists (tests/run_all.sh makes it);
    // without it the Python rows must say they were skipped.
    let venv = root.join(".venv/bin/python");
    let with_python = venv.exists();
    if with_python {
        cmd.arg("--python").arg(&venv);
    }
    let o = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "dtp-bench failed:\n{stderr}");
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("| row | unit | p50 | p99 | max |"),
        "{table}"
    );

    let doc: Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(doc["schema"], 1);
    assert_eq!(doc["quick"], true);
    let m = &doc["machine"];
    assert!(m["nproc"].as_u64().unwrap() >= 1);
    assert!(m["cpu_model"].is_string());
    for k in ["load_average_start", "load_average_end"] {
        assert_eq!(m[k].as_array().unwrap().len(), 3, "{k}");
    }
    let rows = doc["rows"].as_array().unwrap();
    let ids: Vec<&str> = rows.iter().map(|r| r["id"].as_str().unwrap()).collect();
    for r in rows {
        let id = r["id"].as_str().unwrap();
        for k in ["group", "what", "unit"] {
            assert!(r[k].is_string(), "{id}: {k}");
        }
        match (&r["stats"], &r["skipped"]) {
            (Value::Object(s), Value::Null) => {
                let f = |k: &str| s[k].as_f64().unwrap();
                assert!(s["n"].as_u64().unwrap() >= 1, "{id}");
                for k in ["p50", "p99", "max"] {
                    assert!(f(k).is_finite() && f(k) >= 0.0, "{id}: {k}");
                }
                assert!(f("p50") <= f("p99") && f("p99") <= f("max"), "{id}: {s:?}");
            }
            (Value::Null, Value::String(why)) => assert!(!why.is_empty(), "{id}"),
            (s, w) => panic!("{id}: stats {s} and skipped {w}: exactly one must be set"),
        }
        for x in r["ratios"].as_array().unwrap() {
            let against = x["against"].as_str().unwrap();
            assert!(
                ids.contains(&against),
                "{id}: ratio against unknown row {against}"
            );
            for k in ["p50", "p99", "max"] {
                let v = x[k].as_f64().unwrap();
                assert!(v.is_finite() && v > 0.0, "{id} vs {against}: {k} = {v}");
            }
        }
    }
    // Every row the issue asks for is there (with numbers or a reason).
    let mut want: Vec<String> = Vec::new();
    for set in dtp_planner::cases::NAMES {
        for s in [
            "warm",
            "cold",
            "warm.clarabel_rs",
            "warm.clarabel_py",
            "cold.clarabel_py",
            "warm.cvxpy",
        ] {
            want.push(format!("horizon.{set}.{s}"));
        }
    }
    for id in [
        "selector.tick",
        "controller.step",
        "sim.step",
        "robot.aba",
        "robot.crba",
        "robot.aba.pinocchio",
        "robot.crba.pinocchio",
        "loop.rtt",
        "loop.pingpong",
        "cpu.arm",
        "cpu.planner",
        "cpu.selector",
        "cpu.controller",
        "cpu.sim",
        "cpu.observer",
        "cpu.one_process.arm",
        "cpu.one_process.observer",
        "cpu.unwatched.arm",
        "cpu.one_process_unwatched.arm",
        "cpu.bare_zenoh.arm",
        "cpu.bare_zenoh.controller",
        "cpu.bare_zenoh.sim",
        "cpu.bare_zenoh.observer",
        "scenario.in_process",
    ] {
        want.push(id.into());
    }
    for t in [
        "JointState",
        "TorqueCommand",
        "EeState",
        "Reference",
        "Horizon",
    ] {
        for d in ["encode", "decode"] {
            want.push(format!("codec.{t}.{d}"));
        }
    }
    for w in &want {
        assert!(ids.contains(&w.as_str()), "row {w} missing from {ids:?}");
    }
    let row = |id: &str| rows.iter().find(|r| r["id"] == id).unwrap();
    // The rows of dtp itself always have numbers; so do the allocation counts.
    for id in [
        "horizon.free.warm",
        "robot.aba",
        "codec.JointState.decode",
        "loop.rtt",
        "cpu.arm",
        "cpu.one_process.arm",
        "cpu.unwatched.arm",
        "cpu.one_process_unwatched.arm",
        "cpu.bare_zenoh.arm",
        "scenario.in_process",
    ] {
        assert!(row(id)["stats"].is_object(), "{id}: {}", row(id)["skipped"]);
    }
    // An unwatched arm's figure is of an arm that ran: its status says the
    // plant stepped through the 4 s run and the planner solved at 5 Hz.
    for id in ["cpu.unwatched.arm", "cpu.one_process_unwatched.arm"] {
        let run = &row(id)["extra"]["run"];
        assert!(run["sim_t"].as_f64().unwrap() >= 3.0, "{id}: {run}");
        assert!(run["mpc_runs"].as_u64().unwrap() >= 10, "{id}: {run}");
    }
    // The transport's floor is of the arm's traffic: its observer counted
    // the 1 kHz joint and EE states, the selector's 320 Hz and the
    // planner's 5 Hz (a loaded host may skip ticks: the sim's pacing skips
    // when more than a period late, so the lower bounds are loose).
    let seen = &row("cpu.bare_zenoh.arm")["extra"]["run"]["per_second"];
    let rate = |t: &str| seen[t].as_f64().unwrap_or_else(|| panic!("{t}: {seen}"));
    for (t, lo, hi) in [
        ("JointState", 700.0, 1002.0),
        ("EeState", 700.0, 1002.0),
        ("LockState", 220.0, 321.0),
        ("Reference", 220.0, 321.0),
        ("Horizon", 3.0, 5.5),
        ("PlannerStatus", 3.0, 5.5),
        ("Health", 5.0, 10.0),
    ] {
        assert!((lo..=hi).contains(&rate(t)), "{t}: {} a second", rate(t));
    }
    // Every joint state is answered by an EE state (from the callback).
    assert!(
        (rate("EeState") - rate("JointState")).abs() <= 0.05 * rate("JointState"),
        "{seen}"
    );
    // The in-process run's real-time factor is its simulated time over the
    // median wall time (3 runs in --quick).
    let sc = row("scenario.in_process");
    let (p50, n) = (
        sc["stats"]["p50"].as_f64().unwrap(),
        sc["stats"]["n"].as_u64().unwrap(),
    );
    assert_eq!(n, 3);
    let factor = sc["extra"]["real_time_factor_at_p50"].as_f64().unwrap();
    assert!(
        (factor - 25.0 / p50).abs() <= 1e-9 * factor,
        "{factor} vs 25 / {p50}"
    );
    assert!(row("codec.JointState.decode")["extra"]["allocations_per_message"].is_number());
    // The 1 kHz path decodes without allocating (joint vectors inline).
    for t in ["TorqueCommand", "JointState", "EeState"] {
        let id = format!("codec.{t}.decode");
        assert_eq!(row(&id)["extra"]["allocations_per_message"], 0.0, "{id}");
    }
    // A comparison whose both rows have numbers has its ratio.
    for (id, against) in [
        ("horizon.free.warm", "horizon.free.warm.clarabel_py"),
        ("robot.aba", "robot.aba.pinocchio"),
        ("loop.rtt", "loop.pingpong"),
        ("cpu.one_process.arm", "cpu.arm"),
        ("cpu.one_process_unwatched.arm", "cpu.one_process.arm"),
        ("cpu.bare_zenoh.arm", "cpu.arm"),
        ("cpu.bare_zenoh.controller", "cpu.controller"),
    ] {
        if row(against)["stats"].is_object() {
            let r = row(id)["ratios"].as_array().unwrap();
            assert!(
                r.iter().any(|x| x["against"] == against),
                "{id}: no ratio vs {against}"
            );
        } else {
            assert!(
                !with_python || against == "loop.pingpong",
                "{against} skipped: {}",
                row(against)["skipped"]
            );
        }
    }
    assert!(doc["skipped_groups"].is_array());
}
