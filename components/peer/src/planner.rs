//! `dtp planner`: the MPC planner as a zenoh peer.
//!
//! The core runs in its own thread, fed through a channel, so a slow solve
//! never stalls the real-time path (selector and controller keep running on
//! the last horizon). Publishes horizons and one status per run; answers
//! queries on the horizon key with the newest horizon (late joiners) and
//! queries on the goal key with accepted/rejected + reason.
//!
//! Computation time (eq. 15) is measured on the active clock: wall time of
//! the solve in real time; in lockstep the simulated clock does not advance
//! during a solve, so the run takes `timing.planner_latency` by definition
//! and the selector sees the horizon that much later.

use std::collections::{BTreeMap, VecDeque};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dtp_interfaces::{ActiveGoal, EeState, Goal, GoalReply, Horizon, LockState, PlannerStatus};
use dtp_planner::{PlanStatus, Planner};

use super::link::{query, ready_token, reply, subscribe, Out};
use super::params::ScheduledGoal;
use super::schedule::{secs, us, Schedule};
use super::{bad_input, failure, wall_now, PeerArgs, Stop, TimeMode};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
}

enum Ev {
    Ee(EeState),
    Lock(LockState),
    /// A goal query (payload decoded, or the decode error).
    Goal(Result<Goal, String>, zenoh::query::Query),
    /// A query without payload: what is the active goal?
    ActiveGoal(zenoh::query::Query),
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

/// A window in progress (lockstep).
struct Work {
    k: u64,
    ee: EeState,
    jobs: VecDeque<(u64, Job)>,
    out: Vec<Outcome>,
}

struct Shell {
    core: Planner,
    sched: Schedule,
    lockstep: bool,
    epoch: f64,
    goals: Vec<ScheduledGoal>,
    goal_done: Vec<bool>,
    /// A goal has been adopted at least once (the runner plans from then on).
    goal_sent: bool,
    active: Option<(u64, Goal)>,
    /// First measured EE position (relative goals are offsets from it).
    start: Option<[f64; 3]>,
    /// Goal queries waiting for a first EE state.
    waiting: Vec<(Goal, zenoh::query::Query)>,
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
    newest: Arc<Mutex<Option<Horizon>>>,
    horizon_out: Out<Horizon>,
    status_out: Out<PlannerStatus>,
    active_out: Out<ActiveGoal>,
    /// After a restart: published ids continue after the selector's newest
    /// horizon, and the resumed goal keeps its id (the core counts from 1).
    id_offset: u64,
    goal_offset: u64,
    /// After a restart: the goal to resume at the first EE state.
    resume: Option<ActiveGoal>,
}

impl Shell {
    fn set_goal(&mut self, t: f64, g: &Goal, ee: &EeState) -> GoalReply {
        match self.core.set_goal(t, g, ee) {
            Ok(id) => {
                let id = id + self.goal_offset;
                tracing::info!("goal {id} accepted at t = {t}: {g:?}");
                self.active = Some((id, *g));
                self.goal_sent = true;
                self.active_out.put(&ActiveGoal {
                    goal_id: id,
                    goal: *g,
                    t_accepted: t,
                });
                GoalReply {
                    accepted: true,
                    goal_id: id,
                    reason: String::new(),
                    goal: Some(*g),
                }
            }
            Err(e) => {
                tracing::warn!("goal rejected at t = {t}: {}", e.reason);
                GoalReply {
                    accepted: false,
                    goal_id: 0,
                    reason: e.reason,
                    goal: Some(*g),
                }
            }
        }
    }

    /// Goal queries that waited for a first EE state.
    fn answer_waiting(&mut self, t: f64, ee: &EeState) {
        for (g, q) in std::mem::take(&mut self.waiting) {
            let r = self.set_goal(t, &g, ee);
            reply(&q, &r);
        }
    }

    fn handle(&mut self, ev: Ev) {
        match ev {
            Ev::Ee(ee) => self.on_ee(ee),
            Ev::Lock(l) => {
                self.latest_lock = l;
                if self.lockstep {
                    self.locks.insert(us(l.t), l);
                    // The planner only needs recent ticks.
                    while self.locks.len() > 256 {
                        self.locks.pop_first();
                    }
                    self.advance();
                }
            }
            Ev::Goal(Err(e), q) => reply(
                &q,
                &GoalReply {
                    accepted: false,
                    goal_id: 0,
                    reason: format!("malformed: {e}"),
                    goal: None,
                },
            ),
            Ev::Goal(Ok(g), q) => match self.latest_ee {
                Some(ee) => {
                    let t = if self.lockstep {
                        ee.t
                    } else {
                        wall_now(self.epoch)
                    };
                    let r = self.set_goal(t, &g, &ee);
                    reply(&q, &r)
                }
                None => self.waiting.push((g, q)),
            },
            Ev::ActiveGoal(q) => {
                let current = self.core.goal_id().map(|c| c + self.goal_offset);
                let (goal_id, goal) = match (self.active, current) {
                    (Some((id, g)), Some(cur)) if id == cur => (id, Some(g)),
                    _ => (0, None),
                };
                reply(
                    &q,
                    &GoalReply {
                        accepted: goal.is_some(),
                        goal_id,
                        reason: if goal.is_some() {
                            String::new()
                        } else {
                            "no active goal".into()
                        },
                        goal,
                    },
                )
            }
        }
    }

    /// After a restart: resume the goal the selector kept, with its final
    /// time, and skip the scripted goals already behind us.
    fn resume_goal(&mut self, t: f64, t_us_end: u64, ee: &EeState) {
        let Some(a) = self.resume.take() else {
            return;
        };
        for (i, g) in self.goals.iter().enumerate() {
            if us(g.t) <= t_us_end || g.t <= t {
                self.goal_done[i] = true;
            }
        }
        let remaining = a.t_accepted + a.goal.duration - t;
        let g = Goal {
            target: a.goal.target,
            duration: remaining,
        };
        match self.core.set_goal(t, &g, ee) {
            Ok(_) => {
                tracing::info!("resumed goal {} at t = {t}, {remaining} s left", a.goal_id);
                self.active = Some((a.goal_id, a.goal));
                self.goal_sent = true;
                self.active_out.put(&a);
            }
            Err(e) => tracing::warn!("cannot resume goal {}: {}", a.goal_id, e.reason),
        }
    }

    /// Real time: scripted goals whose time has come.
    fn wall_goals(&mut self, t: f64, ee: &EeState) {
        let start = *self.start.get_or_insert(ee.position);
        for i in 0..self.goals.len() {
            if !self.goal_done[i] && self.goals[i].t <= t {
                self.goal_done[i] = true;
                let g = self.goals[i].goal(start);
                self.set_goal(t, &g, ee);
            }
        }
    }

    fn on_ee(&mut self, ee: EeState) {
        self.latest_ee = Some(ee);
        if !self.lockstep {
            let t = wall_now(self.epoch);
            self.resume_goal(t, 0, &ee);
            self.wall_goals(t, &ee);
            self.answer_waiting(t, &ee);
            return;
        }
        self.start.get_or_insert(ee.position);
        let k = self.sched.step_of(ee.t);
        let lo = k * self.sched.sim_us;
        let hi = lo + self.sched.sim_us;
        if self.joined.is_none() && k > 0 {
            // We missed the first windows (started late, restarted, or lost
            // EE state 0): say so for every MPC instant before us, so the
            // selector does not wait for their outcomes.
            let mut p = 0;
            while p < lo {
                self.status_out.put(&PlannerStatus {
                    t: secs(p),
                    goal_id: 0,
                    horizon_id: 0,
                    status: "missed".into(),
                    locked: false,
                    estimated_ct: self.core.estimated_computation_time(),
                    computation_time: 0.0,
                    t_cum_used: 0.0,
                });
                p += self.sched.mpc_us;
            }
        }
        self.joined.get_or_insert(lo);
        if let Some((d, out)) = &self.done {
            if k <= *d {
                if k == *d {
                    // The chain repeats this step: resend the outcomes.
                    for (h, st) in out {
                        if let Some(h) = h {
                            self.horizon_out.put(h);
                        }
                        self.status_out.put(st);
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
        self.resume_goal(ee.t, hi, &ee);
        self.answer_waiting(ee.t, &ee);
        let mut jobs: Vec<(u64, Job)> = Vec::new();
        for (i, g) in self.goals.iter().enumerate() {
            let g_us = us(g.t);
            if !self.goal_done[i] && g_us <= hi {
                // At its instant; a goal from before we joined at once.
                jobs.push((g_us.max(if k == 0 { 0 } else { lo + 1 }), Job::Goal(i)));
            }
        }
        for p in self.sched.planner_instants(k) {
            jobs.push((p, Job::Plan));
        }
        jobs.sort();
        self.work = Some(Work {
            k,
            ee,
            jobs: jobs.into(),
            out: Vec::new(),
        });
        self.advance();
    }

    /// Runs the jobs of the current window; a run waits for the lock state
    /// of the last selector tick at or before it.
    fn advance(&mut self) {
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
                    self.set_goal(secs(t_us), &g, &ee);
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
                    let o = self.run(secs(t_us), &ee, &lock, self.sched.planner_latency());
                    w.out.push(o);
                }
            }
            w.jobs.pop_front();
        }
        self.done = Some((w.k, w.out));
        while self.work.is_none() {
            let Some(ee) = self.backlog.pop_front() else {
                break;
            };
            self.on_ee(ee);
        }
    }

    /// One MPC run (or a `no_goal` status before the first goal); publishes
    /// the horizon, if any, then the status.
    fn run(&mut self, t: f64, ee: &EeState, lock: &LockState, latency: f64) -> Outcome {
        if !self.goal_sent {
            let st = PlannerStatus {
                t,
                goal_id: 0,
                horizon_id: 0,
                status: "no_goal".into(),
                locked: false,
                estimated_ct: self.core.estimated_computation_time(),
                computation_time: 0.0,
                t_cum_used: 0.0,
            };
            self.status_out.put(&st);
            return (None, st);
        }
        // The core knows its own horizon ids only.
        let mut lock = *lock;
        lock.horizon_id = lock.horizon_id.saturating_sub(self.id_offset);
        let start = Instant::now();
        let step = self.core.plan(t, ee, &lock);
        let solved = !matches!(step.status, PlanStatus::Idle | PlanStatus::Finishing);
        let ct = if !solved {
            0.0
        } else if self.lockstep {
            latency
        } else {
            start.elapsed().as_secs_f64()
        };
        if solved {
            self.core.record_computation_time(ct);
        }
        let horizon = step.horizon.map(|mut h| {
            h.id += self.id_offset;
            h.goal_id += self.goal_offset;
            h
        });
        let horizon_id = horizon.as_ref().map_or(0, |h| h.id);
        if let Some(h) = &horizon {
            self.horizon_out.put(h);
            if let Ok(mut n) = self.newest.lock() {
                *n = Some(h.clone());
            }
        }
        let status = serde_json::to_value(step.status)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_else(|| format!("{:?}", step.status));
        let st = PlannerStatus {
            t,
            goal_id: self.core.goal_id().map_or(0, |g| g + self.goal_offset),
            horizon_id,
            status,
            locked: step.locked,
            estimated_ct: step.estimated_ct,
            computation_time: ct,
            t_cum_used: step.t_cum_used,
        };
        self.status_out.put(&st);
        (horizon, st)
    }
}

pub fn run(a: Args) -> i32 {
    const NAME: &str = "planner";
    let (keys, params) = match a.peer.start(NAME) {
        Ok(kp) => kp,
        Err(code) => return code,
    };
    let core = match Planner::new(&params.planner) {
        Ok(c) => c,
        Err(e) => return bad_input(NAME, format!("planner: {e}")),
    };
    let session = match a.peer.zenoh.open() {
        Ok(s) => s,
        Err(e) => return bad_input(NAME, e),
    };
    let lockstep = a.peer.time == TimeMode::Sim;
    let mut goals = params.goals.clone();
    goals.sort_by(|x, y| x.t.total_cmp(&y.t));
    let result = (|| -> Result<(), String> {
        let newest: Arc<Mutex<Option<Horizon>>> = Arc::new(Mutex::new(None));
        let mut shell = Shell {
            core,
            sched: params.schedule(),
            lockstep,
            epoch: a.peer.epoch,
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
            newest: newest.clone(),
            horizon_out: Out::new(&session, keys.horizon())?,
            status_out: Out::new(&session, keys.planner_status())?,
            active_out: Out::new(&session, keys.goal_active())?,
            id_offset: 0,
            goal_offset: 0,
            resume: None,
        };
        // A restart: continue after the selector's newest horizon id and
        // resume the goal it kept (nothing answers on a fresh start).
        let wait = Duration::from_millis(500);
        if let Ok(locks) = query::<LockState, LockState>(&session, &keys.lock(), None, wait) {
            shell.id_offset = locks.iter().map(|l| l.horizon_id).max().unwrap_or(0);
        }
        if let Ok(goals) =
            query::<ActiveGoal, ActiveGoal>(&session, &keys.goal_active(), None, wait)
        {
            if let Some(a) = goals.into_iter().max_by_key(|g| g.goal_id) {
                tracing::info!(
                    "restart: resuming goal {} after horizon {}",
                    a.goal_id,
                    shell.id_offset
                );
                shell.goal_offset = a.goal_id.saturating_sub(1);
                shell.resume = Some(a);
            }
        }
        let (tx, rx) = mpsc::channel::<Ev>();
        let t1 = tx.clone();
        let _e = subscribe::<EeState, _>(&session, keys.ee_state(), move |m| {
            let _ = t1.send(Ev::Ee(m));
        })?;
        let t2 = tx.clone();
        let _l = subscribe::<LockState, _>(&session, keys.lock(), move |m| {
            let _ = t2.send(Ev::Lock(m));
        })?;
        let t3 = tx.clone();
        let _g = session
            .declare_queryable(keys.goal())
            .callback(move |q| {
                let ev = match q.payload() {
                    None => Ev::ActiveGoal(q),
                    Some(p) => {
                        let g = dtp_interfaces::decode::<Goal>(&p.to_bytes())
                            .map_err(|e| e.to_string());
                        Ev::Goal(g, q)
                    }
                };
                let _ = t3.send(ev);
            })
            .wait_ok()?;
        // Late joiners ask the horizon key for the newest horizon.
        let n2 = newest.clone();
        let _h = session
            .declare_queryable(keys.horizon())
            .callback(move |q| {
                if let Ok(h) = n2.lock() {
                    if let Some(h) = h.as_ref() {
                        reply(&q, h);
                    }
                }
            })
            .wait_ok()?;
        let _token = ready_token(&session, &keys, NAME)?;
        let stop = Stop::new(a.peer.exit_on_stdin_close);
        let period = Duration::from_secs_f64(1.0 / params.timing.planner_hz);
        let mut next = Instant::now();
        while !stop.is_set() {
            if lockstep {
                match rx.recv_timeout(Duration::from_millis(50)) {
                    Ok(ev) => shell.handle(ev),
                    Err(mpsc::RecvTimeoutError::Timeout) => {}
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
                continue;
            }
            // Real time: take events until the next MPC deadline, then run
            // on the newest state. Runs that overrun skip deadlines.
            let now = Instant::now();
            if now < next {
                match rx.recv_timeout(next - now) {
                    Ok(ev) => shell.handle(ev),
                    Err(mpsc::RecvTimeoutError::Timeout) => {}
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
                continue;
            }
            while let Ok(ev) = rx.try_recv() {
                shell.handle(ev);
            }
            if let Some(ee) = shell.latest_ee {
                let lock = shell.latest_lock;
                shell.run(wall_now(a.peer.epoch), &ee, &lock, 0.0);
            }
            next += period;
            if Instant::now() > next {
                next = Instant::now() + period;
            }
        }
        Ok(())
    })();
    match result {
        Ok(()) => 0,
        Err(e) => failure(NAME, e),
    }
}

/// `.wait()` for declarations, with the error as a string.
trait WaitOk<T> {
    fn wait_ok(self) -> Result<T, String>;
}

impl<T, R> WaitOk<T> for R
where
    R: zenoh::Wait + zenoh::Resolvable<To = zenoh::Result<T>>,
{
    fn wait_ok(self) -> Result<T, String> {
        self.wait().map_err(|e| e.to_string())
    }
}
