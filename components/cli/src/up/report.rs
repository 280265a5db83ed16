//! Reporting: the trace of a `dtp up` run rebuilt from what its observer
//! recorded (the same rebuilding as the in-process runner's), and the files.

use dtp_interfaces::Schedule;
use dtp_scenario::{trace_from_lockstep, trace_from_realtime, Params, PlantKind, Recording};
use dtp_scenario::{Scenario, Summary};

/// The run's trace: by the lockstep schedule, or by time stamps on the
/// wall clock.
pub fn trace(
    sc: &Scenario,
    params: &Params,
    rec: &Recording,
    lockstep: bool,
) -> anyhow::Result<dtp_scenario::Trace> {
    Ok(if lockstep {
        trace_from_lockstep(sc, PlantKind::Arm, &Schedule::new(&params.timing), rec)?
    } else {
        trace_from_realtime(sc, rec)?
    })
}

/// Writes the outputs to `dir` and prints the summary (JSON) on stdout.
pub fn write(
    dir: &std::path::Path,
    tr: &dtp_scenario::Trace,
    plots: bool,
    quiet: bool,
) -> anyhow::Result<Summary> {
    let summary = dtp_scenario::report(dir, tr, plots)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    if !quiet {
        eprintln!("  wrote {}", dir.display());
    }
    Ok(summary)
}
