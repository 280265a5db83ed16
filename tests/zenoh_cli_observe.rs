//! The traffic can be watched with zenoh-cli (`.venv/bin/zenoh`, installed
//! by tests/run_all.sh): subscribed to `dtp/**` during a short run it prints
//! a JSON payload, schema 2, for every main key.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dtp_scenario::Scenario;

#[test]
fn zenoh_cli_prints_json_for_every_main_key() {
    let cli = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/zenoh");
    assert!(
        cli.exists(),
        "{} not found: tests/run_all.sh installs zenoh-cli into .venv",
        cli.display()
    );
    let dir = harness::scratch("zenoh-cli");
    let mut sc = Scenario::builtin("interrupted").unwrap();
    sc.run_time = 2.5;
    let mut run = harness::Run::new(&sc, &dir);
    let observer_port = run.launch.ports[3];
    // The command of deploy/README.md, with the key printed too.
    let mut child = Command::new(&cli)
        .args(["--connect", &format!("tcp/127.0.0.1:{observer_port}")])
        .args(["--cfg", "scouting/multicast/enabled:false"])
        .args([
            "subscribe",
            "-k",
            "dtp/**",
            "--decoder",
            "json",
            "--line",
            "{key} {value}",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start zenoh-cli");
    let stdout = child.stdout.take().expect("stdout");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    // zenoh-cli (Python) needs a moment to subscribe; the run starts only
    // when the peers are up, so wait until it is linked to the observer.
    let t0 = Instant::now();
    while run.session.info().peers_zid().wait_count() < 1 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "zenoh-cli did not connect"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    for p in ["planner", "selector", "controller", "sim"] {
        run.start(p);
    }
    run.observe();
    run.wait_until(sc.run_time, Duration::from_secs(120));
    run.finish_at(sc.run_time);
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    while let Ok(line) = rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        let Some((key, value)) = line.split_once(' ') else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(value)
            .unwrap_or_else(|e| panic!("not JSON on {key}: {e}: {value}"));
        assert_eq!(
            v["schema"],
            serde_json::json!(dtp_interfaces::SCHEMA_VERSION),
            "{key}: {value}"
        );
        *seen.entry(key.to_string()).or_default() += 1;
    }
    let _ = child.kill();
    let _ = child.wait();
    for k in [
        "joint_state",
        "torque",
        "ee_state",
        "reference",
        "lock",
        "horizon",
        "planner_status",
        "clock",
    ] {
        let key = format!("dtp/arm6/{k}");
        assert!(
            seen.get(&key).copied().unwrap_or(0) > 0,
            "no {key} seen; saw {seen:?}"
        );
    }
}

trait WaitCount {
    fn wait_count(self) -> usize;
}

impl<T: dtp_peer::zenoh::Wait<To = I>, I: Iterator> WaitCount for T {
    fn wait_count(self) -> usize {
        self.wait().count()
    }
}
