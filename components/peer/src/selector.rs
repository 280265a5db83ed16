//! `dtp selector`: the target selector as a zenoh peer (the machine is
//! `dtp_selector::peer::SelectorMachine`).
//!
//! Subscribes to horizons, planner status, EE states and the active goal;
//! publishes the lock state and the reference at every selector tick;
//! answers queries for its newest lock state and the active goal (a
//! restarted planner asks them). On start it asks the planner for its newest
//! horizon (waiting up to 3 s for the planner to be there), so a selector
//! that starts late or restarts picks it up at once.

use crate::shell::Options;
use crate::{exit, PeerArgs, PeerError};
use dtp_interfaces::PeerId;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub peer: PeerArgs,
}

pub fn run(a: Args) -> i32 {
    exit(PeerId::Selector.name(), serve(&a))
}

fn serve(a: &Args) -> Result<i32, PeerError> {
    let (keys, params) = a.peer.start()?;
    let machine = dtp_params::machines::selector(&params, a.peer.time)?;
    a.peer.serve(&keys, machine, &options())
}

/// Its start-up ask for the newest horizon waits up to 3 s for the planner
/// and 1 s for the answer.
pub fn options() -> Options {
    Options {
        ask_timeout: Some(std::time::Duration::from_secs(1)),
        ask_owner: Some((PeerId::Planner.name(), std::time::Duration::from_secs(3))),
        ..Options::default()
    }
}
