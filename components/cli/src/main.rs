//! `dtp`: one command for planning, simulating, inspecting and running the
//! disturbance-aware trajectory planner. Each subcommand lives in its own
//! module of the `dtp` library; this file only dispatches.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "dtp",
    version,
    about = "Disturbance-aware MPC trajectory planning (Paparusso et al.)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve one MPC horizon: JSON problem on stdin, JSON horizon on stdout.
    Plan(dtp::plan_cmd::Args),
    /// Run a scenario of the paper's Sec. V in one process, in simulated time.
    Scenario(dtp::scenario::Args),
    /// Inspect a URDF model: dynamics, kinematics and Jacobian at a state.
    Robot(dtp::robot_cmd::Args),
    /// Zenoh peer: the MPC planner.
    Planner(dtp::peer::planner::Args),
    /// Zenoh peer: the target selector.
    Selector(dtp::peer::selector::Args),
    /// Zenoh peer: the Cartesian impedance controller.
    Controller(dtp::peer::controller::Args),
    /// Zenoh peer: the URDF arm simulator.
    Sim(dtp::peer::sim::Args),
    /// Start the four peers on loopback, run a scenario, print the summary.
    Up(dtp::up::Args),
    /// Send a goal to the running planner.
    Goal(dtp::goal::Args),
    /// Print the keys and message schemas (`--json` for machines).
    Interfaces(dtp::peer::describe::Args),
    /// Measure the 1 kHz sim -> controller -> sim loop over zenoh.
    BenchLoop(dtp::peer::bench::Args),
}

fn main() {
    let cli = Cli::parse();
    let code = match cli.command {
        Command::Plan(a) => dtp::plan_cmd::run(a),
        Command::Scenario(a) => dtp::scenario::run(a),
        Command::Robot(a) => dtp::robot_cmd::run(a),
        Command::Planner(a) => dtp::peer::planner::run(a),
        Command::Selector(a) => dtp::peer::selector::run(a),
        Command::Controller(a) => dtp::peer::controller::run(a),
        Command::Sim(a) => dtp::peer::sim::run(a),
        Command::Up(a) => dtp::up::run(a),
        Command::Goal(a) => dtp::goal::run(a),
        Command::Interfaces(a) => dtp::peer::describe::run(a),
        Command::BenchLoop(a) => dtp::peer::bench::run(a),
    };
    std::process::exit(code);
}
