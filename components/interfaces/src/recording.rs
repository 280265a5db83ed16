//! What a run's traffic was: the messages a trace is rebuilt from
//! (`dtp_scenario::recording`), kept by the in-process runner, the virtual
//! wall clock, `dtp up`'s observer and the MCAP reader alike.

use std::collections::BTreeMap;

use crate::schedule::us;
use crate::{
    EeState, Health, Horizon, JointState, LockState, Msg, PlannerStatus, Reference, Schedule,
};

/// Everything observed on the keys during a run.
#[derive(Debug, Default, Clone)]
pub struct Recording {
    /// Joint states by seq.
    pub joints: BTreeMap<u64, JointState>,
    pub ee: Vec<EeState>,
    pub references: Vec<Reference>,
    pub locks: Vec<LockState>,
    pub horizons: Vec<Horizon>,
    pub statuses: Vec<PlannerStatus>,
    /// The newest health report of each peer.
    pub health: BTreeMap<String, Health>,
}

impl Recording {
    /// Keeps a message the run published (other topics are not needed to
    /// rebuild the trace).
    pub fn record(&mut self, m: &Msg) {
        match m {
            Msg::JointState(j) => {
                self.joints.insert(j.seq, j.clone());
            }
            Msg::EeState(e) => self.ee.push(*e),
            Msg::Reference(r) => self.references.push(*r),
            Msg::Lock(l) => self.locks.push(*l),
            Msg::Horizon(h) => self.horizons.push(h.clone()),
            Msg::PlannerStatus(s) => self.statuses.push(s.clone()),
            Msg::Health(h) => {
                self.health.insert(h.peer.clone(), h.clone());
            }
            _ => {}
        }
    }

    /// Time of the newest joint state.
    pub fn last_t(&self) -> f64 {
        self.joints.values().next_back().map_or(0.0, |j| j.t)
    }

    /// Simulated time of the sim's newest health report (0 before one):
    /// the plant's progress as an observer of the health alone sees it (it
    /// stops when the sim stops stepping).
    pub fn sim_health_t(&self) -> f64 {
        self.health
            .get(crate::PeerId::Sim.name())
            .map_or(0.0, |h| h.t)
    }

    /// Lockstep: whether everything a trace up to `t` needs has been
    /// recorded — the joint state of `t`, the reference of the last selector
    /// tick and the status of the last MPC instant at or before `t`.
    pub fn complete_until(&self, sched: &Schedule, t: f64) -> bool {
        let t_us = us(t);
        let tick = sched.last_selector_tick(t_us);
        let run = t_us / sched.mpc_us * sched.mpc_us;
        self.joints.contains_key(&sched.step_of(t))
            && self.references.iter().rev().any(|r| us(r.t) == tick)
            && self.statuses.iter().rev().any(|s| us(s.t) == run)
    }
}
