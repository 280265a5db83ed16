//! Overload: several `dtp up --realtime` runs of the held motion
//! (`interrupted`: a person holds the arm from 2 s to 10.5 s) side by side
//! on this machine, each arm under its own `--robot`, until deadlines are
//! missed. Every run either completes or stops safely, and none pushes the
//! holder with more than 60 N or moves the tip faster than 0.25 m/s.
//! `DTP_OVERLOAD_RUNS` sets how many (default 4: two arms per core; and 8,
//! four per core, of `dtp up --one-process`, whose four peers share one
//! process and one session, in a second test that runs after the first). The
//! runs start 3 s apart, so the first arm is moving when the load rises
//! under it: a run that never starts (the sim starts stopped until an
//! on-time stream of commands) would prove nothing, and the first one must
//! have moved.

#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

#[path = "zenoh_harness.rs"]
mod harness;

use std::process::{Command, Stdio};

use dtp_interfaces::PeerState;
use dtp_scenario::Summary;

/// The two tests load the machine one after the other.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn runs(default: usize) -> usize {
    std::env::var("DTP_OVERLOAD_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
fn arms_side_by_side_complete_or_stop_safely_and_stay_gentle() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    overload("overload", runs(4), &[]);
}

#[test]
fn one_process_arms_side_by_side_complete_or_stop_safely_and_stay_gentle() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    overload("overload-one-process", runs(8), &["--one-process"]);
}

/// `n` arms of `dtp up --realtime … <extra>`, 3 s apart.
fn overload(name: &str, n: usize, extra: &[&str]) {
    let dir = harness::scratch(name);
    let children: Vec<_> = (0..n)
        .map(|k| {
            if k > 0 {
                std::thread::sleep(std::time::Duration::from_secs(3));
            }
            Command::new(harness::dtp_exe())
                .args([
                    "up",
                    "--realtime",
                    "--scenario",
                    "interrupted",
                    "--until",
                    "25",
                ])
                .args(extra)
                .args(["--quiet", "--no-plots", "--stall-timeout", "60", "--robot"])
                .arg(format!("arm{k}"))
                .arg("--out")
                .arg(dir.join(format!("arm{k}")))
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let mut late = 0;
    let mut stops = 0;
    for (k, c) in children.into_iter().enumerate() {
        let out = c.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "run {k} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s: Summary = serde_json::from_slice(&out.stdout).unwrap();
        let sim = s.faults.get("sim");
        let stopped = sim.is_some_and(|h| h.faults > 0 || h.state == PeerState::Stopped);
        late += sim.map_or(0, |h| h.deadlines_missed);
        stops += sim.map_or(0, |h| h.faults);
        eprintln!(
            "arm{k}: reached {} (error {:.4} m), peak force {:.1} N, peak tip speed {:.3} m/s, sim: {} stops, {} late commands",
            s.reached,
            s.final_position_error_m,
            s.max_interaction_force_n,
            s.max_tip_speed_mps,
            sim.map_or(0, |h| h.faults),
            sim.map_or(0, |h| h.deadlines_missed),
        );
        assert!(
            s.max_interaction_force_n <= 60.0,
            "arm{k}: {} N on the holder",
            s.max_interaction_force_n
        );
        // The tip speed from the trace: ≤ 0.25 m/s except right after the
        // holder lets go (t = 10.5 s), where the arm springs back over its
        // tracking error, up to d_max = 50 mm when the release comes just
        // before the selector would lock (a restart of the motion after a
        // protective stop can make it so): the impedance's own step
        // response, ≈ 0.31 m/s for 50 mm, bounded by 0.35 m/s.
        let (free, release) = tip_speeds(&dir.join(format!("arm{k}")).join("trace.csv"));
        eprintln!("arm{k}: peak tip speed {free:.3} m/s, {release:.3} m/s after the release");
        assert!(free <= 0.25, "arm{k}: tip at {free} m/s");
        assert!(
            release <= 0.35,
            "arm{k}: tip at {release} m/s after the release"
        );
        if k == 0 {
            assert!(
                s.max_tip_speed_mps > 0.01,
                "the first arm never moved, so the overload was never tried on a moving arm"
            );
        }
        assert!(
            s.reached || stopped,
            "arm{k} neither completed nor stopped safely: {s:?}"
        );
    }
    eprintln!("{n} arms: {late} late commands, {stops} protective stops in all");
}

/// End of the hold in `interrupted`, s.
const RELEASE: f64 = 10.5;

/// Peak tip speed of a run's trace outside and within 0.5 s after the
/// holder's release, m/s.
fn tip_speeds(trace: &std::path::Path) -> (f64, f64) {
    let text = std::fs::read_to_string(trace).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (t, v) = (col("t"), [col("vx"), col("vy"), col("vz")]);
    let (mut free, mut release) = (0.0f64, 0.0f64);
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| f[i].parse::<f64>().unwrap();
        let speed = v.iter().map(|&i| num(i).powi(2)).sum::<f64>().sqrt();
        if (RELEASE..RELEASE + 0.5).contains(&num(t)) {
            release = release.max(speed);
        } else {
            free = free.max(speed);
        }
    }
    (free, release)
}
