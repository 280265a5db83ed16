//! `dtp controller`: the Cartesian impedance controller as a zenoh peer.
//!
//! Subscribes to joint states and references; for every joint state it
//! publishes the torque answering its `seq`, then the measured EE state. The
//! work is done in the subscriber callbacks (the fastest path through zenoh);
//! in lockstep a joint state waits, without blocking, until the reference of
//! the last selector tick at or before its time has arrived (see
//! [`super::schedule`]).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use dtp_controller::Controller;
use dtp_interfaces::{EeState, JointState, Reference, TorqueCommand};

use super::link::{ready_token, subscribe_state, Out};
use super::schedule::{us, Schedule};
use super::{bad_input, failure, PeerArgs, Stop, TimeMode};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
}

struct State {
    core: Controller,
    sched: Schedule,
    lockstep: bool,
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
    ee_out: Out<EeState>,
    torque_out: Out<TorqueCommand>,
}

/// Reference holding the measured pose, used before the selector speaks.
fn hold(ee: &EeState) -> Reference {
    Reference {
        t: ee.t,
        horizon_id: 0,
        position: ee.position,
        velocity: [0.0; 3],
        acceleration: [0.0; 3],
        quaternion_xyzw: ee.quaternion_xyzw,
        locked: false,
        t_cum: 0.0,
    }
}

impl State {
    /// Tick whose reference step `k` uses.
    fn needed(&self, k: u64) -> u64 {
        self.sched.last_selector_tick(k * self.sched.sim_us)
    }

    fn on_joint(&mut self, js: JointState) {
        if let Some(a) = &self.answered {
            if a.seq == js.seq {
                // The sim repeated a step (it did not hear us): answer again.
                self.torque_out.put(a);
                if let Some(ee) = &self.last_ee {
                    self.ee_out.put(ee);
                }
                return;
            }
        }
        if !self.lockstep {
            let r = match self.reference {
                Some(r) => r,
                None => match self.core.measure(&js) {
                    Ok(ee) => *self.reference.insert(hold(&ee)),
                    Err(e) => {
                        tracing::warn!("joint state seq {} refused: {e}", js.seq);
                        return;
                    }
                },
            };
            self.compute(&js, &r);
            return;
        }
        if self.pending.as_ref().is_some_and(|p| p.seq == js.seq) {
            // Repeated while we wait: a restarted selector may need our
            // last EE state to produce the reference.
            if let Some(ee) = &self.last_ee {
                self.ee_out.put(ee);
            }
            return;
        }
        if js.seq == 0 {
            // The selector's and planner's state at t = 0 (window 0).
            match self.core.measure(&js) {
                Ok(ee) => {
                    self.ee_out.put(&ee);
                    self.last_ee = Some(ee);
                }
                Err(e) => {
                    tracing::warn!("joint state seq 0 refused: {e}");
                    return;
                }
            }
        }
        let need = self.needed(js.seq);
        match self.refs.get(&need).copied() {
            Some(r) => self.compute(&js, &r),
            None => self.pending = Some(js),
        }
    }

    fn compute(&mut self, js: &JointState, r: &Reference) {
        match self.core.step(js, r, &mut self.tau) {
            Ok(ee) => {
                let cmd = TorqueCommand {
                    t: js.t,
                    seq: js.seq,
                    tau: self.tau.clone(),
                };
                self.torque_out.put(&cmd);
                self.answered = Some(cmd);
                // In lockstep EE state 0 went out before the step.
                if !(self.lockstep && js.seq == 0) {
                    self.ee_out.put(&ee);
                    self.last_ee = Some(ee);
                }
                if self.lockstep {
                    let need = self.needed(js.seq);
                    self.refs = self.refs.split_off(&need);
                }
            }
            Err(e) => tracing::warn!("controller step at seq {} failed: {e}", js.seq),
        }
    }

    fn on_reference(&mut self, r: Reference) {
        if !self.lockstep {
            if self
                .reference
                .is_none_or(|old| r.t >= old.t || old.horizon_id == 0)
            {
                self.reference = Some(r);
            }
            return;
        }
        self.refs.insert(us(r.t), r);
        if let Some(js) = self.pending.take() {
            let need = self.needed(js.seq);
            match self.refs.get(&need).copied() {
                Some(r) => self.compute(&js, &r),
                None => self.pending = Some(js),
            }
        }
    }
}

pub fn run(a: Args) -> i32 {
    const NAME: &str = "controller";
    let (keys, params) = match a.peer.start(NAME) {
        Ok(kp) => kp,
        Err(code) => return code,
    };
    let model = match params.robot.load() {
        Ok(m) => m,
        Err(e) => return bad_input(NAME, e),
    };
    let dof = model.dof();
    let core = match Controller::new(&params.controller, model) {
        Ok(c) => c,
        Err(e) => return bad_input(NAME, format!("controller: {e}")),
    };
    let session = match a.peer.zenoh.open() {
        Ok(s) => s,
        Err(e) => return bad_input(NAME, e),
    };
    let result = (|| -> Result<(), String> {
        let state = Arc::new(Mutex::new(State {
            core,
            sched: params.schedule(),
            lockstep: a.peer.time == TimeMode::Sim,
            refs: BTreeMap::new(),
            reference: None,
            pending: None,
            answered: None,
            last_ee: None,
            tau: vec![0.0; dof],
            ee_out: Out::new(&session, keys.ee_state())?,
            torque_out: Out::new(&session, keys.torque())?,
        }));
        let _r = subscribe_state::<Reference, _>(&session, keys.reference(), &state, |s, m| {
            s.on_reference(m)
        })?;
        let _j = subscribe_state::<JointState, _>(&session, keys.joint_state(), &state, |s, m| {
            s.on_joint(m)
        })?;
        let _token = ready_token(&session, &keys, NAME)?;
        Stop::new(a.peer.exit_on_stdin_close).wait();
        Ok(())
    })();
    match result {
        Ok(()) => 0,
        Err(e) => failure(NAME, e),
    }
}
