//! The simulator's peer machine (it plays the arm's driver): everything the
//! sim peer decides, with no transport and no clock (see
//! `dtp_interfaces::machine`).
//!
//! - **Lockstep**: at start it publishes joint state 0 (and the clock); it
//!   steps each time the torque answering the current `seq` (and stamped
//!   with its time) arrives, and publishes the next state; a torque for any
//!   other step is dropped and counted. Without an answer for `resend`
//!   seconds (timer ticks) it publishes the current state again, so a peer
//!   that restarts mid-run is picked up.
//! - **Wall clock**: it steps at every tick (`dt`) and stamps joint states
//!   with the active time; scripted disturbance times are on the active
//!   clock too. A torque command is used only if it answers a joint state
//!   published at most `command_deadline` ago (so a stranger's or a stale
//!   command is refused). **Protective stop** ([`crate::stop`]): when the
//!   arm ran `torque_timeout` (in steps) past the newest joint state
//!   answered on time, or when `max_late` of the last `deadline_window`
//!   joint states are known to have had no on-time answer (the deadline
//!   monitor: an overloaded host; counted by joint state, so answers that
//!   arrive bunched are no miss), the arm brakes to rest with a bounded
//!   deceleration and holds its joints; it resumes only once the stream is
//!   on time again (at most `resume_max_late` of the last `resume_after`
//!   steps without an on-time command), blending from
//!   the brake's torque to the commands' over `resume_ramp` (a soft start).
//!   It starts in that stop too, until the controller's stream begins.
//! - It stops stepping at `until` (and, with `exit_at_until`, exits printing
//!   the final joint state).
//! - Health (`…/health/sim`): ok / stopped with the reason, drops, late
//!   commands.

use dtp_interfaces::health::{DropReason, HealthMonitor, HEALTH_PERIOD};
use dtp_interfaces::schedule::GRID_TOL;
use dtp_interfaces::{
    Action, Clock, Disturbance, Event, FaultKind, JointState, Machine, Msg, PeerState, TimeMode,
    Topic, TorqueCommand,
};
use dtp_interfaces::{Manifest, PeerId};
use serde::{Deserialize, Serialize};

use crate::stop::{ProtectiveStop, StopConfig};
use crate::Sim;

/// The sim's watchdogs and protective stop (wall clock); documented defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSafety {
    /// No valid torque command for this long → protective stop, s. Default
    /// 0.02 (Franka's 20 missed packets at 1 kHz).
    pub torque_timeout: f64,
    /// A command is on time if it answers a joint state published at most
    /// this long ago, s; older commands are refused. Default 0.003.
    pub command_deadline: f64,
    /// Steps the deadline monitor looks back over. Default 100 (0.1 s).
    pub deadline_window: u32,
    /// Steps without an on-time command, in the window, that stop the arm.
    /// Default 10.
    pub max_late: u32,
    /// Resume when at most `resume_max_late` of the last `resume_after`
    /// steps had no on-time command. Default 100.
    pub resume_after: u32,
    /// See `resume_after`. Default 2.
    pub resume_max_late: u32,
    /// On resuming, the torque is blended from the brake's to the commands'
    /// over this long, s (a soft start: the reference may be up to d_max
    /// away while the selector is locked, until the planner re-plans from the
    /// measured state). Default 0.5.
    pub resume_ramp: f64,
    /// A joint faster than its URDF velocity limit times this → protective
    /// stop (fault `joint_speed`): the loop has gone unstable, e.g. on a link
    /// too slow for the impedance loop. Default 1.0.
    pub speed_limit_scale: f64,
    /// This many joint-speed stops within `latch_window` latch the stop:
    /// the loop itself is unstable (a link too slow for it, a wrist too
    /// stiff for the controller's rate), so resuming on the same stream only
    /// spins the arm up again. The arm stays stopped, however good the stream
    /// looks, until the commands pause for `latch_silence` (a controller
    /// restart) and begin again on time (fault `latched`). Stops for silence
    /// or late commands do not count: a link or a host that recovers resumes
    /// the arm. 0: never latch. Default 3.
    pub latch_after: u32,
    /// See `latch_after`, s of sim time. Default 10.
    pub latch_window: f64,
    /// See `latch_after`, s. Default 0.25.
    pub latch_silence: f64,
    /// The brake.
    pub stop: StopConfig,
    /// Period of the health reports, s. Default 0.5.
    pub health_period: f64,
}

impl Default for SimSafety {
    fn default() -> Self {
        SimSafety {
            torque_timeout: 0.02,
            command_deadline: 0.003,
            deadline_window: 100,
            max_late: 10,
            resume_after: 100,
            resume_max_late: 2,
            resume_ramp: 0.5,
            speed_limit_scale: 1.0,
            latch_after: 3,
            latch_window: 10.0,
            latch_silence: 0.25,
            stop: StopConfig::default(),
            health_period: HEALTH_PERIOD,
        }
    }
}

impl SimSafety {
    pub fn validate(&self) -> Result<(), crate::SimError> {
        let bad = |field: &str, reason: &str| crate::SimError::InvalidConfig {
            field: format!("safety.sim.{field}"),
            reason: reason.into(),
        };
        for (f, v) in [
            ("torque_timeout", self.torque_timeout),
            ("command_deadline", self.command_deadline),
            ("resume_ramp", self.resume_ramp),
            ("speed_limit_scale", self.speed_limit_scale),
            ("latch_window", self.latch_window),
            ("latch_silence", self.latch_silence),
            ("health_period", self.health_period),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(f, "must be finite and > 0"));
            }
        }
        if self.deadline_window == 0 || self.max_late == 0 || self.max_late > self.deadline_window {
            return Err(bad("max_late", "needs 0 < max_late <= deadline_window"));
        }
        if self.resume_after == 0 || self.resume_after > self.deadline_window {
            return Err(bad(
                "resume_after",
                "needs 0 < resume_after <= deadline_window",
            ));
        }
        if self.resume_max_late >= self.max_late {
            return Err(bad("resume_max_late", "must be < max_late"));
        }
        self.stop.validate()
    }
}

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
    pub safety: SimSafety,
}

impl Default for SimPeerConfig {
    fn default() -> Self {
        SimPeerConfig {
            mode: TimeMode::Sim,
            until: f64::INFINITY,
            exit_at_until: false,
            resend: 0.5,
            safety: SimSafety::default(),
        }
    }
}

/// Publication times of recent joint states, by seq (ring buffer).
const RECENT: usize = 256;

/// What became of a published joint state (wall clock).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Answer {
    Pending,
    OnTime,
    Missed,
}

/// The sim peer machine.
pub struct SimMachine {
    core: Sim,
    cfg: SimPeerConfig,
    /// Joint state to answer (lockstep) / last published (real time).
    current: JointState,
    last_progress: f64,
    /// Lockstep: the command the last step was taken on (a copy of it is
    /// the controller's re-send or the transport's duplicate: nothing lost).
    taken: Option<TorqueCommand>,
    latest_tau: Vec<f64>,
    disturbances: Vec<Disturbance>,
    /// Active time minus simulator time (real time only).
    offset: f64,
    started: bool,
    health: HealthMonitor,
    // Wall clock: watchdogs.
    stop: ProtectiveStop,
    stop_tau: Vec<f64>,
    /// (seq, shell time, answer) of recent publications.
    published: [(u64, f64, Answer); RECENT],
    /// The newest joint state answered on time.
    last_on_time: Option<u64>,
    /// Deadline monitor, by joint state (so commands that arrive bunched
    /// but each on time are no miss): the states, within the window, known
    /// to have had no on-time answer (a late answer arrived, or a later
    /// state was answered first). Complete silence is the torque timeout's.
    misses: std::collections::VecDeque<u64>,
    /// The states, within `resume_after` of the newest answered on time,
    /// that were answered on time.
    on_time: std::collections::VecDeque<u64>,
    /// Resuming: the simulator time the ramp began.
    ramp_from: Option<f64>,
    /// Joint speed limits (URDF velocity limit × `speed_limit_scale`; ∞
    /// where the URDF gives none).
    speed_limits: Vec<f64>,
    /// Sim times of the joint-speed stops within `latch_window`.
    speed_stops: std::collections::VecDeque<f64>,
    /// Too many stops: stopped until the commands pause and begin again.
    latched: bool,
}

impl SimMachine {
    /// `disturbances` are scripted on the active clock (set on the core at
    /// start).
    pub fn new(core: Sim, cfg: SimPeerConfig, disturbances: &[Disturbance]) -> Self {
        let dof = core.model().dof();
        let window = cfg.safety.deadline_window.max(1) as usize;
        let latch = cfg.safety.latch_after as usize;
        let speed_limits = core
            .model()
            .joints()
            .iter()
            .map(|j| {
                if j.velocity_limit.is_finite() && j.velocity_limit > 0.0 {
                    j.velocity_limit * cfg.safety.speed_limit_scale
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        SimMachine {
            current: core.state().clone(),
            stop: ProtectiveStop::new(cfg.safety.stop, dof),
            stop_tau: vec![0.0; dof],
            health: HealthMonitor::new(PeerId::Sim, cfg.safety.health_period),
            core,
            cfg,
            last_progress: 0.0,
            taken: None,
            latest_tau: vec![0.0; dof],
            disturbances: disturbances.to_vec(),
            offset: 0.0,
            started: false,
            published: [(u64::MAX, f64::NEG_INFINITY, Answer::Pending); RECENT],
            last_on_time: None,
            misses: std::collections::VecDeque::with_capacity(window + 1),
            on_time: std::collections::VecDeque::with_capacity(window + 1),
            ramp_from: None,
            speed_limits,
            speed_stops: std::collections::VecDeque::with_capacity(latch + 1),
            latched: false,
        }
    }

    /// The simulator core (for inspection).
    pub fn core(&self) -> &Sim {
        &self.core
    }

    /// ok, or stopped (protective stop).
    pub fn state(&self) -> PeerState {
        self.health.state()
    }

    fn lockstep(&self) -> bool {
        self.cfg.mode.lockstep()
    }

    fn at_until(&self) -> bool {
        self.current.t >= self.cfg.until - 1e-12
    }

    fn publish(&mut self, now: f64, out: &mut Vec<Action>) {
        if self.lockstep() {
            out.push(Action::Publish(Msg::Clock(Clock { t: self.current.t })));
        } else {
            let seq = self.current.seq;
            self.published[seq as usize % RECENT] = (seq, now, Answer::Pending);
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
            // Braked and holding until the controller's stream begins.
            let st = self.core.state().clone();
            self.stop.engage(st.t, &st.q, &st.qd);
            self.health.begin(
                PeerState::Stopped,
                FaultKind::TorqueTimeout,
                now,
                "holding until the first torque command",
            );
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
            self.publish(now, out);
        }
    }

    fn on_torque(&mut self, now: f64, cmd: TorqueCommand, out: &mut Vec<Action>) {
        if !self.started {
            return;
        }
        if !self.lockstep() {
            // Only a command the core can take, answering a recent state.
            let dof = self.latest_tau.len();
            if cmd.tau.len() != dof || cmd.tau.iter().any(|v| !v.is_finite()) {
                self.health.dropped(DropReason::Refused);
                out.push(Action::warn(format!(
                    "torque refused: {} values (expected {dof}) or a non-finite one",
                    cmd.tau.len()
                )));
                return;
            }
            let slot = cmd.seq as usize % RECENT;
            let (seq, at, answer) = self.published[slot];
            if seq != cmd.seq
                || (cmd.t - self.offset - cmd.seq as f64 * self.core.dt()).abs() > 1e-5
            {
                self.health.dropped(DropReason::Refused);
                return; // answers no joint state of ours
            }
            if answer != Answer::Pending {
                // A duplicate, or an answer overtaken by a newer one.
                self.health.dropped(DropReason::OutOfOrder);
                return;
            }
            if now - at > self.cfg.safety.command_deadline {
                self.miss(cmd.seq);
                self.health.dropped(DropReason::OutOfOrder);
                return;
            }
            // The states between the previous on-time answer and this one
            // got none.
            let window = u64::from(self.cfg.safety.deadline_window);
            if let Some(prev) = self.last_on_time.filter(|&p| p < cmd.seq) {
                for s in (prev + 1).max(cmd.seq.saturating_sub(window))..cmd.seq {
                    self.miss(s);
                }
            }
            self.published[slot].2 = Answer::OnTime;
            let newest = self.last_on_time.map_or(cmd.seq, |p| p.max(cmd.seq));
            self.last_on_time = Some(newest);
            let recent = u64::from(self.cfg.safety.resume_after);
            self.on_time.retain(|&m| m + recent > newest);
            self.on_time.push_back(cmd.seq);
            self.latest_tau.copy_from_slice(&cmd.tau);
            return;
        }
        if self.taken.as_ref() == Some(&cmd) {
            return; // a copy of the command already stepped on
        }
        if cmd.seq != self.current.seq || (cmd.t - self.current.t).abs() > GRID_TOL {
            // An answer to another step: an older one, or not for us.
            let why = if cmd.seq < self.current.seq {
                DropReason::OutOfOrder
            } else {
                DropReason::OutOfStep
            };
            self.health.dropped(why);
            return;
        }
        if self.step(now, &cmd.tau, out) {
            self.taken = Some(cmd);
            self.publish(now, out);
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
                self.health.dropped(DropReason::Refused);
                out.push(Action::warn(format!("disturbance refused: {e}")));
            }
        }
    }

    /// Records that joint state `s` had no on-time answer (once per state).
    fn miss(&mut self, s: u64) {
        let slot = &mut self.published[s as usize % RECENT];
        if slot.0 != s || slot.2 != Answer::Pending {
            return;
        }
        slot.2 = Answer::Missed;
        self.health.deadline_missed();
        let window = u64::from(self.cfg.safety.deadline_window);
        self.misses.retain(|&m| m + window > s);
        self.misses.push_back(s);
    }

    /// Deadline monitor and watchdog, once per wall-clock step: whether the
    /// arm must be (or stay) stopped.
    fn watch(&mut self, out: &mut Vec<Action>) {
        let s = self.cfg.safety;
        let window = u64::from(s.deadline_window);
        let newest = self.current.seq;
        self.misses.retain(|&m| m + window > newest);
        let late_count = self.misses.len() as u32;
        let recent = u64::from(s.resume_after);
        let stream_ok = self.on_time.len() as u64 + u64::from(s.resume_max_late) >= recent;
        // Silence is counted in steps the arm ran: a stall of the sim's own
        // loop (it did not step, so nothing could answer) is not the
        // controller's.
        let dt = self.core.dt();
        let silent = self
            .last_on_time
            .is_none_or(|on| newest.saturating_sub(on) as f64 * dt > s.torque_timeout + 1e-9);
        let qd = &self.core.state().qd;
        let overspeed = qd
            .iter()
            .zip(&self.speed_limits)
            .position(|(v, lim)| v.abs() > *lim);
        let fault = if silent {
            Some(FaultKind::TorqueTimeout)
        } else if late_count >= s.max_late {
            Some(FaultKind::DeadlineMissed)
        } else if overspeed.is_some() {
            Some(FaultKind::JointSpeed)
        } else {
            None
        };
        let braking = self.stop.engaged() && self.ramp_from.is_none();
        if self.latched {
            // Released only by a pause in the commands; then it resumes as
            // any stop does, on an on-time stream begun after the pause.
            let paused = self
                .last_on_time
                .is_none_or(|on| newest.saturating_sub(on) as f64 * dt >= s.latch_silence - 1e-9);
            if !paused {
                return;
            }
            self.latched = false;
            self.speed_stops.clear();
            self.on_time.clear();
            out.push(Action::info(format!(
                "latch cleared: no command for {} ms; resuming on an on-time stream",
                s.latch_silence * 1e3
            )));
        }
        match (braking, fault) {
            (false, Some(kind)) => {
                self.ramp_from = None;
                if kind == FaultKind::JointSpeed {
                    // The commands themselves drove the arm too fast: resume
                    // only on a fresh stream begun after the stop.
                    self.on_time.clear();
                }
                let st = self.core.state().clone();
                self.stop.engage(st.t, &st.q, &st.qd);
                let (late, window) = (late_count, s.deadline_window);
                if s.latch_after > 0 && kind == FaultKind::JointSpeed {
                    self.speed_stops.retain(|&t0| t0 > st.t - s.latch_window);
                    self.speed_stops.push_back(st.t);
                    if self.speed_stops.len() >= s.latch_after as usize {
                        self.latched = true;
                        let n = self.speed_stops.len();
                        self.health.enter(
                            PeerState::Stopped,
                            FaultKind::Latched,
                            self.current.t,
                            || {
                                format!(
                                    "{n} joint-speed stops within {} s (joint {}; an unstable loop): latched; \
                                     it resumes after the commands pause for {} ms (restart the controller)",
                                    s.latch_window,
                                    overspeed.unwrap_or(0),
                                    s.latch_silence * 1e3
                                )
                            },
                            out,
                        );
                        return;
                    }
                }
                self.health.enter(
                    PeerState::Stopped,
                    kind,
                    self.current.t,
                    || match kind {
                        FaultKind::TorqueTimeout => format!(
                            "no valid torque command for {} ms: protective stop",
                            s.torque_timeout * 1e3
                        ),
                        FaultKind::JointSpeed => format!(
                            "joint {} faster than its limit: protective stop",
                            overspeed.unwrap_or(0)
                        ),
                        _ => format!(
                            "{late} of the last {window} steps without an on-time command: protective stop"
                        ),
                    },
                    out,
                );
            }
            (true, None) if stream_ok => {
                self.ramp_from = Some(self.core.state().t);
                self.misses.clear();
                self.health.ok(self.current.t, out);
            }
            _ => {}
        }
    }

    fn on_tick(&mut self, now: f64, out: &mut Vec<Action>) {
        if !self.started {
            return;
        }
        if !self.lockstep() {
            if !self.at_until() {
                self.watch(out);
            }
            let stepped = if self.stop.engaged() {
                let mut tau = std::mem::take(&mut self.stop_tau);
                let r = self.stop.torque(&mut self.core, &mut tau);
                // Resuming: blend from the brake to the commands.
                if let Some(t0) = self.ramp_from {
                    let s = ((self.core.state().t - t0) / self.cfg.safety.resume_ramp).min(1.0);
                    for (b, c) in tau.iter_mut().zip(&self.latest_tau) {
                        *b += s * (c - *b);
                    }
                    if s >= 1.0 {
                        self.ramp_from = None;
                        self.stop.release();
                    }
                }
                let stepped = match r {
                    Ok(()) => self.step(now, &tau, out),
                    Err(e) => {
                        out.push(Action::warn(format!("protective stop: {e}")));
                        false
                    }
                };
                self.stop_tau = tau;
                stepped
            } else {
                // Borrow the torque out and back: no allocation per step.
                let tau = std::mem::take(&mut self.latest_tau);
                let stepped = self.step(now, &tau, out);
                self.latest_tau = tau;
                stepped
            };
            if stepped {
                self.publish(now, out);
            }
            self.health.publish_if_due(now, self.current.t, out);
            return;
        }
        self.health.publish_if_due(now, self.current.t, out);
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
            self.publish(now, out);
        }
    }
}

impl Machine for SimMachine {
    fn manifest(&self) -> Manifest {
        Manifest {
            peer: PeerId::Sim,
            subscribes: &[Topic::Torque, Topic::Disturbance],
            publishes: &[Topic::JointState, Topic::Clock, Topic::Health],
            serves: &[],
            asks: &[],
            tick_period: Some(if self.lockstep() {
                (self.cfg.resend.max(1e-3) / 4.0).min(self.cfg.safety.health_period)
            } else {
                self.core.dt()
            }),
        }
    }

    fn drop_when_congested(&self) -> bool {
        !self.lockstep()
    }

    fn handle(&mut self, now: f64, event: Event, out: &mut Vec<Action>) {
        match event {
            Event::Start => self.start(now, out),
            Event::Message(Msg::Torque(cmd)) => self.on_torque(now, cmd, out),
            Event::Message(Msg::Disturbance(d)) => self.on_disturbance(d, out),
            Event::Tick => self.on_tick(now, out),
            Event::Malformed(_) => self.health.dropped(DropReason::Malformed),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests;
