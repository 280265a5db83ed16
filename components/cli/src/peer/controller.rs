//! `dtp controller`: the Cartesian impedance controller as a zenoh peer.
//!
//! Subscribes to joint states and references; for every joint state it
//! publishes the measured EE state and then the torque answering its `seq`.
//! The work is done in the subscriber callbacks (the fastest path through
//! zenoh); in lockstep a joint state at a selector step waits, without
//! blocking, until the reference of that step arrives.

use std::sync::{Arc, Mutex};

use dtp_controller::Controller;
use dtp_interfaces::{EeState, JointState, Reference, TorqueCommand};

use super::link::{ready_token, subscribe, Out};
use super::params::Params;
use super::schedule::Schedule;
use super::{bad_input, failure, init_log, PeerArgs, Stop, TimeMode};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
}

struct State {
    core: Controller,
    sched: Schedule,
    lockstep: bool,
    reference: Option<Reference>,
    /// Lockstep: a joint state waiting for the reference of its step.
    pending: Option<JointState>,
    /// The last torque published, re-sent when the sim repeats a step.
    answered: Option<TorqueCommand>,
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
    fn on_joint(&mut self, js: JointState) {
        if let Some(a) = &self.answered {
            if a.seq == js.seq {
                // The sim repeated a step (it did not hear us): answer again.
                self.torque_out.put(a);
                return;
            }
        }
        let ee = match self.core.measure(&js) {
            Ok(ee) => ee,
            Err(e) => {
                tracing::warn!("joint state seq {} refused by the controller: {e}", js.seq);
                return;
            }
        };
        self.ee_out.put(&ee);
        if self.lockstep && self.sched.selector_due(js.seq) {
            let have = self.reference.as_ref().is_some_and(|r| r.t == js.t);
            if !have {
                self.pending = Some(js);
                return;
            }
        }
        self.compute(&js, &ee);
    }

    fn compute(&mut self, js: &JointState, ee: &EeState) {
        // Before the selector speaks, hold the first measured pose.
        let r = *self.reference.get_or_insert_with(|| hold(ee));
        match self.core.step(js, &r, &mut self.tau) {
            Ok(_) => {
                let cmd = TorqueCommand {
                    t: js.t,
                    seq: js.seq,
                    tau: self.tau.clone(),
                };
                self.torque_out.put(&cmd);
                self.answered = Some(cmd);
            }
            Err(e) => tracing::warn!("controller step at seq {} failed: {e}", js.seq),
        }
    }

    fn on_reference(&mut self, r: Reference) {
        if self.reference.is_some_and(|old| r.t < old.t) {
            return; // stale
        }
        self.reference = Some(r);
        if let Some(js) = self.pending.take() {
            if r.t == js.t {
                match self.core.measure(&js) {
                    Ok(ee) => self.compute(&js, &ee),
                    Err(e) => tracing::warn!("joint state refused: {e}"),
                }
            } else {
                self.pending = Some(js);
            }
        }
    }
}

pub fn run(a: Args) -> i32 {
    init_log();
    const NAME: &str = "controller";
    let keys = match a.peer.keys() {
        Ok(k) => k,
        Err(e) => return bad_input(NAME, e),
    };
    let params = match Params::load_or_default(a.peer.params.as_deref()) {
        Ok(p) => p,
        Err(e) => return bad_input(NAME, e),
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
            reference: None,
            pending: None,
            answered: None,
            tau: vec![0.0; dof],
            ee_out: Out::new(&session, keys.ee_state())?,
            torque_out: Out::new(&session, keys.torque())?,
        }));
        let s1 = state.clone();
        let _r = subscribe::<Reference, _>(&session, keys.reference(), move |r| {
            if let Ok(mut s) = s1.lock() {
                s.on_reference(r)
            }
        })?;
        let s2 = state.clone();
        let _j = subscribe::<JointState, _>(&session, keys.joint_state(), move |js| {
            if let Ok(mut s) = s2.lock() {
                s.on_joint(js)
            }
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
