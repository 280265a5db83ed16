//! `dtp record`: records a running system into an MCAP file until Ctrl-C
//! (SIGINT/SIGTERM close the file cleanly) or `--until T` (s of the system's
//! time: the joint states' `t`, simulated in lockstep, the active wall clock
//! otherwise). Prints the recording's statistics (JSON) on stdout.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::Context;
use dtp_params::Params;
use dtp_record::{Recorder, RunInfo, WriteOptions};
use dtp_scenario::Scenario;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub zenoh: dtp_peer::session::ZenohArgs,
    #[command(flatten)]
    pub names: dtp_peer::KeyArgs,
    /// Key expression to record (default `<prefix>/<robot>/**`).
    #[arg(long)]
    pub keys: Option<String>,
    /// Output file.
    #[arg(long, default_value = "run.mcap")]
    pub out: PathBuf,
    /// Stop once the system's time (the joint states' t) reaches this, s.
    #[arg(long)]
    pub until: Option<f64>,
    /// The scenario the system runs (built-in name or file), stored in the
    /// file so `dtp report` can rebuild the run's report.
    #[arg(long)]
    pub scenario: Option<String>,
    /// The peers' parameter file, stored in the file (default: the
    /// scenario's, else the defaults); its URDF drives the Foxglove scene.
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Declare the liveliness token `…/ready/NAME` once subscribed, so a
    /// lockstep sim started with `--wait-for …,NAME` waits for the recorder.
    #[arg(long, value_name = "NAME")]
    pub announce: Option<String>,
    /// Foxglove scene messages per second of system time (0 = none).
    #[arg(long, default_value_t = dtp_record::scene::DEFAULT_HZ)]
    pub scene_hz: f64,
    /// Samples the queue between the subscriber and the writer holds.
    #[arg(long, default_value_t = dtp_record::recorder::DEFAULT_QUEUE)]
    pub queue: usize,
    /// Target uncompressed chunk size, KiB.
    #[arg(long, default_value_t = 1024)]
    pub chunk_kib: u64,
    /// Close a chunk at least this often, ms (what a SIGKILL can lose).
    #[arg(long, default_value_t = 1000)]
    pub flush_ms: u64,
}

pub fn run(a: Args) -> i32 {
    dtp_peer::init_log();
    crate::exit_code("dtp record", record(&a))
}

/// The run information stored in a recording: parameters from `params`,
/// else the scenario's, else the defaults; the URDF they name.
pub fn run_info(
    prefix: &str,
    robot: &str,
    key_expr: String,
    scenario: Option<Scenario>,
    params: Option<Params>,
    time: Option<dtp_interfaces::TimeMode>,
    writer: &str,
) -> anyhow::Result<RunInfo> {
    let params = match (params, &scenario) {
        (Some(p), _) => p,
        (None, Some(sc)) => sc.params(),
        (None, None) => Params::default(),
    };
    let urdf = params.robot.urdf_text()?;
    Ok(RunInfo {
        prefix: prefix.to_string(),
        robot: robot.to_string(),
        key_expr,
        time,
        params,
        scenario,
        urdf,
        writer: writer.to_string(),
        version: dtp_record::meta::VERSION.to_string(),
    })
}

fn record(a: &Args) -> anyhow::Result<()> {
    let bad = |e: String| anyhow::Error::new(crate::BadInput(e));
    let keys = a.names.keys().map_err(|e| bad(e.to_string()))?;
    if a.until.is_some_and(|u| !u.is_finite()) {
        return Err(bad("--until: must be finite".into()));
    }
    if !(a.scene_hz.is_finite() && a.scene_hz >= 0.0) {
        return Err(bad("--scene-hz: must be >= 0".into()));
    }
    let scenario = match &a.scenario {
        Some(s) => Some(Scenario::load(s).map_err(|e| bad(format!("--scenario: {e}")))?),
        None => None,
    };
    let params = match &a.params {
        Some(p) => Some(Params::load(p).map_err(|e| bad(e.to_string()))?),
        None => None,
    };
    let key_expr = a.keys.clone().unwrap_or_else(|| keys.all());
    let info = run_info(
        &a.names.prefix,
        &a.names.robot,
        key_expr,
        scenario,
        params,
        None,
        "dtp record",
    )?;
    let stop = crate::stop_on_signals()?;
    let session = a.zenoh.open().map_err(|e| bad(e.to_string()))?;
    let opts = WriteOptions {
        chunk_bytes: a.chunk_kib.max(1) * 1024,
        flush_every: Duration::from_millis(a.flush_ms.max(1)),
        scene_hz: a.scene_hz,
    };
    let rec = Recorder::start(&session, &a.out, &info, &opts, a.queue)
        .with_context(|| format!("--out {}", a.out.display()))?;
    let _token = match &a.announce {
        Some(name) => Some(dtp_peer::link::ready_token(&session, &keys, name)?),
        None => None,
    };
    eprintln!(
        "dtp record: recording {} into {} (Ctrl-C to stop)",
        info.key_expr,
        a.out.display()
    );
    let started = Instant::now();
    let cpu0 = cpu_seconds();
    let mut reached_at: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
        if let Some(u) = a.until {
            if rec.last_t() >= u - 1e-9 {
                // The other messages of the last instant travel on other
                // links than its joint state: a moment for them.
                let at = *reached_at.get_or_insert_with(Instant::now);
                if at.elapsed() > Duration::from_millis(300) {
                    break;
                }
            }
        }
    }
    let mut stats = rec.stop()?;
    let wall = started.elapsed().as_secs_f64();
    let cpu = cpu_seconds().zip(cpu0).map(|(b, a)| b - a);
    drop(session);
    stats.file_bytes = std::fs::metadata(&a.out).map_or(0, |m| m.len());
    let mut v = serde_json::to_value(&stats)?;
    if let Some(o) = v.as_object_mut() {
        o.insert("file".into(), a.out.display().to_string().into());
        o.insert("wall_s".into(), wall.into());
        if let Some(c) = cpu {
            o.insert("cpu_s".into(), c.into());
            o.insert("cpu_share".into(), (c / wall.max(1e-9)).into());
        }
    }
    println!("{}", serde_json::to_string_pretty(&v)?);
    if stats.dropped > 0 {
        eprintln!(
            "dtp record: {} samples could not be kept (queue full); see dtp.recording in the file",
            stats.dropped
        );
    }
    Ok(())
}

/// CPU time of this process so far (user + system), s; Linux only.
pub fn cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may contain spaces).
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    // USER_HZ is 100 on Linux.
    Some((utime + stime) / 100.0)
}
