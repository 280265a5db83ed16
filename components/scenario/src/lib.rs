//! The paper's scenarios in one process, and what every run produces.
//!
//! - [`spec`]: scenarios (built-in `free`, `interrupted`, `quicker`; TOML/JSON5
//!   files) and [`Scenario::params`], the peers' parameters for one;
//! - [`runner`]: those machines wired together in memory, in simulated time;
//! - [`wall`]: the same machines on the wall-clock rules (`dtp up
//!   --realtime`'s), driven by a virtual clock that plays an overloaded
//!   host (late deliveries, stalls, drops), seeded and reproducible;
//! - [`point_mass`]: the point-mass test plant as a machine;
//! - [`recording`]: a run's traffic and the one way to rebuild a [`Trace`]
//!   from it (in-process and `dtp up` alike);
//! - [`report`], [`plot`]: summary, CSV/JSON files and PNG plots;
//! - [`compare`]: one scenario at several MPC rates, side by side.
//!
//! Nothing here links zenoh.

pub mod compare;
pub mod plot;
pub mod point_mass;
pub mod recording;
pub mod report;
pub mod runner;
pub mod spec;
pub mod wall;

pub use recording::{trace_from_lockstep, trace_from_realtime, TraceError};
pub use report::{summarize, write_files, HorizonRecord, PlanRun, Summary, Trace, TraceRow};
pub use runner::{run, RunError};
pub use spec::{PlantKind, Scenario, ScenarioError};

/// Writes every output of a run (summary, trace, runs, horizons and, with
/// `plots`, the PNGs) to `dir` and returns the summary.
pub fn report(dir: &std::path::Path, tr: &Trace, plots: bool) -> Result<Summary, ReportError> {
    let summary = summarize(tr);
    write_files(dir, tr, &summary).map_err(|source| ReportError::Write {
        dir: dir.to_path_buf(),
        source,
    })?;
    if plots {
        plot::write_plots(dir, tr).map_err(|e| ReportError::Plot(e.to_string()))?;
    }
    Ok(summary)
}

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    #[error("cannot write {dir}: {source}")]
    Write {
        dir: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("cannot draw plots: {0}")]
    Plot(String),
}
