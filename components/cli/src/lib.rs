//! The `dtp` command's subcommands, as a library so that system tests can call
//! them in-process. Exit codes: 0 success, 1 runtime failure, 2 bad input.

pub mod goal;
pub mod peer;
pub mod plan_cmd;
pub mod robot_cmd;
pub mod scenario;
pub mod up;
