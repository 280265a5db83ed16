//! Shortest final time for the horizon QP: the paper's future work (Sec. VI,
//! "providing the planner with time optimality to automatically define the
//! target time").
//!
//! Given `x0` (possibly moving) at `t0`, a target, the limits and N, find the
//! shortest duration `T = t_N − t0` for which the discretised problem of
//! [`crate::qp`] (same constraints, N intervals) has a solution whose
//! trajectory also respects every limit *between* the samples.
//!
//! **Between the samples.** The first-order hold makes the jerk linear on each
//! interval, so `a` is quadratic, `v` cubic and `p` quartic in the time `s`
//! since the interval's start. Their extrema lie at the interval ends or where
//! the next derivative vanishes: `a` where the (linear) jerk crosses zero, `v`
//! at the roots of the quadratic `a(s)` (closed form), `p` at the roots of the
//! cubic `v(s)`, found by bisection on the monotone pieces between the roots
//! of `a(s)`. [`continuous_peaks`] evaluates every candidate, so the check is
//! exact up to round-off (no dense sampling, no grid bound needed). A root
//! found inexactly still gives the extremum to second order, since the
//! derivative vanishes there. The jerk is linear, so its bound at the samples
//! (a QP row) holds on the whole interval. An excess over [`BOUND_TOL_REL`]
//! (the QP's own tolerance) counts as a violation.
//!
//! **Feasible at T** (see `try_axis`). The axes are independent, so each is
//! solved alone. The QP's optimum often breaks a limit between the samples
//! (its cost ignores what happens there; at the paper's limits by up to 6 %
//! in v); then the sample bound of the offending quantity is tightened and the
//! axis re-solved, at most `max_tightenings` times. T is feasible if every
//! axis gets there; a final all-axes solve with the tightened bounds is
//! checked again and gives the horizon.
//!
//! **Search.** Feasibility in `T` is not monotone: the discretisation, the
//! tightening heuristic and, from moving states, the continuous problem itself
//! (jerk-limited "blocked intervals") all leave gaps. [`MinTimeSolver::solve`]:
//! 1. starts at a lower bound `T_lb`, the largest over the axes of
//!    closed-form minimum times of relaxations (see [`axis_time_lower_bound`]);
//!    no trajectory that holds the limits at all times is faster;
//! 2. scans upward, `T ← T·(1 + step)`, `step` from `first_step` (1 %) growing
//!    by `step_growth` (×1.5) per step, until a feasible `T`, or
//!    `max_duration` (60 s, then [`MinTimeError::NoFeasibleTime`]);
//! 3. bisects between the last infeasible and the first feasible scan point
//!    until `hi − lo ≤ max(rel_tol·hi, abs_tol)` (1e-4, 1 ms).
//!
//! **What "shortest" means.** The returned `T*` is feasible (its horizon is
//! the one returned); `infeasible_below`, within `max(rel_tol·T*, abs_tol)`
//! of it, is not, and neither is any scan point below; nothing below `T_lb` is
//! feasible. If `T_lb` itself is feasible, `T*` is exactly shortest. Not
//! excluded: a feasible island narrower than the scan step below
//! `infeasible_below`. They exist (a test finds some on a fine grid, at most
//! ~4 % shorter), but a finer scan does not shorten answers on average, only
//! costs solves.
//!
//! **Known limit.** From a moving start on a long horizon the first interval
//! is long too, and the initial acceleration can carry `v` past its limit
//! inside it, where no sample bound reaches; some such problems have no
//! feasible T at all (typed error). Constraint rows inside the first interval
//! of the QP would fix this.

use dtp_interfaces::CartState;
use serde::{Deserialize, Serialize};

use crate::qp::{
    validate_limits, validate_weights, HorizonProblem, HorizonSolver, Limits, QpError, SolveReport,
    SolveStatus, Weights, BOUND_TOL_REL,
};

/// Relative margin below the overshoot ratio when a sample bound is tightened,
/// so the next solve's peak lands inside the limit rather than on it.
const TIGHTEN_MARGIN: f64 = 1e-4;

/// Parameters of the search; defaults in [`MinTimeConfig::default`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MinTimeConfig {
    /// Number of intervals N.
    pub n: usize,
    pub weights: Weights,
    pub limits: Limits,
    /// Longest duration searched, seconds.
    pub max_duration: f64,
    /// Shortest duration searched, seconds (the answer when the start already
    /// is the target at rest).
    pub min_duration: f64,
    /// Bisection stops when the bracket is at most `max(rel_tol·T, abs_tol)`.
    pub rel_tol: f64,
    pub abs_tol: f64,
    /// First relative step of the upward scan, and its growth per step.
    pub first_step: f64,
    pub step_growth: f64,
    /// Re-solves per duration with sample bounds tightened against
    /// between-sample overshoot (see [`MinTimeSolver`]'s feasibility test).
    pub max_tightenings: usize,
}

impl Default for MinTimeConfig {
    /// N = 11 and the paper's weights and limits; durations up to 60 s,
    /// resolved to 1 ms or 1e-4 relative, whichever is larger (1 ms is the
    /// controller's period); the scan steps by 1 %, then 1.5 %, 2.25 %, …; up
    /// to 5 re-solves per axis and duration with tightened sample bounds.
    fn default() -> Self {
        MinTimeConfig {
            n: 11,
            weights: Weights::default(),
            limits: Limits::default(),
            max_duration: 60.0,
            min_duration: 1e-3,
            rel_tol: 1e-4,
            abs_tol: 1e-3,
            first_step: 0.01,
            step_growth: 1.5,
            max_tightenings: 5,
        }
    }
}

impl MinTimeConfig {
    pub fn validate(&self) -> Result<(), MinTimeError> {
        if self.n < 2 {
            return Err(QpError::HorizonTooShort(self.n).into());
        }
        validate_limits(&self.limits)?;
        validate_weights(&self.weights)?;
        for (field, value) in [
            ("max_duration", self.max_duration),
            ("min_duration", self.min_duration),
            ("rel_tol", self.rel_tol),
            ("abs_tol", self.abs_tol),
            ("first_step", self.first_step),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(MinTimeError::Config { field, value });
            }
        }
        if !(self.step_growth.is_finite() && self.step_growth >= 1.0) {
            return Err(MinTimeError::Config {
                field: "step_growth",
                value: self.step_growth,
            });
        }
        if self.min_duration >= self.max_duration {
            return Err(MinTimeError::Config {
                field: "min_duration",
                value: self.min_duration,
            });
        }
        Ok(())
    }
}

/// Why no shortest time was returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MinTimeError {
    /// Bad problem data (non-finite x0, target or t0) or solver set-up.
    #[error(transparent)]
    Qp(#[from] QpError),
    #[error("{field} out of range (got {value})")]
    Config { field: &'static str, value: f64 },
    /// The start breaks a limit, or will break it whatever the jerk (`v` with
    /// `a` pushing it on: `|v0 + a0|a0|/(2 j_max)| > v_max`).
    #[error("start state outside the limits on axis {axis}: {quantity} = {value} exceeds {limit}")]
    StartOutsideLimits {
        axis: usize,
        quantity: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("target outside s_max on axis {axis}: |{value}| > {limit}")]
    TargetOutsideLimits { axis: usize, value: f64, limit: f64 },
    /// Nothing up to `max_duration` is feasible.
    #[error("no feasible final time up to {max_duration} s after t0 (lower bound {lower_bound} s, {solves} solves)")]
    NoFeasibleTime {
        max_duration: f64,
        lower_bound: f64,
        solves: u32,
    },
}

/// Outcome of one search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MinTimeReport {
    /// Shortest final time found, `t0 + duration`.
    pub t_n: f64,
    pub duration: f64,
    /// Closed-form lower bound on the duration.
    pub lower_bound: f64,
    /// Largest duration found infeasible (the bisection's lower end), or
    /// `lower_bound` when that was feasible.
    pub infeasible_below: f64,
    /// Horizon QP solves, in all.
    pub solves: u32,
    /// Solves the QP accepted but the between-sample check refused.
    pub between_sample_rejections: u32,
    /// Clarabel iterations over all solves.
    pub iterations: u32,
    /// Report of the solve that answered.
    pub answer: SolveReport,
}

/// A quantity a limit applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Quantity {
    Position,
    Velocity,
    Acceleration,
}

/// The worst limit violation on a continuous FOH trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitViolation {
    /// Interval `[t_i, t_{i+1}]`.
    pub interval: usize,
    pub axis: usize,
    pub quantity: Quantity,
    /// Where, and the value there.
    pub time: f64,
    pub value: f64,
    pub limit: f64,
    /// `(|value| − limit) / limit`.
    pub relative: f64,
}

/// Largest `|f|` over `[0, h]` for one interval's polynomial given its
/// candidate points, with the point where it occurs.
fn worst(f: impl Fn(f64) -> f64, cands: &[f64], h: f64) -> (f64, f64) {
    let mut best = (f64::NEG_INFINITY, 0.0);
    for &s in cands {
        let s = s.clamp(0.0, h);
        let v = f(s).abs();
        if v > best.0 {
            best = (v, s);
        }
    }
    best
}

/// Real roots of `c2 s² + c1 s + c0` (numerically stable form); `n` of them.
fn quadratic_roots(c2: f64, c1: f64, c0: f64) -> ([f64; 2], usize) {
    if c2 == 0.0 {
        return if c1 == 0.0 {
            ([0.0; 2], 0)
        } else {
            ([-c0 / c1, 0.0], 1)
        };
    }
    let disc = c1 * c1 - 4.0 * c2 * c0;
    if disc < 0.0 {
        return ([0.0; 2], 0);
    }
    let q = -0.5 * (c1 + c1.signum() * disc.sqrt());
    if q == 0.0 {
        // c1 = 0 and c0 = 0: a double root at 0.
        return ([0.0, 0.0], 1);
    }
    ([q / c2, c0 / q], 2)
}

/// Where a quantity of one axis is largest in magnitude along a horizon.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// The value there (signed).
    pub value: f64,
    pub time: f64,
    pub interval: usize,
}

/// Peaks of `|p|`, `|v|`, `|a|` (index [`Quantity`] as usize) of each axis
/// along the continuous trajectory of a horizon: jerk linear between the
/// samples `u`, states `x` at times `t`. Exact: every interval's extrema are
/// evaluated at the roots of the next derivative (module docs). Positions
/// only with `positions` (their roots cost a bisection); otherwise their peak
/// is the sampled one.
pub fn continuous_peaks(
    t: &[f64],
    x: &[CartState],
    u: &[[f64; 3]],
    positions: bool,
) -> [[Peak; 3]; 3] {
    let none = Peak {
        value: 0.0,
        time: t.first().copied().unwrap_or(0.0),
        interval: 0,
    };
    let mut peaks = [[none; 3]; 3];
    let mut note = |ax: usize, q: usize, value: f64, time: f64, interval: usize| {
        if value.abs() > peaks[ax][q].value.abs() {
            peaks[ax][q] = Peak {
                value,
                time,
                interval,
            };
        }
    };
    for i in 0..t.len().saturating_sub(1) {
        let h = t[i + 1] - t[i];
        if h <= 0.0 {
            continue;
        }
        for ax in 0..3 {
            let (p, v, a) = (x[i][3 * ax], x[i][3 * ax + 1], x[i][3 * ax + 2]);
            let j0 = u[i][ax];
            let dj = (u[i + 1][ax] - j0) / h;
            let acc = |s: f64| a + s * (j0 + s * dj / 2.0);
            let vel = |s: f64| v + s * (a + s * (j0 / 2.0 + s * dj / 6.0));
            let pos = |s: f64| p + s * (v + s * (a / 2.0 + s * (j0 / 6.0 + s * dj / 24.0)));

            // a: extremum where the jerk j0 + dj·s crosses zero.
            let mut cands = [0.0, h, 0.0];
            let nc = if dj != 0.0 {
                cands[2] = -j0 / dj;
                3
            } else {
                2
            };
            let (_, s) = worst(acc, &cands[..nc], h);
            note(ax, Quantity::Acceleration as usize, acc(s), t[i] + s, i);

            // v: extrema at the roots of a(s) = dj/2 s² + j0 s + a.
            let (roots, nr) = quadratic_roots(dj / 2.0, j0, a);
            let mut vc = [0.0, h, 0.0, 0.0];
            let mut nvc = 2;
            let mut splits = [0.0; 2];
            let mut ns = 0;
            for &r in &roots[..nr] {
                if r > 0.0 && r < h {
                    vc[nvc] = r;
                    nvc += 1;
                    splits[ns] = r;
                    ns += 1;
                }
            }
            let (_, s) = worst(vel, &vc[..nvc], h);
            note(ax, Quantity::Velocity as usize, vel(s), t[i] + s, i);

            // p: extrema at the roots of v(s), one at most on each monotone
            // piece of v between the roots of a(s).
            let mut pc = [0.0, h, 0.0, 0.0, 0.0];
            let mut npc = 2;
            if positions {
                if ns == 2 && splits[0] > splits[1] {
                    splits.swap(0, 1);
                }
                let mut edges = [0.0; 4];
                edges[1..=ns].copy_from_slice(&splits[..ns]);
                edges[ns + 1] = h;
                for k in 0..=ns {
                    let (mut lo, mut hi) = (edges[k], edges[k + 1]);
                    let (vlo, vhi) = (vel(lo), vel(hi));
                    if vlo == 0.0 || vhi == 0.0 || vlo.signum() == vhi.signum() {
                        continue;
                    }
                    let up = vhi > 0.0;
                    for _ in 0..60 {
                        let mid = 0.5 * (lo + hi);
                        if (vel(mid) > 0.0) == up {
                            hi = mid;
                        } else {
                            lo = mid;
                        }
                    }
                    pc[npc] = 0.5 * (lo + hi);
                    npc += 1;
                }
            }
            let (_, s) = worst(pos, &pc[..npc], h);
            note(ax, Quantity::Position as usize, pos(s), t[i] + s, i);
        }
    }
    peaks
}

/// Relative excess of a peak over its limit, as the QP measures it:
/// `(|value| − (limit + 1e-9)) / limit`.
/// Without a limit (infinite), −∞.
fn excess(value: f64, limit: f64) -> f64 {
    if limit.is_finite() {
        (value.abs() - (limit + 1e-9)) / limit
    } else {
        f64::NEG_INFINITY
    }
}

/// Limit of a quantity on one axis (infinite position limit without `s_max`).
fn limit_of(limits: &Limits, q: usize, ax: usize) -> f64 {
    match q {
        0 => limits.s_max.map_or(f64::INFINITY, |s| s[ax]),
        1 => limits.v_max[ax],
        _ => limits.a_max[ax],
    }
}

const QUANTITIES: [Quantity; 3] = [
    Quantity::Position,
    Quantity::Velocity,
    Quantity::Acceleration,
];

/// Worst relative violation of the v, a (and, with `s_max`, p) limits along
/// the continuous trajectory of a horizon ([`continuous_peaks`]). Only
/// violations beyond [`BOUND_TOL_REL`] (plus 1e-9 absolute, as in the QP) are
/// returned. The jerk is linear between samples, so its sample bounds need no
/// check here.
pub fn between_sample_violation(
    limits: &Limits,
    t: &[f64],
    x: &[CartState],
    u: &[[f64; 3]],
) -> Option<LimitViolation> {
    let peaks = continuous_peaks(t, x, u, limits.s_max.is_some());
    let mut worst_v: Option<LimitViolation> = None;
    for ax in 0..3 {
        for (q, quantity) in QUANTITIES.iter().enumerate() {
            let limit = limit_of(limits, q, ax);
            let pk = peaks[ax][q];
            let rel = excess(pk.value, limit);
            if rel > BOUND_TOL_REL && worst_v.is_none_or(|w| rel > w.relative) {
                worst_v = Some(LimitViolation {
                    interval: pk.interval,
                    axis: ax,
                    quantity: *quantity,
                    time: pk.time,
                    value: pk.value,
                    limit,
                    relative: rel,
                });
            }
        }
    }
    worst_v
}

/// Minimum time of the double integrator from `(0, v0)` to `(d, 0)` with
/// `|v| ≤ vm`, `|a| ≤ am` (bang-bang, with a cruise at ±vm if needed);
/// assumes `|v0| ≤ vm`.
fn double_integrator_time(d: f64, v0: f64, vm: f64, am: f64) -> f64 {
    // Move so that the motion ends in the + direction: if stopping at once
    // overshoots d, mirror the problem.
    let stop = v0 * v0.abs() / (2.0 * am);
    let (d, v0) = if d >= stop { (d, v0) } else { (-d, -v0) };
    let v0 = v0.clamp(-vm, vm);
    let vp = (am * d + v0 * v0 / 2.0).max(0.0).sqrt();
    if vp <= vm {
        (2.0 * vp - v0) / am
    } else {
        let cruise = d - (vm * vm - v0 * v0) / (2.0 * am) - vm * vm / (2.0 * am);
        (2.0 * vm - v0) / am + cruise / vm
    }
}

/// Exact minimum time of the jerk-limited rest-to-rest motion over `d`
/// (the 7-phase S-curve: jerk ±jm, acceleration up to am, velocity up to vm).
fn rest_to_rest_time(d: f64, vm: f64, am: f64, jm: f64) -> f64 {
    let d = d.abs();
    if d == 0.0 {
        return 0.0;
    }
    // Time from rest to the peak velocity vp (and, by symmetry, back to rest).
    let ramp = |vp: f64| {
        if vp * jm >= am * am {
            vp / am + am / jm
        } else {
            2.0 * (vp / jm).sqrt()
        }
    };
    // Without a cruise, accelerating to vp and braking covers vp·ramp(vp).
    if vm * ramp(vm) <= d {
        return 2.0 * ramp(vm) + (d - vm * ramp(vm)) / vm;
    }
    let vp = (d * jm.sqrt() / 2.0).powf(2.0 / 3.0);
    if vp * jm < am * am {
        return 4.0 * (vp / jm).sqrt();
    }
    let vp = am / 2.0 * (-am / jm + (am * am / (jm * jm) + 4.0 * d / am).sqrt());
    2.0 * (vp / am + am / jm)
}

/// A lower bound on the time any trajectory within the limits needs to take
/// one axis from `x0 = [p, v, a]` to `[target, 0, 0]`: the largest of
/// - the double integrator in (p, v), |v| ≤ v_max, |a| ≤ a_max (jerk unbounded);
/// - the double integrator in (v, a), |a| ≤ a_max, |j| ≤ j_max (position free);
/// - from rest, the exact jerk-limited S-curve time.
///
/// Each is the minimum time of a relaxation, so none exceeds the true minimum.
pub fn axis_time_lower_bound(x0: [f64; 3], target: f64, v_max: f64, a_max: f64, j_max: f64) -> f64 {
    let [p, v, a] = x0;
    let d = target - p;
    let mut t =
        double_integrator_time(d, v, v_max, a_max).max(double_integrator_time(-v, a, a_max, j_max));
    if v == 0.0 && a == 0.0 {
        t = t.max(rest_to_rest_time(d, v_max, a_max, j_max));
    }
    t
}

/// Shortest-final-time search around one [`HorizonSolver`], built once.
/// The horizon of the last successful search is kept (no allocation per search).
pub struct MinTimeSolver {
    cfg: MinTimeConfig,
    solver: HorizonSolver,
    t: Vec<f64>,
    x: Vec<CartState>,
    u: Vec<[f64; 3]>,
}

impl std::fmt::Debug for MinTimeSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MinTimeSolver")
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

/// `limits` with axis `ax`'s position, velocity and acceleration bounds
/// replaced by `b` (the position only if `s_max` is set).
fn with_axis_bounds(limits: &Limits, ax: usize, b: [f64; 3]) -> Limits {
    let mut l = *limits;
    if let Some(s) = l.s_max.as_mut() {
        s[ax] = b[0];
    }
    l.v_max[ax] = b[1];
    l.a_max[ax] = b[2];
    l
}

/// Running counts of one search.
#[derive(Default)]
struct Counts {
    solves: u32,
    rejections: u32,
    iterations: u32,
}

impl MinTimeSolver {
    pub fn new(cfg: &MinTimeConfig) -> Result<Self, MinTimeError> {
        cfg.validate()?;
        let nu = cfg.n + 1;
        Ok(MinTimeSolver {
            cfg: *cfg,
            solver: HorizonSolver::new(cfg.n, cfg.weights, cfg.limits)?,
            t: vec![0.0; nu],
            x: vec![[0.0; 9]; nu],
            u: vec![[0.0; 3]; nu],
        })
    }

    pub fn config(&self) -> &MinTimeConfig {
        &self.cfg
    }

    /// Changes limit values (whether `s_max` exists is fixed, as for
    /// [`HorizonSolver::set_limits`]).
    pub fn set_limits(&mut self, limits: Limits) -> Result<(), MinTimeError> {
        self.solver.set_limits(limits)?;
        self.cfg.limits = limits;
        Ok(())
    }

    /// Changes the search bound `max_duration`.
    pub fn set_max_duration(&mut self, max_duration: f64) -> Result<(), MinTimeError> {
        let cfg = MinTimeConfig {
            max_duration,
            ..self.cfg
        };
        cfg.validate()?;
        self.cfg = cfg;
        Ok(())
    }

    /// The fixed-final-time solver inside, for solves at a given `t_N` with the
    /// same N, weights and limits.
    pub fn horizon_solver(&mut self) -> &mut HorizonSolver {
        &mut self.solver
    }

    /// Checks the start and the target against the limits (see
    /// [`MinTimeError::StartOutsideLimits`]).
    fn check_ends(&self, x0: &CartState, target: &[f64; 3]) -> Result<(), MinTimeError> {
        let lim = &self.cfg.limits;
        let over = |val: f64, bound: f64| val.abs() > bound * (1.0 + BOUND_TOL_REL) + 1e-9;
        for ax in 0..3 {
            let (p, v, a) = (x0[3 * ax], x0[3 * ax + 1], x0[3 * ax + 2]);
            let coast = v + a * a.abs() / (2.0 * lim.j_max[ax]);
            let mut checks = [
                ("v0", v, lim.v_max[ax]),
                ("a0", a, lim.a_max[ax]),
                ("v0 + a0·|a0|/(2·j_max)", coast, lim.v_max[ax]),
                ("p0", 0.0, 1.0),
            ];
            if let Some(s) = lim.s_max {
                checks[3] = ("p0", p, s[ax]);
                if over(target[ax], s[ax]) {
                    return Err(MinTimeError::TargetOutsideLimits {
                        axis: ax,
                        value: target[ax],
                        limit: s[ax],
                    });
                }
            }
            for (quantity, value, limit) in checks {
                if over(value, limit) {
                    return Err(MinTimeError::StartOutsideLimits {
                        axis: ax,
                        quantity,
                        value,
                        limit,
                    });
                }
            }
        }
        Ok(())
    }

    /// The closed-form lower bound on the duration (largest over the axes).
    pub fn lower_bound(&self, x0: &CartState, target: &[f64; 3]) -> f64 {
        let lim = &self.cfg.limits;
        (0..3)
            .map(|ax| {
                axis_time_lower_bound(
                    [x0[3 * ax], x0[3 * ax + 1], x0[3 * ax + 2]],
                    target[ax],
                    lim.v_max[ax],
                    lim.a_max[ax],
                    lim.j_max[ax],
                )
            })
            .fold(0.0, f64::max)
    }

    /// Whether axis `ax` is feasible at duration `d`; if so, the sample
    /// bounds `[p, v, a]` of that axis that made it so.
    ///
    /// The axes of the QP are independent, so one axis is solved alone: the
    /// others are put at rest on their targets (solved by the exact fast path
    /// in microseconds, all zero).
    ///
    /// The QP's optimum at `d` may break a limit between the samples while
    /// another trajectory of the same discretised problem would not. So the
    /// *sample* bound of each quantity whose continuous peak breaks its limit
    /// is tightened and the axis solved again, up to `max_tightenings` times:
    /// first by the overshoot ratio, `L ← L·limit/|peak|`, then by the secant
    /// through the last two (bound, peak) pairs while the peak stays in the
    /// same interval (the peak inside a first interval from a moving start
    /// responds weakly to a bound that holds at the samples only). If the QP
    /// turns infeasible, the bounds back off halfway to the last solved
    /// ones. Tighter sample bounds keep every original constraint, so an
    /// accepted axis is feasible for the discretised problem and within every
    /// limit in continuous time.
    fn try_axis(
        &mut self,
        ax: usize,
        x0: &CartState,
        t0: f64,
        target: &[f64; 3],
        d: f64,
        counts: &mut Counts,
    ) -> Result<Option<[f64; 3]>, MinTimeError> {
        let mut pb = HorizonProblem {
            x0: *x0,
            t0,
            t_n: t0 + d,
            target: *target,
        };
        for other in (0..3).filter(|&o| o != ax) {
            pb.x0[3 * other..3 * other + 3].copy_from_slice(&[target[other], 0.0, 0.0]);
        }
        let truth = self.cfg.limits;
        let mut bounds = [0, 1, 2].map(|q| limit_of(&truth, q, ax));
        // Bounds of the last solve the QP accepted.
        let mut solved_bounds = bounds;
        // Previous (sample bound, peak, interval) per quantity, for the secant.
        let mut prev: [Option<(f64, f64, usize)>; 3] = [None; 3];
        let mut found = None;
        for round in 0..=self.cfg.max_tightenings {
            if round > 0 {
                self.solver
                    .set_limits(with_axis_bounds(&truth, ax, bounds))?;
            }
            let r = match self.solver.solve(&pb) {
                Ok(r) => r,
                Err(e) => {
                    self.solver.set_limits(truth)?;
                    return Err(e.into());
                }
            };
            counts.solves += 1;
            counts.iterations += r.iterations;
            if r.status != SolveStatus::Solved {
                if round == 0 {
                    break;
                }
                // Tightened too far: back off halfway to the last solved bounds.
                for q in 0..3 {
                    bounds[q] = 0.5 * (bounds[q] + solved_bounds[q]);
                    prev[q] = None;
                }
                continue;
            }
            solved_bounds = bounds;
            let s = &self.solver;
            let peaks = continuous_peaks(s.times(), s.states(), s.inputs(), truth.s_max.is_some());
            let mut ok = true;
            for q in 0..3 {
                let limit = limit_of(&truth, q, ax);
                let pk = peaks[ax][q];
                let peak = pk.value.abs();
                if excess(peak, limit) <= BOUND_TOL_REL {
                    continue;
                }
                ok = false;
                let bound = bounds[q];
                let goal = limit * (1.0 - TIGHTEN_MARGIN);
                // At least the overshoot ratio; the secant (only while the
                // peak stays in the same interval) at most halves.
                let ratio = bound * goal / peak;
                bounds[q] = match prev[q] {
                    Some((b0, p0, i0))
                        if i0 == pk.interval && b0 != bound && (peak - p0) / (bound - b0) > 0.0 =>
                    {
                        let slope = (peak - p0) / (bound - b0);
                        (bound - (peak - goal) / slope).max(0.5 * bound).min(ratio)
                    }
                    _ => ratio,
                };
                prev[q] = Some((bound, peak, pk.interval));
            }
            if ok {
                found = Some(bounds);
                break;
            }
            if round == self.cfg.max_tightenings {
                counts.rejections += 1;
            }
        }
        if found.is_none_or(|b| b != [0, 1, 2].map(|q| limit_of(&truth, q, ax))) {
            self.solver.set_limits(truth)?;
        }
        Ok(found)
    }

    /// Whether duration `d` is feasible: every axis, in `order` (the axis that
    /// failed last moves to the front: likeliest to fail again, which saves
    /// solving the others). If so, the sample bounds.
    fn try_duration(
        &mut self,
        x0: &CartState,
        t0: f64,
        target: &[f64; 3],
        d: f64,
        order: &mut [usize; 3],
        counts: &mut Counts,
    ) -> Result<Option<Limits>, MinTimeError> {
        let mut sample = self.cfg.limits;
        for k in 0..3 {
            let ax = order[k];
            match self.try_axis(ax, x0, t0, target, d, counts)? {
                Some(b) => sample = with_axis_bounds(&sample, ax, b),
                None => {
                    // The order changes the cost only, never the answer.
                    order[..=k].rotate_right(1);
                    return Ok(None);
                }
            }
        }
        Ok(Some(sample))
    }

    /// The final check: all axes at once with the sample bounds found, the
    /// horizon kept if it holds every limit in continuous time.
    fn final_solve(
        &mut self,
        x0: &CartState,
        t0: f64,
        target: &[f64; 3],
        d: f64,
        sample: &Limits,
        counts: &mut Counts,
    ) -> Result<Option<SolveReport>, MinTimeError> {
        let truth = self.cfg.limits;
        self.solver.set_limits(*sample)?;
        let r = self.solver.solve(&HorizonProblem {
            x0: *x0,
            t0,
            t_n: t0 + d,
            target: *target,
        });
        self.solver.set_limits(truth)?;
        let r = r?;
        counts.solves += 1;
        counts.iterations += r.iterations;
        let s = &self.solver;
        if r.status != SolveStatus::Solved
            || between_sample_violation(&truth, s.times(), s.states(), s.inputs()).is_some()
        {
            return Ok(None);
        }
        self.t.copy_from_slice(s.times());
        self.x.copy_from_slice(s.states());
        self.u.copy_from_slice(s.inputs());
        Ok(Some(r))
    }

    /// Axes by decreasing lower bound.
    fn axis_order(&self, x0: &CartState, target: &[f64; 3]) -> [usize; 3] {
        let lim = &self.cfg.limits;
        let lb = |ax: usize| {
            axis_time_lower_bound(
                [x0[3 * ax], x0[3 * ax + 1], x0[3 * ax + 2]],
                target[ax],
                lim.v_max[ax],
                lim.a_max[ax],
                lim.j_max[ax],
            )
        };
        let mut order = [0, 1, 2];
        order.sort_by(|&a, &b| lb(b).total_cmp(&lb(a)));
        order
    }

    /// Whether the horizon of `duration` from `x0` at `t0` is feasible in the
    /// search's sense (every axis solved and within every limit between the
    /// samples, after at most `max_tightenings` re-solves per axis); if so,
    /// the report of the final all-axes solve, and the horizon is in
    /// [`Self::times`] etc.
    pub fn solve_at(
        &mut self,
        x0: &CartState,
        t0: f64,
        target: [f64; 3],
        duration: f64,
    ) -> Result<Option<SolveReport>, MinTimeError> {
        let mut counts = Counts::default();
        let mut order = self.axis_order(x0, &target);
        match self.try_duration(x0, t0, &target, duration, &mut order, &mut counts)? {
            Some(sample) => self.final_solve(x0, t0, &target, duration, &sample, &mut counts),
            None => Ok(None),
        }
    }

    /// The shortest feasible final time from `x0` at `t0` to `[target, 0, 0]`
    /// (module docs: algorithm and what "shortest" means). On success the
    /// horizon is in [`Self::times`], [`Self::states`], [`Self::inputs`].
    pub fn solve(
        &mut self,
        x0: &CartState,
        t0: f64,
        target: [f64; 3],
    ) -> Result<MinTimeReport, MinTimeError> {
        HorizonProblem {
            x0: *x0,
            t0,
            t_n: t0 + 1.0,
            target,
        }
        .validate()?;
        self.check_ends(x0, &target)?;
        let cfg = self.cfg;
        let lower_bound = self.lower_bound(x0, &target);
        let mut order = self.axis_order(x0, &target);
        let mut counts = Counts::default();
        let mut d = lower_bound.max(cfg.min_duration);
        let mut lo = None;
        let mut step = cfg.first_step;
        loop {
            // Scan upward to the first feasible duration.
            let mut sample = loop {
                if d > cfg.max_duration {
                    return Err(MinTimeError::NoFeasibleTime {
                        max_duration: cfg.max_duration,
                        lower_bound,
                        solves: counts.solves,
                    });
                }
                if let Some(b) = self.try_duration(x0, t0, &target, d, &mut order, &mut counts)? {
                    break b;
                }
                lo = Some(d);
                if d == cfg.max_duration {
                    d = f64::INFINITY;
                } else {
                    d = (d * (1.0 + step)).min(cfg.max_duration);
                    step *= cfg.step_growth;
                }
            };
            // Bisect the bracket [lo infeasible, d feasible].
            if let Some(mut lo_d) = lo {
                while d - lo_d > (cfg.rel_tol * d).max(cfg.abs_tol) {
                    let mid = 0.5 * (lo_d + d);
                    match self.try_duration(x0, t0, &target, mid, &mut order, &mut counts)? {
                        Some(b) => {
                            d = mid;
                            sample = b;
                        }
                        None => lo_d = mid,
                    }
                }
                lo = Some(lo_d);
            }
            if let Some(answer) = self.final_solve(x0, t0, &target, d, &sample, &mut counts)? {
                return Ok(MinTimeReport {
                    t_n: self.t[self.t.len() - 1],
                    duration: d,
                    lower_bound,
                    infeasible_below: lo.unwrap_or(lower_bound),
                    solves: counts.solves,
                    between_sample_rejections: counts.rejections,
                    iterations: counts.iterations,
                    answer,
                });
            }
            // The axes together disagree with the axes alone (not expected:
            // they are independent): treat d as infeasible and scan on.
            lo = Some(d);
            d *= 1.0 + cfg.first_step;
        }
    }

    /// Sample times of the last successful search's horizon.
    pub fn times(&self) -> &[f64] {
        &self.t
    }

    /// States of the last successful search's horizon (physical units).
    pub fn states(&self) -> &[CartState] {
        &self.x
    }

    /// Jerks of the last successful search's horizon.
    pub fn inputs(&self) -> &[[f64; 3]] {
        &self.u
    }
}

#[cfg(test)]
mod tests;
