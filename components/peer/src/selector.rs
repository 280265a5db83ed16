//! `dtp selector`: the target selector as a zenoh peer.
//!
//! Subscribes to horizons, planner status and EE states; publishes the lock
//! state and the reference at every selector step. On start it queries the
//! horizon key, so a selector that starts late or restarts picks up the
//! newest horizon at once. In lockstep it steps on the EE state of its due
//! steps, after the planner outcomes the schedule says it must have seen.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use dtp_interfaces::{ActiveGoal, EeState, Horizon, LockState, PlannerStatus, Reference};
use dtp_selector::Selector;
use zenoh::Wait;

use super::link::{query, ready_token, reply, subscribe, subscribe_state, Out};
use super::schedule::{secs, us, Schedule};
use super::{bad_input, failure, pace, wall_now, PeerArgs, Stop, TimeMode};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
}

/// A window in progress.
struct Work {
    k: u64,
    ee: EeState,
    ticks: VecDeque<u64>,
    out: Vec<(Reference, LockState)>,
}

struct State {
    core: Selector,
    sched: Schedule,
    lockstep: bool,
    /// Planner outcomes by planner instant (µs): horizon id (0 = none).
    runs: BTreeMap<u64, u64>,
    horizons: HashMap<u64, Horizon>,
    /// Newest planner instant whose outcome has been taken into account.
    consumed: Option<u64>,
    /// Start (µs) of the first window seen: planner outcomes published
    /// before we joined are not waited for.
    joined: Option<u64>,
    /// Lockstep: the window being processed, its EE state and the ticks left.
    work: Option<Work>,
    /// Newest window done, and what it published (re-sent on repeats).
    done: Option<(u64, Vec<(Reference, LockState)>)>,
    latest_ee: Option<EeState>,
    ref_out: Out<Reference>,
    lock_out: Out<LockState>,
}

impl State {
    fn adopt(&mut self, h: &Horizon) {
        if let Err(e) = self.core.set_horizon(h) {
            tracing::warn!("horizon {} refused by the selector: {e}", h.id);
        }
    }

    fn on_horizon(&mut self, h: Horizon) {
        if self.lockstep {
            self.horizons.insert(h.id, h);
            self.advance();
        } else {
            self.adopt(&h);
        }
    }

    fn on_status(&mut self, st: PlannerStatus) {
        if self.lockstep {
            self.runs.insert(us(st.t), st.horizon_id);
            self.advance();
        }
    }

    fn on_ee(&mut self, ee: EeState) {
        self.latest_ee = Some(ee);
        if !self.lockstep {
            return;
        }
        let k = self.sched.step_of(ee.t);
        self.joined.get_or_insert(k * self.sched.sim_us);
        if let Some((d, out)) = &self.done {
            if k <= *d {
                if k == *d {
                    // The chain is repeating this step: answer again.
                    for (r, l) in out {
                        self.lock_out.put(l);
                        self.ref_out.put(r);
                    }
                }
                return;
            }
        }
        if self.work.is_some() {
            return; // still waiting on a planner outcome for an earlier window
        }
        self.work = Some(Work {
            k,
            ee,
            ticks: self.sched.selector_ticks(k).into(),
            out: Vec::new(),
        });
        self.advance();
    }

    /// Runs the ticks of the current window, each once the planner outcomes
    /// it must see are here.
    fn advance(&mut self) {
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
                    let due: Vec<u64> = self.runs.range(..=p).map(|(&t, _)| t).collect();
                    for t in due {
                        if let Some(h) = self.runs.remove(&t) {
                            if let Some(hz) = self.horizons.remove(&h) {
                                self.adopt(&hz);
                            }
                        }
                    }
                    self.consumed = Some(p);
                }
            }
            w.ticks.pop_front();
            let ee = w.ee;
            w.out.push(self.tick(secs(s), &ee));
        }
        self.done = Some((w.k, w.out));
    }

    fn tick(&mut self, t: f64, ee: &EeState) -> (Reference, LockState) {
        let r = self.core.step(t, ee);
        let l = self.core.lock_state();
        // Lock first: the planner needs it; the reference releases the
        // controller.
        self.lock_out.put(&l);
        self.ref_out.put(&r);
        (r, l)
    }
}

pub fn run(a: Args) -> i32 {
    const NAME: &str = "selector";
    let (keys, params) = match a.peer.start(NAME) {
        Ok(kp) => kp,
        Err(code) => return code,
    };
    let core = match Selector::new(&params.selector, params.planner.n + 1) {
        Ok(c) => c,
        Err(e) => return bad_input(NAME, format!("selector: {e}")),
    };
    let session = match a.peer.zenoh.open() {
        Ok(s) => s,
        Err(e) => return bad_input(NAME, e),
    };
    let lockstep = a.peer.time == TimeMode::Sim;
    let result = (|| -> Result<(), String> {
        let state = Arc::new(Mutex::new(State {
            core,
            sched: params.schedule(),
            lockstep,
            runs: BTreeMap::new(),
            horizons: HashMap::new(),
            consumed: None,
            joined: None,
            work: None,
            done: None,
            latest_ee: None,
            ref_out: Out::new(&session, keys.reference())?,
            lock_out: Out::new(&session, keys.lock())?,
        }));
        let _h = subscribe_state::<Horizon, _>(&session, keys.horizon(), &state, |s, m| {
            s.on_horizon(m)
        })?;
        let _p = subscribe_state::<PlannerStatus, _>(
            &session,
            keys.planner_status(),
            &state,
            |s, m| s.on_status(m),
        )?;
        let _e =
            subscribe_state::<EeState, _>(&session, keys.ee_state(), &state, |s, m| s.on_ee(m))?;
        // Latest values for a planner that restarts: the active goal and
        // our newest lock state (its horizon id tells the new planner where
        // to continue the ids).
        let active: Arc<Mutex<Option<ActiveGoal>>> = Arc::new(Mutex::new(None));
        let a1 = active.clone();
        let _ga = subscribe::<ActiveGoal, _>(&session, keys.goal_active(), move |g| {
            if let Ok(mut a) = a1.lock() {
                *a = Some(g);
            }
        })?;
        let a2 = active.clone();
        let _gq = session
            .declare_queryable(keys.goal_active())
            .callback(move |q| {
                if let Ok(a) = a2.lock() {
                    if let Some(g) = a.as_ref() {
                        reply(&q, g);
                    }
                }
            })
            .wait()
            .map_err(|e| e.to_string())?;
        let s = state.clone();
        let _lq = session
            .declare_queryable(keys.lock())
            .callback(move |q| {
                if let Ok(s) = s.lock() {
                    reply(&q, &s.core.lock_state());
                }
            })
            .wait()
            .map_err(|e| e.to_string())?;
        // Late joiner: the planner answers with its newest horizon.
        match query::<Horizon, Horizon>(&session, &keys.horizon(), None, Duration::from_secs(1)) {
            Ok(hs) => {
                if let (Some(h), Ok(mut s)) = (hs.into_iter().max_by_key(|h| h.id), state.lock()) {
                    tracing::info!("picked up horizon {} from the planner", h.id);
                    s.adopt(&h);
                }
            }
            Err(e) => tracing::warn!("{e}"),
        }
        let _token = ready_token(&session, &keys, NAME)?;
        let stop = Stop::new(a.peer.exit_on_stdin_close);
        if lockstep {
            stop.wait();
        } else {
            let period = Duration::from_secs_f64(1.0 / params.timing.selector_hz);
            let epoch = a.peer.epoch;
            pace(period, &stop, || {
                if let Ok(mut s) = state.lock() {
                    if let Some(ee) = s.latest_ee {
                        s.tick(wall_now(epoch), &ee);
                    }
                }
            });
        }
        Ok(())
    })();
    match result {
        Ok(()) => 0,
        Err(e) => failure(NAME, e),
    }
}
