//! `dtp`: one command for planning, simulating, inspecting and running the
//! disturbance-aware trajectory planner. The commands are defined in the
//! `dtp` library (`dtp::Cli`), one module each; this file only dispatches.

use clap::Parser;

/// Counts allocations while `dtp bench` asks (its codec rows); otherwise
/// the system allocator behind one relaxed atomic load.
#[global_allocator]
static ALLOC: dtp::bench::alloc::Counting = dtp::bench::alloc::Counting;

fn main() {
    dtp_peer::session::size_zenoh_runtime();
    std::process::exit(dtp::dispatch(dtp::Cli::parse()));
}
