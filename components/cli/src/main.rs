//! `dtp`: one command for planning, simulating, inspecting and running the
//! disturbance-aware trajectory planner. Each subcommand lives in its own
//! module of the `dtp` library; this file only dispatches.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "dtp", version, about = "Disturbance-aware MPC trajectory planning (Paparusso et al.)")]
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
}

fn main() {
    let cli = Cli::parse();
    let code = match cli.command {
        Command::Plan(a) => dtp::plan_cmd::run(a),
        Command::Scenario(a) => dtp::scenario::run(a),
        Command::Robot(a) => dtp::robot_cmd::run(a),
    };
    std::process::exit(code);
}
