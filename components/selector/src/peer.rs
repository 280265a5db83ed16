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

use std::collections::{BTreeMap, HashMap, VecDeque};

use dtp_interfaces::schedule::{secs, us};
use dtp_interfaces::{
    Action, ActiveGoal, EeState, Event, Horizon, LockState, Machine, Msg, PlannerStatus, Query,
    Reference, Reply, Schedule, Service, TimeMode, Timing, Topic,
};

use crate::Selector;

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
    /// Planner outcomes by planner instant (µs): horizon id (0 = none).
    runs: BTreeMap<u64, u64>,
    horizons: HashMap<u64, Horizon>,
    /// Newest planner instant whose outcome has been taken into account.
    consumed: Option<u64>,
    /// Start (µs) of the first window seen: planner outcomes published
    /// before we joined are not waited for.
    joined: Option<u64>,
    work: Option<Work>,
    /// Newest window done, and what it published (re-sent on repeats).
    done: Option<(u64, Vec<(Reference, LockState)>)>,
    latest_ee: Option<EeState>,
    active_goal: Option<ActiveGoal>,
}

impl SelectorMachine {
    pub fn new(core: Selector, timing: &Timing, mode: TimeMode) -> Self {
        SelectorMachine {
            core,
            sched: Schedule::new(timing),
            mode,
            selector_hz: timing.selector_hz,
            runs: BTreeMap::new(),
            horizons: HashMap::new(),
            consumed: None,
            joined: None,
            work: None,
            done: None,
            latest_ee: None,
            active_goal: None,
        }
    }

    /// The selector core (for inspection).
    pub fn core(&self) -> &Selector {
        &self.core
    }

    fn lockstep(&self) -> bool {
        self.mode.lockstep()
    }

    fn adopt(&mut self, h: &Horizon, out: &mut Vec<Action>) {
        if let Err(e) = self.core.set_horizon(h) {
            out.push(Action::warn(format!(
                "horizon {} refused by the selector: {e}",
                h.id
            )));
        }
    }

    fn on_horizon(&mut self, h: Horizon, out: &mut Vec<Action>) {
        if self.lockstep() {
            self.horizons.insert(h.id, h);
            self.advance(out);
        } else {
            self.adopt(&h, out);
        }
    }

    fn on_status(&mut self, st: PlannerStatus, out: &mut Vec<Action>) {
        if self.lockstep() {
            self.runs.insert(us(st.t), st.horizon_id);
            self.advance(out);
        }
    }

    fn on_ee(&mut self, ee: EeState, out: &mut Vec<Action>) {
        self.latest_ee = Some(ee);
        if !self.lockstep() {
            return;
        }
        let k = self.sched.step_of(ee.t);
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
                        Some(&h) => h == 0 || self.horizons.contains_key(&h),
                    };
                    if !ready {
                        self.work = Some(w);
                        return;
                    }
                }
                if fresh {
                    // Adopt, in order, the horizons of every run up to p.
                    while let Some((&t, _)) = self.runs.range(..=p).next() {
                        if let Some(h) = self.runs.remove(&t) {
                            if let Some(hz) = self.horizons.remove(&h) {
                                self.adopt(&hz, out);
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

    fn tick(&mut self, t: f64, ee: &EeState, out: &mut Vec<Action>) -> (Reference, LockState) {
        let r = self.core.step(t, ee);
        let l = self.core.lock_state();
        out.push(Action::Publish(Msg::Lock(l)));
        out.push(Action::Publish(Msg::Reference(r)));
        (r, l)
    }
}

impl Machine for SelectorMachine {
    fn name(&self) -> &'static str {
        "selector"
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[
            Topic::Horizon,
            Topic::PlannerStatus,
            Topic::EeState,
            Topic::GoalActive,
        ]
    }

    fn publications(&self) -> &'static [Topic] {
        &[Topic::Reference, Topic::Lock]
    }

    fn services(&self) -> &'static [Service] {
        &[Service::NewestLock, Service::ActiveGoal]
    }

    fn tick_period(&self) -> Option<f64> {
        (!self.lockstep()).then(|| 1.0 / self.selector_hz)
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
            Event::Answer(_) => {}
            Event::Message(Msg::Horizon(h)) => self.on_horizon(h, out),
            Event::Message(Msg::PlannerStatus(st)) => self.on_status(st, out),
            Event::Message(Msg::EeState(ee)) => self.on_ee(ee, out),
            Event::Message(Msg::GoalActive(g)) => self.active_goal = Some(g),
            Event::Message(_) => {}
            Event::Query { id, query } => {
                let reply = match query {
                    Query::NewestLock => Some(Reply::Lock(self.core.lock_state())),
                    Query::ActiveGoal => self.active_goal.map(Reply::ActiveGoal),
                    _ => None,
                };
                out.push(Action::Reply { to: id, reply });
            }
            Event::Tick => {
                if !self.lockstep() {
                    if let Some(ee) = self.latest_ee {
                        self.tick(now, &ee, out);
                    }
                }
            }
            Event::Malformed(_) => {}
        }
    }
}

#[cfg(test)]
mod tests;
