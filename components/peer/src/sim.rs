//! `dtp sim`: the URDF arm simulator as a zenoh peer (the machine is
//! `dtp_sim::peer::SimMachine`).
//!
//! It waits until the peers named by `--wait-for` have declared their
//! liveliness tokens, then starts: in lockstep it publishes joint state 0
//! and the clock and steps on each torque answering the current `seq`
//! (re-publishing the state after `--resend-ms` without an answer); on the
//! wall clock it steps every `dt` with the newest torque.

use crate::shell::Options;
use crate::{exit, PeerArgs, PeerError, TimeMode};
use dtp_interfaces::PeerId;
use dtp_params::Params;
use dtp_sim::peer::{SimMachine, SimPeerConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
    #[command(flatten)]
    pub sim: SimFlags,
}

/// The simulator's own flags (`dtp sim`, `dtp arm`).
#[derive(Debug, Clone, clap::Args)]
pub struct SimFlags {
    /// Peers to wait for before the first step (comma separated; `none` to
    /// start at once; `a+b` for peers in one process, such as
    /// `planner+selector+controller` for one `dtp arm`). Default:
    /// controller,selector,planner in lockstep, controller in real time.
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

impl SimFlags {
    /// The machine and its shell options for these flags.
    pub fn machine(
        &self,
        params: &Params,
        time: TimeMode,
    ) -> Result<(SimMachine, Options), PeerError> {
        if self.until.is_some_and(|u| !u.is_finite()) {
            return Err(PeerError::flag("--until", "must be finite"));
        }
        let lockstep = time.lockstep();
        let cfg = SimPeerConfig {
            mode: time,
            until: self.until.unwrap_or(f64::INFINITY),
            exit_at_until: self.exit_at_until,
            resend: self.resend_ms.max(1) as f64 * 1e-3,
            safety: params.safety.sim,
        };
        let machine = dtp_params::machines::sim(params, cfg)?;
        let wait_for = match &self.wait_for {
            Some(v) if v.iter().any(|s| s == "none") => Vec::new(),
            Some(v) => v.clone(),
            None if lockstep => [PeerId::Controller, PeerId::Selector, PeerId::Planner]
                .map(|p| p.name().to_string())
                .to_vec(),
            None => vec![PeerId::Controller.name().to_string()],
        };
        let opts = Options {
            wait_for,
            ..Options::default()
        };
        Ok((machine, opts))
    }
}

pub fn run(a: Args) -> i32 {
    exit(PeerId::Sim.name(), serve(&a))
}

fn serve(a: &Args) -> Result<i32, PeerError> {
    let (keys, params) = a.peer.start()?;
    let (machine, opts) = a.sim.machine(&params, a.peer.time)?;
    a.peer.serve(&keys, machine, &opts)
}
