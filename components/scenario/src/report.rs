//! What a run records (one row per selector tick, every horizon, every MPC
//! run), the summary computed from it, and the files written: `summary.json`,
//! `trace.csv`, `horizons.json`, `mpc_runs.csv`. Used by the in-process runner
//! and by `dtp up`, which fills the same [`Trace`] from zenoh traffic.

use std::io::Write;
use std::path::Path;

use std::collections::BTreeMap;

use dtp_interfaces::{EeState, Health, Horizon, HorizonKind, Reference};
use dtp_planner::{PlanStatus, Scheme};
use serde::{Deserialize, Serialize};

use crate::spec::{PlantKind, Scenario};

/// Position error under which the target counts as reached, m.
pub const REACHED_TOL_M: f64 = 1e-3;

/// One selector tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraceRow {
    pub t: f64,
    pub horizon_id: u64,
    pub locked: bool,
    pub t_cum: f64,
    pub ref_p: [f64; 3],
    pub ref_v: [f64; 3],
    pub ref_a: [f64; 3],
    pub p: [f64; 3],
    pub v: [f64; 3],
    /// Force between the end-effector and its holder/pusher, N.
    pub force: [f64; 3],
    /// Reference and measured orientation, xyzw.
    pub ref_q: [f64; 4],
    pub q: [f64; 4],
    /// Moment between the end-effector and its holder, N·m.
    pub torque: [f64; 3],
    /// The controller's observer estimate of `force` (on the EE state the
    /// selector saw), N; `None` without an observer (the point mass).
    #[serde(default)]
    pub estimated_force: Option<[f64; 3]>,
}

impl TraceRow {
    /// A row from the tick's reference, the EE state the selector saw, and
    /// the environment's force and moment on the tip then.
    pub fn new(r: &Reference, ee: &EeState, force: [f64; 3], torque: [f64; 3]) -> Self {
        TraceRow {
            t: r.t,
            horizon_id: r.horizon_id,
            locked: r.locked,
            t_cum: r.t_cum,
            ref_p: r.position,
            ref_v: r.velocity,
            ref_a: r.acceleration,
            p: ee.position,
            v: ee.velocity,
            force,
            ref_q: r.quaternion_xyzw,
            q: ee.quaternion_xyzw,
            torque,
            estimated_force: ee.estimated_force,
        }
    }
}

/// A horizon and when the selector received it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonRecord {
    pub t_release: f64,
    pub horizon: Horizon,
}

/// One MPC execution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanRun {
    pub t: f64,
    pub status: PlanStatus,
    pub locked: bool,
    /// t_ct^k the run assumed (eq. 15).
    pub estimated_ct: f64,
    /// Computation time measured (or modelled) for the run; None if no solve.
    pub measured_ct: Option<f64>,
    pub t_cum_used: f64,
}

/// Everything a run records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    pub scenario: String,
    pub scheme: Scheme,
    pub plant: PlantKind,
    pub start: [f64; 3],
    pub target: [f64; 3],
    /// Orientation to reach, xyzw: the goal's, or the start orientation.
    pub target_orientation: [f64; 4],
    /// Hold intervals of the scenario (for plots).
    pub holds: Vec<(f64, f64)>,
    pub v_max: [f64; 3],
    pub a_max: [f64; 3],
    pub rows: Vec<TraceRow>,
    pub horizons: Vec<HorizonRecord>,
    pub runs: Vec<PlanRun>,
    /// The newest health report of each peer (distributed runs).
    #[serde(default)]
    pub health: BTreeMap<String, Health>,
}

impl Trace {
    /// An empty trace; `start_q` is the start orientation (the target one
    /// when the scenario has no orientation).
    pub fn new(
        sc: &Scenario,
        plant: PlantKind,
        start: [f64; 3],
        target: [f64; 3],
        start_q: [f64; 4],
    ) -> Self {
        Trace {
            scenario: sc.name.clone(),
            scheme: sc.scheme,
            plant,
            start,
            target,
            target_orientation: sc.orientation.unwrap_or(start_q),
            holds: sc
                .disturbances
                .iter()
                .filter(|d| matches!(d.kind, dtp_interfaces::DisturbanceKind::Hold { .. }))
                .map(|d| (d.t_start, d.t_end))
                .collect(),
            v_max: sc.planner.limits.v_max,
            a_max: sc.planner.limits.a_max,
            rows: Vec::new(),
            horizons: Vec::new(),
            runs: Vec::new(),
            health: BTreeMap::new(),
        }
    }
}

/// The outcome of a run (written as `summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub scenario: String,
    pub scheme: Scheme,
    pub plant: PlantKind,
    pub start: [f64; 3],
    pub target: [f64; 3],
    /// Final position error ≤ 1 mm.
    pub reached: bool,
    pub final_position_error_m: f64,
    /// Angle between the final and the target orientation (the goal's, or
    /// the start orientation), rad.
    pub final_orientation_error_rad: f64,
    /// Time after which the position stays within 1 mm of the target.
    pub completion_time_s: Option<f64>,
    /// t_N of the last planned (non-hold) horizon.
    #[serde(rename = "last_planned_tN_s")]
    pub last_planned_tn_s: Option<f64>,
    /// MPC executions that solved a QP.
    pub mpc_runs: usize,
    /// Of those, runs that saw the locking condition active.
    pub locked_runs: usize,
    pub infeasible_runs: usize,
    pub first_infeasible_s: Option<f64>,
    /// Whether a hold horizon was published (infeasible while locked).
    pub held_for_new_target: bool,
    /// Largest change of the reference position between two selector ticks.
    pub max_reference_step_m: f64,
    /// Largest |reference velocity| and |reference acceleration| on any axis.
    pub max_reference_speed_mps: f64,
    pub max_reference_acceleration_mps2: f64,
    /// Largest |Δp_ref|/Δt on any axis between two ticks.
    pub max_reference_rate_mps: f64,
    /// Largest force between the end-effector and its holder/pusher.
    pub max_interaction_force_n: f64,
    /// Largest moment between the end-effector and its holder.
    pub max_interaction_torque_nm: f64,
    /// Largest measured tip speed, m/s.
    pub max_tip_speed_mps: f64,
    pub max_tracking_error_m: f64,
    /// Total time the selector spent locked.
    pub locked_time_s: f64,
    /// First selector tick with the reference locked.
    #[serde(default)]
    pub first_locked_s: Option<f64>,
    /// Largest force the controller's observer estimated (None without one).
    #[serde(default)]
    pub max_estimated_force_n: Option<f64>,
    pub mean_measured_ct_s: Option<f64>,
    pub last_estimated_ct_s: Option<f64>,
    pub selector_ticks: usize,
    pub horizons: usize,
    /// Peers that faulted or dropped messages during the run (their last
    /// health report); empty when none did.
    #[serde(default)]
    pub faults: BTreeMap<String, Health>,
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Computes the summary of a trace.
pub fn summarize(tr: &Trace) -> Summary {
    let err = |r: &TraceRow| norm(sub(r.p, tr.target));
    let final_err = tr.rows.last().map_or(f64::NAN, err);
    let reached = final_err <= REACHED_TOL_M;
    let completion = if reached {
        match tr.rows.iter().rposition(|r| err(r) > REACHED_TOL_M) {
            Some(k) => tr.rows.get(k + 1).map(|r| r.t),
            None => tr.rows.first().map(|r| r.t),
        }
    } else {
        None
    };
    let solved: Vec<&PlanRun> = tr
        .runs
        .iter()
        .filter(|r| {
            matches!(
                r.status,
                PlanStatus::Solved | PlanStatus::InfeasibleKept | PlanStatus::InfeasibleHold
            )
        })
        .collect();
    let infeasible: Vec<&&PlanRun> = solved
        .iter()
        .filter(|r| r.status != PlanStatus::Solved)
        .collect();
    let mut max_step: f64 = 0.0;
    let mut max_rate: f64 = 0.0;
    let mut locked_time = 0.0;
    for w in tr.rows.windows(2) {
        let d = sub(w[1].ref_p, w[0].ref_p);
        max_step = max_step.max(norm(d));
        let dt = w[1].t - w[0].t;
        if dt > 0.0 {
            for x in d {
                max_rate = max_rate.max(x.abs() / dt);
            }
        }
        if w[1].locked {
            locked_time += dt;
        }
    }
    let amax = |f: fn(&TraceRow) -> [f64; 3]| {
        tr.rows
            .iter()
            .flat_map(&f)
            .fold(0.0f64, |m, x| m.max(x.abs()))
    };
    let measured: Vec<f64> = tr.runs.iter().filter_map(|r| r.measured_ct).collect();
    Summary {
        scenario: tr.scenario.clone(),
        scheme: tr.scheme,
        plant: tr.plant,
        start: tr.start,
        target: tr.target,
        reached,
        final_position_error_m: final_err,
        final_orientation_error_rad: tr.rows.last().map_or(f64::NAN, |r| {
            dtp_interfaces::rotation::angle_between(
                &dtp_interfaces::rotation::normalize(&r.q),
                &dtp_interfaces::rotation::normalize(&tr.target_orientation),
            )
        }),
        completion_time_s: completion,
        last_planned_tn_s: tr
            .horizons
            .iter()
            .rev()
            .find(|h| h.horizon.kind == HorizonKind::Plan)
            .and_then(|h| h.horizon.t.last().copied()),
        mpc_runs: solved.len(),
        locked_runs: solved.iter().filter(|r| r.locked).count(),
        infeasible_runs: infeasible.len(),
        first_infeasible_s: infeasible.first().map(|r| r.t),
        held_for_new_target: tr
            .horizons
            .iter()
            .any(|h| h.horizon.kind == HorizonKind::Hold),
        max_reference_step_m: max_step,
        max_reference_speed_mps: amax(|r| r.ref_v),
        max_reference_acceleration_mps2: amax(|r| r.ref_a),
        max_reference_rate_mps: max_rate,
        max_interaction_force_n: tr.rows.iter().map(|r| norm(r.force)).fold(0.0, f64::max),
        max_interaction_torque_nm: tr.rows.iter().map(|r| norm(r.torque)).fold(0.0, f64::max),
        max_tip_speed_mps: tr.rows.iter().map(|r| norm(r.v)).fold(0.0, f64::max),
        max_tracking_error_m: tr
            .rows
            .iter()
            .map(|r| norm(sub(r.ref_p, r.p)))
            .fold(0.0, f64::max),
        locked_time_s: locked_time,
        first_locked_s: tr.rows.iter().find(|r| r.locked).map(|r| r.t),
        max_estimated_force_n: tr
            .rows
            .iter()
            .filter_map(|r| r.estimated_force.map(norm))
            .reduce(f64::max),
        mean_measured_ct_s: if measured.is_empty() {
            None
        } else {
            Some(measured.iter().sum::<f64>() / measured.len() as f64)
        },
        last_estimated_ct_s: solved.last().map(|r| r.estimated_ct),
        selector_ticks: tr.rows.len(),
        horizons: tr.horizons.len(),
        faults: tr
            .health
            .iter()
            .filter(|(_, h)| h.faults > 0 || h.dropped.total() > 0 || h.deadlines_missed > 0)
            .map(|(p, h)| (p.clone(), h.clone()))
            .collect(),
    }
}

/// Writes `summary.json`, `trace.csv`, `mpc_runs.csv` and `horizons.json`.
pub fn write_files(dir: &Path, tr: &Trace, summary: &Summary) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let json = serde_json::to_string_pretty(summary).map_err(std::io::Error::other)?;
    std::fs::write(dir.join("summary.json"), json + "\n")?;

    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("trace.csv"))?);
    writeln!(
        f,
        "t,horizon_id,locked,t_cum,ref_x,ref_y,ref_z,ref_vx,ref_vy,ref_vz,ref_ax,ref_ay,ref_az,x,y,z,vx,vy,vz,fx,fy,fz,ref_qx,ref_qy,ref_qz,ref_qw,qx,qy,qz,qw,mx,my,mz,est_fx,est_fy,est_fz"
    )?;
    for r in &tr.rows {
        write!(
            f,
            "{},{},{},{}",
            r.t,
            r.horizon_id,
            u8::from(r.locked),
            r.t_cum
        )?;
        for v in r
            .ref_p
            .iter()
            .chain(&r.ref_v)
            .chain(&r.ref_a)
            .chain(&r.p)
            .chain(&r.v)
            .chain(&r.force)
            .chain(&r.ref_q)
            .chain(&r.q)
            .chain(&r.torque)
        {
            write!(f, ",{v}")?;
        }
        match r.estimated_force {
            Some(e) => write!(f, ",{},{},{}", e[0], e[1], e[2])?,
            None => write!(f, ",,,")?,
        }
        writeln!(f)?;
    }
    f.flush()?;

    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("mpc_runs.csv"))?);
    writeln!(f, "t,status,locked,estimated_ct,measured_ct,t_cum_used")?;
    for r in &tr.runs {
        let status = serde_json::to_value(r.status)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        let measured = r.measured_ct.map_or(String::new(), |m| m.to_string());
        writeln!(
            f,
            "{},{},{},{},{},{}",
            r.t,
            status,
            u8::from(r.locked),
            r.estimated_ct,
            measured,
            r.t_cum_used
        )?;
    }
    f.flush()?;

    let h = serde_json::to_string(&tr.horizons).map_err(std::io::Error::other)?;
    std::fs::write(dir.join("horizons.json"), h)?;
    Ok(())
}
