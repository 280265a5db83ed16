//! The controller's peer machine: everything the controller peer decides,
//! with no transport and no clock (see `dtp_interfaces::machine`).
//!
//! For every joint state it publishes the torque answering its `seq`, then
//! the measured EE state.
//! - **Lockstep**: joint state `k` waits (without blocking anything) until
//!   the reference of the last selector tick at or before `k·dt` has arrived
//!   ([`Schedule`]). EE state 0 is measured and published before the first
//!   step: the selector and the planner need it at `t = 0`.
//! - **Wall clock**: the newest reference; before the first one, the
//!   measured pose is held ([`Reference::holding`]).
//! - A repeated joint state (the sim did not hear us) is answered again.

use std::collections::BTreeMap;

use dtp_interfaces::schedule::us;
use dtp_interfaces::{
    Action, EeState, Event, JointState, Machine, Msg, Reference, Schedule, TimeMode, Timing, Topic,
    TorqueCommand,
};

use crate::Controller;

/// The controller peer machine.
pub struct ControllerMachine {
    core: Controller,
    sched: Schedule,
    mode: TimeMode,
    /// Lockstep: references by tick (µs).
    refs: BTreeMap<u64, Reference>,
    /// Real time: the newest reference (or the initial hold).
    reference: Option<Reference>,
    /// Lockstep: a joint state waiting for its reference.
    pending: Option<JointState>,
    /// The last answer, re-sent when the sim repeats a step.
    answered: Option<TorqueCommand>,
    last_ee: Option<EeState>,
    tau: Vec<f64>,
}

impl ControllerMachine {
    pub fn new(core: Controller, timing: &Timing, mode: TimeMode) -> Self {
        let dof = core.model().dof();
        ControllerMachine {
            core,
            sched: Schedule::new(timing),
            mode,
            refs: BTreeMap::new(),
            reference: None,
            pending: None,
            answered: None,
            last_ee: None,
            tau: vec![0.0; dof],
        }
    }

    fn lockstep(&self) -> bool {
        self.mode.lockstep()
    }

    fn on_joint(&mut self, js: JointState, out: &mut Vec<Action>) {
        if let Some(a) = &self.answered {
            if a.seq == js.seq {
                // The sim repeated a step (it did not hear us): answer again.
                out.push(Action::Publish(Msg::Torque(a.clone())));
                if let Some(ee) = self.last_ee {
                    out.push(Action::Publish(Msg::EeState(ee)));
                }
                return;
            }
        }
        if !self.lockstep() {
            let r = match self.reference {
                Some(r) => r,
                None => match self.core.measure(&js) {
                    Ok(ee) => *self.reference.insert(Reference::holding(&ee)),
                    Err(e) => {
                        out.push(Action::warn(format!(
                            "joint state seq {} refused: {e}",
                            js.seq
                        )));
                        return;
                    }
                },
            };
            self.compute(&js, &r, out);
            return;
        }
        if self.pending.as_ref().is_some_and(|p| p.seq == js.seq) {
            // Repeated while we wait: a restarted selector may need our
            // last EE state to produce the reference.
            if let Some(ee) = self.last_ee {
                out.push(Action::Publish(Msg::EeState(ee)));
            }
            return;
        }
        if js.seq == 0 {
            // The selector's and planner's state at t = 0 (window 0).
            match self.core.measure(&js) {
                Ok(ee) => {
                    out.push(Action::Publish(Msg::EeState(ee)));
                    self.last_ee = Some(ee);
                }
                Err(e) => {
                    out.push(Action::warn(format!("joint state seq 0 refused: {e}")));
                    return;
                }
            }
        }
        self.pending = Some(js);
        self.try_pending(out);
    }

    /// Lockstep: steps the waiting joint state if its reference is here.
    fn try_pending(&mut self, out: &mut Vec<Action>) {
        let Some(js) = self.pending.take() else {
            return;
        };
        let need = self.sched.reference_tick_of_step(js.seq);
        match self.refs.get(&need).copied() {
            Some(r) => {
                self.compute(&js, &r, out);
                // Older references are no longer needed.
                self.refs = self.refs.split_off(&need);
            }
            None => self.pending = Some(js),
        }
    }

    fn compute(&mut self, js: &JointState, r: &Reference, out: &mut Vec<Action>) {
        match self.core.step(js, r, &mut self.tau) {
            Ok(ee) => {
                let cmd = TorqueCommand {
                    t: js.t,
                    seq: js.seq,
                    tau: self.tau.clone(),
                };
                out.push(Action::Publish(Msg::Torque(cmd.clone())));
                self.answered = Some(cmd);
                // In lockstep EE state 0 went out before the step.
                if !(self.lockstep() && js.seq == 0) {
                    out.push(Action::Publish(Msg::EeState(ee)));
                    self.last_ee = Some(ee);
                }
            }
            Err(e) => out.push(Action::warn(format!(
                "controller step at seq {} failed: {e}",
                js.seq
            ))),
        }
    }

    fn on_reference(&mut self, r: Reference, out: &mut Vec<Action>) {
        if !self.lockstep() {
            if self
                .reference
                .is_none_or(|old| r.t >= old.t || old.horizon_id == 0)
            {
                self.reference = Some(r);
            }
            return;
        }
        self.refs.insert(us(r.t), r);
        self.try_pending(out);
    }
}

impl Machine for ControllerMachine {
    fn name(&self) -> &'static str {
        "controller"
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::JointState, Topic::Reference]
    }

    fn publications(&self) -> &'static [Topic] {
        &[Topic::Torque, Topic::EeState]
    }

    fn tick_period(&self) -> Option<f64> {
        None
    }

    fn handle(&mut self, _now: f64, event: Event, out: &mut Vec<Action>) {
        match event {
            Event::Message(Msg::JointState(js)) => self.on_joint(js, out),
            Event::Message(Msg::Reference(r)) => self.on_reference(r, out),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests;
