//! `dtp-bench`: the benchmark table (`dtp-bench [--quick] …`) and the 1 kHz
//! loop's latency (`dtp-bench loop …`). Runs the `dtp` binary beside it.

use clap::{Parser, Subcommand};

/// Counts allocations while the codec rows ask; otherwise the system
/// allocator behind one relaxed atomic load.
#[global_allocator]
static ALLOC: dtp_bench::alloc::Counting = dtp_bench::alloc::Counting;

#[derive(Parser)]
#[command(
    name = "dtp-bench",
    version,
    about = "Every hot path of dtp against the tools a user would otherwise pick: one table, bench.json",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Sub>,
    #[command(flatten)]
    table: dtp_bench::Args,
}

#[derive(Subcommand)]
enum Sub {
    /// Measure the 1 kHz sim -> controller -> sim loop over zenoh.
    Loop(dtp_bench::bench_loop::Args),
}

fn main() {
    dtp_peer::session::size_zenoh_runtime();
    let cli = Cli::parse();
    std::process::exit(match cli.command {
        Some(Sub::Loop(a)) => dtp_bench::bench_loop::run(a),
        None => dtp_bench::run(cli.table),
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    /// clap's own consistency checks on the very `Cli` the binary parses.
    #[test]
    fn flags_are_consistent() {
        Cli::command().debug_assert();
    }
}
