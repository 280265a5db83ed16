//! The planning strategy of the paper's Sec. IV-B (eqs. 15–20) around the
//! horizon QP, the moving-average computation-time estimator, and the
//! baseline scheme of Sec. V-A for comparison.
//!
//! One [`Planner::plan`] call is one MPC execution at time `t̄_k`, with the
//! measured end-effector state and the selector's locking report sampled at
//! that time. The returned horizon becomes available to the selector after the
//! computation time, which the caller measures (or, in simulated time, models)
//! and reports back with [`Planner::record_computation_time`].
//!
//! **Proposed scheme.**
//! - First run of a goal: `x_{0,0}` = measured state, `t_{0,0} = t̄ + t_ct`,
//!   `t_{0,N} = t_f` (eq. 18).
//! - Locking inactive: `t_{k,0} = t̄_k + t_ct^k` (15); `x_{k,0}` interpolated
//!   from the previous horizon at `t_{k,0} − t_cum^{k−1}` (16);
//!   `t_{k,N} = t_{k−1,N} + t_cum^{k−1}` (17, read with `k−1`: the extracted
//!   text's `t_{k,N−1}` is a typo).
//! - Locking active: `x_{k,0}` = measured state (19), `t_{k,0}` from (15),
//!   `t_{k,N}` from (20) with the smallest per-axis `v_max`.
//! - Infeasible while unlocked: keep the last horizon (nothing published).
//!   Infeasible while locked: publish a `Hold` horizon at the measured position
//!   and stop planning until a new goal arrives.
//! - **Stop rule**: when locking is inactive and the new horizon would be
//!   shorter than `min_horizon` (default 0.2 s, one MPC period), the planner
//!   does not re-plan; the last horizon runs out to the target. When locked, a
//!   horizon from (20) is never shorter than `min_horizon`.
//!
//! **Baseline** ([15] with closed-loop initialisation): every run starts from
//! the measured state with the fixed final time `t_f`; the selector does not
//! lock (`SelectorConfig::locking = false`) and nothing shifts `t_N`.

use dtp_interfaces::{CartState, EeState, Goal, Horizon, HorizonKind, LockState, STATE_DIM};
use dtp_selector::interpolate;
use serde::{Deserialize, Serialize};

use crate::qp::{HorizonProblem, HorizonSolver, Limits, QpError, SolveStatus, Weights};

/// Which planning scheme runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Scheme {
    /// The paper's disturbance-aware scheme (Sec. IV).
    #[default]
    Proposed,
    /// [15] with closed-loop initialisation (Sec. V-A).
    Baseline,
}

/// Planner parameters; every field has the paper's value as default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Number of intervals N of each horizon.
    pub n: usize,
    pub weights: Weights,
    pub limits: Limits,
    /// Safety factor η of eq. (20).
    pub eta: f64,
    pub scheme: Scheme,
    /// First computation-time estimate, seconds (paper: 0.03).
    pub ct_initial: f64,
    /// Number of past computation times averaged.
    pub ct_window: usize,
    /// Shortest horizon worth re-planning, seconds (see the stop rule).
    pub min_horizon: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            n: 11,
            weights: Weights::default(),
            limits: Limits::default(),
            eta: 1.3,
            scheme: Scheme::Proposed,
            ct_initial: 0.03,
            ct_window: 10,
            min_horizon: 0.2,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlannerError {
    #[error(transparent)]
    Qp(#[from] QpError),
    #[error("{field} must be a finite number > 0 (got {value})")]
    NotPositive { field: &'static str, value: f64 },
    #[error("ct_window must be at least 1")]
    Window,
}

impl PlannerConfig {
    pub fn validate(&self) -> Result<(), PlannerError> {
        if self.n < 2 {
            return Err(QpError::HorizonTooShort(self.n).into());
        }
        crate::qp::validate_limits(&self.limits)?;
        crate::qp::validate_weights(&self.weights)?;
        for (field, value) in [
            ("eta", self.eta),
            ("ct_initial", self.ct_initial),
            ("min_horizon", self.min_horizon),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(PlannerError::NotPositive { field, value });
            }
        }
        if self.ct_window == 0 {
            return Err(PlannerError::Window);
        }
        Ok(())
    }
}

/// Moving average of the last `window` computation times; `initial` until the
/// first measurement.
#[derive(Debug, Clone)]
pub struct ComputationTimeEstimator {
    initial: f64,
    samples: Vec<f64>,
    next: usize,
    filled: usize,
}

impl ComputationTimeEstimator {
    pub fn new(initial: f64, window: usize) -> Self {
        ComputationTimeEstimator {
            initial,
            samples: vec![0.0; window.max(1)],
            next: 0,
            filled: 0,
        }
    }

    pub fn estimate(&self) -> f64 {
        if self.filled == 0 {
            self.initial
        } else {
            self.samples[..self.filled].iter().sum::<f64>() / self.filled as f64
        }
    }

    /// Adds a measurement; non-finite or negative values are ignored.
    pub fn record(&mut self, seconds: f64) {
        if !(seconds.is_finite() && seconds >= 0.0) {
            return;
        }
        self.samples[self.next] = seconds;
        self.next = (self.next + 1) % self.samples.len();
        self.filled = (self.filled + 1).min(self.samples.len());
    }
}

/// Why a goal was refused; `Display` is the reason sent back to whoever
/// submitted it (it starts with the kind: `malformed`, `outside the
/// workspace`, `unreachable in time`, …).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GoalRejection {
    #[error("malformed: {0}")]
    Malformed(String),
    #[error("outside the workspace: |target[{axis}]| = {value} > s_max {limit}")]
    OutsideWorkspace { axis: usize, value: f64, limit: f64 },
    #[error("unreachable in time: duration {duration} s is shorter than the computation time plus min_horizon")]
    TooShort { duration: f64 },
    #[error(
        "unreachable in time: no trajectory within the limits reaches the target in {duration} s"
    )]
    Unreachable { duration: f64 },
    #[error("no valid end-effector state yet")]
    NoState,
    #[error("numerical failure while checking the goal")]
    NumericalFailure,
}

/// What one MPC run did: the wire's [`dtp_interfaces::RunStatus`] (the
/// core produces `idle`, `solved`, `infeasible_kept`, `infeasible_hold` and
/// `finishing`; `no_goal` and `missed` are the peer machine's).
pub type PlanStatus = dtp_interfaces::RunStatus;

/// Output of [`Planner::plan`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlanStep {
    /// Horizon to publish, if any.
    pub horizon: Option<Horizon>,
    pub status: PlanStatus,
    /// Whether this run saw the locking condition active (case 2 of Sec. IV-B).
    pub locked: bool,
    /// Computation time the run assumed (t_ct^k of eq. 15).
    pub estimated_ct: f64,
    /// `t_cum^{k−1}` the run used (eqs. 16–17).
    pub t_cum_used: f64,
}

#[derive(Debug, Clone, Copy)]
struct ActiveGoal {
    id: u64,
    target: [f64; 3],
    t_in: f64,
    t_f: f64,
    /// ‖r_f − x_{0,0}‖ of eq. (20), positions only.
    initial_distance: f64,
}

/// The MPC planner core.
#[derive(Debug)]
pub struct Planner {
    cfg: PlannerConfig,
    solver: HorizonSolver,
    estimator: ComputationTimeEstimator,
    goal: Option<ActiveGoal>,
    next_goal_id: u64,
    next_horizon_id: u64,
    /// Last horizon published for the current goal.
    prev: Option<Horizon>,
    /// Planning is suspended (hold published, or goal finished).
    idle: bool,
}

impl Planner {
    pub fn new(cfg: &PlannerConfig) -> Result<Self, PlannerError> {
        cfg.validate()?;
        Ok(Planner {
            cfg: *cfg,
            solver: HorizonSolver::new(cfg.n, cfg.weights, cfg.limits)?,
            estimator: ComputationTimeEstimator::new(cfg.ct_initial, cfg.ct_window),
            goal: None,
            next_goal_id: 1,
            next_horizon_id: 1,
            prev: None,
            idle: true,
        })
    }

    pub fn config(&self) -> &PlannerConfig {
        &self.cfg
    }

    /// Accepts a point-to-point goal at time `t` from the measured state, after
    /// checking it: finite, positive duration, inside `s_max` if set, and
    /// reachable in time (a first horizon from the measured state is solvable).
    pub fn set_goal(&mut self, t: f64, goal: &Goal, ee: &EeState) -> Result<u64, GoalRejection> {
        if goal.target.iter().any(|v| !v.is_finite()) {
            return Err(GoalRejection::Malformed(
                "target must be three finite numbers".into(),
            ));
        }
        if !(goal.duration.is_finite() && goal.duration > 0.0) {
            return Err(GoalRejection::Malformed(format!(
                "duration must be a finite number > 0 (got {})",
                goal.duration
            )));
        }
        if let Some(s) = self.cfg.limits.s_max {
            for ax in 0..3 {
                if goal.target[ax].abs() > s[ax] {
                    return Err(GoalRejection::OutsideWorkspace {
                        axis: ax,
                        value: goal.target[ax].abs(),
                        limit: s[ax],
                    });
                }
            }
        }
        let x0 = ee.cart_state();
        if x0.iter().any(|v| !v.is_finite()) || !t.is_finite() {
            return Err(GoalRejection::NoState);
        }
        let t0 = t + self.estimator.estimate();
        let t_f = t + goal.duration;
        if t_f - t0 < self.cfg.min_horizon {
            return Err(GoalRejection::TooShort {
                duration: goal.duration,
            });
        }
        let pb = HorizonProblem {
            x0,
            t0,
            t_n: t_f,
            target: goal.target,
        };
        match self.solver.solve(&pb) {
            Ok(r) if r.status == SolveStatus::Solved => {}
            Ok(r) if r.status == SolveStatus::Infeasible => {
                return Err(GoalRejection::Unreachable {
                    duration: goal.duration,
                })
            }
            Ok(_) => return Err(GoalRejection::NumericalFailure),
            Err(e) => return Err(GoalRejection::Malformed(e.to_string())),
        }
        let id = self.next_goal_id;
        self.next_goal_id += 1;
        self.goal = Some(ActiveGoal {
            id,
            target: goal.target,
            t_in: t,
            t_f,
            initial_distance: dist3(&goal.target, &ee.position),
        });
        self.prev = None;
        self.idle = false;
        Ok(id)
    }

    /// Estimated computation time t_ct used by the next run.
    pub fn estimated_computation_time(&self) -> f64 {
        self.estimator.estimate()
    }

    /// Reports the measured computation time of the last run.
    pub fn record_computation_time(&mut self, seconds: f64) {
        self.estimator.record(seconds);
    }

    /// The last horizon published for the current goal.
    pub fn last_horizon(&self) -> Option<&Horizon> {
        self.prev.as_ref()
    }

    pub fn goal_id(&self) -> Option<u64> {
        self.goal.map(|g| g.id)
    }

    /// One MPC execution at time `t` (t̄_k).
    pub fn plan(&mut self, t: f64, ee: &EeState, lock: &LockState) -> PlanStep {
        let t_ct = self.estimator.estimate();
        let mut step = PlanStep {
            horizon: None,
            status: PlanStatus::Idle,
            locked: false,
            estimated_ct: t_ct,
            t_cum_used: 0.0,
        };
        let Some(goal) = self.goal else {
            return step;
        };
        if self.idle {
            return step;
        }
        let measured = ee.cart_state();
        if measured.iter().any(|v| !v.is_finite()) || !t.is_finite() {
            return step;
        }
        let t0 = t + t_ct; // eq. (15)

        // Locked time on the previous horizon counts only if the selector is
        // reporting on that horizon (it may not have adopted it yet).
        let t_cum = match &self.prev {
            Some(p) if lock.horizon_id == p.id && lock.t_cum.is_finite() => lock.t_cum.max(0.0),
            _ => 0.0,
        };
        let locked = self.cfg.scheme == Scheme::Proposed && lock.locked && self.prev.is_some();
        step.locked = locked;

        let (x0, t_n) = match (self.cfg.scheme, &self.prev) {
            (Scheme::Baseline, _) | (Scheme::Proposed, None) => (measured, goal.t_f),
            (Scheme::Proposed, Some(prev)) if !locked => {
                step.t_cum_used = t_cum;
                let x0 = interpolate(&prev.t, &prev.x, t0 - t_cum); // eq. (16)
                let t_n = prev.t[prev.t.len() - 1] + t_cum; // eq. (17)
                (x0, t_n)
            }
            (Scheme::Proposed, Some(_)) => {
                // Eq. (20).
                let v_max = self
                    .cfg
                    .limits
                    .v_max
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min);
                let pos = [measured[0], measured[3], measured[6]];
                let remaining = dist3(&goal.target, &pos);
                let mut rate = self.cfg.eta / v_max;
                if goal.initial_distance > 0.0 {
                    rate = rate.max((goal.t_f - goal.t_in) / goal.initial_distance);
                }
                (measured, t0 + (rate * remaining).max(self.cfg.min_horizon))
            }
        };

        if t_n - t0 < self.cfg.min_horizon {
            // Stop rule: too short to be worth re-planning. Once the last
            // horizon has run out, the goal is finished.
            if let Some(prev) = &self.prev {
                if t - t_cum >= prev.t[prev.t.len() - 1] {
                    self.idle = true;
                    return step;
                }
            }
            step.status = PlanStatus::Finishing;
            return step;
        }

        let pb = HorizonProblem {
            x0,
            t0,
            t_n,
            target: goal.target,
        };
        let status = match self.solver.solve(&pb) {
            Ok(r) => r.status,
            Err(_) => SolveStatus::NumericalFailure,
        };
        if status == SolveStatus::Solved {
            let h = Horizon {
                id: self.next_horizon_id,
                goal_id: goal.id,
                kind: HorizonKind::Plan,
                t: self.solver.times().to_vec(),
                x: self.solver.states().to_vec(),
            };
            self.next_horizon_id += 1;
            self.prev = Some(h.clone());
            step.horizon = Some(h);
            step.status = PlanStatus::Solved;
        } else if locked {
            let mut hold: CartState = [0.0; STATE_DIM];
            for ax in 0..3 {
                hold[3 * ax] = measured[3 * ax];
            }
            let h = Horizon {
                id: self.next_horizon_id,
                goal_id: goal.id,
                kind: HorizonKind::Hold,
                t: vec![t0],
                x: vec![hold],
            };
            self.next_horizon_id += 1;
            self.prev = Some(h.clone());
            self.idle = true;
            step.horizon = Some(h);
            step.status = PlanStatus::InfeasibleHold;
        } else {
            step.status = PlanStatus::InfeasibleKept;
        }
        step
    }
}

fn dist3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests;
