//! The selector's peer machine: everything the selector peer decides, with
//! no transport and no clock (see `dtp_interfaces::machine`).
//!
//! - **Lockstep**: on EE state `k` it runs the selector ticks of window `k`
//!   ([`Schedule`]), each once the planner outcomes it must see are here: the
//!   `planner_status` of every MPC instant released by then, and the horizon
//!   it names. Horizons are adopted in the order of their runs. A repeated EE
//!   state `k` gets the window's references and lock states again.
//!   Outcomes of MPC instants before the machine joined are not waited for.
//! - **Wall clock**: at each tick (`selector_hz`) one step on the newest EE
//!   state; horizons are adopted as they arrive.
//! - **Late join / restart**: at start it asks the planner for its newest
//!   horizon. It keeps the newest `goal/active` and answers queries for it
//!   and for its newest lock state, so a planner that restarts resumes the
//!   goal and continues the horizon ids.
//! - Each tick publishes the lock state first (the planner needs it), then
//!   the reference (which releases the controller).
//! - **Safety** (wall clock): a stale EE state (older than `ee_timeout`: the
//!   controller or its link is gone), or a protective stop reported by the
//!   sim → the reference stops advancing and
//!   holds (the locked branch, so the time counts as locked time and the
//!   planner re-plans from the measured state when it is back); a silent
//!   planner (no status for `planner_timeout`) → it keeps following the last
//!   horizon, as the paper does, and says so in its health. A horizon is
//!   adopted only if it is for the active goal and starts near now.
//! - **Lockstep hygiene**: an EE state that is not the next window (or a
//!   repeat), a status off the MPC grid or already consumed, a horizon that
//!   does not match its run's goal: dropped and counted, never waited for.

use std::collections::{BTreeMap, HashMap, VecDeque};

use dtp_interfaces::health::{DropReason, HealthMonitor, HEALTH_PERIOD};
use dtp_interfaces::schedule::{secs, tick_at, us};
use dtp_interfaces::{
    Action, ActiveGoal, EeState, Event, FaultKind, Horizon, LockState, Machine, Msg, PeerState,
    PlannerStatus, Query, Reference, Reply, Schedule, Service, TimeMode, Timing, Topic,
};
use dtp_interfaces::{Manifest, PeerId};
use serde::{Deserialize, Serialize};

use crate::Selector;

/// The selector's safe-state rules; documented defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectorSafety {
    /// Wall clock: hold the reference when the newest EE state is older
    /// than this, s. Default 0.05.
    pub ee_timeout: f64,
    /// Wall clock: report the planner silent after this long without a
    /// status, s. Default 1.0 (five MPC periods).
    pub planner_timeout: f64,
    /// Period of the health reports, s. Default 0.5.
    pub health_period: f64,
    /// Wall clock: after the sim resumes from a protective stop, go on
    /// holding this long, s: the sim blends its brake into the commands over
    /// its `resume_ramp`, and a reference that moved on meanwhile would leave
    /// the arm behind, to catch up at speed once the blend is over. Not a
    /// parameter of its own: the sim's `resume_ramp` (default 0.5).
    #[serde(skip)]
    pub resume_hold: f64,
}

impl Default for SelectorSafety {
    fn default() -> Self {
        SelectorSafety {
            ee_timeout: 0.05,
            planner_timeout: 1.0,
            health_period: HEALTH_PERIOD,
            resume_hold: 0.5,
        }
    }
}

impl SelectorSafety {
    pub fn validate(&self) -> Result<(), crate::SelectorError> {
        for (f, v) in [
            ("ee_timeout", self.ee_timeout),
            ("planner_timeout", self.planner_timeout),
            ("health_period", self.health_period),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::SelectorError::Safety { field: f, value: v });
            }
        }
        Ok(())
    }
}

/// Candidate horizons kept per id (lockstep), and ids kept.
const PER_ID: usize = 4;
const IDS_KEPT: usize = 64;

/// A lockstep window in progress.
struct Work {
    k: u64,
    ee: EeState,
    ticks: VecDeque<u64>,
    out: Vec<(Reference, LockState)>,
}

/// The selector peer machine.
pub struct SelectorMachine {
    core: Selector,
    sched: Schedule,
    mode: TimeMode,
    selector_hz: f64,
    safety: SelectorSafety,
    /// Planner outcomes by planner instant (µs): horizon id (0 = none) and
    /// goal id.
    runs: BTreeMap<u64, (u64, u64)>,
    /// Horizons received, by id (a few candidates each: a stranger's horizon
    /// with a real id must not replace the real one).
    horizons: HashMap<u64, Vec<Horizon>>,
    /// Newest planner instant whose outcome has been taken into account.
    consumed: Option<u64>,
    /// Start (µs) of the first window seen: planner outcomes published
    /// before we joined are not waited for.
    joined: Option<u64>,
    work: Option<Work>,
    /// Newest window done, and what it published (re-sent on repeats).
    done: Option<(u64, Vec<(Reference, LockState)>)>,
    latest_ee: Option<EeState>,
    /// Wall clock: when the newest EE state and planner status arrived.
    ee_at: f64,
    status_at: Option<f64>,
    /// Wall clock: t_{k,0} of the adopted horizon.
    adopted_t0: Option<f64>,
    active_goal: Option<ActiveGoal>,
    /// Wall clock: the sim reports a protective stop.
    arm_stopped: bool,
    /// Its reason, as the sim's health report gives it.
    sim_stop: String,
    /// Wall clock: when the sim last left a protective stop.
    arm_resumed_at: Option<f64>,
    health: HealthMonitor,
}

impl SelectorMachine {
    pub fn new(core: Selector, timing: &Timing, mode: TimeMode, safety: &SelectorSafety) -> Self {
        SelectorMachine {
            core,
            sched: Schedule::new(timing),
            mode,
            selector_hz: timing.selector_hz,
            safety: *safety,
            runs: BTreeMap::new(),
            horizons: HashMap::new(),
            consumed: None,
            joined: None,
            work: None,
            done: None,
            latest_ee: None,
            ee_at: 0.0,
            status_at: None,
            adopted_t0: None,
            active_goal: None,
            arm_stopped: false,
            sim_stop: String::new(),
            arm_resumed_at: None,
            health: HealthMonitor::new(PeerId::Selector, safety.health_period),
        }
    }

    /// ok, or holding the reference (stale EE state).
    pub fn state(&self) -> PeerState {
        self.health.state()
    }

    /// The selector core (for inspection).
    pub fn core(&self) -> &Selector {
        &self.core
    }

    fn lockstep(&self) -> bool {
        self.mode.lockstep()
    }

    fn adopt(&mut self, h: &Horizon, out: &mut Vec<Action>) {
        match self.core.set_horizon(h) {
            Ok(true) => self.adopted_t0 = h.t.first().copied(),
            Ok(false) => self.health.dropped(DropReason::OutOfOrder),
            Err(e) => {
                self.health.dropped(DropReason::Refused);
                out.push(Action::warn(format!(
                    "horizon {} refused by the selector: {e}",
                    h.id
                )));
            }
        }
    }

    fn on_horizon(&mut self, now: f64, h: Horizon, out: &mut Vec<Action>) {
        if self.lockstep() {
            let c = self.horizons.entry(h.id).or_default();
            if c.contains(&h) {
                // A copy of one kept (the planner's re-send or the
                // transport's duplicate): nothing lost.
            } else if c.len() < PER_ID {
                c.push(h);
            } else {
                self.health.dropped(DropReason::Refused);
            }
            if self.horizons.len() > IDS_KEPT {
                if let Some(&oldest) = self.horizons.keys().min() {
                    self.horizons.remove(&oldest);
                }
            }
            self.advance(out);
            return;
        }
        // Wall clock: for the active goal, starting near now, newer in time.
        let t0 = h.t.first().copied().unwrap_or(f64::NAN);
        let goal_ok = self.active_goal.is_none_or(|g| g.goal_id == h.goal_id);
        if !(goal_ok && t0 > now - 2.0 && t0 < now + 1.0) {
            self.health.dropped(DropReason::Refused);
        } else if self.adopted_t0.is_some_and(|a| t0 <= a) {
            self.health.dropped(DropReason::OutOfOrder);
        } else {
            self.adopt(&h, out);
        }
    }

    fn on_status(&mut self, now: f64, st: PlannerStatus, out: &mut Vec<Action>) {
        if !self.lockstep() {
            self.status_at = Some(now);
            return;
        }
        // Runs come for the windows the selector is at (or the planner's
        // backlog, at most its latency ahead).
        let p = tick_at(st.t, self.sched.mpc_us).filter(|&p| {
            self.latest_ee
                .is_none_or(|e| p <= us(e.t) + self.sched.delay_us + 2 * self.sched.mpc_us)
        });
        let Some(p) = p else {
            self.health.dropped(DropReason::OutOfStep);
            return;
        };
        if self.consumed.is_some_and(|c| p <= c) {
            self.health.dropped(DropReason::OutOfOrder);
        } else {
            self.runs.insert(p, (st.horizon_id, st.goal_id));
            self.advance(out);
        }
    }

    fn on_ee(&mut self, now: f64, ee: EeState, out: &mut Vec<Action>) {
        if !self.lockstep() {
            match self.latest_ee {
                Some(old) if ee.t < old.t => self.health.dropped(DropReason::OutOfOrder),
                _ if ee.t > now + 1.0 => self.health.dropped(DropReason::OutOfStep),
                _ => {
                    self.latest_ee = Some(ee);
                    self.ee_at = now;
                }
            }
            return;
        }
        let k = self.sched.step_of(ee.t);
        let on_grid = self.sched.step_at(ee.t).is_some();
        // The next window, a repeat of the last, or the window waited on.
        let expected = match (&self.work, &self.done) {
            (Some(w), _) => k == w.k,
            (None, Some((d, _))) => k == *d || k == self.sched.next_ee_state_after(*d),
            (None, None) => true,
        };
        if !on_grid || !expected {
            let why = if self.done.as_ref().is_some_and(|(d, _)| k < *d) {
                DropReason::OutOfOrder
            } else {
                DropReason::OutOfStep
            };
            self.health.dropped(why);
            return;
        }
        self.latest_ee = Some(ee);
        self.joined.get_or_insert(self.sched.window_start(k));
        if let Some((d, published)) = &self.done {
            if k <= *d {
                if k == *d {
                    // The chain is repeating this step: answer again.
                    for (r, l) in published {
                        out.push(Action::Publish(Msg::Lock(*l)));
                        out.push(Action::Publish(Msg::Reference(*r)));
                    }
                }
                return;
            }
        }
        if self.work.is_some() {
            return; // still waiting on a planner outcome for an earlier window
        }
        let mut ticks = VecDeque::new();
        self.sched.each_selector_tick(k, |s| ticks.push_back(s));
        self.work = Some(Work {
            k,
            ee,
            ticks,
            out: Vec::new(),
        });
        self.advance(out);
    }

    /// Runs the ticks of the current window, each once the planner outcomes
    /// it must see are here.
    fn advance(&mut self, out: &mut Vec<Action>) {
        let Some(mut w) = self.work.take() else {
            return;
        };
        while let Some(&s) = w.ticks.front() {
            if let Some(p) = self.sched.planner_needed_by(s) {
                let fresh = self.consumed.is_none_or(|c| p > c);
                if fresh && p >= self.joined.unwrap_or(0) {
                    let ready = match self.runs.get(&p) {
                        None => false,
                        Some(&(h, g)) => h == 0 || self.candidate(h, g).is_some(),
                    };
                    if !ready {
                        self.work = Some(w);
                        return;
                    }
                }
                if fresh {
                    // Adopt, in order, the horizons of every run up to p.
                    while let Some((&t, _)) = self.runs.range(..=p).next() {
                        if let Some((h, g)) = self.runs.remove(&t) {
                            if let Some(i) = self.candidate(h, g) {
                                if let Some(mut c) = self.horizons.remove(&h) {
                                    let hz = c.swap_remove(i);
                                    self.adopt(&hz, out);
                                }
                            }
                        }
                    }
                    self.consumed = Some(p);
                }
            }
            w.ticks.pop_front();
            let ee = w.ee;
            w.out.push(self.tick(secs(s), &ee, out));
        }
        self.done = Some((w.k, w.out));
    }

    /// Which of the horizons received with id `h` is the run's (its goal).
    fn candidate(&self, h: u64, goal: u64) -> Option<usize> {
        self.horizons
            .get(&h)?
            .iter()
            .position(|c| c.goal_id == goal)
    }

    fn tick(&mut self, t: f64, ee: &EeState, out: &mut Vec<Action>) -> (Reference, LockState) {
        self.tick_with(t, ee, false, out)
    }

    fn tick_with(
        &mut self,
        t: f64,
        ee: &EeState,
        hold: bool,
        out: &mut Vec<Action>,
    ) -> (Reference, LockState) {
        let r = if hold {
            self.core.hold(t, ee)
        } else {
            self.core.step(t, ee)
        };
        let l = self.core.lock_state();
        out.push(Action::Publish(Msg::Lock(l)));
        out.push(Action::Publish(Msg::Reference(r)));
        (r, l)
    }
}

impl SelectorMachine {
    fn on_tick(&mut self, now: f64, out: &mut Vec<Action>) {
        let t_report = self.latest_ee.map_or(0.0, |e| e.t);
        if self.lockstep() {
            self.health.publish_if_due(now, t_report, out);
            return;
        }
        let Some(ee) = self.latest_ee else {
            self.health.publish_if_due(now, now, out);
            return;
        };
        let stale = now - self.ee_at > self.safety.ee_timeout;
        let resuming = !self.arm_stopped
            && self
                .arm_resumed_at
                .is_some_and(|at| now - at < self.safety.resume_hold);
        let arm_held = self.arm_stopped || resuming;
        if arm_held {
            let (hold, sim_stop) = (self.safety.resume_hold, &self.sim_stop);
            self.health.enter(
                PeerState::Holding,
                FaultKind::ArmStopped,
                now,
                || {
                    format!(
                        "the sim is stopped ({sim_stop}): holding the reference until {hold} s after it resumes"
                    )
                },
                out,
            );
        } else if stale {
            let timeout = self.safety.ee_timeout;
            self.health.enter(
                PeerState::Holding,
                FaultKind::EeStale,
                now,
                || {
                    format!(
                        "no EE state for {} ms: holding the reference",
                        timeout * 1e3
                    )
                },
                out,
            );
        } else if self
            .status_at
            .is_some_and(|at| now - at > self.safety.planner_timeout)
        {
            let timeout = self.safety.planner_timeout;
            self.health.ok(now, out);
            self.health.note(
                FaultKind::PlannerSilent,
                now,
                || format!("no planner status for {timeout} s: following the last horizon"),
                out,
            );
        } else {
            self.health.ok(now, out);
        }
        self.tick_with(now, &ee, stale || arm_held, out);
        self.health.publish_if_due(now, now, out);
    }
}

impl Machine for SelectorMachine {
    fn manifest(&self) -> Manifest {
        Manifest {
            peer: PeerId::Selector,
            subscribes: &[
                Topic::Horizon,
                Topic::PlannerStatus,
                Topic::EeState,
                Topic::GoalActive,
                Topic::Health,
            ],
            publishes: &[Topic::Reference, Topic::Lock, Topic::Health],
            serves: &[Service::NewestLock, Service::ActiveGoal],
            asks: &[Service::NewestHorizon],
            tick_period: Some(if self.lockstep() {
                self.safety.health_period
            } else {
                1.0 / self.selector_hz
            }),
        }
    }

    fn drop_when_congested(&self) -> bool {
        !self.lockstep()
    }

    fn handle(&mut self, now: f64, event: Event, out: &mut Vec<Action>) {
        match event {
            Event::Start => out.push(Action::Ask(Service::NewestHorizon)),
            Event::Answer(Reply::Horizon(h)) => {
                out.push(Action::info(format!(
                    "picked up horizon {} from the planner",
                    h.id
                )));
                self.adopt(&h, out);
            }
            Event::Answer(_) | Event::Polled(_) => {}
            Event::Message(Msg::Horizon(h)) => self.on_horizon(now, h, out),
            Event::Message(Msg::PlannerStatus(st)) => self.on_status(now, st, out),
            Event::Message(Msg::EeState(ee)) => self.on_ee(now, ee, out),
            Event::Message(Msg::Health(h)) if h.peer == PeerId::Sim.name() && !self.lockstep() => {
                let stopped = h.state == PeerState::Stopped;
                if self.arm_stopped && !stopped {
                    self.arm_resumed_at = Some(now);
                }
                self.arm_stopped = stopped;
                if let (true, Some(f)) = (stopped, &h.last_fault) {
                    self.sim_stop.clone_from(&f.detail);
                }
            }
            Event::Message(Msg::GoalActive(g)) => {
                if self.active_goal.is_some_and(|a| g.goal_id < a.goal_id) {
                    self.health.dropped(DropReason::OutOfOrder);
                } else {
                    self.active_goal = Some(g);
                }
            }
            Event::Message(_) => {}
            Event::Query { id, query } => {
                let reply = match query {
                    Query::NewestLock => Some(Reply::Lock(self.core.lock_state())),
                    Query::ActiveGoal => self.active_goal.map(Reply::ActiveGoal),
                    _ => None,
                };
                out.push(Action::Reply { to: id, reply });
            }
            Event::Tick => self.on_tick(now, out),
            Event::Malformed(_) => self.health.dropped(DropReason::Malformed),
        }
    }
}

#[cfg(test)]
mod tests;
