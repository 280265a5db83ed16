//! `dtp-bench`: every hot path side by side with the tool a user would
//! otherwise pick, in one run, one table and one `bench.json`; and
//! `dtp-bench loop`, the 1 kHz loop over zenoh ([`bench_loop`]). A binary
//! of its own beside `dtp` (which it runs for the peers and `dtp up`), so
//! the product binary carries neither its code nor its counting allocator.
//! Every figure is p50 / p99 / max, every comparison a ratio of two rows
//! measured in the same run. Measurement code lives here, not in the cores:
//! it calls their public APIs.
//!
//! Rows (`--rows`, comma-separated groups; default all but `arms`):
//! - `horizon` ([`horizon`]): the QP of every case set, warm and cold, and the
//!   same QPs through Clarabel's and cvxpy's Python APIs;
//! - `cores` ([`cores`]): selector tick, controller step, sim step, ABA and
//!   CRBA in one closed loop, and Pinocchio's `aba`/`crba` on the same URDF
//!   and states; the in-process arm scenario's wall time;
//! - `codec` ([`codec`]): encode/decode per message type with allocations;
//! - `loop` ([`net`]): the 1 kHz loop over zenoh against a bare ping-pong;
//! - `cpu` ([`cpu`]): CPU per peer and for the observer of `dtp up --realtime`,
//!   and of the same traffic through zenoh alone ([`traffic`]), its floor;
//! - `arms`: how many arms run side by side (slow; not in `--quick`).
//!
//! Python anchors run `components/bench/anchors.py` (embedded, written to
//! the output folder) with `--python` or `./.venv/bin/python`; nothing is
//! installed. A row without numbers says why (`skipped`).

pub mod alloc;
pub mod bench_loop;
pub mod codec;
pub mod cores;
pub mod cpu;
pub mod horizon;
pub mod net;
pub mod stats;
pub mod traffic;

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::{json, Value};

use stats::Row;

/// The anchors' script, shipped in the binary.
const ANCHORS_PY: &str = include_str!("../anchors.py");

/// The `dtp` binary beside this one: the peers and `dtp up` the rows run.
pub fn dtp_exe() -> anyhow::Result<PathBuf> {
    let me = std::env::current_exe().context("current_exe")?;
    let dtp = me.with_file_name("dtp");
    anyhow::ensure!(
        dtp.is_file(),
        "dtp-bench runs the dtp binary installed beside it, and {} is missing",
        dtp.display()
    );
    Ok(dtp)
}

/// Row groups, in table order.
pub const GROUPS: [&str; 6] = ["horizon", "cores", "codec", "loop", "cpu", "arms"];

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Write the results here (JSON).
    #[arg(long, default_value = "bench.json")]
    pub out: PathBuf,
    /// Fewer samples and shorter runs (under a minute); never the arms row.
    #[arg(long)]
    pub quick: bool,
    /// Row groups to run, comma-separated: horizon, cores, codec, loop, cpu,
    /// arms (default: all but arms).
    #[arg(long, value_delimiter = ',')]
    pub rows: Vec<String>,
    /// Python for the anchors (default: ./.venv/bin/python if present).
    #[arg(long, value_name = "PATH")]
    pub python: Option<PathBuf>,
    /// Arms row: the counts to try, in increasing order (default 1,2,3,4;
    /// with `--one-process` 2,4,6,8,10).
    #[arg(long, value_delimiter = ',')]
    pub arms: Vec<usize>,
    /// Arms row: run arm k on CPU k mod cores (`dtp up --cpu`).
    #[arg(long)]
    pub pin: bool,
    /// Arms row: every arm with `dtp up --ee-state when-used` (320 EE states
    /// a second instead of 1000).
    #[arg(long)]
    pub ee_when_used: bool,
    /// Arms row: every arm with `dtp up --one-process` (its four peers in
    /// one process on one session).
    #[arg(long)]
    pub one_process: bool,
    /// Arms row: every arm with `dtp up --watch status` (nothing subscribed
    /// to its 1 kHz streams; a run passes when it reaches the target with
    /// < 1 % missed and no protective stop, the holder's force unobserved).
    /// With `--one-process` the counts are 8, 16, 24, 32, 40.
    #[arg(long)]
    pub watch_status: bool,
    /// Folder for logs, the anchors' job and the peers' files.
    #[arg(long, default_value = "out/bench")]
    pub work: PathBuf,
    /// Print the table of an earlier run's bench.json and measure nothing
    /// (docs/performance.md's last-run table is this of docs/bench.json).
    #[arg(long, value_name = "BENCH_JSON")]
    pub render: Option<PathBuf>,
    #[arg(long, hide = true)]
    pub echo_listen: Option<u16>,
    #[arg(long, hide = true, default_value_t = 0)]
    pub echo_reply_bytes: usize,
    #[arg(long, hide = true)]
    pub exit_on_stdin_close: bool,
    /// One role of the arm's traffic through zenoh alone ([`traffic`]).
    #[arg(long, hide = true)]
    pub traffic_role: Option<String>,
    #[arg(long, hide = true, value_delimiter = ',')]
    pub traffic_ports: Vec<u16>,
    /// The observer of that traffic, which starts the roles: writes
    /// `<work>/traffic.json` after this many seconds.
    #[arg(long, hide = true)]
    pub traffic_seconds: Option<f64>,
}

pub fn run(a: Args) -> i32 {
    dtp_peer::init_log();
    if let Some(path) = &a.render {
        return match render(path) {
            Ok(t) => {
                print!("{t}");
                0
            }
            Err(e) => {
                eprintln!("dtp-bench --render: {e:#}");
                2
            }
        };
    }
    if let Some(p) = a.echo_listen {
        return match net::echo(p, a.echo_reply_bytes) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("dtp-bench --echo-listen: {e:#}");
                1
            }
        };
    }
    let traffic = match (&a.traffic_role, a.traffic_seconds) {
        (Some(r), _) => Some(traffic::peer(r, &a.traffic_ports)),
        (None, Some(s)) => Some(traffic::observer(&a.work, s)),
        (None, None) => None,
    };
    if let Some(r) = traffic {
        return match r {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("dtp-bench (traffic): {e:#}");
                1
            }
        };
    }
    let groups: Vec<String> = if a.rows.is_empty() {
        GROUPS[..5].iter().map(|s| s.to_string()).collect()
    } else {
        a.rows.clone()
    };
    if let Some(g) = groups.iter().find(|g| !GROUPS.contains(&g.as_str())) {
        eprintln!(
            "dtp-bench: --rows: unknown group {g} (one of {})",
            GROUPS.join(", ")
        );
        return 2;
    }
    match bench(&a, &groups) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("dtp-bench: {e:#}");
            1
        }
    }
}

/// The machine, for the table's header.
fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, m)| m.trim().to_string())
        })
        .unwrap_or_else(|| "?".into());
    json!({
        "nproc": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "cpu_model": cpu,
        "load_average": load(),
    })
}

/// 1, 5 and 15 minute load averages.
fn load() -> Vec<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .map(|s| {
            s.split_whitespace()
                .take(3)
                .filter_map(|x| x.parse().ok())
                .collect()
        })
        .unwrap_or_default()
}

/// The Python to use, or why there is none.
fn python(a: &Args) -> Result<PathBuf, String> {
    match &a.python {
        Some(p) if p.exists() => Ok(p.clone()),
        Some(p) => Err(format!("--python {} not found", p.display())),
        None => {
            let p = PathBuf::from(".venv/bin/python");
            if p.exists() {
                Ok(p)
            } else {
                Err("no ./.venv/bin/python (tests/run_all.sh creates it; or pass --python)".into())
            }
        }
    }
}

/// Runs the anchors' script on `job`; its JSON answer, or why there is none.
fn anchors(py: &Result<PathBuf, String>, work: &Path, job: &Value) -> Result<Value, String> {
    let py = py.as_ref().map_err(|e| e.clone())?;
    let go = || -> anyhow::Result<Value> {
        let script = work.join("anchors.py");
        std::fs::write(&script, ANCHORS_PY)?;
        let job_path = work.join("anchors_job.json");
        std::fs::write(&job_path, serde_json::to_vec(job)?)?;
        let o = std::process::Command::new(py)
            .arg(&script)
            .arg(&job_path)
            .output()
            .with_context(|| format!("running {}", py.display()))?;
        if !o.status.success() {
            let err = String::from_utf8_lossy(&o.stderr);
            anyhow::bail!(
                "{} exited with {}: {}",
                script.display(),
                o.status,
                err.lines().last().unwrap_or("")
            );
        }
        Ok(serde_json::from_slice(&o.stdout)?)
    };
    go().map_err(|e| format!("Python anchors failed: {e:#}"))
}

fn bench(a: &Args, groups: &[String]) -> anyhow::Result<()> {
    let on = |g: &str| groups.iter().any(|x| x == g);
    std::fs::create_dir_all(&a.work).with_context(|| a.work.display().to_string())?;
    let work = a.work.canonicalize().unwrap_or_else(|_| a.work.clone());
    let q = a.quick;
    let py = python(a);
    let load_start = load();
    let mut rows: Vec<Row> = Vec::new();
    let mut skipped_groups = Vec::new();

    if on("horizon") {
        eprintln!("dtp-bench: horizon solves…");
        let sets = horizon::sets();
        let sizes = if q {
            horizon::Sizes {
                warm: 1000,
                cold: 300,
                clarabel: 200,
            }
        } else {
            horizon::Sizes {
                warm: 10000,
                cold: 2000,
                clarabel: 1000,
            }
        };
        for s in &sets {
            rows.extend(horizon::rows(s, &sizes));
        }
        let mut job = horizon::job(&sets)?;
        let (passes, cold, cvx) = if q { (2, 1, 1) } else { (10, 3, 3) };
        job["qp_passes"] = json!(passes);
        job["cold_passes"] = json!(cold);
        job["cvxpy_passes"] = json!(cvx);
        eprintln!("dtp-bench: the same QPs in Python…");
        let ans = anchors(&py, &work, &job);
        rows.extend(horizon::anchor_rows(
            &sets,
            ans.as_ref().map_err(String::as_str),
        ));
    }
    let mut msgs = Vec::new();
    if on("cores") || on("codec") {
        eprintln!("dtp-bench: cores…");
        let m = cores::measure(if q { 3000 } else { 20000 })?;
        if on("cores") {
            let job = cores::job(&work, &m, if q { 5000 } else { 50000 })?;
            let ans = anchors(&py, &work, &job);
            rows.extend(m.rows.iter().cloned());
            rows.extend(cores::anchor_rows(&m, ans.as_ref().map_err(String::as_str)));
            rows.push(cores::in_process(if q { 3 } else { 9 }));
        }
        msgs = m.msgs;
    }
    if on("codec") {
        eprintln!("dtp-bench: codec…");
        rows.extend(codec::rows(&msgs, if q { 2000 } else { 20000 }));
    }
    if on("loop") {
        eprintln!("dtp-bench: the 1 kHz loop over zenoh, and the bare ping-pong…");
        rows.extend(net::rows(&work.join("net"), if q { 2.0 } else { 10.0 }));
    }
    if on("cpu") {
        eprintln!("dtp-bench: CPU of dtp up --realtime…");
        rows.extend(cpu::rows(&work, if q { 4.0 } else { 10.0 }));
    }
    if on("arms") {
        if q {
            skipped_groups.push(json!({"group": "arms", "reason": "not in --quick"}));
        } else {
            eprintln!("dtp-bench: arms side by side…");
            rows.extend(cpu::arms_rows(
                &work.join("arms"),
                &match (a.arms.is_empty(), a.one_process, a.watch_status) {
                    (false, _, _) => a.arms.clone(),
                    (true, false, _) => vec![1, 2, 3, 4],
                    (true, true, false) => vec![2, 4, 6, 8, 10],
                    (true, true, true) => vec![8, 16, 24, 32, 40],
                },
                25.0,
                a.pin,
                cpu::Knobs {
                    cpu: None,
                    ee_when_used: a.ee_when_used,
                    one_process: a.one_process,
                    watch_status: a.watch_status,
                    bare_zenoh: false,
                },
            ));
        }
    }
    stats::fill_ratios(&mut rows);
    let mut m = machine();
    m["load_average_start"] = json!(load_start);
    m["load_average_end"] = m["load_average"].clone();
    if let Some(o) = m.as_object_mut() {
        o.remove("load_average");
    }
    let doc = json!({
        "schema": 1,
        "command": "dtp-bench",
        "quick": q,
        "groups": groups,
        "python": py.as_ref().map(|p| p.display().to_string()).unwrap_or_default(),
        "machine": m,
        "ratio": "this row's figure / the named row's (< 1: this row costs less)",
        "rows": rows,
        "skipped_groups": skipped_groups,
    });
    print!("{}", table(&doc));
    std::fs::write(&a.out, serde_json::to_string_pretty(&doc)?)
        .with_context(|| a.out.display().to_string())?;
    eprintln!("dtp-bench: wrote {}", a.out.display());
    Ok(())
}

/// The table of the bench.json at `path`.
pub fn render(path: &Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let doc: Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    anyhow::ensure!(
        doc["schema"] == 1 && doc["rows"].is_array(),
        "{}: not a bench.json of schema 1",
        path.display()
    );
    Ok(table(&doc))
}

fn num(x: f64) -> String {
    if x >= 100.0 {
        format!("{x:.0}")
    } else if x >= 10.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.2}")
    }
}

/// A ratio with three significant digits, and its inverse when < 1 (0.012 (1/84)).
fn ratio(x: f64) -> String {
    if x >= 1.0 {
        format!("{x:.2}")
    } else {
        let digits = (2 - x.log10().floor() as i32).max(0) as usize;
        let inv = 1.0 / x;
        if inv < 10.0 {
            format!("{x:.digits$} (1/{inv:.1})")
        } else {
            format!("{x:.digits$} (1/{inv:.0})")
        }
    }
}

/// The table of a `bench.json` document (Markdown, so it can go into the
/// docs as printed: `dtp-bench --render bench.json`).
pub fn table(doc: &Value) -> String {
    let m = &doc["machine"];
    let mut s = format!(
        "machine: {} x {}, load {} at start, {} at end{}\n\n",
        m["nproc"],
        m["cpu_model"].as_str().unwrap_or("?"),
        m["load_average_start"],
        m["load_average_end"],
        if doc["quick"].as_bool() == Some(true) {
            " (--quick)"
        } else {
            ""
        }
    );
    s.push_str("| row | unit | p50 | p99 | max | n | ratio p50 / p99 (this / that) | note |\n|---|---|---|---|---|---|---|---|\n");
    let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    let text = |v: &Value| v.as_str().unwrap_or("?").to_string();
    for r in doc["rows"].as_array().into_iter().flatten() {
        let note = extra_note(r);
        let st = &r["stats"];
        if st.is_object() {
            let ratios: Vec<String> = r["ratios"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|x| {
                    format!(
                        "{} / {} vs {}",
                        ratio(f(&x["p50"])),
                        ratio(f(&x["p99"])),
                        text(&x["against"])
                    )
                })
                .collect();
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
                text(&r["what"]),
                text(&r["unit"]),
                num(f(&st["p50"])),
                num(f(&st["p99"])),
                num(f(&st["max"])),
                st["n"],
                ratios.join("; "),
                note
            ));
        } else {
            s.push_str(&format!(
                "| {} | {} | — | — | — | — | | skipped: {} |\n",
                text(&r["what"]),
                text(&r["unit"]),
                text(&r["skipped"])
            ));
        }
    }
    s
}

/// The one or two facts of a row's `extra` worth a table cell.
fn extra_note(r: &Value) -> String {
    let e = &r["extra"];
    let mut v = Vec::new();
    if let Some(x) = e["allocations_per_message"].as_f64() {
        v.push(format!("{x} allocs/msg"));
    }
    if let Some(x) = e["missed_share"].as_f64() {
        v.push(format!("missed {:.2} %", 100.0 * x));
    }
    if let Some(x) = e["whole_window_percent"].as_f64() {
        v.push(format!("whole run {x:.1} %"));
    }
    let run = &e["run"];
    if let (Some(m), Some(l)) = (run["mpc_runs"].as_u64(), run["locked_runs"].as_u64()) {
        v.push(format!(
            "unwatched run: {m} MPC runs, {l} locked, t_N shifted {:.2} s",
            run["tN_shift_s"].as_f64().unwrap_or(f64::NAN)
        ));
    }
    if r["group"] == "horizon" {
        let share = |k: &str| e[k].as_f64().unwrap_or(0.0) * 100.0;
        if e.get("axes_clarabel").is_some() {
            v.push(format!(
                "axes: kkt {:.0} %, active set {:.0} %, clarabel {:.0} %",
                share("axes_equality_kkt"),
                share("axes_active_set"),
                share("axes_clarabel")
            ));
        }
        if let Some(n) = e["unsolved"].as_u64().filter(|n| *n > 0) {
            v.push(format!("{n} unsolved"));
        }
    }
    if let Some(rates) = run["per_second"].as_object() {
        let r: Vec<String> = rates
            .iter()
            .map(|(t, n)| format!("{t} {:.0}", n.as_f64().unwrap_or(f64::NAN)))
            .collect();
        v.push(format!("observed per second: {}", r.join(", ")));
    }
    if let Some(x) = e["real_time_factor_at_p50"].as_f64() {
        v.push(format!("{x:.0}× real time at the p50"));
    }
    if let Some(d) = e["max_abs_qdd_difference_to_dtp"].as_f64() {
        v.push(format!("|qdd − dtp's| ≤ {d:.1e}"));
    }
    v.join(", ")
}
