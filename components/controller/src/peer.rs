//! The controller's peer machine: everything the controller peer decides,
//! with no transport and no clock (see `dtp_interfaces::machine`).
//!
//! For every joint state it publishes the torque answering its `seq`, then
//! the measured EE state (with `timing.ee_state = when_used`, only the EE
//! states the selector and the planner act on: [`Schedule::publishes_ee_state`]).
//! It answers a query on the EE state key with its newest EE state (the
//! wall-clock planner polls it at each of its ticks); on the wall clock only
//! while its joint states are fresh (the last within `joint_state_timeout`),
//! so a planner is never answered with the measurement of a lost arm.
//! - **Lockstep**: joint state `k` waits (without blocking anything) until
//!   the reference of the last selector tick at or before `k·dt` has arrived
//!   ([`Schedule`]). EE state 0 is measured and published before the first
//!   step: the selector and the planner need it at `t = 0`. A joint state
//!   that is not the next step (or a repeat), or whose time is not its
//!   step's, is dropped and counted; so is a reference off the selector's
//!   grid or for a tick already passed.
//! - **Wall clock**: the newest reference, if it is fresh (younger than
//!   `reference_timeout`) and close (within `max_reference_offset` of the
//!   measured position and `max_orientation_offset` of the orientation).
//!   Otherwise — at start and after a restart too, and while the sim reports
//!   a protective stop — the controller **holds the measured pose**
//!   ([`Reference::holding`], captured when the hold begins), compliant as
//!   usual, and rejoins once a fresh reference is within `rejoin_offset`:
//!   since the selector locks at d_max and the planner then re-plans from
//!   the measured state, a (re)started controller rejoins the motion without
//!   a jump.
//! - **Rate** (`timing.controller_hz`, default every step): the machine
//!   answers every joint state, but computes a torque only at the steps of
//!   its own ticks ([`Schedule::controller_computes_at`]; on the wall clock,
//!   the first joint state after each tick) and re-sends the held torque,
//!   with the state's `seq`, on the others. So the sim still gets one
//!   command per joint state and its torque and deadline watchdogs see the
//!   same stream at any controller rate; the EE state (the measurement) and
//!   the observer still run on every state. In lockstep a held step waits
//!   for its reference as a computing one does, so the traffic is the same.
//! - A repeated joint state (the sim did not hear us) is answered again.
//! - A reference farther than `max_reference_offset` is refused in both
//!   modes (lockstep: a close one for the same tick takes precedence; a far
//!   one alone means holding for that step — so a forged far reference that
//!   races the real one for the very tick a step is waiting on makes that
//!   step hold; forgeries are what the ACL of `dtp up --secure` prevents).
//! - **Contact observer** ([`ControllerMachine::with_observer`]): every
//!   joint state also advances a [`MomentumObserver`] on the controller's
//!   model, with the torque this machine commanded for the previous step
//!   (what the sim applied since) over the time between the two states, and
//!   the EE state carries its tip-force estimate (`estimated_force`). The
//!   first joint state, and one more than
//!   `joint_state_timeout` after the last command (a restarted sim, a cut
//!   link: the torque applied meanwhile is unknown) restart it from a zero
//!   estimate. Only what was commanded is known here: a protective stop of
//!   the sim, or the wall-clock sim applying a stale command, shows up as
//!   an external force.

use std::collections::BTreeMap;

use dtp_interfaces::health::{DropReason, HealthMonitor, HEALTH_PERIOD};
use dtp_interfaces::schedule::{tick_at, us};
use dtp_interfaces::{
    Action, EeState, Event, FaultKind, JointState, JointVec, Machine, Msg, PeerState, Query,
    Reference, Reply, Schedule, Service, TimeMode, Timing, Topic, TorqueCommand,
};
use dtp_interfaces::{Manifest, PeerId};
use serde::{Deserialize, Serialize};

use crate::{Controller, MomentumObserver};

/// The controller's safe-state rules; documented defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSafety {
    /// Wall clock: hold the measured pose when the newest reference is older
    /// than this, s. Default 0.05.
    pub reference_timeout: f64,
    /// Refuse references farther than this from the measured position, m.
    /// Default (null): twice the selector's d_max (0.1 m with the paper's).
    pub max_reference_offset: Option<f64>,
    /// Wall clock: a holding controller rejoins only a reference this close
    /// to the measured position, m (hysteresis: it keeps following up to
    /// `max_reference_offset`). The selector locks and the planner re-plans
    /// from the measured state within one MPC period, so a close reference
    /// comes soon. Default 0.01.
    pub rejoin_offset: f64,
    /// Refuse references whose orientation is farther than this from the
    /// measured one, rad. Default 0.5.
    pub max_orientation_offset: f64,
    /// Wall clock: report `joint_state_stale` after this long without a
    /// joint state, s. Default 0.05.
    pub joint_state_timeout: f64,
    /// Period of the health reports, s. Default 0.5.
    pub health_period: f64,
}

impl Default for ControllerSafety {
    fn default() -> Self {
        ControllerSafety {
            reference_timeout: 0.05,
            max_reference_offset: None,
            rejoin_offset: 0.01,
            max_orientation_offset: 0.5,
            joint_state_timeout: 0.05,
            health_period: HEALTH_PERIOD,
        }
    }
}

impl ControllerSafety {
    pub fn validate(&self) -> Result<(), crate::ControllerError> {
        let offset = self.max_reference_offset.unwrap_or(1.0);
        for (f, v) in [
            ("reference_timeout", self.reference_timeout),
            ("max_reference_offset", offset),
            ("rejoin_offset", self.rejoin_offset),
            ("max_orientation_offset", self.max_orientation_offset),
            ("joint_state_timeout", self.joint_state_timeout),
            ("health_period", self.health_period),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::ControllerError::InvalidConfig {
                    field: format!("safety.controller.{f}"),
                    reason: "must be finite and > 0".into(),
                });
            }
        }
        Ok(())
    }
}

/// How far a reference may be from the measured pose.
#[derive(Debug, Clone, Copy)]
struct Limits {
    position: f64,
    orientation: f64,
}

impl Limits {
    /// Whether `r` is close enough to `ee` to be tracked.
    fn close(&self, r: &Reference, ee: &EeState) -> bool {
        self.within(r, ee, self.position)
    }

    /// Whether `r` is within `position` of `ee` (and the orientation limit).
    fn within(&self, r: &Reference, ee: &EeState, position: f64) -> bool {
        let d: f64 = (0..3)
            .map(|i| (r.position[i] - ee.position[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        d <= position && rotation_angle(&r.quaternion_xyzw, &ee.quaternion_xyzw) <= self.orientation
    }
}

/// Angle of the rotation between two unit quaternions (xyzw), rad.
fn rotation_angle(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let dot: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    let na: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    2.0 * (dot.abs() / (na * nb)).min(1.0).acos()
}

/// The controller peer machine.
pub struct ControllerMachine {
    core: Controller,
    sched: Schedule,
    mode: TimeMode,
    safety: ControllerSafety,
    limits: Limits,
    /// Lockstep: references by tick (µs), and whether each is close.
    refs: BTreeMap<u64, (Reference, bool)>,
    /// Wall clock: the newest reference and when it arrived.
    reference: Option<(Reference, f64)>,
    /// Wall clock: the pose held while no usable reference is there.
    hold: Option<Reference>,
    /// Lockstep: a joint state waiting for its reference.
    pending: Option<JointState>,
    /// The last answer, re-sent when the sim repeats a step.
    answered: Option<TorqueCommand>,
    last_ee: Option<EeState>,
    /// Wall clock: when the last joint state arrived.
    last_joint: Option<f64>,
    /// Wall clock: the sim reports a protective stop.
    arm_stopped: bool,
    /// Its reason, as the sim's health report gives it.
    sim_stop: String,
    tau: Vec<f64>,
    health: HealthMonitor,
    /// The contact observer, and the time of the state it last saw.
    observer: Option<MomentumObserver>,
    observed_t: Option<f64>,
    /// Wall clock: the time of the last computed (not held) torque.
    computed_t: Option<f64>,
}

impl ControllerMachine {
    /// `d_max` is the selector's (the default `max_reference_offset` is twice it).
    pub fn new(
        core: Controller,
        timing: &Timing,
        mode: TimeMode,
        safety: &ControllerSafety,
        d_max: f64,
    ) -> Self {
        let dof = core.model().dof();
        ControllerMachine {
            core,
            sched: Schedule::new(timing),
            mode,
            safety: *safety,
            limits: Limits {
                position: safety.max_reference_offset.unwrap_or(2.0 * d_max),
                orientation: safety.max_orientation_offset,
            },
            refs: BTreeMap::new(),
            reference: None,
            hold: None,
            pending: None,
            answered: None,
            last_ee: None,
            last_joint: None,
            arm_stopped: false,
            sim_stop: String::new(),
            tau: vec![0.0; dof],
            health: HealthMonitor::new(PeerId::Controller, safety.health_period),
            observer: None,
            observed_t: None,
            computed_t: None,
        }
    }

    /// Runs `observer` (built on the controller's model) on every joint
    /// state and publishes its tip-force estimate on the EE state.
    pub fn with_observer(mut self, observer: MomentumObserver) -> Self {
        self.observer = Some(observer);
        self
    }

    /// The contact observer, if one runs.
    pub fn observer(&self) -> Option<&MomentumObserver> {
        self.observer.as_ref()
    }

    /// Advances the observer to `js` (once per state) and returns its
    /// estimate; `None` without an observer or if the state is refused.
    fn observe(&mut self, js: &JointState) -> Option<[f64; 3]> {
        let obs = self.observer.as_mut()?;
        if self.observed_t == Some(js.t) {
            return Some(obs.external_force());
        }
        // The torque applied since the last state: our last command, if it
        // answered that state and the gap is a step, not an outage.
        let applied = self.answered.as_ref().filter(|a| {
            Some(a.t) == self.observed_t
                && js.t > a.t
                && js.t - a.t <= self.safety.joint_state_timeout
        });
        let (tau, dt) = match applied {
            Some(a) => (&a.tau[..], js.t - a.t),
            None => {
                obs.reset();
                // Checked but not used on a (re)start.
                (&self.tau[..], 1.0)
            }
        };
        match obs.update(js, tau, dt) {
            Ok(()) => {
                self.observed_t = Some(js.t);
                Some(obs.external_force())
            }
            Err(_) => {
                // The step itself refuses the same state and says why.
                obs.reset();
                self.observed_t = None;
                None
            }
        }
    }

    /// ok, or holding the measured pose.
    pub fn state(&self) -> PeerState {
        self.health.state()
    }

    fn lockstep(&self) -> bool {
        self.mode.lockstep()
    }

    /// Whether `last_ee` is a current measurement: always in lockstep; on
    /// the wall clock while joint states arrive (`joint_state_timeout`).
    fn measuring(&self, now: f64) -> bool {
        self.lockstep()
            || self
                .last_joint
                .is_some_and(|at| now - at <= self.safety.joint_state_timeout)
    }

    fn on_joint(&mut self, now: f64, js: JointState, out: &mut Vec<Action>) {
        if let Some(a) = &self.answered {
            if a.seq == js.seq && a.t == js.t {
                // The sim repeated a step (it did not hear us): answer again.
                out.push(Action::Publish(Msg::Torque(a.clone())));
                if let Some(ee) = self.last_ee {
                    out.push(Action::Publish(Msg::EeState(ee)));
                }
                return;
            }
        }
        if !self.lockstep() {
            // By time, not seq: a restarted sim counts its steps from 0 again.
            if self.answered.as_ref().is_some_and(|a| js.t <= a.t) {
                self.health.dropped(DropReason::OutOfOrder);
                return;
            }
            if js.t > now + 1.0 {
                self.health.dropped(DropReason::OutOfStep);
                return;
            }
            // After a gap (a restarted sim, a cut link) the arm may be
            // anywhere: the hold is taken anew from this measurement.
            if self
                .last_joint
                .is_none_or(|at| now - at > self.safety.joint_state_timeout)
            {
                self.hold = None;
            }
            self.last_joint = Some(now);
            let r = self.wall_reference(now, &js, out);
            if let Some(r) = r {
                if self.wall_due(js.t) {
                    self.computed_t = Some(js.t);
                    self.compute(&js, &r, out);
                } else {
                    self.hold_torque(&js, out);
                }
            }
            return;
        }
        // Lockstep: the next step, a repeat, or (fresh start) any step; its
        // time must be its step's.
        let expected = self.answered.as_ref().map(|a| a.seq + 1);
        let on_grid = self.sched.step_at(js.t) == Some(js.seq);
        let repeat = self.pending.as_ref().is_some_and(|p| p.seq == js.seq);
        if !on_grid || (!repeat && expected.is_some_and(|e| js.seq != e)) {
            self.health.dropped(DropReason::OutOfStep);
            return;
        }
        if repeat {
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
                Ok(mut ee) => {
                    ee.estimated_force = self.observe(&js);
                    out.push(Action::Publish(Msg::EeState(ee)));
                    self.last_ee = Some(ee);
                }
                Err(e) => {
                    self.health.dropped(DropReason::Refused);
                    out.push(Action::warn(format!("joint state seq 0 refused: {e}")));
                    return;
                }
            }
        }
        self.pending = Some(js);
        self.try_pending(out);
    }

    /// Wall clock: the reference to track now — the newest if fresh and
    /// close, else the hold (captured from the measured pose when it begins).
    fn wall_reference(
        &mut self,
        now: f64,
        js: &JointState,
        out: &mut Vec<Action>,
    ) -> Option<Reference> {
        let ee = match self.core.measure(js) {
            Ok(ee) => ee,
            Err(e) => {
                self.health.dropped(DropReason::Refused);
                out.push(Action::warn(format!(
                    "joint state seq {} refused: {e}",
                    js.seq
                )));
                return None;
            }
        };
        // Following, a reference is used up to max_reference_offset away;
        // holding, it is rejoined only within rejoin_offset.
        let reach = if self.hold.is_some() {
            self.safety.rejoin_offset
        } else {
            self.limits.position
        };
        let why = match self.reference {
            _ if self.arm_stopped => Some(FaultKind::ArmStopped),
            None => Some(FaultKind::Startup),
            Some((_, at)) if now - at > self.safety.reference_timeout => {
                Some(FaultKind::ReferenceStale)
            }
            Some((r, _)) if !self.limits.within(&r, &ee, reach) => Some(FaultKind::ReferenceFar),
            Some(_) => None,
        };
        match why {
            None => {
                self.hold = None;
                self.health.ok(js.t, out);
                self.reference.map(|(r, _)| r)
            }
            Some(kind) => {
                let hold = *self.hold.get_or_insert(Reference::holding(&ee));
                let (timeout, limit) = (self.safety.reference_timeout, self.limits.position);
                let sim_stop = &self.sim_stop;
                let detail = move || match kind {
                    FaultKind::Startup => "started: holding the measured pose".to_string(),
                    FaultKind::ArmStopped => {
                        format!("the sim is stopped ({sim_stop}): holding the measured pose")
                    }
                    FaultKind::ReferenceStale => {
                        format!(
                            "no reference for {} ms: holding the measured pose",
                            timeout * 1e3
                        )
                    }
                    _ => format!("reference more than {limit} m away: holding the measured pose"),
                };
                if kind == FaultKind::Startup {
                    if self.health.active() != Some(kind) {
                        self.health.begin(PeerState::Holding, kind, js.t, &detail());
                    }
                } else {
                    self.health
                        .enter(PeerState::Holding, kind, js.t, detail, out);
                }
                Some(hold)
            }
        }
    }

    /// Lockstep: steps the waiting joint state if its reference is here.
    fn try_pending(&mut self, out: &mut Vec<Action>) {
        let Some(js) = self.pending.take() else {
            return;
        };
        let need = self.sched.reference_tick_of_step(js.seq);
        match self.refs.get(&need).copied() {
            Some(_) if self.answered.is_some() && !self.sched.controller_computes_at(js.seq) => {
                self.hold_torque(&js, out);
                self.refs = self.refs.split_off(&need);
            }
            Some((r, close)) => {
                let r = if close {
                    self.health.ok(js.t, out);
                    r
                } else {
                    // (A reference is only ever far from a measured pose.)
                    let hold = self.last_ee.map_or(r, |ee| Reference::holding(&ee));
                    let limit = self.limits.position;
                    self.health.enter(
                        PeerState::Holding,
                        FaultKind::ReferenceFar,
                        js.t,
                        || format!("reference more than {limit} m away: holding the measured pose"),
                        out,
                    );
                    hold
                };
                self.compute(&js, &r, out);
                // Older references are no longer needed.
                self.refs = self.refs.split_off(&need);
            }
            None => self.pending = Some(js),
        }
    }

    /// Wall clock: whether a controller tick passed since the last computed
    /// torque (ticks counted as in lockstep: those before `t + dt`).
    fn wall_due(&self, t: f64) -> bool {
        if self.sched.ctl_us == self.sched.sim_us {
            return true;
        }
        let ticks = |t: f64| (us(t) + self.sched.sim_us - 1) / self.sched.ctl_us;
        match (self.computed_t, &self.answered) {
            (Some(last), Some(_)) => t < last || ticks(t) > ticks(last),
            _ => true,
        }
    }

    /// Answers `js` with the torque last computed (the controller's rate is
    /// below the plant's), and publishes the measured EE state.
    fn hold_torque(&mut self, js: &JointState, out: &mut Vec<Action>) {
        self.answer(js, None, out);
    }

    fn compute(&mut self, js: &JointState, r: &Reference, out: &mut Vec<Action>) {
        self.answer(js, Some(r), out);
    }

    /// Answers `js`: with a torque computed toward `r`, or with the one last
    /// computed (`None`); publishes the measured EE state with the
    /// observer's estimate.
    fn answer(&mut self, js: &JointState, r: Option<&Reference>, out: &mut Vec<Action>) {
        let force = self.observe(js);
        let ee = match r {
            Some(r) => self.core.step(js, r, &mut self.tau),
            None => self.core.measure(js),
        };
        match ee {
            Ok(mut ee) => {
                ee.estimated_force = force;
                let cmd = TorqueCommand {
                    t: js.t,
                    seq: js.seq,
                    tau: JointVec::from_slice(&self.tau),
                };
                out.push(Action::Publish(Msg::Torque(cmd.clone())));
                // In lockstep EE state 0 went out before the step; with
                // `timing.ee_state = when_used` only the states the selector
                // or the planner acts on go out.
                let prev = self.answered.as_ref().map(|a| us(a.t));
                if !(self.lockstep() && js.seq == 0)
                    && self.sched.publishes_ee_state(prev, us(js.t))
                {
                    out.push(Action::Publish(Msg::EeState(ee)));
                }
                self.answered = Some(cmd);
                self.last_ee = Some(ee);
            }
            Err(e) => {
                self.health.dropped(DropReason::Refused);
                let seq = js.seq;
                out.push(Action::warn(if r.is_some() {
                    format!("controller step at seq {seq} failed: {e}")
                } else {
                    format!("joint state seq {seq} refused: {e}")
                }))
            }
        }
    }

    fn on_reference(&mut self, now: f64, r: Reference, out: &mut Vec<Action>) {
        if !self.lockstep() {
            match self.reference {
                Some((old, _)) if r.t < old.t => self.health.dropped(DropReason::OutOfOrder),
                // Stamped ahead of every clock (hosts are synchronised to
                // well within this).
                _ if r.t > now + 1.0 => self.health.dropped(DropReason::OutOfStep),
                _ => self.reference = Some((r, now)),
            }
            return;
        }
        // Ahead of the step by more than the selector can be (its ticks come
        // a window ahead at most): not for this run.
        let ahead = self.last_ee.is_some_and(|e| r.t > e.t + 1.0);
        let Some(t_us) = tick_at(r.t, self.sched.sel_us).filter(|_| !ahead) else {
            self.health.dropped(DropReason::OutOfStep);
            return;
        };
        let passed = self
            .answered
            .as_ref()
            .is_some_and(|a| t_us < self.sched.reference_tick_of_step(a.seq));
        if passed {
            self.health.dropped(DropReason::OutOfOrder);
            return;
        }
        let close = self.last_ee.is_none_or(|ee| self.limits.close(&r, &ee));
        match self.refs.get(&t_us) {
            // A close reference for a tick takes precedence over a far one.
            Some(&(_, true)) if !close => self.health.dropped(DropReason::Refused),
            _ => {
                if !close {
                    self.health.dropped(DropReason::Refused);
                }
                self.refs.insert(t_us, (r, close));
            }
        }
        self.try_pending(out);
    }

    fn on_tick(&mut self, now: f64, out: &mut Vec<Action>) {
        let t = self.last_ee.map_or(0.0, |e| e.t);
        if !self.lockstep()
            && self
                .last_joint
                .is_some_and(|at| now - at > self.safety.joint_state_timeout)
        {
            let timeout = self.safety.joint_state_timeout;
            self.health.enter(
                PeerState::Holding,
                FaultKind::JointStateStale,
                t,
                || format!("no joint state for {} ms", timeout * 1e3),
                out,
            );
        }
        self.health.publish_if_due(now, t, out);
    }
}

impl Machine for ControllerMachine {
    fn manifest(&self) -> Manifest {
        Manifest {
            peer: PeerId::Controller,
            subscribes: &[Topic::JointState, Topic::Reference, Topic::Health],
            publishes: &[Topic::Torque, Topic::EeState, Topic::Health],
            serves: &[Service::NewestEe],
            asks: &[],
            tick_period: Some(if self.lockstep() {
                self.safety.health_period
            } else {
                self.safety
                    .joint_state_timeout
                    .min(self.safety.health_period)
                    / 2.0
            }),
        }
    }

    fn drop_when_congested(&self) -> bool {
        !self.lockstep()
    }

    fn handle(&mut self, now: f64, event: Event, out: &mut Vec<Action>) {
        match event {
            Event::Message(Msg::JointState(js)) => self.on_joint(now, js, out),
            Event::Message(Msg::Reference(r)) => self.on_reference(now, r, out),
            Event::Message(Msg::Health(h)) if h.peer == PeerId::Sim.name() && !self.lockstep() => {
                self.arm_stopped = h.state == PeerState::Stopped;
                if let (true, Some(f)) = (self.arm_stopped, &h.last_fault) {
                    self.sim_stop.clone_from(&f.detail);
                }
            }
            Event::Malformed(_) => self.health.dropped(DropReason::Malformed),
            Event::Tick => self.on_tick(now, out),
            // The wall-clock planner polls the EE state at its ticks.
            Event::Query { id, query } => out.push(Action::Reply {
                to: id,
                reply: match query {
                    Query::NewestEe if self.measuring(now) => self.last_ee.map(Reply::Ee),
                    _ => None,
                },
            }),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests;
