//! A peer machine's health bookkeeping: its state (ok / holding / stopped),
//! the fault that put it there, what it dropped and why, and when to publish
//! [`Health`] (every `period`, and at once on a change of state).

use crate::machine::{Action, Msg};
use crate::msg::{Drops, Fault, FaultKind, Health, PeerState};
use crate::topology::PeerId;

/// Why a message was dropped (see [`Drops`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    Malformed,
    OutOfStep,
    OutOfOrder,
    Refused,
}

/// Default period of health reports, s (2 Hz).
pub const HEALTH_PERIOD: f64 = 0.5;

#[derive(Debug, Clone)]
pub struct HealthMonitor {
    peer: &'static str,
    period: f64,
    state: PeerState,
    /// The kind of the fault holding the state (None when ok).
    active: Option<FaultKind>,
    last_fault: Option<Fault>,
    faults: u64,
    drops: Drops,
    deadlines_missed: u64,
    last_sent: Option<f64>,
    changed: bool,
}

impl HealthMonitor {
    pub fn new(peer: PeerId, period: f64) -> Self {
        HealthMonitor {
            peer: peer.name(),
            period,
            state: PeerState::Ok,
            active: None,
            last_fault: None,
            faults: 0,
            drops: Drops::default(),
            deadlines_missed: 0,
            last_sent: None,
            changed: true,
        }
    }

    pub fn state(&self) -> PeerState {
        self.state
    }

    /// The fault holding the state, if any.
    pub fn active(&self) -> Option<FaultKind> {
        self.active
    }

    pub fn drops(&self) -> Drops {
        self.drops
    }

    pub fn faults(&self) -> u64 {
        self.faults
    }

    /// Counts a dropped message.
    pub fn dropped(&mut self, why: DropReason) {
        let d = &mut self.drops;
        match why {
            DropReason::Malformed => d.malformed += 1,
            DropReason::OutOfStep => d.out_of_step += 1,
            DropReason::OutOfOrder => d.out_of_order += 1,
            DropReason::Refused => d.refused += 1,
        }
    }

    pub fn deadline_missed(&mut self) {
        self.deadlines_missed += 1;
    }

    /// Enters `state` because of `kind` at `t` (a new fault is counted and
    /// logged once; staying in it is not a new fault).
    pub fn enter(
        &mut self,
        state: PeerState,
        kind: FaultKind,
        t: f64,
        detail: impl FnOnce() -> String,
        out: &mut Vec<Action>,
    ) {
        if self.state == state && self.active == Some(kind) {
            return;
        }
        let detail = detail();
        out.push(Action::warn(format!(
            "{:?}: {kind:?} at t = {t:.3}: {detail}",
            state
        )));
        self.state = state;
        self.active = Some(kind);
        self.faults += 1;
        self.last_fault = Some(Fault { kind, t, detail });
        self.changed = true;
    }

    /// Starts in `state` (a safe initial state, not counted as a fault).
    pub fn begin(&mut self, state: PeerState, kind: FaultKind, t: f64, detail: &str) {
        self.state = state;
        self.active = Some(kind);
        self.last_fault = Some(Fault {
            kind,
            t,
            detail: detail.to_string(),
        });
        self.changed = true;
    }

    /// Records a fault that does not change the state (e.g. the selector
    /// following its last horizon while the planner is silent).
    pub fn note(
        &mut self,
        kind: FaultKind,
        t: f64,
        detail: impl FnOnce() -> String,
        out: &mut Vec<Action>,
    ) {
        if self.last_fault.as_ref().is_some_and(|f| f.kind == kind) && self.active == Some(kind) {
            return;
        }
        let detail = detail();
        out.push(Action::warn(format!("{kind:?} at t = {t:.3}: {detail}")));
        self.faults += 1;
        self.last_fault = Some(Fault { kind, t, detail });
        self.active = Some(kind);
        self.changed = true;
    }

    /// Back to normal (the last fault stays reported).
    pub fn ok(&mut self, t: f64, out: &mut Vec<Action>) {
        if self.state != PeerState::Ok || self.active.is_some() {
            if self.state != PeerState::Ok {
                out.push(Action::info(format!("ok again at t = {t:.3}")));
            }
            self.state = PeerState::Ok;
            self.active = None;
            self.changed = true;
        }
    }

    /// The report now.
    pub fn report(&self, t: f64) -> Health {
        Health {
            t,
            peer: self.peer.to_string(),
            state: self.state,
            last_fault: self.last_fault.clone(),
            faults: self.faults,
            dropped: self.drops,
            deadlines_missed: self.deadlines_missed,
        }
    }

    /// Publishes a report when one is due (`period` after the last, or at
    /// once after a change); `now` is the shell's clock, `t` the time to
    /// stamp (the active clock).
    pub fn publish_if_due(&mut self, now: f64, t: f64, out: &mut Vec<Action>) {
        let due = self.changed || self.last_sent.is_none_or(|s| now - s >= self.period);
        if due {
            out.push(Action::Publish(Msg::Health(self.report(t))));
            self.last_sent = Some(now);
            self.changed = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn healths(out: &[Action]) -> Vec<Health> {
        out.iter()
            .filter_map(|a| match a.published() {
                Some(Msg::Health(h)) => Some(h.clone()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn reports_periodically_and_at_once_on_a_change() {
        let mut m = HealthMonitor::new(PeerId::Sim, 0.5);
        let mut out = Vec::new();
        m.publish_if_due(0.0, 0.0, &mut out);
        m.publish_if_due(0.2, 0.2, &mut out);
        assert_eq!(
            healths(&out).len(),
            1,
            "first report at once, then periodic"
        );
        m.enter(
            PeerState::Stopped,
            FaultKind::TorqueTimeout,
            0.3,
            || "x".into(),
            &mut out,
        );
        m.enter(
            PeerState::Stopped,
            FaultKind::TorqueTimeout,
            0.31,
            || "x".into(),
            &mut out,
        );
        m.publish_if_due(0.3, 0.3, &mut out);
        let h = healths(&out);
        assert_eq!(h.len(), 2);
        assert_eq!(
            (h[1].state, h[1].faults),
            (PeerState::Stopped, 1),
            "staying is not a new fault"
        );
        m.dropped(DropReason::OutOfStep);
        m.ok(0.6, &mut out);
        m.publish_if_due(0.6, 0.6, &mut out);
        let h = healths(&out);
        assert_eq!(h[2].state, PeerState::Ok);
        assert_eq!(
            h[2].last_fault.as_ref().map(|f| f.kind),
            Some(FaultKind::TorqueTimeout)
        );
        assert_eq!(h[2].dropped.out_of_step, 1);
    }
}
