//! MPC planner core of dtp (paper Secs. III and IV-B), transport-free.
//!
//! - [`model`]: the first-order-hold triple integrator (eqs. 1–4);
//! - [`qp`]: the fixed-final-time horizon QP (eqs. 5–10), solved per axis by
//!   the first of these methods that succeeds, Clarabel last;
//! - [`kkt`]: its exact fast path when no bound is active;
//! - [`active_set`]: the exact dual active-set method (with its KKT
//!   certificate) that answers when bounds are active;
//! - [`cases`]: the standard benchmark problems, one set per kind of bound;
//! - [`strategy`]: the planning strategy (eqs. 15–20), the computation-time
//!   estimator and the paper's baseline scheme;
//! - [`peer`]: the planner's peer machine (lockstep windows, goals, restarts);
//! - [`tmin`]: the shortest feasible final time (the paper's future work).
//!
//! Time is always passed in; nothing here reads a clock or touches a network.

// Index loops mirror the equations (x_i[c], axis ax) in this numeric code.
#![allow(clippy::needless_range_loop)]

pub mod active_set;
pub mod cases;
mod dense;
pub mod kkt;
pub mod model;
pub mod peer;
pub mod qp;
pub mod strategy;
pub mod tmin;

pub use qp::{
    ExportedQp, HorizonProblem, HorizonSolver, Limits, Methods, QpError, SolveMethod, SolveReport,
    SolveStatus, Weights,
};
pub use strategy::{
    AcceptedGoal, AngularLimits, ComputationTimeEstimator, GoalRejection, PlanStatus, PlanStep,
    Planner, PlannerConfig, PlannerError, Scheme,
};
pub use tmin::{MinTimeConfig, MinTimeError, MinTimeReport, MinTimeSolver};
