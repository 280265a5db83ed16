//! One scenario at several MPC rates: what changes (`dtp scenario NAME
//! --planner-hz 5,50,320`). Each run is a [`Trace`]; [`compare`] gives one
//! [`RateRow`] per run and [`write`] the table (`planner_rates.json`) and the
//! figure (`planner_rates.png`, drawn by [`crate::plot::planner_rates`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::report::{summarize, Trace, TraceRow};

/// A reference change between two ticks larger than this counts as a step, m
/// (following a plan at 0.2 m/s moves it 0.6 mm per 320 Hz tick).
pub const STEP_M: f64 = 0.005;

/// What one run at one MPC rate did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RateRow {
    pub planner_hz: f64,
    /// Time after which the position stays within 1 mm of the target, s.
    pub completion_time_s: Option<f64>,
    #[serde(rename = "last_planned_tN_s")]
    pub last_planned_tn_s: Option<f64>,
    /// After the last hold ends: how long until the selector is unlocked
    /// and the reference moves again, s (0 if it was not locked then).
    pub move_again_after_release_s: Option<f64>,
    /// The longest the reference stood locked at a stretch (until a run
    /// re-planned from the measured state, or the arm caught up), s.
    pub longest_lock_s: f64,
    /// Ticks where the reference position jumped by more than [`STEP_M`],
    /// and the largest change between two ticks, m.
    pub reference_steps: usize,
    pub max_reference_step_m: f64,
    pub peak_force_n: f64,
    pub peak_torque_nm: f64,
    pub mpc_runs: usize,
    pub locked_runs: usize,
    pub locked_time_s: f64,
}

fn moving(r: &TraceRow) -> bool {
    !r.locked && r.ref_v.iter().any(|v| v.abs() > 1e-9)
}

/// The row of one run.
pub fn row(planner_hz: f64, tr: &Trace) -> RateRow {
    let s = summarize(tr);
    let release = tr
        .holds
        .iter()
        .map(|h| h.1)
        .fold(f64::NEG_INFINITY, f64::max);
    let move_again = tr
        .rows
        .iter()
        .find(|r| r.t >= release && moving(r))
        .filter(|_| release.is_finite())
        .map(|r| r.t - release);
    let mut longest: f64 = 0.0;
    let mut since = None;
    for r in &tr.rows {
        match (r.locked, since) {
            (true, None) => since = Some(r.t),
            (false, Some(t0)) => {
                longest = longest.max(r.t - t0);
                since = None;
            }
            _ => {}
        }
    }
    let steps = tr
        .rows
        .windows(2)
        .filter(|w| {
            let d: f64 = (0..3)
                .map(|i| (w[1].ref_p[i] - w[0].ref_p[i]).powi(2))
                .sum();
            d.sqrt() > STEP_M
        })
        .count();
    RateRow {
        planner_hz,
        completion_time_s: s.completion_time_s,
        last_planned_tn_s: s.last_planned_tn_s,
        move_again_after_release_s: move_again,
        longest_lock_s: longest,
        reference_steps: steps,
        max_reference_step_m: s.max_reference_step_m,
        peak_force_n: s.max_interaction_force_n,
        peak_torque_nm: s.max_interaction_torque_nm,
        mpc_runs: s.mpc_runs,
        locked_runs: s.locked_runs,
        locked_time_s: s.locked_time_s,
    }
}

/// One row per run.
pub fn compare(runs: &[(f64, Trace)]) -> Vec<RateRow> {
    runs.iter().map(|(hz, tr)| row(*hz, tr)).collect()
}

/// Writes `planner_rates.json` and, with `plots`, `planner_rates.png` into
/// `dir`; returns the rows.
pub fn write(
    dir: &Path,
    runs: &[(f64, Trace)],
    plots: bool,
) -> Result<Vec<RateRow>, crate::ReportError> {
    let rows = compare(runs);
    let io = |source| crate::ReportError::Write {
        dir: dir.to_path_buf(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(io)?;
    let json = serde_json::to_string_pretty(&rows).map_err(|e| io(std::io::Error::other(e)))?;
    std::fs::write(dir.join("planner_rates.json"), json + "\n").map_err(io)?;
    if plots {
        crate::plot::planner_rates(&dir.join("planner_rates.png"), runs)
            .map_err(|e| crate::ReportError::Plot(e.to_string()))?;
    }
    Ok(rows)
}
