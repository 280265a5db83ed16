//! `dtp plan` and `dtp scenario` as a user runs them: exit codes and the
//! one-line error.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use std::io::Write;
use std::process::{Command, Stdio};

fn plan(input: &str) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_dtp"))
        .arg("plan")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("dtp runs");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const OK: &str = r#"{"x0":[0,0,0,0,0,0,0,0,0],"t0":0,"tN":10,"target":[0.2,-0.2,0.05],"v_max":0.2,"a_max":5,"j_max":100}"#;

#[test]
fn a_feasible_problem_prints_the_horizon() {
    let (code, out, _) = plan(OK);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["feasible"], true);
    assert_eq!(v["x"].as_array().unwrap().len(), 12);
    assert_eq!(v["u"][0].as_array().unwrap().len(), 3);
}

#[test]
fn an_infeasible_problem_is_an_answer() {
    let (code, out, _) = plan(&OK.replace("\"tN\":10", "\"tN\":0.4"));
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["feasible"], false);
}

#[test]
fn bad_input_exits_2_with_one_line_naming_the_field() {
    for (input, field) in [
        (OK.replace(",\"j_max\":100", ""), "j_max"),
        (OK.replace("[0.2,-0.2,0.05]", "[0.2]"), "target"),
        (OK.replace("\"tN\":10", "\"tN\":-1"), "tN"),
        (OK.replace("\"a_max\":5", "\"a_max\":-5"), "a_max"),
        (OK.replace("\"t0\":0", "\"t0\":1e999"), "JSON"),
        ("not json".to_string(), "JSON"),
    ] {
        let (code, out, err) = plan(&input);
        assert_eq!(code, 2, "{input}");
        assert!(out.is_empty());
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(field), "{err} should name {field}");
        assert!(!err.contains("panicked"));
    }
}

#[test]
fn a_bad_scenario_file_exits_2_naming_the_field() {
    let dir = std::env::temp_dir().join(format!("dtp-bad-scenario-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    std::fs::write(
        &file,
        "name = \"bad\"\ntarget_offset = [0.2, 0.0, 0.0]\nduration = -3.0\nrun_time = 5.0\n",
    )
    .unwrap();
    for (arg, needle) in [
        (file.to_str().unwrap(), "duration"),
        ("no-such", "unknown scenario"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_dtp"))
            .args(["scenario", arg, "--plant", "point-mass", "-q", "--no-plots"])
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
