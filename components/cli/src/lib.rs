//! The `dtp` command's subcommands, one module each, as a library so that
//! system tests can call them in-process. The peers themselves
//! (`dtp planner|selector|controller|sim`) are `dtp_peer`'s. Exit codes: 0
//! success, 1 runtime failure, 2 bad input.

pub mod goal;
pub mod interfaces_cmd;
pub mod plan_cmd;
pub mod record_cmd;
pub mod replay_cmd;
pub mod report_cmd;
pub mod robot_cmd;
pub mod scenario_cmd;
pub mod status;
pub mod up;
pub mod view_cmd;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "dtp",
    version,
    about = "Disturbance-aware MPC trajectory planning (Paparusso et al.)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Solve one MPC horizon: JSON problem on stdin, JSON horizon on stdout.
    Plan(plan_cmd::Args),
    /// Run a scenario of the paper's Sec. V in one process, in simulated time.
    Scenario(crate::scenario_cmd::Args),
    /// Inspect a URDF model: dynamics, kinematics and Jacobian at a state.
    Robot(crate::robot_cmd::Args),
    /// Zenoh peer: the MPC planner.
    Planner(dtp_peer::planner::Args),
    /// Zenoh peer: the target selector.
    Selector(dtp_peer::selector::Args),
    /// Zenoh peer: the Cartesian impedance controller.
    Controller(dtp_peer::controller::Args),
    /// Zenoh peer: the URDF arm simulator.
    Sim(dtp_peer::sim::Args),
    /// Zenoh peers: one arm's four (planner, selector, controller, sim) in
    /// one process on one session.
    Arm(dtp_peer::arm::Args),
    /// Start the four peers on loopback, run a scenario, print the summary.
    Up(crate::up::Args),
    /// Send a goal to the running planner.
    Goal(crate::goal::Args),
    /// Print the keys and message schemas (`--json` for machines).
    Interfaces(crate::interfaces_cmd::Args),
    /// The health of a running system: each peer's state, last fault, drops.
    Status(status::Args),
    /// Record a running system into an MCAP file (until Ctrl-C or --until).
    Record(crate::record_cmd::Args),
    /// Summary, trace and plots of a recording (as `dtp up` writes them).
    Report(crate::report_cmd::Args),
    /// Republish a recording with its original timing (under `replay/` by default).
    Replay(crate::replay_cmd::Args),
    /// Serve a running system live to Foxglove (WebSocket, ws://HOST:8765).
    View(crate::view_cmd::Args),
}

/// Runs the parsed command; returns the exit code.
pub fn dispatch(cli: Cli) -> i32 {
    match cli.command {
        Command::Plan(a) => plan_cmd::run(a),
        Command::Scenario(a) => scenario_cmd::run(a),
        Command::Robot(a) => robot_cmd::run(a),
        Command::Planner(a) => dtp_peer::planner::run(a),
        Command::Selector(a) => dtp_peer::selector::run(a),
        Command::Controller(a) => dtp_peer::controller::run(a),
        Command::Sim(a) => dtp_peer::sim::run(a),
        Command::Arm(a) => dtp_peer::arm::run(a),
        Command::Up(a) => up::run(a),
        Command::Goal(a) => goal::run(a),
        Command::Interfaces(a) => interfaces_cmd::run(a),
        Command::Status(a) => status::run(a),
        Command::Record(a) => record_cmd::run(a),
        Command::Report(a) => report_cmd::run(a),
        Command::Replay(a) => replay_cmd::run(a),
        Command::View(a) => view_cmd::run(a),
    }
}

/// A flag set by the first SIGINT or SIGTERM, for a command that stops
/// cleanly (closes its files) when asked; a second signal exits at once.
pub fn stop_on_signals() -> anyhow::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    use anyhow::Context;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first: exits if the flag is already set.
        signal_hook::flag::register_conditional_shutdown(sig, 1, stop.clone())
            .context("installing the signal handler")?;
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    Ok(stop)
}

/// The exit code of a command's outcome: 0, or the error printed after
/// `what` and 2 for [`BadInput`], 1 for anything else.
pub fn exit_code(what: &str, r: anyhow::Result<()>) -> i32 {
    match r {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("{what}: {e:#}");
            if e.is::<BadInput>() {
                2
            } else {
                1
            }
        }
    }
}

/// A bad flag, file or parameter (exit code 2); the text names it.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    /// clap's own consistency checks (duplicate flags, bad defaults) on the
    /// very `Cli` the binary parses; release builds do not run them.
    #[test]
    fn flags_are_consistent() {
        Cli::command().debug_assert();
    }

    /// `ZenohArgs::to_flags` gives back the same settings when parsed by a peer.
    #[test]
    fn zenoh_flags_round_trip() {
        let z = dtp_peer::session::ZenohArgs::loopback(Some(7447), &[7448, 7449]);
        let mut argv = vec!["dtp".to_string(), "controller".into()];
        argv.extend(z.to_flags());
        let Command::Controller(a) = Cli::try_parse_from(argv).unwrap().command else {
            panic!("parsed as another command")
        };
        assert_eq!(a.peer.zenoh.to_flags(), z.to_flags());
        let text = format!("{}", a.peer.zenoh.config().unwrap());
        assert!(text.contains("tcp/127.0.0.1:7448"), "{text}");
    }
}
