//! `dtp plan` and `dtp scenario` as a user runs them: exit codes, the
//! one-line error, JSON Lines streaming.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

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
        // One error answer on stdout too, for a process driving a stream.
        assert_eq!(out.lines().count(), 1, "{out}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert!(v["error"].as_str().unwrap().contains(field), "{v}");
        assert!(v.get("feasible").is_none());
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(field), "{err} should name {field}");
        assert!(!err.contains("panicked"));
    }
}

fn answers(out: &str) -> Vec<serde_json::Value> {
    out.lines()
        .map(|l| serde_json::from_str(l).expect("each answer is one JSON line"))
        .collect()
}

#[test]
fn every_answer_carries_the_method_and_solve_time() {
    let (code, out, _) = plan(OK);
    assert_eq!(code, 0);
    let v = &answers(&out)[0];
    assert_eq!(v["method"], "equality_kkt");
    assert!(v["solve_us"].as_f64().unwrap() >= 0.0);
    assert_eq!(v["tN"], 10.0);
}

#[test]
fn tn_null_answers_the_shortest_final_time() {
    let (code, out, _) = plan(&OK.replace("\"tN\":10", "\"tN\":null"));
    assert_eq!(code, 0);
    let v = &answers(&out)[0];
    assert_eq!(v["feasible"], true);
    let t_n = v["tN"].as_f64().unwrap();
    assert!(t_n > 1.0 && t_n < 1.3, "{v}");
    assert_eq!(v["t"].as_array().unwrap().len(), 12);
    assert_eq!(v["t"][11].as_f64().unwrap(), t_n);
    assert!(v["solves"].as_u64().unwrap() >= 2);
    assert!(v["method"].is_string());
    // Nothing up to the bound: an answer, not an error.
    let (code, out, _) = plan(&OK.replace("\"tN\":10", "\"tN\":null,\"max_duration\":0.5"));
    assert_eq!(code, 0);
    let v = &answers(&out)[0];
    assert_eq!(v["feasible"], false);
    assert_eq!(v["status"], "no_feasible_time");
    assert!(v["reason"].as_str().unwrap().contains("0.5"));
}

#[test]
fn json_lines_get_one_answer_line_each_and_a_bad_line_does_not_stop_them() {
    let lines = [
        OK.to_string(),
        OK.replace("\"tN\":10", "\"tN\":null,\"id\":2"),
        OK.replace("\"a_max\":5", "\"a_max\":\"lots\",\"id\":3"),
        "{\"x0\": [1, 2".to_string(),
        OK.replace("\"tN\":10", "\"tN\":0.4"),
    ];
    let (code, out, err) = plan(&(lines.join("\n") + "\n"));
    assert_eq!(code, 2, "a bad line makes the exit code 2: {err}");
    let a = answers(&out);
    assert_eq!(a.len(), 5, "{out}");
    assert_eq!(a[0]["feasible"], true);
    assert_eq!(
        (a[1]["feasible"].clone(), a[1]["id"].clone()),
        (true.into(), 2.into())
    );
    assert_eq!(
        (a[2]["field"].clone(), a[2]["id"].clone()),
        ("a_max".into(), 3.into())
    );
    assert_eq!(a[2]["line"], 3);
    assert!(a[3]["error"].as_str().unwrap().contains("invalid JSON"));
    assert_eq!(a[4]["feasible"], false);
    assert_eq!(err.lines().count(), 2, "{err}");
    // All good lines: exit 0.
    let (code, out, _) = plan(&format!("{OK}\n{OK}\n{OK}"));
    assert_eq!((code, answers(&out).len()), (0, 3));
}

#[test]
fn answers_stream_one_line_at_a_time() {
    // Write one problem, read its answer, only then write the next: this only
    // terminates if each answer is flushed before the next line is read.
    let mut child = Command::new(env!("CARGO_BIN_EXE_dtp"))
        .arg("plan")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("dtp runs");
    let mut stdin = child.stdin.take().unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            if tx.send(line.unwrap()).is_err() {
                break;
            }
        }
    });
    let timeout = Duration::from_secs(60);
    let inputs = [
        OK.replace("\"tN\":10", "\"tN\":null,\"id\":\"first\""),
        OK.replace("\"j_max\":100", "\"j_max\":0,\"id\":\"bad\""),
        OK.replace("\"tN\":10", "\"tN\":12,\"id\":\"third\""),
    ];
    for (k, input) in inputs.iter().enumerate() {
        writeln!(stdin, "{input}").unwrap();
        stdin.flush().unwrap();
        let line = rx
            .recv_timeout(timeout)
            .expect("an answer before the next line");
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        match k {
            0 => assert_eq!(
                (v["id"].as_str(), v["feasible"].as_bool()),
                (Some("first"), Some(true))
            ),
            1 => assert_eq!(
                (v["id"].as_str(), v["field"].as_str()),
                (Some("bad"), Some("j_max"))
            ),
            _ => assert_eq!(
                (v["id"].as_str(), v["tN"].as_f64()),
                (Some("third"), Some(12.0))
            ),
        }
    }
    drop(stdin);
    assert!(rx.recv_timeout(timeout).is_err(), "no extra answer");
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(2));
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

/// The CPUs a process may run on, as `/proc/PID/status` lists them.
fn cpus_allowed(pid: u32) -> Option<String> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .map(|v| v.trim().to_string())
}

/// `dtp up --cpu N` runs itself and every peer it launches on CPU N; a CPU
/// it may not use is a one-line error naming the flag.
#[test]
fn up_cpu_pins_the_run_and_every_peer() {
    let dir = std::env::temp_dir().join(format!("dtp-up-cpu-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_dtp"))
        .args(["up", "--cpu", "4096", "--quiet", "--no-plots"])
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--cpu: CPU 4096 is not one"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");

    // The last CPU this machine has (the parent of the peers stays where
    // the test runs, so the peers' list shows the flag, not inheritance).
    let last = std::thread::available_parallelism().unwrap().get() - 1;
    let mut up = Command::new(env!("CARGO_BIN_EXE_dtp"))
        .args(["up", "--realtime", "--until", "3", "--quiet", "--no-plots"])
        .args(["--cpu", &last.to_string(), "--robot", "cpu_test"])
        .arg("--out")
        .arg(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    assert_ne!(
        cpus_allowed(std::process::id()).as_deref(),
        Some(last.to_string().as_str()),
        "this test itself must not be pinned already"
    );
    // Its peers, once they are up: children of `dtp up` in /proc.
    let mut seen = Vec::new();
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while seen.len() < 4 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        seen = std::fs::read_dir("/proc")
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
            .filter(|pid| {
                std::fs::read_to_string(format!("/proc/{pid}/stat"))
                    .ok()
                    .and_then(|s| {
                        let after = s.rsplit_once(')')?.1.split_whitespace().nth(1)?.to_string();
                        after.parse::<u32>().ok()
                    })
                    == Some(up.id())
            })
            .collect();
    }
    assert!(seen.len() >= 4, "the four peers never showed up: {seen:?}");
    assert_eq!(
        cpus_allowed(up.id()).as_deref(),
        Some(last.to_string().as_str())
    );
    for pid in &seen {
        assert_eq!(
            cpus_allowed(*pid).as_deref(),
            Some(last.to_string().as_str()),
            "peer {pid}"
        );
    }
    assert!(up.wait().unwrap().success());
    let _ = std::fs::remove_dir_all(&dir);
}
