//! CPU rows: `dtp up --realtime` for a few seconds, each of its children's
//! and its own user + system time read from `/proc/<pid>/stat` every 250 ms
//! (on the wall clock one simulated second is one second, so CPU seconds per
//! simulated second is the share of one core). The figures are over sliding
//! 1 s windows after a 1 s warm-up; `dtp up` itself is the observer. And the arms count: N such runs side by side.

use dtp_interfaces::PeerId;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde_json::{json, Value};

use super::stats::{Row, Stats};
use dtp::up::{ARM, PEERS};

/// USER_HZ; 100 on Linux.
const TICKS: f64 = 100.0;

/// (parent pid, user + system time in s) of `pid`.
fn stat(pid: u32) -> Option<(u32, f64)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let f: Vec<&str> = s.rsplit_once(')')?.1.split_whitespace().collect();
    let ppid = f.get(1)?.parse().ok()?;
    let ut: f64 = f.get(11)?.parse().ok()?;
    let st: f64 = f.get(12)?.parse().ok()?;
    Some((ppid, (ut + st) / TICKS))
}

/// The subcommand a `dtp` process runs (`planner`, …) or the program's name.
fn role(pid: u32) -> Option<String> {
    let c = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let args: Vec<String> = c
        .split(|b| *b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    if let Some(i) = args.iter().position(|a| a == "--traffic-role") {
        return args.get(i + 1).cloned();
    }
    let sub = args.get(1)?;
    Some(if PEERS.contains(&sub.as_str()) || sub == ARM {
        sub.clone()
    } else {
        args[0].rsplit('/').next().unwrap_or("?").to_string()
    })
}

/// Direct children of `parent`.
fn children(parent: u32) -> Vec<u32> {
    let Ok(d) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    d.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|p| stat(*p).is_some_and(|(pp, _)| pp == parent))
        .collect()
}

/// How an arm runs: `dtp up`'s knobs that the CPU and arms rows compare.
#[derive(Debug, Clone, Copy, Default)]
pub struct Knobs {
    /// `--cpu N`.
    pub cpu: Option<usize>,
    /// `--ee-state when-used`.
    pub ee_when_used: bool,
    /// `--one-process`.
    pub one_process: bool,
    /// `--watch status`: nothing subscribes to the arm's 1 kHz streams.
    pub watch_status: bool,
    /// Not `dtp up` but the arm's traffic through zenoh alone
    /// ([`super::traffic`]): the floor under the other rows.
    pub bare_zenoh: bool,
}

impl Knobs {
    /// The processes of the arm, by role.
    fn roles(&self) -> &'static [&'static str] {
        if self.one_process {
            &[ARM]
        } else {
            &PEERS
        }
    }
}

/// `dtp up` of one arm on the wall clock (with `bare_zenoh`, this
/// binary as its traffic's observer instead).
fn up_command(robot: &str, out: &Path, seconds: f64, k: Knobs) -> anyhow::Result<Command> {
    let mut c = Command::new(if k.bare_zenoh {
        std::env::current_exe().context("current_exe")?
    } else {
        crate::dtp_exe()?
    });
    c.args(up_args(robot, out, seconds, k));
    Ok(c)
}

/// The arguments of [`up_command`].
fn up_args(robot: &str, out: &Path, seconds: f64, k: Knobs) -> Vec<String> {
    if k.bare_zenoh {
        return vec![
            "--traffic-seconds".into(),
            format!("{seconds}"),
            "--work".into(),
            out.display().to_string(),
        ];
    }
    let mut v: Vec<String> = [
        "up",
        "--realtime",
        "--scenario",
        "interrupted",
        "--quiet",
        "--no-plots",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend([
        "--until".into(),
        format!("{seconds}"),
        "--stall-timeout".into(),
        "60".into(),
        "--robot".into(),
        robot.into(),
        "--out".into(),
        out.display().to_string(),
    ]);
    if let Some(c) = k.cpu {
        v.extend(["--cpu".into(), c.to_string()]);
    }
    if k.ee_when_used {
        v.extend(["--ee-state".into(), "when-used".into()]);
    }
    if k.one_process {
        v.push("--one-process".into());
    }
    if k.watch_status {
        v.extend(["--watch".into(), "status".into()]);
    }
    v
}

/// The CPU rows, then against them the same arm with `dtp up --cpu 1`
/// (every peer and the observer on one core), with `--ee-state when-used`
/// (the controller publishes 320 EE states a second, not 1000), with both,
/// with `--one-process` (the four peers on one session), alone, with
/// `--ee-state when-used` and with `--cpu 1`, and with `--watch status`
/// (nothing subscribed to the 1 kHz streams), four processes and one; and
/// first, right after it, the same traffic through zenoh alone
/// ([`super::traffic`]), per peer too: the transport's floor under them.
pub fn rows(out: &Path, seconds: f64) -> Vec<Row> {
    let mut rows = rows_for(out, seconds, Knobs::default());
    let (pinned, when_used, one) = (Some(1), true, true);
    // The floor first, next to the run it is the floor of (the host's
    // load moves both).
    for (k, id_part, what) in [
        (
            Knobs {
                bare_zenoh: true,
                ..Knobs::default()
            },
            "bare_zenoh",
            "the same traffic through zenoh alone (no codec, no machines)",
        ),
        (
            Knobs {
                cpu: pinned,
                ..Knobs::default()
            },
            "pinned",
            "dtp up --cpu 1",
        ),
        (
            Knobs {
                ee_when_used: when_used,
                ..Knobs::default()
            },
            "ee_when_used",
            "dtp up --ee-state when-used",
        ),
        (
            Knobs {
                cpu: pinned,
                ee_when_used: when_used,
                ..Knobs::default()
            },
            "pinned_ee_when_used",
            "dtp up --cpu 1 --ee-state when-used",
        ),
        (
            Knobs {
                one_process: one,
                ..Knobs::default()
            },
            "one_process",
            "dtp up --one-process",
        ),
        (
            Knobs {
                one_process: one,
                ee_when_used: when_used,
                ..Knobs::default()
            },
            "one_process_ee_when_used",
            "dtp up --one-process --ee-state when-used",
        ),
        (
            Knobs {
                one_process: one,
                cpu: pinned,
                ..Knobs::default()
            },
            "pinned_one_process",
            "dtp up --cpu 1 --one-process",
        ),
        (
            Knobs {
                watch_status: true,
                ..Knobs::default()
            },
            "unwatched",
            "dtp up --watch status",
        ),
        (
            Knobs {
                one_process: one,
                watch_status: true,
                ..Knobs::default()
            },
            "one_process_unwatched",
            "dtp up --one-process --watch status",
        ),
    ] {
        for r in rows_for(out, seconds, k) {
            // The arm and the observer; for the floor every peer too.
            if !(k.bare_zenoh || r.id == "cpu.arm" || r.id == "cpu.observer") {
                continue;
            }
            let id = r.id.clone();
            let id = id.as_str();
            let mut r = match (k.watch_status, id) {
                // Another observer (of the status only): no comparison.
                (true, "cpu.observer") => r,
                (true, _) if k.one_process => r.vs(id).vs("cpu.one_process.arm"),
                _ => r.vs(id),
            };
            r.id = id.replace("cpu.", &format!("cpu.{id_part}."));
            r.what = format!("{}, {what}", r.what);
            rows.push(r);
        }
    }
    rows
}

/// CPU share of one core per peer and for the observer.
fn rows_for(out: &Path, seconds: f64, k: Knobs) -> Vec<Row> {
    match measure(out, seconds, k) {
        Ok(r) => r,
        Err(e) => ["cpu.arm", "cpu.observer"]
            .iter()
            .map(|id| Row::new(*id, "cpu", *id).skip(format!("failed: {e:#}")))
            .collect(),
    }
}

fn measure(out: &Path, seconds: f64, k: Knobs) -> anyhow::Result<Vec<Row>> {
    let roles = k.roles();
    let mut child = up_command("bench", &out.join("cpu"), seconds, k)?
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting dtp up")?;
    let up = child.id();
    // Samples per role: (wall s since start, cpu s).
    let mut samples: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let start = Instant::now();
    let mut first_all: Option<f64> = None;
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break s;
        }
        let t = start.elapsed().as_secs_f64();
        let mut seen = Vec::new();
        for pid in children(up) {
            if let (Some(r), Some((_, cpu))) = (role(pid), stat(pid)) {
                if roles.contains(&r.as_str()) {
                    seen.push(r.clone());
                    samples.entry(r).or_default().push((t, cpu));
                }
            }
        }
        if let Some((_, cpu)) = stat(up) {
            samples.entry("observer".into()).or_default().push((t, cpu));
        }
        if first_all.is_none() && seen.len() == roles.len() {
            first_all = Some(t);
        }
        std::thread::sleep(Duration::from_millis(250));
    };
    if !status.success() {
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = std::io::Read::read_to_string(&mut e, &mut err);
        }
        anyhow::bail!("dtp up exited with {status}: {}", err.trim());
    }
    let from = first_all.context("the peers' processes were never seen running")? + 1.0;
    // Per role, the share of each sampling window after the warm-up, and
    // over the whole steady window.
    let window = |v: &[(f64, f64)]| -> (Vec<f64>, f64, f64) {
        let v: Vec<&(f64, f64)> = v.iter().filter(|(t, _)| *t >= from).collect();
        // Sliding windows of ≥ 1 s (CPU time has 10 ms resolution).
        let shares = (0..v.len())
            .filter_map(|i| {
                let j = (i..v.len()).find(|&j| v[j].0 >= v[i].0 + 1.0)?;
                Some(100.0 * (v[j].1 - v[i].1) / (v[j].0 - v[i].0))
            })
            .collect();
        match (v.first(), v.last()) {
            (Some(a), Some(b)) if b.0 > a.0 => {
                (shares, 100.0 * (b.1 - a.1) / (b.0 - a.0), b.0 - a.0)
            }
            _ => (shares, f64::NAN, 0.0),
        }
    };
    let mut rows = Vec::new();
    let mut total = 0.0;
    let mut per_peer = serde_json::Map::new();
    let mut sum_windows: Vec<f64> = Vec::new();
    for &p in roles {
        let (shares, whole, span) = window(samples.get(p).map_or(&[][..], |v| v));
        total += whole;
        per_peer.insert(p.to_string(), json!(whole));
        for (i, s) in shares.iter().enumerate() {
            if i < sum_windows.len() {
                sum_windows[i] += s;
            } else {
                sum_windows.push(*s);
            }
        }
        if k.one_process {
            continue; // one process: its row is the arm's
        }
        rows.push(
            Row::new(
                format!("cpu.{p}"),
                "cpu",
                format!("CPU, {p} peer (% of one core = CPU ms per simulated s / 10)"),
            )
            .unit("%")
            .samples(shares)
            .extra(json!({"whole_window_percent": whole, "window_s": span})),
        );
    }
    // Unwatched, what the run did is in status.json (nothing else saw it):
    // its MPC runs, the locked ones and how far the holds shifted t_N.
    let done = if k.bare_zenoh {
        let path = out.join("cpu").join("traffic.json");
        serde_json::from_slice::<Value>(
            &std::fs::read(&path).with_context(|| path.display().to_string())?,
        )?
    } else if k.watch_status {
        let path = out.join("cpu").join("status.json");
        let s: Value = serde_json::from_slice(
            &std::fs::read(&path).with_context(|| path.display().to_string())?,
        )?;
        let shift = s["last_planned_tN_s"]
            .as_f64()
            .zip(s["first_planned_tN_s"].as_f64());
        json!({
            "sim_t": s["sim_t"],
            "mpc_runs": s["mpc_runs"],
            "locked_runs": s["locked_runs"],
            "tN_shift_s": shift.map(|(l, f)| l - f),
        })
    } else {
        Value::Null
    };
    rows.insert(
        0,
        Row::new(
            "cpu.arm",
            "cpu",
            if k.one_process {
                "CPU, one arm's four peers together, one process (% of one core)"
            } else {
                "CPU, one arm's four peers together (% of one core)"
            },
        )
            .unit("%")
            .samples(sum_windows)
            .extra(json!({"whole_window_percent": total, "per_peer_percent": per_peer, "seconds": seconds, "run": done})),
    );
    let (shares, whole, span) = window(samples.get("observer").map_or(&[][..], |v| v));
    rows.push(
        Row::new(
            "cpu.observer",
            "cpu",
            "CPU, dtp up's observer (% of one core)",
        )
        .unit("%")
        .samples(shares)
        .extra(json!({"whole_window_percent": whole, "window_s": span})),
    );
    Ok(rows)
}

/// How many arms run side by side with every run reaching its target, < 1 %
/// deadlines missed and ≤ 60 N on the holder: `counts` in increasing order,
/// stopping at the first that fails.
pub fn arms_rows(out: &Path, counts: &[usize], seconds: f64, pin: bool, knobs: Knobs) -> Vec<Row> {
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    let exe = match crate::dtp_exe() {
        Ok(e) => e,
        Err(e) => return vec![Row::new("arms.carried", "arms", "arms").skip(format!("{e:#}"))],
    };
    let mut carried = 0;
    let mut tried = Vec::new();
    for &n in counts {
        let children: Vec<_> = (0..n)
            .map(|k| {
                Command::new(&exe)
                    .args(up_args(
                        &format!("arm{k}"),
                        &out.join(format!("arms{n}/arm{k}")),
                        seconds,
                        Knobs {
                            cpu: pin.then_some(k % cores),
                            ..knobs
                        },
                    ))
                    .stdout(Stdio::piped())
                    .stderr(Stdio::null())
                    .spawn()
            })
            .collect();
        let mut ok = true;
        let mut runs = Vec::new();
        for c in children {
            let stdout = c
                .ok()
                .and_then(|c| c.wait_with_output().ok())
                .map(|o| o.stdout);
            if knobs.watch_status {
                // status.json: the pose at the end and the sim's health, no
                // force (that needs the 1 kHz streams): no protective stop
                // stands in for it.
                let st = stdout.and_then(|o| serde_json::from_slice::<Value>(&o).ok());
                let sim = st.as_ref().map(|s| &s["health"][PeerId::Sim.name()]);
                let missed = sim.and_then(|h| h["deadlines_missed"].as_f64());
                let stops = sim.and_then(|h| h["faults"].as_u64());
                let reached = st.as_ref().is_some_and(|s| s["reached"] == true);
                let share = missed.map(|m| m / (seconds * 1000.0));
                let pass = reached && share.is_some_and(|x| x < 0.01) && stops == Some(0);
                ok &= pass;
                runs.push(json!({
                    "reached": reached, "deadlines_missed_share": share,
                    "protective_stops": stops, "max_force_n": null, "pass": pass,
                }));
                continue;
            }
            let run = stdout.and_then(|o| serde_json::from_slice::<dtp_scenario::Summary>(&o).ok());
            match run {
                Some(s) => {
                    let missed = s
                        .faults
                        .get(PeerId::Sim.name())
                        .map_or(0, |h| h.deadlines_missed);
                    let share = missed as f64 / (seconds * 1000.0);
                    let pass = s.reached && share < 0.01 && s.max_interaction_force_n <= 60.0;
                    ok &= pass;
                    runs.push(json!({
                        "reached": s.reached, "deadlines_missed_share": share,
                        "max_force_n": s.max_interaction_force_n, "pass": pass,
                    }));
                }
                None => {
                    ok = false;
                    runs.push(
                        json!({"pass": false, "error": "dtp up failed or printed no summary"}),
                    );
                }
            }
        }
        tried.push(json!({"arms": n, "pass": ok, "runs": runs}));
        if !ok {
            break;
        }
        carried = n;
    }
    vec![Row::new(
        "arms.carried",
        "arms",
        format!(
            "arms carried at 1 kHz (interrupted, all reach, < 1 % missed, {}){}{}{}",
            if knobs.watch_status {
                "no protective stop; --watch status: the holder's force is not observed"
            } else {
                "<= 60 N"
            },
            if pin {
                ", arm k on CPU k mod cores"
            } else {
                ""
            },
            if knobs.ee_when_used {
                ", --ee-state when-used"
            } else {
                ""
            },
            if knobs.one_process {
                ", --one-process"
            } else {
                ""
            }
        ),
    )
    .unit("arms")
    .stats(Stats::single(carried as f64), "none tried")
    .extra(json!({"tried": tried, "seconds": seconds, "pinned": pin,
        "ee_state_when_used": knobs.ee_when_used, "one_process": knobs.one_process,
        "watch_status": knobs.watch_status}))]
}
