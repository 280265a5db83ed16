//! MPC planner core of dtp (paper Secs. III and IV-B), transport-free.
//!
//! - [`model`]: the first-order-hold triple integrator (eqs. 1–4);
//! - [`qp`]: the fixed-final-time horizon QP (eqs. 5–10), solved with Clarabel;
//! - [`kkt`]: its exact fast path when no bound is active;
//! - [`strategy`]: the planning strategy (eqs. 15–20), the computation-time
//!   estimator and the paper's baseline scheme;
//! - [`tmin`]: the shortest feasible final time (the paper's future work).
//!
//! Time is always passed in; nothing here reads a clock or touches a network.

// Index loops mirror the equations (x_i[c], axis ax) in this numeric code.
#![allow(clippy::needless_range_loop)]

pub mod kkt;
pub mod model;
pub mod qp;
pub mod strategy;
pub mod tmin;

pub use qp::{
    HorizonProblem, HorizonSolver, Limits, QpError, SolveMethod, SolveReport, SolveStatus, Weights,
};
pub use strategy::{
    ComputationTimeEstimator, GoalRejection, PlanStatus, PlanStep, Planner, PlannerConfig,
    PlannerError, Scheme,
};
pub use tmin::{MinTimeConfig, MinTimeError, MinTimeReport, MinTimeSolver};
