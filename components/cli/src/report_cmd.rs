//! `dtp report`: the report of any recording — `summary.json`, `trace.csv`,
//! `mpc_runs.csv`, `horizons.json` and the plots — rebuilt from the MCAP
//! file exactly as `dtp up --record` rebuilds its own (the file carries the
//! scenario, the parameters and the clock).

use std::path::PathBuf;

use anyhow::Context;
use dtp_scenario::Scenario;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording (`dtp record`, `dtp up --record`).
    pub file: PathBuf,
    /// Output directory.
    #[arg(long, default_value = "out/report")]
    pub out: PathBuf,
    /// Scenario to report against when the file has none (built-in name or file).
    #[arg(long)]
    pub scenario: Option<String>,
    /// Do not write PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// No "wrote" line.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(a: Args) -> i32 {
    crate::exit_code("dtp report", report(&a))
}

/// The trace of a recording read back (the one rebuilding of `dtp up`).
pub fn trace_of(
    loaded: &dtp_record::Loaded,
    scenario: Option<Scenario>,
) -> anyhow::Result<dtp_scenario::Trace> {
    let sc = scenario
        .or_else(|| loaded.scenario.clone())
        .ok_or_else(|| {
            anyhow::Error::new(crate::BadInput(format!(
                "{}: no scenario stored in the recording; pass --scenario",
                loaded.path.display()
            )))
        })?;
    let params = loaded.params.clone().unwrap_or_else(|| sc.params());
    let lockstep = loaded.time().lockstep();
    let mut sc = sc;
    if loaded.truncated.is_some() && lockstep {
        // The last instant before the cut may lack a message or two.
        let sched = dtp_interfaces::Schedule::new(&params.timing);
        let limit = dtp_interfaces::schedule::us(sc.run_time);
        if let Some(end) =
            dtp_scenario::recording::lockstep_complete_until(&sched, &loaded.recording, limit)
        {
            if end < limit {
                eprintln!(
                    "dtp report: the recording is whole up to t = {:.6} s; reporting up to there",
                    end as f64 * 1e-6
                );
                sc.run_time = end as f64 * 1e-6;
            }
        }
    }
    crate::up::report::trace(&sc, &params, &loaded.recording, lockstep)
}

fn report(a: &Args) -> anyhow::Result<()> {
    let scenario = match &a.scenario {
        Some(s) => Some(
            Scenario::load(s)
                .map_err(|e| anyhow::Error::new(crate::BadInput(format!("--scenario: {e}"))))?,
        ),
        None => None,
    };
    let loaded = dtp_record::read(&a.file)
        .map_err(|e| anyhow::Error::new(crate::BadInput(e.to_string())))?;
    if let Some(why) = &loaded.truncated {
        eprintln!(
            "dtp report: {} was cut short ({why}); reporting the {} messages before the cut",
            a.file.display(),
            loaded.entries.len()
        );
    }
    let trace = trace_of(&loaded, scenario).context("rebuilding the trace")?;
    crate::up::report::write(&a.out, &trace, !a.no_plots, a.quiet)?;
    Ok(())
}
