//! What a run's traffic was ([`Recording`]) and the one way to rebuild a
//! [`Trace`] from it: the in-process runner records every message its
//! machines publish, `dtp up` records what its observer session receives,
//! and both are turned into the same trace here.

use std::collections::BTreeMap;

use dtp_interfaces::schedule::{secs, us};
use dtp_interfaces::{EeState, Horizon, JointState, PlannerStatus, Recording, Reference, Schedule};
use dtp_planner::PlanStatus;

use crate::report::{HorizonRecord, PlanRun, Trace, TraceRow};
use crate::spec::{PlantKind, Scenario};

/// A recording that cannot be turned into a trace.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TraceError {
    #[error("no EE state at t = 0 was recorded")]
    NoStart,
    #[error("EE state {k} (for the tick at {tick_us} us) was not recorded")]
    MissingEe { k: u64, tick_us: u64 },
    #[error("joint state {0} was not recorded")]
    MissingJoint(u64),
    #[error("horizon {0} was not recorded")]
    MissingHorizon(u64),
}

fn target_of(sc: &Scenario, start: [f64; 3]) -> [f64; 3] {
    [
        start[0] + sc.target_offset[0],
        start[1] + sc.target_offset[1],
        start[2] + sc.target_offset[2],
    ]
}

fn plan_run(st: &PlannerStatus) -> Option<PlanRun> {
    // `no_goal` and `missed` are not runs.
    let status = PlanStatus::try_from(st.status).ok()?;
    Some(PlanRun {
        t: st.t,
        status,
        locked: st.locked,
        estimated_ct: st.estimated_ct,
        measured_ct: status.solved_a_qp().then_some(st.computation_time),
        t_cum_used: st.t_cum_used,
    })
}

/// Lockstep: the newest selector tick at or before `limit_us` up to which
/// `rec` holds everything [`trace_from_lockstep`] needs (the EE state and
/// the joint state of every tick, the horizon of every run released by
/// then), µs; `None` without the start. A file cut short (SIGKILL) ends
/// mid-step: the messages of one instant arrive from different peers in
/// any order, so its last tick may lack one of them.
pub fn lockstep_complete_until(sched: &Schedule, rec: &Recording, limit_us: u64) -> Option<u64> {
    let ee: std::collections::BTreeSet<u64> = rec.ee.iter().map(|e| sched.step_of(e.t)).collect();
    if !ee.contains(&0) {
        return None;
    }
    let horizons: std::collections::BTreeSet<u64> = rec.horizons.iter().map(|h| h.id).collect();
    // The first instant something is missing at.
    let mut broken = u64::MAX;
    let ticks: std::collections::BTreeSet<u64> = rec.references.iter().map(|r| us(r.t)).collect();
    for &s in ticks.range(..=limit_us) {
        let j = if s == 0 { 0 } else { s.div_ceil(sched.sim_us) };
        if !ee.contains(&sched.window_of(s)) || !rec.joints.contains_key(&j) {
            broken = s;
            break;
        }
    }
    for st in &rec.statuses {
        if st.horizon_id != 0 && plan_run(st).is_some() && !horizons.contains(&st.horizon_id) {
            broken = broken.min(sched.release_us(us(st.t)));
        }
    }
    ticks
        .range(..broken.min(limit_us.saturating_add(1)))
        .next_back()
        .copied()
}

/// The trace of a lockstep run: one row per selector tick up to `run_time`
/// with the EE state the selector saw ([`Schedule::window_of`]) and the
/// interaction force of the sim state at that instant, every MPC run after
/// the goal, every horizon with the time its computation ended.
pub fn trace_from_lockstep(
    sc: &Scenario,
    plant: PlantKind,
    sched: &Schedule,
    rec: &Recording,
) -> Result<Trace, TraceError> {
    let end_us = us(sc.run_time);
    let mut ee_by_k: BTreeMap<u64, EeState> = BTreeMap::new();
    for e in &rec.ee {
        ee_by_k.entry(sched.step_of(e.t)).or_insert(*e);
    }
    let first = ee_by_k.get(&0).ok_or(TraceError::NoStart)?;
    let start = first.position;
    let mut tr = Trace::new(
        sc,
        plant,
        start,
        target_of(sc, start),
        first.quaternion_xyzw,
    );
    tr.health = rec.health.clone();
    let mut refs: BTreeMap<u64, Reference> = BTreeMap::new();
    for r in &rec.references {
        refs.entry(us(r.t)).or_insert(*r);
    }
    for (&s, r) in refs.range(..=end_us) {
        let k = sched.window_of(s);
        let ee = ee_by_k
            .get(&k)
            .ok_or(TraceError::MissingEe { k, tick_us: s })?;
        // The plant has stepped at every multiple of dt before this tick.
        let j = if s == 0 { 0 } else { s.div_ceil(sched.sim_us) };
        let js = rec.joints.get(&j).ok_or(TraceError::MissingJoint(j))?;
        tr.rows.push(TraceRow::new(
            r,
            ee,
            js.interaction_force,
            js.interaction_torque,
        ));
    }
    let mut statuses: BTreeMap<u64, &PlannerStatus> = BTreeMap::new();
    for st in &rec.statuses {
        statuses.entry(us(st.t)).or_insert(st);
    }
    let horizons: BTreeMap<u64, &Horizon> = rec.horizons.iter().map(|h| (h.id, h)).collect();
    for (&p, st) in statuses.range(..=end_us) {
        let Some(run) = plan_run(st) else {
            continue;
        };
        tr.runs.push(run);
        if st.horizon_id != 0 {
            let release = sched.release_us(p);
            if release <= end_us {
                let h = horizons
                    .get(&st.horizon_id)
                    .ok_or(TraceError::MissingHorizon(st.horizon_id))?;
                tr.horizons.push(HorizonRecord {
                    t_release: secs(release),
                    horizon: (*h).clone(),
                });
            }
        }
    }
    Ok(tr)
}

/// The trace of a real-time run: one row per reference received, with the
/// newest EE state and joint state at or before it; horizons released when
/// their run's computation ended.
pub fn trace_from_realtime(sc: &Scenario, rec: &Recording) -> Result<Trace, TraceError> {
    let mut ee: Vec<EeState> = rec.ee.clone();
    ee.sort_by(|a, b| a.t.total_cmp(&b.t));
    let first = ee.first().ok_or(TraceError::NoStart)?;
    let start = first.position;
    let mut tr = Trace::new(
        sc,
        PlantKind::Arm,
        start,
        target_of(sc, start),
        first.quaternion_xyzw,
    );
    tr.health = rec.health.clone();
    let joints: Vec<&JointState> = rec.joints.values().collect();
    let mut refs: Vec<Reference> = rec.references.clone();
    refs.sort_by(|a, b| a.t.total_cmp(&b.t));
    let (mut i, mut j) = (0, 0);
    for r in &refs {
        while i + 1 < ee.len() && ee[i + 1].t <= r.t {
            i += 1;
        }
        while j + 1 < joints.len() && joints[j + 1].t <= r.t {
            j += 1;
        }
        let (force, torque) = joints.get(j).map_or(([0.0; 3], [0.0; 3]), |js| {
            (js.interaction_force, js.interaction_torque)
        });
        tr.rows.push(TraceRow::new(r, &ee[i], force, torque));
    }
    let horizons: BTreeMap<u64, &Horizon> = rec.horizons.iter().map(|h| (h.id, h)).collect();
    for st in &rec.statuses {
        let Some(run) = plan_run(st) else {
            continue;
        };
        tr.runs.push(run);
        if let Some(h) = horizons.get(&st.horizon_id) {
            tr.horizons.push(HorizonRecord {
                t_release: st.t + st.computation_time,
                horizon: (*h).clone(),
            });
        }
    }
    Ok(tr)
}
