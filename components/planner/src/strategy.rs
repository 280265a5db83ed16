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
//!   `t_{k,N}` from (20) with the smallest per-axis `v_max`. Every measured
//!   state a run starts from (18, 19) keeps its position, has its velocity
//!   clamped to `v_max` and starts at zero acceleration (`measured_start`:
//!   a holder letting go is a transient the reference must not inherit;
//!   the QP bounds only its samples, ~0.7 s apart on a locked horizon).
//! - Infeasible while unlocked: keep the last horizon (nothing published).
//!   Infeasible while locked: publish a `Hold` horizon at the measured position
//!   and stop planning until a new goal arrives.
//! - **Stop rule**: when locking is inactive and the new horizon would be
//!   shorter than `min_horizon` (default 0.2 s, one MPC period), the planner
//!   does not re-plan; the last horizon runs out to the target. When locked, a
//!   horizon from (20) is never shorter than `min_horizon`.
//!
//! **Baseline** ([15] with closed-loop initialisation): every run starts from
//! the measured state with the fixed final time `t_f` (its velocity as
//! measured, its acceleration saturated to `a_max`); the selector does not
//! lock (`SelectorConfig::locking = false`) and nothing shifts `t_N`.
//!
//! **Time-optimal goals** (a goal without a duration; the paper's future
//! work): when the goal is accepted the planner searches the shortest final
//! time ([`crate::tmin`]) from the measured state at the first run's `t_{0,0}`
//! and from then on plans exactly as for a goal with that final time
//! (locking, eq. 17 shifts, eq. 20). The reply says the duration chosen.
//!
//! **Orientation** (a goal with an orientation; the paper's future work,
//! after [24]'s idea of planning the rotation with the translation): the
//! rotation from the orientation `q_0` measured at acceptance to the goal's
//! is a rotation vector φ_f (base frame, `q_f = exp(φ_f) ⊗ q_0`); its three
//! components are planned as three more decoupled triple-integrator axes,
//! with [`AngularLimits`], on the same times as the position (one QP per
//! group, the same N, weights and `t_{k,0}`, `t_{k,N}`). Every rule above
//! applies to them as to the position axes: eq. (16) interpolates the
//! previous rotation states, eqs. (18)–(19) take the measured rotation
//! `φ = log(q ⊗ q_0⁻¹)`, `φ̇ = J_l(φ)⁻¹ ω`, `φ̈ ≈ J_l(φ)⁻¹ α` (started as
//! the position is: rate clamped to ω_max, zero acceleration); eq. (20) takes
//! the larger of the position's and the rotation's times (η/ω_max on the
//! remaining angle); the time-optimal final time is the larger of the two
//! searches. A horizon is solved only if both groups are.

use dtp_interfaces::interpolate;
use dtp_interfaces::rotation::{self, Quat};
use dtp_interfaces::{
    CartState, EeState, Goal, Horizon, HorizonKind, LockState, RotationPlan, STATE_DIM,
};
use serde::{Deserialize, Serialize};

use crate::qp::{HorizonProblem, HorizonSolver, Limits, QpError, SolveStatus, Weights};
use crate::tmin::{MinTimeConfig, MinTimeError, MinTimeSolver};

/// Limits of the orientation plan per rotation-vector axis (base frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AngularLimits {
    /// |φ̇| per axis, rad/s. Default 0.5.
    pub omega_max: [f64; 3],
    /// |φ̈| per axis, rad/s². Default 2.5.
    pub alpha_max: [f64; 3],
    /// |d³φ/dt³| per axis, rad/s³. Default 50.
    pub jerk_max: [f64; 3],
}

impl Default for AngularLimits {
    /// A careful wrist near people: 90° in about 3.3 s from rest to rest
    /// (the paper plans no rotation, so it gives no values).
    fn default() -> Self {
        AngularLimits {
            omega_max: [0.5; 3],
            alpha_max: [2.5; 3],
            jerk_max: [50.0; 3],
        }
    }
}

impl AngularLimits {
    /// As the QP's limits (no position bound).
    pub fn as_limits(&self) -> Limits {
        Limits {
            v_max: self.omega_max,
            a_max: self.alpha_max,
            j_max: self.jerk_max,
            s_max: None,
        }
    }
}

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
    /// Limits of the orientation plan (goals with an orientation).
    pub angular_limits: AngularLimits,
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
            angular_limits: AngularLimits::default(),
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
        let a = &self.angular_limits;
        for (field, v) in [
            ("angular_limits.omega_max", a.omega_max),
            ("angular_limits.alpha_max", a.alpha_max),
            ("angular_limits.jerk_max", a.jerk_max),
        ] {
            for value in v {
                if !(value.is_finite() && value > 0.0) {
                    return Err(PlannerError::NotPositive { field, value });
                }
            }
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
    #[error("out of reach: the target is {distance:.3} m from the arm's first joint, which reaches {radius:.3} m")]
    OutOfReach { distance: f64, radius: f64 },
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
    #[error("unreachable: no shortest time: {0}")]
    NoShortestTime(String),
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

/// A goal as adopted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcceptedGoal {
    pub id: u64,
    /// The goal with the duration chosen (`t_f − t_in`; for a time-optimal
    /// goal, what the search found) and the orientation normalised.
    pub goal: Goal,
}

#[derive(Debug, Clone, Copy)]
struct ActiveGoal {
    id: u64,
    target: [f64; 3],
    t_in: f64,
    t_f: f64,
    /// ‖r_f − x_{0,0}‖ of eq. (20), positions only.
    initial_distance: f64,
    rotation: Option<GoalRotation>,
    /// Submitted without a duration.
    time_optimal: bool,
}

/// The orientation part of a goal.
#[derive(Debug, Clone, Copy)]
struct GoalRotation {
    /// q_0: the orientation measured at acceptance.
    origin: Quat,
    /// φ_f: `q_goal = exp(φ_f) ⊗ q_0`.
    target: [f64; 3],
    /// |φ_f| (eq. 20's initial distance for the rotation).
    initial_angle: f64,
}

/// The MPC planner core.
#[derive(Debug)]
pub struct Planner {
    cfg: PlannerConfig,
    solver: HorizonSolver,
    /// The rotation-vector axes (angular limits).
    rot_solver: HorizonSolver,
    /// Shortest final times, position and rotation.
    tmin: MinTimeSolver,
    rot_tmin: MinTimeSolver,
    estimator: ComputationTimeEstimator,
    goal: Option<ActiveGoal>,
    next_goal_id: u64,
    next_horizon_id: u64,
    /// Last horizon published for the current goal.
    prev: Option<Horizon>,
    /// Planning is suspended (hold published, or goal finished).
    idle: bool,
    /// The arm's reach: a ball (centre, radius; m) no target outside of
    /// which is accepted.
    reach: Option<([f64; 3], f64)>,
}

impl Planner {
    /// Refuses targets farther than `radius` from `center` (the arm's
    /// reach, from its model; `dtp_robot::RobotModel::reach`).
    pub fn with_reach(mut self, center: [f64; 3], radius: f64) -> Self {
        self.reach = Some((center, radius));
        self
    }

    pub fn new(cfg: &PlannerConfig) -> Result<Self, PlannerError> {
        cfg.validate()?;
        let rot_limits = cfg.angular_limits.as_limits();
        let min_time = |limits| {
            MinTimeSolver::new(&MinTimeConfig {
                n: cfg.n,
                weights: cfg.weights,
                limits,
                ..MinTimeConfig::default()
            })
            .map_err(|e| match e {
                MinTimeError::Qp(q) => PlannerError::Qp(q),
                other => PlannerError::Qp(QpError::Setup(other.to_string())),
            })
        };
        Ok(Planner {
            cfg: *cfg,
            solver: HorizonSolver::new(cfg.n, cfg.weights, cfg.limits)?,
            rot_solver: HorizonSolver::new(cfg.n, cfg.weights, rot_limits)?,
            tmin: min_time(cfg.limits)?,
            rot_tmin: min_time(rot_limits)?,
            estimator: ComputationTimeEstimator::new(cfg.ct_initial, cfg.ct_window),
            goal: None,
            next_goal_id: 1,
            next_horizon_id: 1,
            prev: None,
            idle: true,
            reach: None,
        })
    }

    pub fn config(&self) -> &PlannerConfig {
        &self.cfg
    }

    /// Accepts a point-to-point goal at time `t` from the measured state, after
    /// checking it: finite, positive duration, inside `s_max` if set, and
    /// reachable in time (a first horizon from the measured state is solvable).
    /// The first run is taken to be at `t` (see [`Planner::set_goal_before`]).
    pub fn set_goal(
        &mut self,
        t: f64,
        goal: &Goal,
        ee: &EeState,
    ) -> Result<AcceptedGoal, GoalRejection> {
        self.set_goal_before(t, goal, ee, t)
    }

    /// As [`Planner::set_goal`], with the first MPC run expected at
    /// `first_run ≥ t`: a goal without a duration gets the shortest final
    /// time from a horizon starting at `first_run + t_ct` (the arm is
    /// assumed to move little meanwhile; a goal with a duration is checked
    /// the same way).
    pub fn set_goal_before(
        &mut self,
        t: f64,
        goal: &Goal,
        ee: &EeState,
        first_run: f64,
    ) -> Result<AcceptedGoal, GoalRejection> {
        if goal.target.iter().any(|v| !v.is_finite()) {
            return Err(GoalRejection::Malformed(
                "target must be three finite numbers".into(),
            ));
        }
        if let Some(d) = goal.duration {
            if !(d.is_finite() && d > 0.0) {
                return Err(GoalRejection::Malformed(format!(
                    "duration must be a finite number > 0 (got {d})"
                )));
            }
        }
        let orientation = match goal.orientation {
            Some(q) => {
                let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                if !(n.is_finite() && (n - 1.0).abs() <= dtp_interfaces::codec::QUATERNION_NORM_TOL)
                {
                    return Err(GoalRejection::Malformed(format!(
                        "orientation must be a unit quaternion xyzw (norm {n})"
                    )));
                }
                Some(rotation::normalize(&q))
            }
            None => None,
        };
        if let Some((c, radius)) = self.reach {
            let distance = (0..3)
                .map(|i| (goal.target[i] - c[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            if distance > radius {
                return Err(GoalRejection::OutOfReach { distance, radius });
            }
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
        let x0 = measured_start(ee.cart_state(), &self.cfg.limits, self.cfg.scheme);
        let q0 = rotation::normalize(&ee.quaternion_xyzw);
        let measured_ok = x0.iter().all(|v| v.is_finite())
            && t.is_finite()
            && ee
                .quaternion_xyzw
                .iter()
                .chain(&ee.angular_velocity)
                .chain(&ee.angular_acceleration)
                .all(|v| v.is_finite());
        if !(measured_ok && first_run.is_finite() && first_run >= t) {
            return Err(GoalRejection::NoState);
        }
        let rot = orientation.map(|qf| {
            let target = rotation::log(&rotation::mul(&qf, &rotation::conj(&q0)));
            GoalRotation {
                origin: q0,
                target,
                initial_angle: norm3(&target),
            }
        });
        let rot_x0 = rot.map(|r| {
            measured_rotation(ee, &r, &[0.0; 3], &self.cfg.angular_limits, self.cfg.scheme)
        });
        let t0 = first_run + self.estimator.estimate();
        let t_f = match goal.duration {
            Some(d) => t + d,
            None => t0 + self.shortest_duration(&x0, t0, goal.target, rot.as_ref(), rot_x0)?,
        };
        if t_f - t0 < self.cfg.min_horizon {
            return Err(GoalRejection::TooShort { duration: t_f - t });
        }
        let pb = HorizonProblem {
            x0,
            t0,
            t_n: t_f,
            target: goal.target,
        };
        let mut outcome = self.solver.solve(&pb);
        if let (Ok(r), Some(g), Some(x)) = (&outcome, &rot, rot_x0) {
            if r.status == SolveStatus::Solved {
                outcome = self.rot_solver.solve(&HorizonProblem {
                    x0: x,
                    t0,
                    t_n: t_f,
                    target: g.target,
                });
            }
        }
        match outcome {
            Ok(r) if r.status == SolveStatus::Solved => {}
            Ok(r) if r.status == SolveStatus::Infeasible => {
                return Err(GoalRejection::Unreachable { duration: t_f - t })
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
            rotation: rot,
            time_optimal: goal.duration.is_none(),
        });
        self.prev = None;
        self.idle = false;
        Ok(AcceptedGoal {
            id,
            goal: Goal {
                target: goal.target,
                duration: Some(t_f - t),
                orientation,
            },
        })
    }

    /// The shortest duration `T` (from `t0`) for which the position and, if
    /// any, the rotation reach their targets within the limits: the larger
    /// of the two searches, then lengthened by 1 % steps (at most 20) until
    /// the fixed-time QPs of both solve at `t0 + T` (the searches' horizons
    /// use tightened sample bounds, and feasibility is not monotone in T).
    fn shortest_duration(
        &mut self,
        x0: &CartState,
        t0: f64,
        target: [f64; 3],
        rot: Option<&GoalRotation>,
        rot_x0: Option<CartState>,
    ) -> Result<f64, GoalRejection> {
        let why = |e: MinTimeError| match e {
            MinTimeError::TargetOutsideLimits { axis, value, limit } => {
                GoalRejection::OutsideWorkspace {
                    axis,
                    value: value.abs(),
                    limit,
                }
            }
            other => GoalRejection::NoShortestTime(other.to_string()),
        };
        let mut d = self.tmin.solve(x0, t0, target).map_err(why)?.duration;
        if let (Some(g), Some(x)) = (rot, rot_x0) {
            let r = self.rot_tmin.solve(&x, t0, g.target).map_err(|e| match e {
                MinTimeError::StartOutsideLimits { .. } | MinTimeError::NoFeasibleTime { .. } => {
                    GoalRejection::NoShortestTime(format!("rotation: {e}"))
                }
                other => why(other),
            })?;
            d = d.max(r.duration);
        }
        d = d.max(self.cfg.min_horizon);
        for _ in 0..20 {
            let t_n = t0 + d;
            let pos = self.solver.solve(&HorizonProblem {
                x0: *x0,
                t0,
                t_n,
                target,
            });
            let mut ok = matches!(pos, Ok(r) if r.status == SolveStatus::Solved);
            if let (true, Some(g), Some(x)) = (ok, rot, rot_x0) {
                let r = self.rot_solver.solve(&HorizonProblem {
                    x0: x,
                    t0,
                    t_n,
                    target: g.target,
                });
                ok = matches!(r, Ok(r) if r.status == SolveStatus::Solved);
            }
            if ok {
                return Ok(d);
            }
            d *= 1.01;
        }
        Err(GoalRejection::NoShortestTime(format!(
            "the position and rotation plans do not both solve near {d} s"
        )))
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
        let measured = measured_start(measured, &self.cfg.limits, self.cfg.scheme);
        let t0 = t + t_ct; // eq. (15)

        // Locked time on the previous horizon counts only if the selector is
        // reporting on that horizon (it may not have adopted it yet).
        let t_cum = match &self.prev {
            Some(p) if lock.horizon_id == p.id && lock.t_cum.is_finite() => lock.t_cum.max(0.0),
            _ => 0.0,
        };
        let locked = self.cfg.scheme == Scheme::Proposed && lock.locked && self.prev.is_some();
        step.locked = locked;

        // The measured rotation state, on the branch of the last plan.
        let measured_rot = goal.rotation.map(|r| {
            let hint = match &self.prev {
                Some(Horizon {
                    t: tp,
                    rotation: Some(pr),
                    ..
                }) => {
                    let x = interpolate(tp, &pr.x, t - t_cum);
                    [x[0], x[3], x[6]]
                }
                _ => [0.0; 3],
            };
            measured_rotation(ee, &r, &hint, &self.cfg.angular_limits, self.cfg.scheme)
        });
        let (x0, rot_x0, t_n) = match (self.cfg.scheme, &self.prev) {
            (Scheme::Baseline, _) | (Scheme::Proposed, None) => (measured, measured_rot, goal.t_f),
            (Scheme::Proposed, Some(prev)) if !locked => {
                step.t_cum_used = t_cum;
                let x0 = interpolate(&prev.t, &prev.x, t0 - t_cum); // eq. (16)
                let rot_x0 = match &prev.rotation {
                    Some(r) => Some(interpolate(&prev.t, &r.x, t0 - t_cum)),
                    None => measured_rot,
                };
                let t_n = prev.t[prev.t.len() - 1] + t_cum; // eq. (17)
                (x0, rot_x0, t_n)
            }
            (Scheme::Proposed, Some(_)) => {
                // Eq. (20), for the position and, with the angular limits,
                // for the rotation: the longer of the two.
                let min_of = |v: [f64; 3]| v.iter().copied().fold(f64::INFINITY, f64::min);
                let pos = [measured[0], measured[3], measured[6]];
                let remaining = dist3(&goal.target, &pos);
                let mut rate = self.cfg.eta / min_of(self.cfg.limits.v_max);
                if goal.initial_distance > 0.0 {
                    rate = rate.max((goal.t_f - goal.t_in) / goal.initial_distance);
                }
                let mut needed = rate * remaining;
                if let (Some(g), Some(x)) = (goal.rotation, measured_rot) {
                    let left = dist3(&g.target, &[x[0], x[3], x[6]]);
                    let mut rate = self.cfg.eta / min_of(self.cfg.angular_limits.omega_max);
                    if g.initial_angle > 0.0 {
                        rate = rate.max((goal.t_f - goal.t_in) / g.initial_angle);
                    }
                    needed = needed.max(rate * left);
                }
                (
                    measured,
                    measured_rot,
                    t0 + needed.max(self.cfg.min_horizon),
                )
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

        let mut status = self.solve_both(&goal, x0, rot_x0, t0, t_n);
        if status != SolveStatus::Solved
            && self.prev.is_none()
            && goal.time_optimal
            && self.cfg.scheme == Scheme::Proposed
        {
            // The first run of a time-optimal goal came later than expected
            // (or the arm moved): the final time moves out by what the plan
            // from here needs.
            if let Ok(d) =
                self.shortest_duration(&x0, t0, goal.target, goal.rotation.as_ref(), rot_x0)
            {
                if let Some(g) = self.goal.as_mut() {
                    g.t_f = t0 + d;
                }
                status = self.solve_both(&goal, x0, rot_x0, t0, t0 + d);
            }
        }
        let plan_rotation = goal.rotation.map(|g| RotationPlan {
            origin_xyzw: g.origin,
            x: self.rot_solver.states().to_vec(),
        });
        if status == SolveStatus::Solved {
            let h = Horizon {
                id: self.next_horizon_id,
                goal_id: goal.id,
                kind: HorizonKind::Plan,
                t: self.solver.times().to_vec(),
                x: self.solver.states().to_vec(),
                rotation: plan_rotation,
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
            // Hold the measured orientation too (a rotation vector of zero
            // from it), if the goal plans one.
            let rotation = goal.rotation.map(|_| RotationPlan {
                origin_xyzw: rotation::normalize(&ee.quaternion_xyzw),
                x: vec![[0.0; STATE_DIM]],
            });
            let h = Horizon {
                id: self.next_horizon_id,
                goal_id: goal.id,
                kind: HorizonKind::Hold,
                t: vec![t0],
                x: vec![hold],
                rotation,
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

impl Planner {
    /// Solves the position QP and, if the goal has one and the position
    /// solved, the rotation QP on the same times.
    fn solve_both(
        &mut self,
        goal: &ActiveGoal,
        x0: CartState,
        rot_x0: Option<CartState>,
        t0: f64,
        t_n: f64,
    ) -> SolveStatus {
        let status = |r: Result<crate::qp::SolveReport, QpError>| {
            r.map_or(SolveStatus::NumericalFailure, |r| r.status)
        };
        let pos = status(self.solver.solve(&HorizonProblem {
            x0,
            t0,
            t_n,
            target: goal.target,
        }));
        match (pos, goal.rotation, rot_x0) {
            (SolveStatus::Solved, Some(g), Some(x)) => {
                status(self.rot_solver.solve(&HorizonProblem {
                    x0: x,
                    t0,
                    t_n,
                    target: g.target,
                }))
            }
            _ => pos,
        }
    }
}

/// The measured rotation state relative to the goal's `q_0`:
/// `φ = log(q ⊗ q_0⁻¹)` on the branch nearest `hint`, `φ̇ = J_l(φ)⁻¹ ω`,
/// `φ̈ ≈ J_l(φ)⁻¹ α` (the `J̇_l φ̇` term is left out: it vanishes for a
/// rotation about a fixed axis, and the acceleration estimate is a
/// filtered difference anyway).
///
/// The rates then start the plan as [`measured_start`] starts the
/// position's: proposed scheme, `|φ̇| ≤ ω_max` and `φ̈ = 0`; baseline,
/// `|φ̇| ≤ ω_max`, `|φ̈| ≤ α_max` and `|φ̇ + φ̈|φ̈|/(2 j_max)| ≤ ω_max` (what
/// the limits can bring back). A grip on the tool's small inertia
/// (2.6e-4 kg·m² about the shipped arm's tool axis) makes the measured
/// angular acceleration ring far beyond α_max, and a start the limits
/// cannot bring back makes every horizon infeasible however long (eq. 19
/// would then hold the arm for good).
fn measured_rotation(
    ee: &EeState,
    g: &GoalRotation,
    hint: &[f64; 3],
    lim: &AngularLimits,
    scheme: Scheme,
) -> CartState {
    let q = rotation::normalize(&ee.quaternion_xyzw);
    let phi = rotation::log_near(&rotation::mul(&q, &rotation::conj(&g.origin)), hint);
    let w = rotation::left_jacobian_inv_mul(&phi, &ee.angular_velocity);
    let a = rotation::left_jacobian_inv_mul(&phi, &ee.angular_acceleration);
    let mut x = [0.0; STATE_DIM];
    for ax in 0..3 {
        let (wm, am, jm) = (lim.omega_max[ax], lim.alpha_max[ax], lim.jerk_max[ax]);
        let v = w[ax].clamp(-wm, wm);
        x[3 * ax] = phi[ax];
        x[3 * ax + 1] = v;
        x[3 * ax + 2] = match scheme {
            Scheme::Proposed => 0.0,
            Scheme::Baseline => {
                // Braking at j_max from a (same sign as v) adds a²/(2 j) to |v|.
                let room = if a[ax] * v > 0.0 {
                    wm - v.abs()
                } else {
                    wm + v.abs()
                };
                let a_lim = am.min((2.0 * jm * room).sqrt());
                a[ax].clamp(-a_lim, a_lim)
            }
        };
    }
    x
}

/// The measured translational state a run starts from (eqs. 18–19).
///
/// Proposed scheme: the position as measured, the velocity clamped per
/// axis to `v_max`, the acceleration zero. A holder letting go leaves the
/// tip springing back, faster than `v_max` and accelerating at about F/m
/// (18 m/s² seen after 47 N), and the re-plan while locked (eq. 19) starts
/// from that state. The QP bounds its states only at the N + 1 samples,
/// which a locked horizon from eq. (20) spaces ~0.7 s apart: from a start
/// accelerating even at `a_max` the plan swings far between two samples
/// (0.44 m in 0.7 s, past the target), and the reference the selector
/// interpolates linearly between them then moves at 0.6 m/s with every
/// sample within its bounds, and the tip follows it (0.69 m/s after a
/// release under overload; `components/scenario/tests/wall_overload.rs`
/// replays such runs exactly). Started at rest in
/// acceleration, the reference stays within `v_max` between samples; the
/// transient is the holder's, the impedance absorbs it.
///
/// Baseline scheme (every run from the measured state, 0.2 s apart): the
/// velocity as measured, the acceleration saturated to `a_max`, as in [15]'s
/// closed-loop initialisation with the limits the QP can bring back.
fn measured_start(mut x: CartState, lim: &Limits, scheme: Scheme) -> CartState {
    for ax in 0..3 {
        let (vm, am) = (lim.v_max[ax], lim.a_max[ax]);
        match scheme {
            Scheme::Proposed => {
                x[3 * ax + 1] = x[3 * ax + 1].clamp(-vm, vm);
                x[3 * ax + 2] = 0.0;
            }
            Scheme::Baseline => x[3 * ax + 2] = x[3 * ax + 2].clamp(-am, am),
        }
    }
    x
}

fn norm3(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn dist3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests;
