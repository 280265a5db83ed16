//! `dtp scenario`: the paper's Sec. V in one process, in simulated time
//! (`dtp_scenario::run`: the peer machines wired together in memory).
//!
//! `dtp scenario interrupted --plant arm --scheme baseline --out runs/x`
//! writes `summary.json`, `trace.csv` (one row per selector tick),
//! `mpc_runs.csv`, `horizons.json`, `trajectory.png` and
//! `computation_time.png`.

use std::io::Write;
use std::path::PathBuf;

use dtp_planner::Scheme;
use dtp_scenario::{PlantKind, Scenario};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SchemeArg {
    Proposed,
    Baseline,
}

impl From<SchemeArg> for Scheme {
    fn from(s: SchemeArg) -> Scheme {
        match s {
            SchemeArg::Proposed => Scheme::Proposed,
            SchemeArg::Baseline => Scheme::Baseline,
        }
    }
}

/// What makes the selector lock (`selector.trigger`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TriggerArg {
    /// Eq. 13: the end-effector d_max from the reference.
    Distance,
    /// The controller's estimated external force above f_contact.
    Contact,
    /// Either.
    Either,
}

impl From<TriggerArg> for dtp_selector::Trigger {
    fn from(t: TriggerArg) -> Self {
        match t {
            TriggerArg::Distance => dtp_selector::Trigger::Distance,
            TriggerArg::Contact => dtp_selector::Trigger::Contact,
            TriggerArg::Either => dtp_selector::Trigger::Either,
        }
    }
}

/// The plant of an in-process run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlantArg {
    /// 5 kg point mass under a Cartesian impedance force.
    PointMass,
    /// The URDF arm simulator under the Cartesian impedance controller.
    Arm,
}

impl From<PlantArg> for PlantKind {
    fn from(p: PlantArg) -> PlantKind {
        match p {
            PlantArg::PointMass => PlantKind::PointMass,
            PlantArg::Arm => PlantKind::Arm,
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Built-in scenario (free, interrupted, quicker, fastest, reorient,
    /// free-mismatch, interrupted-mismatch, bump) or a .toml/.json5 file.
    #[arg(default_value = "interrupted")]
    pub scenario: String,
    /// Planning scheme; overrides the scenario's.
    #[arg(long, value_enum)]
    pub scheme: Option<SchemeArg>,
    /// Locking trigger; overrides the scenario's `selector.trigger`
    /// (the output folder gets `-contact` / `-either`).
    #[arg(long, value_enum)]
    pub trigger: Option<TriggerArg>,
    /// Plant to simulate.
    #[arg(long, value_enum, default_value = "arm")]
    pub plant: PlantArg,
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
    /// Print the peers' parameters for this scenario (every field, JSON; a
    /// starting point for `--params` files) and exit.
    #[arg(long)]
    pub print_params: bool,
    /// MPC rate(s), Hz, up to the selector's 320 (default: the scenario's,
    /// 5). Several (`5,50,320`): one run each into `<out>/<hz>hz/`, then
    /// `planner_rates.png` and `planner_rates.json` comparing them.
    #[arg(long, value_delimiter = ',', value_name = "HZ")]
    pub planner_hz: Vec<f64>,
    /// Modelled computation time of an MPC run, s (default: the scenario's,
    /// 0.015); must let the next run see the horizon (at 320 Hz: ≤ 3.125 ms).
    #[arg(long, value_name = "S")]
    pub planner_delay: Option<f64>,
}

/// Applies `--planner-hz` (one rate) and `--planner-delay` to a scenario.
pub fn with_rates(
    sc: &Scenario,
    planner_hz: Option<f64>,
    planner_delay: Option<f64>,
) -> Result<Scenario, String> {
    let mut sc = sc.clone();
    if let Some(hz) = planner_hz {
        sc.rates.mpc_hz = hz;
    }
    if let Some(d) = planner_delay {
        sc.planner_delay = d;
    }
    sc.validate().map_err(|e| {
        let hint = if planner_hz.is_some() && planner_delay.is_none() {
            " (pass a shorter --planner-delay)"
        } else {
            ""
        };
        format!("--planner-hz/--planner-delay: {e}{hint}")
    })?;
    Ok(sc)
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
    let trigger = match sc.selector.trigger {
        dtp_selector::Trigger::Distance => "",
        dtp_selector::Trigger::Contact => "-contact",
        dtp_selector::Trigger::Either => "-either",
    };
    PathBuf::from("runs").join(format!("{}-{scheme}-{plant}{trigger}", sc.name))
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
        sc.scheme = s.into();
    }
    if let Some(t) = a.trigger {
        sc.selector.trigger = t.into();
    }
    if let Some(rt) = a.run_time {
        sc.run_time = rt;
        if let Err(e) = sc.validate() {
            eprintln!("dtp scenario: --run-time: {e}");
            return 2;
        }
    }
    if a.planner_hz.len() > 1 {
        return compare_rates(&sc, &a);
    }
    let sc = match with_rates(&sc, a.planner_hz.first().copied(), a.planner_delay) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("dtp scenario: {e}");
            return 2;
        }
    };
    if a.print_params {
        return match serde_json::to_string_pretty(&sc.params()) {
            Ok(s) => {
                println!("{s}");
                0
            }
            Err(e) => {
                eprintln!("dtp scenario: {e}");
                1
            }
        };
    }
    let plant: PlantKind = a.plant.into();
    let out = a.out.clone().unwrap_or_else(|| default_out(&sc, plant));
    let quiet = a.quiet;
    if !quiet {
        eprintln!(
            "dtp scenario {} ({:?} scheme, {:?} plant, {} s simulated)",
            sc.name, sc.scheme, plant, sc.run_time
        );
    }
    let wall = std::time::Instant::now();
    let total = sc.run_time;
    let trace = match dtp_scenario::run(&sc, plant, |t| {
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
        let w = wall.elapsed().as_secs_f64();
        eprintln!(
            "\r  done: {total:.1} s simulated in {w:.3} s wall ({:.0}x real time)",
            total / w
        );
    }
    match dtp_scenario::report(&out, &trace, !a.no_plots) {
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

/// `--planner-hz A,B,…`: the scenario at each rate (each run's files in
/// `<out>/<hz>hz/`), then the comparison figure and table.
fn compare_rates(sc: &Scenario, a: &Args) -> i32 {
    let plant: PlantKind = a.plant.into();
    let out = a.out.clone().unwrap_or_else(|| default_out(sc, plant));
    let mut runs = Vec::new();
    for &hz in &a.planner_hz {
        let sc = match with_rates(sc, Some(hz), a.planner_delay) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("dtp scenario: {e}");
                return 2;
            }
        };
        if !a.quiet {
            eprintln!("dtp scenario {} at {hz} Hz", sc.name);
        }
        let trace = match dtp_scenario::run(&sc, plant, |_| {}) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("dtp scenario: {hz} Hz: {e}");
                return 1;
            }
        };
        let dir = out.join(format!("{hz}hz"));
        if let Err(e) = dtp_scenario::report(&dir, &trace, !a.no_plots) {
            eprintln!("dtp scenario: {e}");
            return 1;
        }
        runs.push((hz, trace));
    }
    match dtp_scenario::compare::write(&out, &runs, !a.no_plots) {
        Ok(rows) => {
            match serde_json::to_string_pretty(&rows) {
                Ok(s) => println!("{s}"),
                Err(e) => eprintln!("dtp scenario: {e}"),
            }
            if !a.quiet {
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
