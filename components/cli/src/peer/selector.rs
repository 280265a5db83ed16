//! `dtp selector`: the target selector as a zenoh peer.
//!
//! Subscribes to horizons, planner status and EE states; publishes the lock
//! state and the reference at every selector step. On start it queries the
//! horizon key, so a selector that starts late or restarts picks up the
//! newest horizon at once. In lockstep it steps on the EE state of its due
//! steps, after the planner outcomes the schedule says it must have seen.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use dtp_interfaces::{EeState, Horizon, LockState, PlannerStatus, Reference};
use dtp_selector::Selector;

use super::link::{query, ready_token, subscribe, Out};
use super::params::Params;
use super::schedule::Schedule;
use super::{bad_input, failure, init_log, pace, wall_now, PeerArgs, Stop, TimeMode};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
}

struct State {
    core: Selector,
    sched: Schedule,
    lockstep: bool,
    /// Planner outcomes by planner step: horizon id (0 = none).
    runs: BTreeMap<u64, u64>,
    horizons: HashMap<u64, Horizon>,
    /// Lockstep: EE state of a due step waiting for planner outcomes.
    pending: Option<EeState>,
    /// First step seen: planner runs before it are not waited for.
    joined: Option<u64>,
    /// Newest planner step whose outcome has been taken into account.
    consumed: Option<u64>,
    last: Option<(u64, Reference, LockState)>,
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
            self.retry();
        } else {
            self.adopt(&h);
        }
    }

    fn on_status(&mut self, st: PlannerStatus) {
        if self.lockstep {
            self.runs.insert(self.sched.step(st.t), st.horizon_id);
            self.retry();
        }
    }

    fn retry(&mut self) {
        if let Some(ee) = self.pending.take() {
            self.try_step(ee);
        }
    }

    fn on_ee(&mut self, ee: EeState) {
        self.latest_ee = Some(ee);
        if !self.lockstep {
            return;
        }
        let n = self.sched.step(ee.t);
        self.joined.get_or_insert(n);
        if let Some((m, r, l)) = &self.last {
            if *m == n {
                // The chain is repeating this step: answer again.
                self.lock_out.put(l);
                self.ref_out.put(r);
                return;
            }
        }
        if self.sched.selector_due(n) {
            self.try_step(ee);
        }
    }

    /// Lockstep step `n`, once every planner run due by `n` is known.
    fn try_step(&mut self, ee: EeState) {
        let n = self.sched.step(ee.t);
        if let Some(p) = self.sched.planner_needed_by(n) {
            let joined = self.joined.unwrap_or(0);
            let done = self.consumed.is_some_and(|c| p <= c);
            if p >= joined && !done {
                match self.runs.get(&p) {
                    None => {
                        self.pending = Some(ee);
                        return;
                    }
                    Some(&h) if h != 0 && !self.horizons.contains_key(&h) => {
                        self.pending = Some(ee);
                        return;
                    }
                    _ => {}
                }
            }
            // Adopt, in order, every horizon of the runs due by n.
            let due: Vec<u64> = self.runs.range(..=p).map(|(&k, _)| k).collect();
            for k in due {
                if let Some(h) = self.runs.remove(&k) {
                    if let Some(hz) = self.horizons.remove(&h) {
                        self.adopt(&hz);
                    }
                }
            }
            self.consumed = Some(self.consumed.map_or(p, |c| c.max(p)));
        }
        self.tick(n, ee.t, &ee);
    }

    fn tick(&mut self, n: u64, t: f64, ee: &EeState) {
        let r = self.core.step(t, ee);
        let l = self.core.lock_state();
        // Lock first: the planner of a later step needs it, and the
        // reference releases the chain.
        self.lock_out.put(&l);
        self.ref_out.put(&r);
        self.last = Some((n, r, l));
    }
}

pub fn run(a: Args) -> i32 {
    init_log();
    const NAME: &str = "selector";
    let keys = match a.peer.keys() {
        Ok(k) => k,
        Err(e) => return bad_input(NAME, e),
    };
    let params = match Params::load_or_default(a.peer.params.as_deref()) {
        Ok(p) => p,
        Err(e) => return bad_input(NAME, e),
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
            pending: None,
            joined: None,
            consumed: None,
            last: None,
            latest_ee: None,
            ref_out: Out::new(&session, keys.reference())?,
            lock_out: Out::new(&session, keys.lock())?,
        }));
        let s = state.clone();
        let _h = subscribe::<Horizon, _>(&session, keys.horizon(), move |h| {
            if let Ok(mut s) = s.lock() {
                s.on_horizon(h)
            }
        })?;
        let s = state.clone();
        let _p = subscribe::<PlannerStatus, _>(&session, keys.planner_status(), move |st| {
            if let Ok(mut s) = s.lock() {
                s.on_status(st)
            }
        })?;
        let s = state.clone();
        let _e = subscribe::<EeState, _>(&session, keys.ee_state(), move |ee| {
            if let Ok(mut s) = s.lock() {
                s.on_ee(ee)
            }
        })?;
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
                        let t = wall_now(epoch);
                        let n = s.sched.step(t);
                        s.tick(n, t, &ee);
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
