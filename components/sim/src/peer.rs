//! The simulator's peer machine (it plays the arm's driver): everything the
//! sim peer decides, with no transport and no clock (see
//! `dtp_interfaces::machine`).
//!
//! - **Lockstep**: at start it publishes joint state 0 (and the clock); it
//!   steps each time the torque answering the current `seq` arrives, and
//!   publishes the next state. Without an answer for `resend` seconds (timer
//!   ticks) it publishes the current state again, so a peer that restarts
//!   mid-run is picked up.
//! - **Wall clock**: it steps at every tick (`dt`) with the newest valid
//!   torque (zero before the first) and stamps joint states with the active
//!   time; scripted disturbance times are on the active clock too.
//! - It stops stepping at `until` (and, with `exit_at_until`, exits printing
//!   the final joint state).

use dtp_interfaces::{
    Action, Clock, Disturbance, Event, JointState, Machine, Msg, TimeMode, Topic, TorqueCommand,
};

use crate::Sim;

/// How the sim peer runs (besides the core's [`crate::SimConfig`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SimPeerConfig {
    pub mode: TimeMode,
    /// Stop stepping at this simulated time, s.
    pub until: f64,
    /// Once at `until`, exit printing the final joint state (lockstep).
    pub exit_at_until: bool,
    /// Lockstep: publish the current joint state again after this long
    /// without an answer, s.
    pub resend: f64,
}

impl Default for SimPeerConfig {
    fn default() -> Self {
        SimPeerConfig {
            mode: TimeMode::Sim,
            until: f64::INFINITY,
            exit_at_until: false,
            resend: 0.5,
        }
    }
}

/// The sim peer machine.
pub struct SimMachine {
    core: Sim,
    cfg: SimPeerConfig,
    /// Joint state to answer (lockstep) / last published (real time).
    current: JointState,
    last_progress: f64,
    latest_tau: Vec<f64>,
    disturbances: Vec<Disturbance>,
    /// Active time minus simulator time (real time only).
    offset: f64,
    started: bool,
}

impl SimMachine {
    /// `disturbances` are scripted on the active clock (set on the core at
    /// start).
    pub fn new(core: Sim, cfg: SimPeerConfig, disturbances: &[Disturbance]) -> Self {
        let dof = core.model().dof();
        SimMachine {
            current: core.state().clone(),
            core,
            cfg,
            last_progress: 0.0,
            latest_tau: vec![0.0; dof],
            disturbances: disturbances.to_vec(),
            offset: 0.0,
            started: false,
        }
    }

    /// The simulator core (for inspection).
    pub fn core(&self) -> &Sim {
        &self.core
    }

    fn lockstep(&self) -> bool {
        self.cfg.mode.lockstep()
    }

    fn at_until(&self) -> bool {
        self.current.t >= self.cfg.until - 1e-12
    }

    fn publish(&self, out: &mut Vec<Action>) {
        if self.lockstep() {
            out.push(Action::Publish(Msg::Clock(Clock { t: self.current.t })));
        }
        out.push(Action::Publish(Msg::JointState(self.current.clone())));
    }

    fn step(&mut self, now: f64, tau: &[f64], out: &mut Vec<Action>) -> bool {
        if self.at_until() {
            return false;
        }
        match self.core.step(tau) {
            Ok(js) => {
                self.current.clone_from(js);
                if !self.lockstep() {
                    self.current.t += self.offset;
                }
                self.last_progress = now;
                true
            }
            Err(e) => {
                out.push(Action::warn(format!("sim step refused the torque: {e}")));
                false
            }
        }
    }

    fn start(&mut self, now: f64, out: &mut Vec<Action>) {
        self.started = true;
        self.last_progress = now;
        if !self.lockstep() {
            // The simulator counts from 0; the others see the active clock.
            self.offset = now - self.current.t;
            self.current.t += self.offset;
        }
        let off = self.offset;
        let shifted: Vec<Disturbance> = self
            .disturbances
            .iter()
            .map(|d| Disturbance {
                t_start: d.t_start - off,
                t_end: d.t_end - off,
                ..*d
            })
            .collect();
        if let Err(e) = self.core.set_disturbances(&shifted) {
            out.push(Action::warn(format!("disturbances: {e}")));
        }
        self.disturbances = shifted;
        if self.lockstep() {
            self.publish(out);
        }
    }

    fn on_torque(&mut self, now: f64, cmd: TorqueCommand, out: &mut Vec<Action>) {
        if !self.lockstep() {
            // Adopt only a command the core can take, so one bad message does
            // not stall the wall-clock loop (it keeps the previous torque).
            let dof = self.latest_tau.len();
            if cmd.tau.len() != dof || cmd.tau.iter().any(|v| !v.is_finite()) {
                out.push(Action::warn(format!(
                    "torque refused: {} values (expected {dof}) or a non-finite one",
                    cmd.tau.len()
                )));
                return;
            }
            self.latest_tau.copy_from_slice(&cmd.tau);
            return;
        }
        if !self.started || cmd.seq != self.current.seq {
            return; // an answer to an older step (duplicate)
        }
        if self.step(now, &cmd.tau, out) {
            self.publish(out);
        }
    }

    fn on_disturbance(&mut self, mut d: Disturbance, out: &mut Vec<Action>) {
        // Times arrive on the active clock; the core counts from its start.
        d.t_start -= self.offset;
        d.t_end -= self.offset;
        self.disturbances.push(d);
        match self.core.set_disturbances(&self.disturbances) {
            Ok(()) => out.push(Action::info(format!("disturbance added: {d:?}"))),
            Err(e) => {
                self.disturbances.pop();
                out.push(Action::warn(format!("disturbance refused: {e}")));
            }
        }
    }

    fn on_tick(&mut self, now: f64, out: &mut Vec<Action>) {
        if !self.started {
            return;
        }
        if !self.lockstep() {
            // Borrow the torque out and back: no allocation per step.
            let tau = std::mem::take(&mut self.latest_tau);
            let stepped = self.step(now, &tau, out);
            self.latest_tau = tau;
            if stepped {
                self.publish(out);
            }
            return;
        }
        if self.cfg.exit_at_until && self.at_until() {
            out.push(Action::Exit {
                code: 0,
                output: Some(serde_json::to_string(&self.current).unwrap_or_default()),
            });
            return;
        }
        if !self.at_until() && now - self.last_progress >= self.cfg.resend {
            out.push(Action::info(format!(
                "no torque for seq {}: publishing it again",
                self.current.seq
            )));
            self.last_progress = now;
            self.publish(out);
        }
    }
}

impl Machine for SimMachine {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::Torque, Topic::Disturbance]
    }

    fn publications(&self) -> &'static [Topic] {
        &[Topic::JointState, Topic::Clock]
    }

    fn tick_period(&self) -> Option<f64> {
        Some(if self.lockstep() {
            self.cfg.resend.max(1e-3) / 4.0
        } else {
            self.core.dt()
        })
    }

    fn handle(&mut self, now: f64, event: Event, out: &mut Vec<Action>) {
        match event {
            Event::Start => self.start(now, out),
            Event::Message(Msg::Torque(cmd)) => self.on_torque(now, cmd, out),
            Event::Message(Msg::Disturbance(d)) => self.on_disturbance(d, out),
            Event::Tick => self.on_tick(now, out),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests;
