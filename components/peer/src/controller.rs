//! `dtp controller`: the Cartesian impedance controller as a zenoh peer (the
//! machine is `dtp_controller::peer::ControllerMachine`).
//!
//! Subscribes to joint states and references; for every joint state it
//! publishes the torque answering its `seq`, then the measured EE state. The
//! work is done in the subscriber callbacks (the fastest path through zenoh).

use crate::shell::Options;
use crate::{exit, PeerArgs, PeerError};
use dtp_interfaces::PeerId;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
}

pub fn run(a: Args) -> i32 {
    exit(PeerId::Controller.name(), serve(&a))
}

fn serve(a: &Args) -> Result<i32, PeerError> {
    let (keys, params) = a.peer.start()?;
    let machine = dtp_params::machines::controller(&params, a.peer.time)?;
    a.peer.serve(&keys, machine, &Options::default())
}
