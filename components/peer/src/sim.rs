//! `dtp sim`: the URDF arm simulator as a zenoh peer.
//!
//! Lockstep (`--time sim`): waits until the peers named by `--wait-for` have
//! declared their liveliness tokens, publishes joint state 0 and the clock,
//! then steps each time the torque answering the current `seq` arrives
//! (stepping happens in the torque callback: no thread hop on the 1 kHz
//! path). If no answer comes within `--resend-ms`, the current joint state is
//! published again, so a peer that restarts mid-run is picked up.
//!
//! Real time (`--time wall`): steps every `dt` of wall clock with the newest
//! torque (zero before the first) and stamps joint states with the active
//! wall time.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dtp_interfaces::{Clock, Disturbance, JointState, TorqueCommand};
use dtp_sim::Sim;
use zenoh::Wait;

use super::link::{peers_alive, ready_token, subscribe_state, Out};
use super::{bad_input, failure, pace, wall_now, PeerArgs, Stop, TimeMode};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
    /// Peers to wait for before the first step (comma separated; `none` to
    /// start at once). Default: controller,selector,planner in lockstep,
    /// controller in real time.
    #[arg(long, value_delimiter = ',')]
    pub wait_for: Option<Vec<String>>,
    /// Lockstep: re-publish the current joint state after this long without
    /// an answer, ms.
    #[arg(long, default_value_t = 500)]
    pub resend_ms: u64,
    /// Stop stepping at this simulated time, s (the peer keeps running).
    #[arg(long)]
    pub until: Option<f64>,
    /// With `--until`: once there, print the final joint state (JSON, one
    /// line) on stdout and exit 0.
    #[arg(long)]
    pub exit_at_until: bool,
}

struct State {
    core: Sim,
    /// Joint state to answer (lockstep) / last published (real time).
    current: JointState,
    last_progress: Instant,
    until: f64,
    latest_tau: Vec<f64>,
    disturbances: Vec<Disturbance>,
    /// Active time minus simulator time (real time only).
    offset: f64,
    js_out: Out<JointState>,
    clock_out: Out<Clock>,
    lockstep: bool,
}

impl State {
    fn publish(&self) {
        if self.lockstep {
            self.clock_out.put(&Clock { t: self.current.t });
        }
        self.js_out.put(&self.current);
    }

    fn step(&mut self, tau: &[f64]) -> bool {
        if self.current.t >= self.until - 1e-12 {
            return false;
        }
        match self.core.step(tau) {
            Ok(js) => {
                self.current = js.clone();
                if !self.lockstep {
                    self.current.t += self.offset;
                }
                self.last_progress = Instant::now();
                true
            }
            Err(e) => {
                tracing::warn!("sim step refused the torque: {e}");
                false
            }
        }
    }

    fn on_torque(&mut self, cmd: TorqueCommand) {
        if !self.lockstep {
            // Adopt only a command the core can take, so one bad message does
            // not stall the wall-clock loop (it keeps the previous torque).
            let dof = self.latest_tau.len();
            if cmd.tau.len() != dof || cmd.tau.iter().any(|v| !v.is_finite()) {
                tracing::warn!(
                    "torque refused: {} values (expected {dof}) or a non-finite one",
                    cmd.tau.len()
                );
                return;
            }
            self.latest_tau = cmd.tau;
            return;
        }
        if cmd.seq != self.current.seq {
            return; // an answer to an older step (duplicate)
        }
        if self.step(&cmd.tau) {
            self.publish();
        }
    }

    fn on_disturbance(&mut self, mut d: Disturbance) {
        // Times arrive on the active clock; the core counts from its start.
        d.t_start -= self.offset;
        d.t_end -= self.offset;
        self.disturbances.push(d);
        match self.core.set_disturbances(&self.disturbances) {
            Ok(()) => tracing::info!("disturbance added: {d:?}"),
            Err(e) => {
                self.disturbances.pop();
                tracing::warn!("disturbance refused: {e}");
            }
        }
    }
}

pub fn run(a: Args) -> i32 {
    const NAME: &str = "sim";
    let (keys, params) = match a.peer.start(NAME) {
        Ok(kp) => kp,
        Err(code) => return code,
    };
    if let Some(u) = a.until {
        if !u.is_finite() {
            return bad_input(NAME, "--until: must be finite");
        }
    }
    let model = match params.robot.load() {
        Ok(m) => m,
        Err(e) => return bad_input(NAME, e),
    };
    let mut cfg = params.sim.clone();
    if cfg.q0.is_empty() && model.dof() == dtp_robot::arm6::HOME_Q.len() {
        cfg.q0 = dtp_robot::arm6::HOME_Q.to_vec();
    }
    let dof = model.dof();
    let mut core = match Sim::new(&cfg, model) {
        Ok(c) => c,
        Err(e) => return bad_input(NAME, format!("sim: {e}")),
    };
    if let Err(e) = core.set_disturbances(&params.disturbances) {
        return bad_input(NAME, format!("disturbances: {e}"));
    }
    let lockstep = a.peer.time == TimeMode::Sim;
    let wait_for: Vec<String> = match &a.wait_for {
        Some(v) if v.iter().any(|s| s == "none") => Vec::new(),
        Some(v) => v.clone(),
        None if lockstep => vec!["controller".into(), "selector".into(), "planner".into()],
        None => vec!["controller".into()],
    };
    let session = match a.peer.zenoh.open() {
        Ok(s) => s,
        Err(e) => return bad_input(NAME, e),
    };
    let stop = Stop::new(a.peer.exit_on_stdin_close);
    let result = (|| -> Result<(), String> {
        let current = core.state().clone();
        let state = Arc::new(Mutex::new(State {
            core,
            current,
            last_progress: Instant::now(),
            until: a.until.unwrap_or(f64::INFINITY),
            latest_tau: vec![0.0; dof],
            disturbances: params.disturbances.clone(),
            offset: 0.0,
            js_out: Out::new(&session, keys.joint_state())?,
            clock_out: Out::new(&session, keys.clock())?,
            lockstep,
        }));
        let _t = subscribe_state::<TorqueCommand, _>(&session, keys.torque(), &state, |s, m| {
            s.on_torque(m)
        })?;
        let _d =
            subscribe_state::<Disturbance, _>(&session, keys.disturbance(), &state, |s, m| {
                s.on_disturbance(m)
            })?;
        let _token = ready_token(&session, &keys, NAME)?;
        // Start order does not matter: wait for the peers we need.
        let mut last_log = Instant::now();
        loop {
            if stop.is_set() {
                return Ok(());
            }
            let alive = peers_alive(&session, &keys, Duration::from_millis(500));
            let missing: Vec<&String> = wait_for.iter().filter(|p| !alive.contains(p)).collect();
            // Direct links too, so the first joint state finds every
            // subscriber (a lost one is re-sent anyway).
            // (Behind a router, the router is the one link that matters.)
            let linked = session.info().peers_zid().wait().count();
            let routed = session.info().routers_zid().wait().count() > 0;
            if missing.is_empty() && (routed || linked >= wait_for.len()) {
                break;
            }
            if last_log.elapsed() > Duration::from_secs(2) {
                tracing::warn!("waiting for {missing:?}");
                last_log = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if lockstep {
            if let Ok(mut s) = state.lock() {
                s.last_progress = Instant::now();
                s.publish();
            }
            let resend = Duration::from_millis(a.resend_ms.max(1));
            while !stop.is_set() {
                std::thread::sleep(resend / 4);
                if let Ok(mut s) = state.lock() {
                    if a.exit_at_until && s.current.t >= s.until - 1e-12 {
                        println!("{}", serde_json::to_string(&s.current).unwrap_or_default());
                        stop.set();
                        break;
                    }
                    if s.current.t < s.until - 1e-12 && s.last_progress.elapsed() >= resend {
                        tracing::info!("no torque for seq {}: publishing it again", s.current.seq);
                        s.last_progress = Instant::now();
                        s.publish();
                    }
                }
            }
        } else {
            if let Ok(mut s) = state.lock() {
                s.offset = wall_now(a.peer.epoch) - s.current.t;
                s.current.t += s.offset;
                let off = s.offset;
                let shifted: Vec<Disturbance> = params
                    .disturbances
                    .iter()
                    .map(|d| Disturbance {
                        t_start: d.t_start - off,
                        t_end: d.t_end - off,
                        ..*d
                    })
                    .collect();
                // Scripted disturbances are on the active clock too.
                if let Err(e) = s.core.set_disturbances(&shifted) {
                    tracing::warn!("disturbances: {e}");
                }
                s.disturbances = shifted;
            }
            let period = Duration::from_secs_f64(params.timing.dt);
            pace(period, &stop, || {
                if let Ok(mut s) = state.lock() {
                    // Borrow the torque out and back: no allocation per step.
                    let tau = std::mem::take(&mut s.latest_tau);
                    let stepped = s.step(&tau);
                    s.latest_tau = tau;
                    if stepped {
                        s.publish();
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
