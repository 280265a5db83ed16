//! `dtp planner`: the MPC planner as a zenoh peer (the machine is
//! `dtp_planner::peer::PlannerMachine`).
//!
//! Publishes horizons, one status per run and `goal/active`; answers goal
//! queries (accepted/rejected + reason) and queries on the horizon key (the
//! newest horizon, for late joiners). On the wall clock it runs at
//! `timing.planner_hz` in this process's timer thread, so a slow solve never
//! stalls the selector or the controller (other processes).

use crate::shell::Options;
use crate::{exit, PeerArgs, PeerError};
use dtp_interfaces::PeerId;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
}

pub fn run(a: Args) -> i32 {
    exit(PeerId::Planner.name(), serve(&a))
}

fn serve(a: &Args) -> Result<i32, PeerError> {
    let (keys, params) = a.peer.start()?;
    let machine = dtp_params::machines::planner(&params, a.peer.time)?;
    a.peer.serve(&keys, machine, &Options::default())
}
