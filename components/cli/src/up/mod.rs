//! `dtp up`: the four peers as separate processes on loopback, one
//! scenario, the summary and plots from the traffic.
//!
//! - [`launch`]: spawns `dtp planner|selector|controller|sim` (this
//!   executable; or the Python simulator) in zenoh peer mode, each in its own
//!   process group, stopped by closing its standard input;
//! - [`observe`]: `dtp up`'s own session records the traffic, shows
//!   progress, and reports a peer that exits early or a run that stalls;
//! - [`report`]: the trace rebuilt from the recording, the summary, the files;
//! - [`secure`]: `--secure`, credentials and access control for every
//!   session (and the configs of `deploy/zenoh/secure/`).
//!
//! By default it runs in simulated-time lockstep, so the outcome is the
//! in-process `dtp scenario` outcome bit for bit; `--realtime` runs on the
//! wall clock. Ctrl-C (or SIGTERM) stops the peers, closes the recording
//! and exits 1; a second one exits at once.

pub mod launch;
pub mod observe;
pub mod report;
pub use dtp_peer::secure;

use std::path::PathBuf;

use anyhow::{bail, Context};
use dtp_params::Params;
use dtp_scenario::Scenario;

pub use launch::{free_ports, wait_alive, Launch, PeerProc, ARM, PEERS};
pub use observe::{run_peers, RunOptions, RunOutcome, RunRecord, Watch};

/// File name of `dtp up --record`'s recording in the output folder.
pub const RECORDING: &str = "run.mcap";

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario: a built-in name (free, interrupted, quicker) or a file.
    #[arg(long, default_value = "interrupted")]
    pub scenario: String,
    /// Simulator peer: `rust` (`dtp sim`) or `python` (the Pinocchio
    /// simulator of components/pysim, `PYTHON -m dtp_pysim`).
    #[arg(long, value_parser = ["rust", "python"], default_value = "rust")]
    pub sim: String,
    /// Python for `--sim python` (default: `.venv/bin/python` of the
    /// working directory or of the repository).
    #[arg(long, value_name = "PATH")]
    pub python: Option<PathBuf>,
    /// Planning scheme; overrides the scenario's.
    #[arg(long, value_enum)]
    pub scheme: Option<crate::scenario_cmd::SchemeArg>,
    /// Directory for the summary, the plots, the parameters and the peer logs.
    #[arg(long, default_value = "out/up")]
    pub out: PathBuf,
    /// Run on the wall clock instead of simulated-time lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// With --realtime: for a shared, non-real-time host (a CI VM, a
    /// laptop), whose stalls of up to ~50 ms are then no protective stop:
    /// the watchdogs loosened (torque timeout 60 ms, ...) and a softer wrist
    /// (25 N·m/rad); docs/safety.md, "Shared hosts". Also with --params. Not for an
    /// arm next to people.
    #[arg(long, requires = "realtime")]
    pub shared_host: bool,
    /// First of five loopback ports: planner, selector, controller, this
    /// observer, sim (0 = pick free ports).
    #[arg(long, default_value_t = 0)]
    pub base_port: u16,
    #[command(flatten)]
    pub names: dtp_peer::KeyArgs,
    /// Give up when simulated time stops advancing for this long, s.
    #[arg(long, default_value_t = 30.0)]
    pub stall_timeout: f64,
    /// No progress line.
    #[arg(long)]
    pub quiet: bool,
    /// Peer parameters to use instead of the scenario's (advanced).
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// End of the run, s of simulated time (default: the scenario's `run_time`).
    #[arg(long)]
    pub until: Option<f64>,
    /// Do not write PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Also record every key into `run.mcap` in the output folder (see
    /// `dtp record`); the summary, trace and plots are then made from that
    /// file, as `dtp report run.mcap` makes them.
    #[arg(long)]
    pub record: bool,
    /// MPC rate, Hz, up to the selector's 320 (default: the scenario's, 5).
    #[arg(long, value_name = "HZ")]
    pub planner_hz: Option<f64>,
    /// Lockstep: modelled computation time of an MPC run, s (default: the
    /// scenario's, 0.015); must let the next run see the horizon.
    #[arg(long, value_name = "S")]
    pub planner_delay: Option<f64>,
    /// Authenticate every session (zenoh usrpwd; fresh random passwords in
    /// OUT/secure/, mode 0600) and let each key be put only by its owner
    /// (zenoh access control). See deploy/README.md, "Secure deployment".
    #[arg(long)]
    pub secure: bool,
    /// With --secure: the passwords to use instead of fresh ones, a file of
    /// `user:password` lines for planner, selector, controller, sim,
    /// observer and operator (mode 0600).
    #[arg(long, value_name = "FILE", requires = "secure")]
    pub credentials: Option<PathBuf>,
    /// Run this command and every peer it launches on CPU N (Linux
    /// affinity, inherited): one arm's peers then pass each message on one
    /// core, a fifth to a third less CPU on a 2-core VM (docs/performance.md). For
    /// several arms on one host give each its own CPU.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Which EE states the controller publishes: every plant step (1 kHz,
    /// the default) or only those the selector and the planner act on (320
    /// per second; a fifth less CPU for the arm, docs/performance.md).
    /// Overrides the scenario's `rates.ee_state` (`timing.ee_state` of the
    /// peers' parameters, also with `--params`).
    #[arg(long, value_name = "RATE")]
    pub ee_state: Option<EeStateArg>,
    /// Run the four peers in one process on one zenoh session (`dtp arm`)
    /// instead of four: the same machines, keys and traffic, without a
    /// thread wake-up or a loopback send between them (docs/performance.md); they then fail together.
    #[arg(long, conflicts_with_all = ["secure", "sim"])]
    pub one_process: bool,
    /// What this command's observer subscribes to: `everything` (the
    /// summary, trace and plots) or `status` (wall clock: the planner's
    /// status and horizons and the peers' health only, so the arm runs as
    /// with nothing watching its 1 kHz streams; writes `status.json`
    /// instead, docs/performance.md).
    #[arg(
        long,
        value_enum,
        default_value = "everything",
        requires_if("status", "realtime"),
        conflicts_with = "record"
    )]
    pub watch: Watch,
}

/// `--ee-state` values (`timing.ee_state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EeStateArg {
    EveryStep,
    WhenUsed,
}

impl From<EeStateArg> for dtp_interfaces::EeStateRate {
    fn from(a: EeStateArg) -> Self {
        match a {
            EeStateArg::EveryStep => dtp_interfaces::EeStateRate::EveryStep,
            EeStateArg::WhenUsed => dtp_interfaces::EeStateRate::WhenUsed,
        }
    }
}

/// The Python simulator program: `--python` or `./.venv/bin/python`.
fn python_sim(a: &Args) -> anyhow::Result<(PathBuf, Vec<String>)> {
    let python = a
        .python
        .clone()
        .unwrap_or_else(|| PathBuf::from(".venv/bin/python"));
    if !python.exists() {
        bail!(
            "--sim python: {} not found (pass --python with a Python that has dtp_pysim; tests/run_all.sh makes .venv)",
            python.display()
        );
    }
    Ok((python, vec!["-m".into(), "dtp_pysim".into()]))
}

pub fn run(a: Args) -> i32 {
    dtp_peer::init_log();
    match up(&a) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("dtp up: {e:#}");
            if e.is::<crate::BadInput>() {
                2
            } else {
                1
            }
        }
    }
}

fn up(a: &Args) -> anyhow::Result<()> {
    let bad = |e: String| anyhow::Error::new(crate::BadInput(e));
    if let Some(cpu) = a.cpu {
        dtp_peer::session::pin_to_cpu(cpu).map_err(|e| bad(format!("--cpu: {e}")))?;
    }
    let mut sc = Scenario::load(&a.scenario).map_err(|e| bad(format!("--scenario: {e}")))?;
    if let Some(s) = a.scheme {
        sc.scheme = s.into();
    }
    if let Some(u) = a.until {
        sc.run_time = u;
        sc.validate().map_err(|e| bad(format!("--until: {e}")))?;
    }
    if a.planner_hz.is_some() || a.planner_delay.is_some() {
        sc = crate::scenario_cmd::with_rates(&sc, a.planner_hz, a.planner_delay).map_err(bad)?;
    }
    let mut params = match &a.params {
        Some(p) => Params::load(p).map_err(|e| bad(e.to_string()))?,
        None => sc.params(),
    };
    if let Some(e) = a.ee_state {
        params.timing.ee_state = e.into();
    }
    if a.shared_host {
        params = params.shared_host();
    }
    params
        .validate()
        .map_err(|e| bad(format!("scenario parameters: {e}")))?;
    a.names.keys().map_err(|e| bad(e.to_string()))?;
    if let Some(c) = &a.credentials {
        secure::Credentials::load(c).map_err(|e| bad(format!("{e:#}")))?;
    }
    let sim_program = if a.sim == "python" {
        Some(python_sim(a).map_err(|e| bad(e.to_string()))?)
    } else {
        None
    };
    if !a.quiet {
        eprintln!(
            "dtp up: scenario {} ({:?} scheme), 4 peers on tcp/127.0.0.1{}, {} s {}",
            sc.name,
            sc.scheme,
            if a.secure { " (secure)" } else { "" },
            sc.run_time,
            if a.realtime {
                "on the wall clock"
            } else {
                "simulated, lockstep"
            }
        );
    }
    let opts = RunOptions {
        sim_program,
        until: sc.run_time,
        out: a.out.clone(),
        lockstep: !a.realtime,
        base_port: a.base_port,
        prefix: a.names.prefix.clone(),
        robot: a.names.robot.clone(),
        stall_timeout: a.stall_timeout,
        progress: !a.quiet,
        record: a.record.then(|| observe::RunRecord {
            path: a.out.join(RECORDING),
            scenario: sc.clone(),
        }),
        secure: a.secure.then(|| a.credentials.clone()),
        interrupt: Some(crate::stop_on_signals()?),
        one_process: a.one_process,
        watch: a.watch,
    };
    let outcome = run_peers(&params, &opts)?;
    let rec = &outcome.recording;
    if a.watch == Watch::Status {
        let s = report::StatusSummary::of(rec, outcome.wall_seconds, outcome.final_ee.as_ref());
        return report::write_status(&a.out, &s, a.quiet);
    }
    if !a.quiet {
        eprintln!(
            "  done: {} s in {:.2} s wall; {} joint states, {} references, {} horizons observed",
            sc.run_time,
            outcome.wall_seconds,
            rec.joints.len(),
            rec.references.len(),
            rec.horizons.len()
        );
    }
    let trace = match &outcome.record_stats {
        // One way from traffic to a trace: the file read back, as `dtp report`.
        Some(st) => {
            let path = a.out.join(RECORDING);
            let loaded = dtp_record::read(&path)?;
            if !a.quiet {
                eprintln!(
                    "  recorded {} samples into {} ({} bytes, {} dropped)",
                    st.written,
                    path.display(),
                    st.file_bytes,
                    st.dropped
                );
            }
            crate::report_cmd::trace_of(&loaded, None).context("rebuilding the trace")?
        }
        None => report::trace(&sc, &params, rec, !a.realtime).context("rebuilding the trace")?,
    };
    report::write(&a.out, &trace, !a.no_plots, a.quiet)?;
    Ok(())
}
