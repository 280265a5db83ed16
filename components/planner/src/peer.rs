//! The planner's peer machine: everything the planner peer decides, with no
//! transport and no clock (see `dtp_interfaces::machine`).
//!
//! - **Goals**: scripted goals ([`ScheduledGoal`]) are adopted at their time;
//!   goal queries are answered accepted (with the id) or rejected with the
//!   reason; a goal query that arrives before the first EE state waits for it.
//!   Every accepted goal is published on `goal/active`.
//! - **Lockstep** (`TimeMode::Sim`): on EE state `k` the machine runs, in
//!   order, the scripted goals and the MPC instants of window `k`
//!   ([`Schedule`]); each run waits for the lock state of the last selector
//!   tick at or before it. EE states of later windows that arrive meanwhile
//!   are kept and processed in order. A repeated EE state `k` (the chain is
//!   repeating a step) gets the window's outcomes again. Every MPC instant
//!   gets one `planner_status`: `no_goal` before the first goal, and, when
//!   the machine joins late, `missed` for every instant before it, so the
//!   selector never waits for an outcome that will not come. The
//!   computation time of a run is the schedule's by definition
//!   ([`Schedule::run_latency`]: `timing.planner_latency`, or the seeded
//!   sequence of `timing.computation_time = random`), and the selector
//!   adopts its horizon from then on.
//! - **Wall clock**: the machine subscribes to nothing. At each tick
//!   (`planner_hz`) it polls the controller for its newest EE state and the
//!   selector for its newest lock state (`Action::Poll`: 4 messages a run
//!   instead of ~1300 a second it would otherwise be woken by, for 5 runs),
//!   and runs once both polls are over, with the tick's time; its
//!   computation time is measured from the tick to the moment its horizon
//!   is out ([`Machine::after_tick`]), so it includes the polls' round trip.
//!   A tick that comes while the last tick's polls are still out is
//!   skipped. Scripted goals are adopted at the first polled EE state at or
//!   after their time, and a goal query is answered from an EE state polled
//!   for it (the newest one known if the controller does not answer).
//! - **Safety** (wall clock): the planner never plans from a stale EE state
//!   or lock state: the run is reported `skipped` and the last horizon stays
//!   in force when the controller did not answer the EE poll within
//!   `ee_timeout` (it answers only while its own joint states are fresh:
//!   `safety.controller.joint_state_timeout`), or the selector the lock
//!   poll within `lock_timeout`. Freshness is judged by arrival, as it was
//!   before the polls, not by the stamps: the sim's time is its step count,
//!   which falls behind the wall clock on a loaded host.
//! - **Lost EE states** (lockstep): the chain only ever resends its newest
//!   EE state, so a state lost on a link would stall the run behind it.
//!   States more than one window ahead of the newest are kept (in order, up
//!   to 1 s ahead), not used; when the chain stalls on a run of ours and
//!   repeats its step, the lost windows are bridged (logged, each MPC
//!   instant in them reported `missed`) and the kept states processed: the
//!   very same run when the lost windows hold no instant. Not over a
//!   scripted goal due in them.
//! - **Lockstep hygiene**: an EE state off the step grid or further ahead
//!   than that, a lock state off the selector's grid or far ahead: dropped
//!   and counted, never waited for.
//! - **Restart**: at start the machine asks the selector for its newest
//!   lock state and the active goal. Horizon ids then continue after the
//!   selector's newest one, and the active goal is resumed with its final
//!   time (same id), so a restarted planner carries on the motion.

use std::collections::{BTreeMap, VecDeque};

use dtp_interfaces::health::{DropReason, HealthMonitor, HEALTH_PERIOD};
use dtp_interfaces::schedule::{secs, tick_at, us};
use dtp_interfaces::{
    Action, ActiveGoal, EeState, Event, FaultKind, Goal, GoalReply, Horizon, LockState, Machine,
    Msg, PeerState, PlannerStatus, Query, QueryId, Reply, RunStatus, Schedule, Service, TimeMode,
    Timing, Topic,
};
use dtp_interfaces::{Manifest, PeerId};
use serde::{Deserialize, Serialize};

/// The planner's safe-state rules; documented defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerSafety {
    /// Wall clock: skip a run when the newest EE state is older than this,
    /// s. Default 0.05.
    pub ee_timeout: f64,
    /// Wall clock: skip a run when the newest lock state is older than this,
    /// s. Default 0.05.
    pub lock_timeout: f64,
    /// Period of the health reports, s. Default 0.5.
    pub health_period: f64,
}

impl Default for PlannerSafety {
    fn default() -> Self {
        PlannerSafety {
            ee_timeout: 0.05,
            lock_timeout: 0.05,
            health_period: HEALTH_PERIOD,
        }
    }
}

impl PlannerSafety {
    pub fn validate(&self) -> Result<(), crate::PlannerError> {
        for (field, value) in [
            ("safety.planner.ee_timeout", self.ee_timeout),
            ("safety.planner.lock_timeout", self.lock_timeout),
            ("safety.planner.health_period", self.health_period),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(crate::PlannerError::NotPositive { field, value });
            }
        }
        Ok(())
    }
}

use crate::strategy::{GoalRejection, Planner};

/// A goal the planner adopts at the first step at or after `t` (scripted
/// runs; people send goals with `dtp goal`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledGoal {
    pub t: f64,
    pub target: [f64; 3],
    /// Seconds; null or absent: as soon as the limits allow.
    #[serde(default)]
    pub duration: Option<f64>,
    /// Orientation to reach, xyzw, base frame (absolute, also with
    /// `relative`); null or absent: keep the orientation.
    #[serde(default)]
    pub orientation: Option<[f64; 4]>,
    /// `target` is an offset from the first measured EE position (as a
    /// scenario's `target_offset`). Default false.
    #[serde(default)]
    pub relative: bool,
}

impl ScheduledGoal {
    /// The goal, with a relative target resolved against `start`.
    pub fn goal(&self, start: [f64; 3]) -> Goal {
        let mut target = self.target;
        if self.relative {
            for (t, s) in target.iter_mut().zip(start) {
                *t += s;
            }
        }
        Goal {
            target,
            duration: self.duration,
            orientation: self.orientation,
        }
    }
}

/// What a run published: its horizon, if any, and its status.
type Outcome = (Option<Horizon>, PlannerStatus);

/// One thing to do at an instant of a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Job {
    /// Adopt scripted goal `i` (before a run at the same instant).
    Goal(usize),
    Plan,
}

/// A lockstep window in progress.
struct Work {
    k: u64,
    ee: EeState,
    jobs: VecDeque<(u64, Job)>,
    out: Vec<Outcome>,
}

/// A wall-clock run whose status waits for its computation time.
struct Pending {
    t: f64,
    status: PlannerStatus,
    solved: bool,
}

/// The planner peer machine.
pub struct PlannerMachine {
    core: Planner,
    sched: Schedule,
    mode: TimeMode,
    planner_hz: f64,
    goals: Vec<ScheduledGoal>,
    goal_done: Vec<bool>,
    /// A goal has been adopted at least once (runs happen from then on).
    goal_sent: bool,
    active: Option<(u64, Goal)>,
    /// First measured EE position (relative goals are offsets from it).
    start: Option<[f64; 3]>,
    /// Goal queries waiting for a first EE state.
    waiting: Vec<(Goal, QueryId)>,
    latest_ee: Option<EeState>,
    latest_lock: LockState,
    /// Lockstep: lock states by selector tick (µs).
    locks: BTreeMap<u64, LockState>,
    joined: Option<u64>,
    work: Option<Work>,
    /// EE states of later windows that arrived while a run waited for its
    /// lock state (the chain does not wait for the planner when the
    /// planner latency spans several steps).
    backlog: VecDeque<EeState>,
    done: Option<(u64, Vec<Outcome>)>,
    newest: Option<Horizon>,
    /// After a restart: published ids continue after the selector's newest
    /// horizon, and the resumed goal keeps its id (the core counts from 1).
    id_offset: u64,
    goal_offset: u64,
    /// After a restart: the goal to resume at the first EE state.
    resume: Option<ActiveGoal>,
    pending: Option<Pending>,
    /// Wall clock: when the last tick came.
    last_tick: Option<f64>,
    safety: PlannerSafety,
    /// Wall clock: the polls out (a tick's, or a goal query's).
    poll: Option<WallPoll>,
    /// Lockstep: the newest window seen.
    max_k: Option<u64>,
    /// Lockstep: EE states that arrived ahead of the next window, in order
    /// ([`Self::on_ee_ahead`]; room for [`MAX_GAP_S`] of them, allocated up
    /// front).
    ahead: VecDeque<EeState>,
    health: HealthMonitor,
}

/// Wall clock: the polls of one tick, or of a goal query, and what they
/// brought back so far.
#[derive(Debug, Clone, Copy)]
struct WallPoll {
    /// The tick whose run waits for them; `None`: a goal query's poll of
    /// the EE state alone.
    tick: Option<f64>,
    /// Polls not over yet.
    open: u8,
    ee: Option<EeState>,
    lock: Option<LockState>,
}

/// Lock states kept for the runs to come (only recent ticks are needed).
const LOCKS_KEPT: usize = 256;
/// Lockstep: how far ahead of the next window an EE state is kept (for a
/// run of states lost on the way: `PlannerMachine::on_ee_ahead`), s; a state
/// further ahead is refused as out of step.
const MAX_GAP_S: f64 = 1.0;

/// EE states in [`MAX_GAP_S`] at the plant's rate, at most 2048 (400 kB;
/// a faster plant keeps less than a second).
fn ahead_room(timing: &Timing) -> usize {
    let n = (MAX_GAP_S / timing.dt).ceil();
    if n.is_finite() && n >= 0.0 {
        (n as usize + 2).min(2048)
    } else {
        2048
    }
}

impl PlannerMachine {
    /// A machine around `core`; scripted goals are sorted by time.
    pub fn new(
        core: Planner,
        timing: &Timing,
        mode: TimeMode,
        goals: &[ScheduledGoal],
        safety: &PlannerSafety,
    ) -> Self {
        let mut goals = goals.to_vec();
        goals.sort_by(|x, y| x.t.total_cmp(&y.t));
        PlannerMachine {
            core,
            sched: Schedule::new(timing),
            mode,
            planner_hz: timing.planner_hz,
            goal_done: vec![false; goals.len()],
            goals,
            goal_sent: false,
            active: None,
            start: None,
            waiting: Vec::new(),
            latest_ee: None,
            latest_lock: LockState::default(),
            locks: BTreeMap::new(),
            joined: None,
            work: None,
            backlog: VecDeque::new(),
            done: None,
            newest: None,
            id_offset: 0,
            goal_offset: 0,
            resume: None,
            pending: None,
            last_tick: None,
            safety: *safety,
            poll: None,
            max_k: None,
            ahead: VecDeque::with_capacity(ahead_room(timing)),
            health: HealthMonitor::new(PeerId::Planner, safety.health_period),
        }
    }

    /// ok, or holding (skipping runs on stale inputs).
    pub fn state(&self) -> PeerState {
        self.health.state()
    }

    fn lockstep(&self) -> bool {
        self.mode.lockstep()
    }

    fn publish(out: &mut Vec<Action>, m: Msg) {
        out.push(Action::Publish(m));
    }

    /// When the first MPC run after a goal accepted at `t` is expected
    /// (a time-optimal goal's final time counts from it): lockstep, the
    /// first instant at or after a scripted goal's (`at_instant`), or after
    /// the window of the newest EE state for a query; wall clock, one tick
    /// after the last.
    fn first_run(&self, t: f64, at_instant: bool) -> f64 {
        let period = self.sched.mpc_us;
        if self.lockstep() {
            let from = if at_instant {
                us(t)
            } else {
                self.sched.window_start(self.sched.step_of(t)) + self.sched.sim_us + 1
            };
            secs(from.div_ceil(period) * period)
        } else if let Some(tick) = self.poll.and_then(|p| p.tick) {
            tick.max(t) // this tick's run, once its polls are over
        } else {
            self.last_tick.map_or(t, |lt| lt.max(t - secs(period))) + secs(period)
        }
    }

    fn set_goal(&mut self, t: f64, g: &Goal, ee: &EeState, out: &mut Vec<Action>) -> GoalReply {
        self.set_goal_at(t, g, ee, false, out)
    }

    fn set_goal_at(
        &mut self,
        t: f64,
        g: &Goal,
        ee: &EeState,
        at_instant: bool,
        out: &mut Vec<Action>,
    ) -> GoalReply {
        let first_run = self.first_run(t, at_instant);
        match self.core.set_goal_before(t, g, ee, first_run) {
            Ok(accepted) => {
                let id = accepted.id + self.goal_offset;
                let g = accepted.goal;
                out.push(Action::info(format!(
                    "goal {id} accepted at t = {t}: {g:?}"
                )));
                self.active = Some((id, g));
                self.goal_sent = true;
                Self::publish(
                    out,
                    Msg::GoalActive(ActiveGoal {
                        goal_id: id,
                        goal: g,
                        t_accepted: t,
                    }),
                );
                GoalReply {
                    accepted: true,
                    goal_id: id,
                    reason: String::new(),
                    goal: Some(g),
                }
            }
            Err(e) => {
                out.push(Action::warn(format!("goal rejected at t = {t}: {e}")));
                rejected(&e, Some(*g))
            }
        }
    }

    /// Goal queries that waited for a first EE state.
    fn answer_waiting(&mut self, t: f64, ee: &EeState, out: &mut Vec<Action>) {
        for (g, id) in std::mem::take(&mut self.waiting) {
            let r = self.set_goal(t, &g, ee, out);
            out.push(Action::Reply {
                to: id,
                reply: Some(Reply::Goal(r)),
            });
        }
    }

    fn on_query(&mut self, id: QueryId, q: Query, out: &mut Vec<Action>) {
        let reply = match q {
            Query::SubmitGoal(Err(e)) => Some(Reply::Goal(GoalReply {
                accepted: false,
                goal_id: 0,
                reason: format!("malformed: {e}"),
                goal: None,
            })),
            Query::SubmitGoal(Ok(g)) if !self.lockstep() => {
                // Answered from an EE state polled for it (`on_polled`).
                self.waiting.push((g, id));
                if self.poll.is_none() {
                    self.poll = Some(WallPoll {
                        tick: None,
                        open: 1,
                        ee: None,
                        lock: None,
                    });
                    out.push(self.poll_of(Service::NewestEe));
                }
                return;
            }
            Query::SubmitGoal(Ok(g)) => match self.latest_ee {
                Some(ee) => Some(Reply::Goal(self.set_goal(ee.t, &g, &ee, out))),
                None => {
                    self.waiting.push((g, id));
                    return;
                }
            },
            Query::ShowGoal => {
                let current = self.core.goal_id().map(|c| c + self.goal_offset);
                let r = match (self.active, current) {
                    (Some((gid, g)), Some(cur)) if gid == cur => GoalReply {
                        accepted: true,
                        goal_id: gid,
                        reason: String::new(),
                        goal: Some(g),
                    },
                    _ => GoalReply {
                        accepted: false,
                        goal_id: 0,
                        reason: "no active goal".into(),
                        goal: None,
                    },
                };
                Some(Reply::Goal(r))
            }
            Query::NewestHorizon => self.newest.clone().map(Reply::Horizon),
            Query::NewestLock | Query::ActiveGoal | Query::NewestEe => None,
        };
        out.push(Action::Reply { to: id, reply });
    }

    fn on_answer(&mut self, now: f64, r: Reply, out: &mut Vec<Action>) {
        match r {
            Reply::Ee(ee) => self.on_polled_ee(now, ee, out),
            Reply::Lock(l) if self.poll.is_some() => self.on_polled_lock(now, l),
            // At start (no poll is out yet): continue the horizon ids.
            Reply::Lock(l) => self.id_offset = self.id_offset.max(l.horizon_id),
            Reply::ActiveGoal(a) => {
                if self.resume.is_none_or(|r| a.goal_id > r.goal_id) {
                    out.push(Action::info(format!(
                        "restart: resuming goal {} (horizon ids after {})",
                        a.goal_id, self.id_offset
                    )));
                    self.goal_offset = a.goal_id.saturating_sub(1);
                    self.resume = Some(a);
                }
            }
            Reply::Goal(_) | Reply::Horizon(_) => {}
        }
    }

    /// After a restart: resume the goal the selector kept, with its final
    /// time, and skip the scripted goals already behind us.
    fn resume_goal(&mut self, t: f64, t_us_end: u64, ee: &EeState, out: &mut Vec<Action>) {
        let Some(a) = self.resume.take() else {
            return;
        };
        for (i, g) in self.goals.iter().enumerate() {
            if us(g.t) <= t_us_end || g.t <= t {
                self.goal_done[i] = true;
            }
        }
        let remaining = a.t_accepted + a.goal.duration.unwrap_or(0.0) - t;
        let g = Goal {
            duration: Some(remaining),
            ..a.goal
        };
        match self.core.set_goal(t, &g, ee) {
            Ok(_) => {
                out.push(Action::info(format!(
                    "resumed goal {} at t = {t}, {remaining} s left",
                    a.goal_id
                )));
                self.active = Some((a.goal_id, a.goal));
                self.goal_sent = true;
                Self::publish(out, Msg::GoalActive(a));
            }
            Err(e) => out.push(Action::warn(format!(
                "cannot resume goal {}: {e}",
                a.goal_id
            ))),
        }
    }

    /// Real time: scripted goals whose time has come.
    fn wall_goals(&mut self, t: f64, ee: &EeState, out: &mut Vec<Action>) {
        let start = *self.start.get_or_insert(ee.position);
        for i in 0..self.goals.len() {
            if !self.goal_done[i] && self.goals[i].t <= t {
                self.goal_done[i] = true;
                let g = self.goals[i].goal(start);
                self.set_goal(t, &g, ee, out);
            }
        }
    }

    fn status(&self, t: f64, status: RunStatus) -> PlannerStatus {
        PlannerStatus {
            t,
            goal_id: 0,
            horizon_id: 0,
            status,
            locked: false,
            estimated_ct: self.core.estimated_computation_time(),
            computation_time: 0.0,
            t_cum_used: 0.0,
        }
    }

    /// Lockstep: EE state `k` releases window `k`.
    fn on_ee(&mut self, now: f64, ee: EeState, out: &mut Vec<Action>) {
        let Some(k) = self.sched.step_at(ee.t) else {
            self.health.dropped(DropReason::OutOfStep);
            return;
        };
        let gap = self
            .max_k
            .map(|m| self.sched.next_ee_state_after(m))
            .filter(|next| k > *next);
        if let Some(next) = gap {
            self.on_ee_ahead(now, next, ee, k, out);
            return;
        }
        // States kept from ahead of a gap that has filled since: the ones
        // that arrived in order win.
        while self
            .ahead
            .front()
            .is_some_and(|e| self.sched.step_of(e.t) <= k)
        {
            self.ahead.pop_front();
            self.health.dropped(DropReason::OutOfStep);
        }
        self.max_k = Some(self.max_k.map_or(k, |m| m.max(k)));
        self.latest_ee = Some(ee);
        self.start.get_or_insert(ee.position);
        let lo = self.sched.window_start(k);
        let hi = lo + self.sched.sim_us;
        if self.joined.is_none() && k > 0 {
            // We missed the first windows (started late, restarted, or lost
            // EE state 0).
            self.report_missed(0, k, out);
        }
        self.joined.get_or_insert(lo);
        if let Some((d, outcomes)) = &self.done {
            if k <= *d {
                if k == *d {
                    // The chain repeats this step: resend the outcomes.
                    for (h, st) in outcomes {
                        if let Some(h) = h {
                            out.push(Action::Publish(Msg::Horizon(h.clone())));
                        }
                        out.push(Action::Publish(Msg::PlannerStatus(st.clone())));
                    }
                }
                return;
            }
        }
        if let Some(w) = &self.work {
            if k > w.k {
                self.backlog.push_back(ee);
            }
            return;
        }
        self.resume_goal(ee.t, hi, &ee, out);
        self.answer_waiting(ee.t, &ee, out);
        let mut jobs: Vec<(u64, Job)> = Vec::new();
        // A goal from before we joined, at once (the first instant after
        // the window we joined in starts).
        let floor = match self.joined {
            Some(j) if j > 0 => j + 1,
            _ => 0,
        };
        for (i, g) in self.goals.iter().enumerate() {
            let g_us = us(g.t);
            if !self.goal_done[i] && g_us <= hi {
                // At its instant, also when it fell in a window whose EE
                // state was not published (`timing.ee_state = when_used`).
                jobs.push((g_us.max(floor), Job::Goal(i)));
            }
        }
        self.sched
            .each_planner_instant(k, |p| jobs.push((p, Job::Plan)));
        jobs.sort();
        self.work = Some(Work {
            k,
            ee,
            jobs: jobs.into(),
            out: Vec::new(),
        });
        self.advance(now, out);
    }

    /// Lockstep: EE state `k` is ahead of the next window `next` — a
    /// stranger's message, or the chain's newest state after some were lost
    /// on the way here (the chain only ever resends its newest state, so
    /// waiting for them would stall the run). It is kept, in order, up to
    /// [`MAX_GAP_S`] ahead. Seen again, it is the stalled chain repeating
    /// its step: the windows before the first kept state are bridged and the
    /// kept states processed in order.
    fn on_ee_ahead(&mut self, now: f64, next: u64, ee: EeState, k: u64, out: &mut Vec<Action>) {
        if secs(self.sched.window_start(k) - self.sched.window_start(next)) > MAX_GAP_S {
            self.health.dropped(DropReason::OutOfStep);
            return;
        }
        // Kept states newer than this one were not the chain's (it sends in
        // order): dropped.
        while self
            .ahead
            .back()
            .is_some_and(|e| self.sched.step_of(e.t) > k)
        {
            self.ahead.pop_back();
            self.health.dropped(DropReason::OutOfStep);
        }
        let newest = self.ahead.back().map(|e| self.sched.step_of(e.t));
        if newest != Some(k) {
            if self.ahead.len() < self.ahead.capacity() {
                self.ahead.push_back(ee);
            } else {
                self.health.dropped(DropReason::OutOfStep);
            }
            return;
        }
        // The chain repeats its step: bridge every hole, oldest first.
        while let Some(e) = self.ahead.pop_front() {
            let j = self.sched.step_of(e.t);
            let next = self.max_k.map_or(j, |m| self.sched.next_ee_state_after(m));
            if j > next && !self.bridge_gap(next, j, out) {
                self.health.dropped(DropReason::OutOfStep);
                continue;
            }
            self.on_ee(now, e, out);
        }
    }

    /// Lockstep: the EE states of windows `from..k` never arrived and state
    /// `k` is here (from [`Self::on_ee_ahead`]). Their MPC instants are
    /// reported missed, as on a late join, and `k` becomes the next window.
    /// Refused (`false`) over a scripted goal due in them.
    fn bridge_gap(&mut self, from: u64, k: u64, out: &mut Vec<Action>) -> bool {
        let lo = self.sched.window_start(k);
        let goal_skipped = self
            .goals
            .iter()
            .zip(&self.goal_done)
            .any(|(g, done)| !done && us(g.t) <= lo);
        if goal_skipped {
            return false;
        }
        let missed = self.report_missed(from, k, out);
        out.push(Action::warn(format!(
            "the EE states of t = {} to {} s never arrived: continuing with t = {} s \
             ({missed} MPC instants reported missed)",
            secs(self.sched.window_start(from)),
            secs(self.sched.window_start(k - 1)),
            secs(lo),
        )));
        self.max_k = Some(k - 1);
        true
    }

    /// Lockstep: reports every MPC instant of the windows `from..k` (whose
    /// EE states never reached us: a late join, or states lost on the way)
    /// missed, so the selector does not wait for their outcomes; returns how
    /// many.
    fn report_missed(&self, from: u64, k: u64, out: &mut Vec<Action>) -> usize {
        let mut n = 0;
        self.sched.each_planner_instant_in(from, k, |p| {
            Self::publish(
                out,
                Msg::PlannerStatus(self.status(secs(p), RunStatus::Missed)),
            );
            n += 1;
        });
        n
    }

    /// Lockstep: a selector tick's lock state.
    fn on_lock(&mut self, now: f64, l: LockState, out: &mut Vec<Action>) {
        let ahead = self.latest_ee.is_some_and(|e| l.t > e.t + 1.0);
        let Some(t_us) = tick_at(l.t, self.sched.sel_us).filter(|_| !ahead) else {
            self.health.dropped(DropReason::OutOfStep);
            return;
        };
        self.latest_lock = l;
        {
            self.locks.insert(t_us, l);
            while self.locks.len() > LOCKS_KEPT {
                self.locks.pop_first();
            }
            self.advance(now, out);
        }
    }

    /// Lockstep: runs the jobs of the current window; a run waits for the
    /// lock state of the last selector tick at or before it.
    fn advance(&mut self, now: f64, out: &mut Vec<Action>) {
        let Some(mut w) = self.work.take() else {
            return;
        };
        while let Some(&(t_us, job)) = w.jobs.front() {
            let ee = w.ee;
            match job {
                Job::Goal(i) => {
                    self.goal_done[i] = true;
                    let start = self.start.unwrap_or(ee.position);
                    let g = self.goals[i].goal(start);
                    self.set_goal_at(secs(t_us), &g, &ee, true, out);
                }
                Job::Plan => {
                    let tick = self.sched.last_selector_tick(t_us);
                    let lock = match self.locks.get(&tick) {
                        Some(l) => *l,
                        None if tick < self.joined.unwrap_or(0) => self.latest_lock,
                        None => {
                            self.work = Some(w);
                            return;
                        }
                    };
                    let (horizon, mut status, solved) = self.run(secs(t_us), &ee, &lock, out);
                    if solved {
                        let ct = self.sched.run_latency(t_us);
                        self.core.record_computation_time(ct);
                        status.computation_time = ct;
                    }
                    out.push(Action::Publish(Msg::PlannerStatus(status.clone())));
                    w.out.push((horizon, status));
                }
            }
            w.jobs.pop_front();
        }
        self.done = Some((w.k, w.out));
        while self.work.is_none() {
            let Some(ee) = self.backlog.pop_front() else {
                break;
            };
            self.on_ee(now, ee, out);
        }
    }

    /// One MPC run (or a `no_goal` status before the first goal): publishes
    /// the horizon, if any, and returns the status to publish once the
    /// computation time is known, and whether a QP was solved.
    fn run(
        &mut self,
        t: f64,
        ee: &EeState,
        lock: &LockState,
        out: &mut Vec<Action>,
    ) -> (Option<Horizon>, PlannerStatus, bool) {
        if !self.goal_sent {
            return (None, self.status(t, RunStatus::NoGoal), false);
        }
        // The core knows its own horizon ids only.
        let mut lock = *lock;
        lock.horizon_id = lock.horizon_id.saturating_sub(self.id_offset);
        let step = self.core.plan(t, ee, &lock);
        let horizon = step.horizon.map(|mut h| {
            h.id += self.id_offset;
            h.goal_id += self.goal_offset;
            h
        });
        if let Some(h) = &horizon {
            out.push(Action::Publish(Msg::Horizon(h.clone())));
            self.newest = Some(h.clone());
        }
        let status = PlannerStatus {
            t,
            goal_id: self.core.goal_id().map_or(0, |g| g + self.goal_offset),
            horizon_id: horizon.as_ref().map_or(0, |h| h.id),
            status: step.status,
            locked: step.locked,
            estimated_ct: step.estimated_ct,
            computation_time: 0.0,
            t_cum_used: step.t_cum_used,
        };
        (horizon, status, step.status.solved_a_qp())
    }
}

impl PlannerMachine {
    /// Wall clock: the polls of a run (the run comes once they are over:
    /// [`Self::on_polled`]); lockstep: health reports only.
    fn on_tick(&mut self, now: f64, out: &mut Vec<Action>) {
        if self.lockstep() {
            let t = self.latest_ee.map_or(0.0, |e| e.t);
            self.health.publish_if_due(now, t, out);
            return;
        }
        self.last_tick = Some(now);
        match &mut self.poll {
            // A goal query's EE poll is out: this tick's run takes it.
            Some(p) if p.tick.is_none() => {
                p.tick = Some(now);
                p.open += 1;
                out.push(self.poll_of(Service::NewestLock));
            }
            // The last tick's polls are not over: this tick is skipped.
            Some(_) => {}
            None => {
                self.poll = Some(WallPoll {
                    tick: Some(now),
                    open: 2,
                    ee: None,
                    lock: None,
                });
                out.push(self.poll_of(Service::NewestEe));
                out.push(self.poll_of(Service::NewestLock));
            }
        }
        self.health.publish_if_due(now, now, out);
    }

    /// Wall clock: a poll of `service`, waiting as long as its state may be old.
    fn poll_of(&self, service: Service) -> Action {
        let timeout = match service {
            Service::NewestLock => self.safety.lock_timeout,
            _ => self.safety.ee_timeout,
        };
        Action::Poll { service, timeout }
    }

    /// Wall clock: an EE state answering a poll. Goals waiting for one are
    /// adopted (at the poll's tick, whose run follows).
    fn on_polled_ee(&mut self, now: f64, ee: EeState, out: &mut Vec<Action>) {
        let Some(tick) = self.poll.map(|p| p.tick) else {
            self.health.dropped(DropReason::OutOfOrder); // no poll of ours is out
            return;
        };
        if self.latest_ee.is_some_and(|old| ee.t < old.t) {
            self.health.dropped(DropReason::OutOfOrder);
            return;
        }
        if ee.t > now + 1.0 {
            self.health.dropped(DropReason::OutOfStep);
            return;
        }
        if let Some(p) = &mut self.poll {
            p.ee = Some(ee);
        }
        self.latest_ee = Some(ee);
        let t = tick.unwrap_or(now);
        self.resume_goal(t, 0, &ee, out);
        self.wall_goals(t, &ee, out);
        self.answer_waiting(t, &ee, out);
    }

    /// Wall clock: a lock state answering a poll.
    fn on_polled_lock(&mut self, now: f64, l: LockState) {
        if l.t < self.latest_lock.t {
            self.health.dropped(DropReason::OutOfOrder);
        } else if l.t > now + 1.0 {
            self.health.dropped(DropReason::OutOfStep);
        } else if let Some(p) = &mut self.poll {
            p.lock = Some(l);
            self.latest_lock = l;
        }
    }

    /// Wall clock: a poll is over; once all of them are, the tick's run (a
    /// `skipped` status if an input is missing or stale).
    fn on_polled(&mut self, now: f64, out: &mut Vec<Action>) {
        let Some(p) = &mut self.poll else {
            return;
        };
        p.open = p.open.saturating_sub(1);
        if p.open > 0 {
            return;
        }
        let p = *p;
        self.poll = None;
        if p.ee.is_none() && !self.waiting.is_empty() {
            // The controller did not answer: the newest state known, if any
            // (otherwise the goals wait for the next poll).
            if let Some(ee) = self.latest_ee {
                self.answer_waiting(p.tick.unwrap_or(now), &ee, out);
            }
        }
        let (Some(tick), Some(ee)) = (p.tick, p.ee.or(self.latest_ee)) else {
            return; // a goal query's poll, or no EE state ever
        };
        let stale = if p.ee.is_none() {
            Some((FaultKind::EeStale, self.safety.ee_timeout, "EE"))
        } else if p.lock.is_none() {
            Some((FaultKind::LockStale, self.safety.lock_timeout, "lock"))
        } else {
            None
        };
        match stale {
            Some((kind, timeout, what)) if self.goal_sent => {
                self.health.enter(
                    PeerState::Holding,
                    kind,
                    now,
                    || {
                        format!(
                            "no {what} state answered within {} ms: runs skipped",
                            timeout * 1e3
                        )
                    },
                    out,
                );
                let st = PlannerStatus {
                    goal_id: self.core.goal_id().map_or(0, |g| g + self.goal_offset),
                    ..self.status(tick, RunStatus::Skipped)
                };
                self.pending = Some(Pending {
                    t: tick,
                    status: st,
                    solved: false,
                });
            }
            _ => {
                self.health.ok(now, out);
                let lock = p.lock.unwrap_or(self.latest_lock);
                let (_, status, solved) = self.run(tick, &ee, &lock, out);
                self.pending = Some(Pending {
                    t: tick,
                    status,
                    solved,
                });
            }
        }
    }
}

/// The reply to a rejected goal.
fn rejected(e: &GoalRejection, goal: Option<Goal>) -> GoalReply {
    GoalReply {
        accepted: false,
        goal_id: 0,
        reason: e.to_string(),
        goal,
    }
}

impl Machine for PlannerMachine {
    fn manifest(&self) -> Manifest {
        let lockstep = self.lockstep();
        Manifest {
            peer: PeerId::Planner,
            subscribes: if lockstep {
                &[Topic::EeState, Topic::Lock]
            } else {
                &[] // polled at each tick (`on_tick`)
            },
            publishes: &[
                Topic::Horizon,
                Topic::PlannerStatus,
                Topic::GoalActive,
                Topic::Health,
            ],
            serves: &[Service::Goal, Service::NewestHorizon],
            // The start's asks; on the wall clock also each tick's polls.
            asks: if lockstep {
                &[Service::NewestLock, Service::ActiveGoal]
            } else {
                &[Service::NewestLock, Service::ActiveGoal, Service::NewestEe]
            },
            tick_period: Some(if lockstep {
                self.safety.health_period
            } else {
                1.0 / self.planner_hz
            }),
        }
    }

    fn drop_when_congested(&self) -> bool {
        !self.lockstep()
    }

    fn handle(&mut self, now: f64, event: Event, out: &mut Vec<Action>) {
        match event {
            Event::Start => {
                out.push(Action::Ask(Service::NewestLock));
                out.push(Action::Ask(Service::ActiveGoal));
            }
            Event::Message(Msg::EeState(ee)) if self.lockstep() => self.on_ee(now, ee, out),
            Event::Message(Msg::Lock(l)) if self.lockstep() => self.on_lock(now, l, out),
            Event::Message(_) => {}
            Event::Query { id, query } => self.on_query(id, query, out),
            Event::Answer(r) => self.on_answer(now, r, out),
            Event::Polled(_) => self.on_polled(now, out),
            Event::Tick => self.on_tick(now, out),
            Event::Malformed(_) => self.health.dropped(DropReason::Malformed),
        }
    }

    fn after_tick(&mut self, now: f64, out: &mut Vec<Action>) {
        if let Some(mut p) = self.pending.take() {
            if p.solved {
                let ct = (now - p.t).max(0.0);
                self.core.record_computation_time(ct);
                p.status.computation_time = ct;
            }
            out.push(Action::Publish(Msg::PlannerStatus(p.status)));
        }
    }
}

#[cfg(test)]
mod tests;
