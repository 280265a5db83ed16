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

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dtp_interfaces::{EeState, Goal, GoalReply, Horizon, LockState, PlannerStatus};
use dtp_planner::Planner;

use super::link::{ready_token, reply, subscribe, Out};
use super::params::{Params, ScheduledGoal};
use super::schedule::Schedule;
use super::{bad_input, failure, init_log, wall_now, PeerArgs, Stop, TimeMode};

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

struct Shell {
    core: Planner,
    sched: Schedule,
    lockstep: bool,
    epoch: f64,
    goals: Vec<ScheduledGoal>,
    next_goal: usize,
    active: Option<(u64, Goal)>,
    /// Goal queries waiting for a first EE state.
    waiting: Vec<(Goal, zenoh::query::Query)>,
    latest_ee: Option<EeState>,
    latest_lock: LockState,
    /// Lockstep: lock states by selector step.
    locks: BTreeMap<u64, LockState>,
    joined: Option<u64>,
    last_run: Option<(u64, PlannerStatus)>,
    pending_run: Option<EeState>,
    newest: Arc<Mutex<Option<Horizon>>>,
    horizon_out: Out<Horizon>,
    status_out: Out<PlannerStatus>,
}

impl Shell {
    fn set_goal(&mut self, t: f64, g: &Goal, ee: &EeState) -> GoalReply {
        match self.core.set_goal(t, g, ee) {
            Ok(id) => {
                tracing::info!("goal {id} accepted at t = {t}: {g:?}");
                self.active = Some((id, *g));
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

    /// Scripted goals due by `ee.t`, then goals that waited for a state.
    fn apply_goals(&mut self, ee: &EeState) {
        while let Some(g) = self.goals.get(self.next_goal).copied() {
            if g.t > ee.t + 1e-12 {
                break;
            }
            self.next_goal += 1;
            self.set_goal(ee.t, &g.goal(), ee);
        }
        for (g, q) in std::mem::take(&mut self.waiting) {
            let r = self.set_goal(ee.t, &g, ee);
            reply(&q, &r);
        }
    }

    fn handle(&mut self, ev: Ev) {
        match ev {
            Ev::Ee(ee) => self.on_ee(ee),
            Ev::Lock(l) => {
                self.latest_lock = l;
                if self.lockstep {
                    let m = self.sched.step(l.t);
                    self.locks.insert(m, l);
                    // Keep a few steps: the planner needs only the last one.
                    while self.locks.len() > 64 {
                        self.locks.pop_first();
                    }
                    if let Some(ee) = self.pending_run.take() {
                        self.try_run(ee);
                    }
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
                let (goal_id, goal) = match (self.active, self.core.goal_id()) {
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

    fn on_ee(&mut self, ee: EeState) {
        self.latest_ee = Some(ee);
        if !self.lockstep {
            self.apply_goals(&ee);
            return;
        }
        let n = self.sched.step(ee.t);
        self.joined.get_or_insert(n);
        self.apply_goals(&ee);
        if let Some((m, st)) = &self.last_run {
            if *m == n {
                // The chain repeats this step: resend the outcome.
                if let Ok(h) = self.newest.lock() {
                    if let Some(h) = h.as_ref().filter(|h| h.id == st.horizon_id) {
                        self.horizon_out.put(h);
                    }
                }
                self.status_out.put(st);
                return;
            }
        }
        if self.sched.planner_due(n) {
            self.try_run(ee);
        }
    }

    /// Lockstep run at step n, once the lock state of the selector step
    /// before n is here.
    fn try_run(&mut self, ee: EeState) {
        let n = self.sched.step(ee.t);
        let lock = match self.sched.last_selector_before(n) {
            None => LockState::default(),
            Some(m) => match self.locks.get(&m) {
                Some(l) => *l,
                None if m < self.joined.unwrap_or(0) => self.latest_lock,
                None => {
                    self.pending_run = Some(ee);
                    return;
                }
            },
        };
        let st = self.run(ee.t, &ee, &lock, self.sched.planner_latency());
        self.last_run = Some((n, st));
    }

    /// One MPC run; returns the status published.
    fn run(&mut self, t: f64, ee: &EeState, lock: &LockState, ct: f64) -> PlannerStatus {
        let start = Instant::now();
        let step = self.core.plan(t, ee, lock);
        let ct = if self.lockstep {
            ct
        } else {
            start.elapsed().as_secs_f64()
        };
        if step.status != dtp_planner::PlanStatus::Idle {
            self.core.record_computation_time(ct);
        }
        let horizon_id = step.horizon.as_ref().map_or(0, |h| h.id);
        if let Some(h) = step.horizon {
            self.horizon_out.put(&h);
            if let Ok(mut n) = self.newest.lock() {
                *n = Some(h);
            }
        }
        let status = serde_json::to_value(step.status)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_else(|| format!("{:?}", step.status));
        let st = PlannerStatus {
            t,
            goal_id: self.core.goal_id().unwrap_or(0),
            horizon_id,
            status,
            computation_time: ct,
        };
        self.status_out.put(&st);
        st
    }
}

pub fn run(a: Args) -> i32 {
    init_log();
    const NAME: &str = "planner";
    let keys = match a.peer.keys() {
        Ok(k) => k,
        Err(e) => return bad_input(NAME, e),
    };
    let params = match Params::load_or_default(a.peer.params.as_deref()) {
        Ok(p) => p,
        Err(e) => return bad_input(NAME, e),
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
            goals,
            next_goal: 0,
            active: None,
            waiting: Vec::new(),
            latest_ee: None,
            latest_lock: LockState::default(),
            locks: BTreeMap::new(),
            joined: None,
            last_run: None,
            pending_run: None,
            newest: newest.clone(),
            horizon_out: Out::new(&session, keys.horizon())?,
            status_out: Out::new(&session, keys.planner_status())?,
        };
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
