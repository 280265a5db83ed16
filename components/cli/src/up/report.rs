//! Reporting: the trace of a `dtp up` run rebuilt from what its observer
//! recorded (the same rebuilding as the in-process runner's), and the files.

use std::collections::BTreeMap;

use dtp_interfaces::Recording;
use dtp_interfaces::{EeState, Health, HorizonKind, RunStatus, Schedule};
use dtp_params::Params;
use dtp_scenario::{trace_from_lockstep, trace_from_realtime, PlantKind};
use dtp_scenario::{Scenario, Summary};
use serde::Serialize;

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

/// What `dtp up --watch status` knows of a run (`status.json`): the
/// planner's runs and horizons and the peers' newest health, not the 1 kHz
/// streams. The fields named as in `summary.json` mean the same.
#[derive(Debug, Clone, Serialize)]
pub struct StatusSummary {
    /// Always `status`.
    pub watch: &'static str,
    pub wall_seconds: f64,
    /// Simulated time of the sim's newest health report, s.
    pub sim_t: f64,
    /// Planner statuses received (one per MPC run).
    pub statuses: usize,
    /// MPC runs that solved a QP (with or without a solution, as in
    /// `summary.json`), those of them that saw the locking condition, and
    /// those without a solution.
    pub mpc_runs: usize,
    pub locked_runs: usize,
    pub infeasible_runs: usize,
    /// t_N of the first planned horizon (the goal's final time) and of the
    /// last planned (non-hold) one: the difference is how far the final
    /// time was shifted by the holds (eqs. 16-17).
    #[serde(rename = "first_planned_tN_s")]
    pub first_planned_tn_s: Option<f64>,
    #[serde(rename = "last_planned_tN_s")]
    pub last_planned_tn_s: Option<f64>,
    /// The arm's EE position at the end of the run (the controller's last
    /// answer, asked twice a second, so up to 0.5 s before the sim stopped),
    /// and its distance to the last planned horizon's final position (the
    /// goal's target): `reached` when ≤ 1 mm, as in `summary.json`. All
    /// three are null when the controller never answered (with `--secure`
    /// the observer user may not query).
    pub final_position: Option<[f64; 3]>,
    pub final_position_error_m: Option<f64>,
    pub reached: Option<bool>,
    /// The newest health report of every peer.
    pub health: BTreeMap<String, Health>,
}

impl StatusSummary {
    pub fn of(rec: &Recording, wall_seconds: f64, final_ee: Option<&EeState>) -> Self {
        let runs = || rec.statuses.iter().filter(|s| s.status.solved_a_qp());
        let plans = || rec.horizons.iter().filter(|h| h.kind == HorizonKind::Plan);
        let last_plan = plans().next_back();
        let target = last_plan
            .and_then(|h| h.x.last())
            .map(|x| [x[0], x[3], x[6]]);
        let final_position = final_ee.map(|e| e.position);
        let error = final_position
            .zip(target)
            .map(|(p, t)| (0..3).map(|i| (p[i] - t[i]).powi(2)).sum::<f64>().sqrt());
        StatusSummary {
            watch: "status",
            wall_seconds,
            sim_t: rec.sim_health_t(),
            statuses: rec.statuses.len(),
            mpc_runs: runs().count(),
            locked_runs: runs().filter(|s| s.locked).count(),
            infeasible_runs: runs().filter(|s| s.status != RunStatus::Solved).count(),
            first_planned_tn_s: plans().next().and_then(|h| h.t.last().copied()),
            last_planned_tn_s: last_plan.and_then(|h| h.t.last().copied()),
            final_position,
            final_position_error_m: error,
            reached: error.map(|e| e <= dtp_scenario::report::REACHED_TOL_M),
            health: rec.health.clone(),
        }
    }
}

/// Writes `status.json` to `dir` and prints it on stdout.
pub fn write_status(dir: &std::path::Path, s: &StatusSummary, quiet: bool) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(s)?;
    let path = dir.join("status.json");
    std::fs::write(&path, &text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    println!("{text}");
    if !quiet {
        eprintln!("  wrote {}", path.display());
    }
    Ok(())
}
