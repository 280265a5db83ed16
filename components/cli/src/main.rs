//! `dtp`: one command for planning, simulating, inspecting and running the
//! disturbance-aware trajectory planner. The commands are defined in the
//! `dtp` library (`dtp::Cli`), one module each; this file only dispatches.

use clap::Parser;

fn main() {
    dtp_peer::session::size_zenoh_runtime();
    std::process::exit(dtp::dispatch(dtp::Cli::parse()));
}
