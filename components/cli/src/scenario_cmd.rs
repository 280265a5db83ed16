//! `dtp scenario`: the paper's Sec. V in one process, in simulated time.
//!
//! `dtp scenario interrupted --plant arm --scheme baseline --out runs/x`
//! writes `summary.json`, `trace.csv` (one row per selector tick),
//! `mpc_runs.csv`, `horizons.json`, `trajectory.png` and
//! `computation_time.png`.

pub mod plot;
pub mod report;
pub mod runner;
pub mod spec;

use std::io::Write;
use std::path::PathBuf;

use dtp_planner::Scheme;

pub use report::{summarize, write_files, HorizonRecord, PlanRun, Summary, Trace, TraceRow};
pub use runner::{run as run_scenario, Plant, RunError};
pub use spec::{PlantKind, Scenario, ScenarioError};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SchemeArg {
    Proposed,
    Baseline,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Built-in scenario (free, interrupted, quicker) or a .toml/.json5 file.
    #[arg(default_value = "interrupted")]
    pub scenario: String,
    /// Planning scheme; overrides the scenario's.
    #[arg(long, value_enum)]
    pub scheme: Option<SchemeArg>,
    /// Plant to simulate.
    #[arg(long, value_enum, default_value = "arm")]
    pub plant: PlantKind,
    /// Output folder (default runs/<scenario>-<scheme>-<plant>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Simulated time to run, s (default: the scenario's).
    #[arg(long)]
    pub run_time: Option<f64>,
    /// Do not write PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// No progress output.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Output folder name for a run.
pub fn default_out(sc: &Scenario, plant: PlantKind) -> PathBuf {
    let scheme = match sc.scheme {
        Scheme::Proposed => "proposed",
        Scheme::Baseline => "baseline",
    };
    let plant = match plant {
        PlantKind::PointMass => "point-mass",
        PlantKind::Arm => "arm",
    };
    PathBuf::from("runs").join(format!("{}-{scheme}-{plant}", sc.name))
}

/// Writes every output of a run and prints the summary.
pub fn report(dir: &std::path::Path, tr: &Trace, plots: bool) -> Result<Summary, String> {
    let summary = summarize(tr);
    write_files(dir, tr, &summary).map_err(|e| format!("cannot write {}: {e}", dir.display()))?;
    if plots {
        plot::write_plots(dir, tr).map_err(|e| format!("cannot draw plots: {e}"))?;
    }
    Ok(summary)
}

pub fn run(a: Args) -> i32 {
    let mut sc = match Scenario::load(&a.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("dtp scenario: {e}");
            return 2;
        }
    };
    if let Some(s) = a.scheme {
        sc.scheme = match s {
            SchemeArg::Proposed => Scheme::Proposed,
            SchemeArg::Baseline => Scheme::Baseline,
        };
    }
    if let Some(rt) = a.run_time {
        sc.run_time = rt;
        if let Err(e) = sc.validate() {
            eprintln!("dtp scenario: --run-time: {e}");
            return 2;
        }
    }
    let out = a.out.clone().unwrap_or_else(|| default_out(&sc, a.plant));
    let quiet = a.quiet;
    if !quiet {
        eprintln!(
            "dtp scenario {} ({:?} scheme, {:?} plant, {} s simulated)",
            sc.name, sc.scheme, a.plant, sc.run_time
        );
    }
    let wall = std::time::Instant::now();
    let total = sc.run_time;
    let trace = match runner::run(&sc, a.plant, |t| {
        if !quiet {
            eprint!("\r  t = {t:5.1} / {total:.1} s");
            let _ = std::io::stderr().flush();
        }
    }) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("\ndtp scenario: {e}");
            return 1;
        }
    };
    if !quiet {
        eprintln!(
            "\r  done: {total:.1} s simulated in {:.2} s wall",
            wall.elapsed().as_secs_f64()
        );
    }
    match report(&out, &trace, !a.no_plots) {
        Ok(summary) => {
            match serde_json::to_string_pretty(&summary) {
                Ok(s) => println!("{s}"),
                Err(e) => eprintln!("dtp scenario: {e}"),
            }
            if !quiet {
                eprintln!("  wrote {}", out.display());
            }
            0
        }
        Err(e) => {
            eprintln!("dtp scenario: {e}");
            1
        }
    }
}
