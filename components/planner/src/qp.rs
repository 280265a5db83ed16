//! The fixed-final-time horizon QP of the paper's Sec. III (eq. 10), solved per
//! axis by exact dense methods, with Clarabel as the solver of record.
//!
//! The three axes are independent, so each is its own QP: its decision
//! variables are the jerk samples `u_0 … u_N` and, to keep the KKT system
//! sparse, the states `x_1 … x_N` tied to them by the first-order-hold model
//! of [`crate::model`] as equality rows.
//!
//! **Methods.** Each axis is answered by the first of these that succeeds
//! (see [`Methods`] to force one):
//! 1. [`SolveMethod::EqualityKkt`]: if the equality-constrained optimum
//!    satisfies every bound it is the optimum ([`crate::kkt`]);
//! 2. [`SolveMethod::ActiveSet`]: an exact dual active-set method on the
//!    condensed 12-jerk problem, warm-started from the axis' previous active
//!    set and accepted only if its KKT conditions verify
//!    ([`crate::active_set`]);
//! 3. [`SolveMethod::Clarabel`]: the interior-point solver on the sparse QP,
//!    the solver of record: it takes every axis the others could not certify
//!    and is the only one that reports infeasibility.
//!
//! **Scaling.** Near the end of a motion the horizon shrinks (h → a few ms), far
//! from it h is about a second: in physical units the QP data then span many
//! orders of magnitude. We solve in scaled units instead: time over the horizon
//! length T = t_N − t_0 and, per axis, positions over a length L, so that
//! `p̃ = (p − p₀)/L, ṽ = vT/L, ã = aT²/L, ũ = uT³/L`. The scaled model has
//! h̃ = 1/N for every horizon, so the constraint matrix is built once, at
//! construction, and only P's (diagonal) weights, q and b change between
//! solves. Each axis' cost is divided by a positive constant, which leaves its
//! minimiser unchanged (tested against an unscaled KKT solve in physical
//! units).
//!
//! **Tolerance.** After each solve, whichever method answered, the trajectory
//! is re-propagated in physical units from the returned jerks; a horizon is
//! reported `Solved` only if every bound holds within [`BOUND_TOL_REL`] of the
//! bound (plus 1e-9 absolute) and the terminal state within
//! [`TERMINAL_TOL_REL`] of L.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use dtp_interfaces::{CartState, STATE_DIM};
use serde::{Deserialize, Serialize};

use crate::active_set::{AxisQp, Bound, DualActiveSet, Outcome};
use crate::kkt::Condensed;
use crate::model::{propagate_axis, Foh};

/// Relative tolerance on v/a/j/s bounds of a returned horizon.
pub const BOUND_TOL_REL: f64 = 1e-6;
/// Tolerance on the terminal state, relative to the axis' length scale.
pub const TERMINAL_TOL_REL: f64 = 1e-6;

/// Cost weights of eq. (9): Q = blkdiag(q_pos, q_vel, q_acc) per axis, R per axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Weights {
    pub q_pos: f64,
    pub q_vel: f64,
    pub q_acc: f64,
    pub r: f64,
}

impl Default for Weights {
    /// The paper's Sec. V: Q̄ = blkdiag(0, 1, 1), R̄ = 0.01.
    fn default() -> Self {
        Weights {
            q_pos: 0.0,
            q_vel: 1.0,
            q_acc: 1.0,
            r: 0.01,
        }
    }
}

/// Kinematic limits per axis (X, Y, Z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    pub v_max: [f64; 3],
    pub a_max: [f64; 3],
    pub j_max: [f64; 3],
    /// Optional |p| ≤ s_max (absolute position in the base frame).
    pub s_max: Option<[f64; 3]>,
}

impl Default for Limits {
    /// The paper's Sec. V: v 0.2 m/s, a 5 m/s², jerk 100 m/s³, no position limit.
    fn default() -> Self {
        Limits {
            v_max: [0.2; 3],
            a_max: [5.0; 3],
            j_max: [100.0; 3],
            s_max: None,
        }
    }
}

/// Why a horizon problem or solver set-up was refused (bad input, not a
/// numerical outcome).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpError {
    #[error("{field} must be a finite number > 0 (got {value})")]
    NotPositive { field: &'static str, value: f64 },
    #[error("{field} must be a finite number ≥ 0 (got {value})")]
    Negative { field: &'static str, value: f64 },
    #[error("{field} must be finite")]
    NotFinite { field: &'static str },
    #[error("N must be at least 2 (got {0})")]
    HorizonTooShort(usize),
    #[error("tN ({t_n}) must be greater than t0 ({t0})")]
    TimeOrder { t0: f64, t_n: f64 },
    #[error("clarabel refused the problem set-up: {0}")]
    Setup(String),
}

/// Outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    Solved,
    Infeasible,
    NumericalFailure,
}

/// One horizon problem: from `x0` at `t0` to `[target, 0, 0]` per axis at `t_n`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HorizonProblem {
    pub x0: CartState,
    pub t0: f64,
    pub t_n: f64,
    pub target: [f64; 3],
}

impl HorizonProblem {
    pub fn validate(&self) -> Result<(), QpError> {
        if self.x0.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NotFinite { field: "x0" });
        }
        if self.target.iter().any(|v| !v.is_finite()) {
            return Err(QpError::NotFinite { field: "target" });
        }
        if !self.t0.is_finite() {
            return Err(QpError::NotFinite { field: "t0" });
        }
        if !self.t_n.is_finite() {
            return Err(QpError::NotFinite { field: "tN" });
        }
        if self.t_n - self.t0 <= 0.0 {
            return Err(QpError::TimeOrder {
                t0: self.t0,
                t_n: self.t_n,
            });
        }
        Ok(())
    }
}

/// Summary of the last solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    pub status: SolveStatus,
    /// Value of eq. (9) in physical units (NaN unless solved).
    pub cost: f64,
    /// Clarabel iterations, summed over the axes it solved (0 if none).
    pub iterations: u32,
    /// Active-set add/drop steps, summed over the axes the method was tried on.
    pub active_set_steps: u32,
    /// Largest bound violation relative to the bound (≤ BOUND_TOL_REL when solved).
    pub max_violation: f64,
    /// The most expensive method that answered an axis
    /// (`equality_kkt` < `active_set` < `clarabel`).
    pub method: SolveMethod,
    /// The method that answered each axis; `None` if none did (an earlier
    /// axis was infeasible, or every enabled method failed).
    pub axis_methods: [Option<SolveMethod>; 3],
}

/// How a horizon (or one axis) was solved, cheapest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveMethod {
    /// No bound active: the equality-constrained optimum (see [`crate::kkt`]).
    EqualityKkt,
    /// The dual active-set method with its KKT certificate (see
    /// [`crate::active_set`]).
    ActiveSet,
    /// Clarabel's interior-point method on the full QP.
    Clarabel,
}

/// Which methods may answer an axis; they are tried in the order of
/// [`SolveMethod`]. Default: all. With `clarabel` off an axis the others
/// cannot certify makes the horizon a `numerical_failure` (useful to test a
/// method alone); infeasibility is then never reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Methods {
    pub equality_kkt: bool,
    pub active_set: bool,
    pub clarabel: bool,
}

impl Default for Methods {
    fn default() -> Self {
        Methods {
            equality_kkt: true,
            active_set: true,
            clarabel: true,
        }
    }
}

impl Methods {
    /// Only `method`, without fallback.
    pub fn only(method: SolveMethod) -> Self {
        Methods {
            equality_kkt: method == SolveMethod::EqualityKkt,
            active_set: method == SolveMethod::ActiveSet,
            clarabel: method == SolveMethod::Clarabel,
        }
    }
}

/// One axis' QP as Clarabel receives it: minimise ½xᵀPx + qᵀx subject to
/// Ax + s = b, s in (zero cone of `n_zero` rows) × (nonnegative cone of
/// `n_nonneg` rows). P is upper triangular (here diagonal). See
/// [`HorizonSolver::export_qps`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExportedQp {
    pub n_vars: usize,
    pub n_zero: usize,
    pub n_nonneg: usize,
    pub p: Csc,
    pub q: Vec<f64>,
    pub a: Csc,
    pub b: Vec<f64>,
    /// The first `n_jerks` variables are the scaled jerks ũ_0 … ũ_N.
    pub n_jerks: usize,
    /// u = ũ · `u_scale` (m/s³).
    pub u_scale: f64,
}

/// A compressed-sparse-column matrix (as Clarabel's and SciPy's).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Csc {
    pub m: usize,
    pub n: usize,
    pub colptr: Vec<usize>,
    pub rowval: Vec<usize>,
    pub nzval: Vec<f64>,
}

impl Csc {
    fn of(c: &CscMatrix<f64>, values: Option<&[f64]>) -> Self {
        Csc {
            m: c.m,
            n: c.n,
            colptr: c.colptr.clone(),
            rowval: c.rowval.clone(),
            nzval: values.map_or_else(|| c.nzval.clone(), <[f64]>::to_vec),
        }
    }
}

/// Components of a per-axis state a constraint or cost row refers to.
const POS: usize = 0;
const VEL: usize = 1;
const ACC: usize = 2;

/// Validates limits and weights, naming the bad field.
pub fn validate_limits(l: &Limits) -> Result<(), QpError> {
    for (field, v) in [("v_max", l.v_max), ("a_max", l.a_max), ("j_max", l.j_max)] {
        for x in v {
            if !(x.is_finite() && x > 0.0) {
                return Err(QpError::NotPositive { field, value: x });
            }
        }
    }
    if let Some(s) = l.s_max {
        for x in s {
            if !(x.is_finite() && x > 0.0) {
                return Err(QpError::NotPositive {
                    field: "s_max",
                    value: x,
                });
            }
        }
    }
    Ok(())
}

pub fn validate_weights(w: &Weights) -> Result<(), QpError> {
    for (field, v) in [("q_pos", w.q_pos), ("q_vel", w.q_vel), ("q_acc", w.q_acc)] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(QpError::Negative { field, value: v });
        }
    }
    if !(w.r.is_finite() && w.r > 0.0) {
        return Err(QpError::NotPositive {
            field: "r",
            value: w.r,
        });
    }
    Ok(())
}

/// Where each quantity sits in the QP, per axis.
///
/// Variables per axis: the jerks `ũ_0 … ũ_N`, then the states `x̃_1 … x̃_N`
/// (x̃_0 is data). Positions are variables only when they are limited or
/// weighted (`pos_vars`); otherwise they are eliminated and the terminal
/// position becomes one dense row `p̃_N = Σ (h̃ṽ_i + h̃²/2 ã_i + …)`, which
/// shrinks the KKT system by a third.
#[derive(Debug, Clone, Copy)]
struct Layout {
    n: usize,
    nu: usize,
    pos_vars: bool,
    /// State components per step that are variables (3 or 2).
    nc: usize,
    /// Variables per axis.
    nv: usize,
    n_eq_axis: usize,
    n_ineq_axis: usize,
}

impl Layout {
    fn new(n: usize, limits: &Limits, weights: &Weights) -> Self {
        let pos_vars = limits.s_max.is_some() || weights.q_pos > 0.0;
        let nu = n + 1;
        let nc = if pos_vars { 3 } else { 2 };
        let limited = if limits.s_max.is_some() { 3 } else { 2 };
        Layout {
            n,
            nu,
            pos_vars,
            nc,
            nv: nu + nc * n,
            // Model rows per step, terminal rows; without positions, one
            // position row replaces the position model rows and terminal row.
            n_eq_axis: nc * n + nc + usize::from(!pos_vars),
            n_ineq_axis: 2 * (n - 1) * limited + 2 * nu,
        }
    }

    /// Components that are variables, and the first one.
    fn comps(&self) -> std::ops::Range<usize> {
        if self.pos_vars {
            POS..ACC + 1
        } else {
            VEL..ACC + 1
        }
    }

    /// Index of state component `c` at step `i ≥ 1` of the axis at `base`.
    fn x(&self, base: usize, i: usize, c: usize) -> usize {
        let first = if self.pos_vars { POS } else { VEL };
        base + self.nu + (i - 1) * self.nc + (c - first)
    }

    /// Coefficient of ũ_j in p̃_N (eliminated-position row).
    fn pos_u_coef(&self, foh: &Foh, j: usize) -> f64 {
        let mut c = 0.0;
        if j < self.n {
            c += foh.b0[POS];
        }
        if j >= 1 {
            c += foh.b1[POS];
        }
        c
    }
}

/// A reusable solver for horizons of a fixed N, weights and limit structure.
/// All buffers are allocated in [`HorizonSolver::new`], except Clarabel's,
/// which are built on the first axis that needs it and then reused.
///
/// The axes are independent, so each is its own QP, answered by the first
/// method of [`Methods`] that succeeds (see the module docs). Clarabel's QP
/// layout of one axis (`Layout`): equality rows are the model
/// `x̃_{i+1} − Φ̃x̃_i − b̃₀ũ_i − b̃₁ũ_{i+1} = 0` and the terminal state;
/// inequality rows are `±v, ±a (±p)` at i = 1…N−1 and `±u` at i = 0…N, one
/// non-zero each. Keeping the states as variables keeps the KKT system banded
/// and small to factor, where the condensed form (states eliminated) has dense
/// triangular blocks; the dense methods use the condensed form, which for
/// N = 11 is only 12 variables.
pub struct HorizonSolver {
    n: usize,
    nu: usize,
    weights: Weights,
    limits: Limits,
    /// Scaled model (h̃ = 1/N).
    foh: Foh,
    layout: Layout,
    clarabel: Clarabel,
    p_vals: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    /// Condensed form of one axis (fast path and active set).
    condensed: Condensed,
    axis_qp: AxisQp,
    dual: DualActiveSet,
    /// Per axis, the active rows of the last answer (warm start).
    warm: [Vec<Bound>; 3],
    methods: Methods,
    /// Scaled jerks of the last solve, `3 × (N+1)`.
    scaled_u: Vec<f64>,
    // Per-solve scratch.
    axis_x: Vec<[f64; 3]>,
    axis_u: Vec<f64>,
    // Outputs in physical units.
    t: Vec<f64>,
    x: Vec<CartState>,
    u: Vec<[f64; 3]>,
    report: SolveReport,
}

/// Clarabel for one axis, built when an axis first needs it.
struct Clarabel {
    /// Reference accuracy (see [`HorizonSolver::set_reference_accuracy`]).
    reference: bool,
    solver: Option<DefaultSolver<f64>>,
}

impl std::fmt::Debug for HorizonSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HorizonSolver")
            .field("n", &self.n)
            .field("weights", &self.weights)
            .field("limits", &self.limits)
            .field("methods", &self.methods)
            .field("report", &self.report)
            .finish_non_exhaustive()
    }
}

/// Clarabel's settings: its default tolerances (1e-8) without iterative
/// refinement for speed, or, for reference answers, 1e-10 with refinement
/// (about one more iteration per axis, and each dearer).
fn settings(reference: bool) -> DefaultSettings<f64> {
    let tol = if reference { 1e-10 } else { 1e-8 };
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .max_iter(100)
        .iterative_refinement_enable(reference)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(tol)
        .build()
        .expect("static Clarabel settings are valid")
}

/// Clarabel's problem for one axis (see [`Layout`]): P diagonal (values set
/// per solve), A with the model, terminal and bound rows, and the cones.
fn clarabel_structure(
    n: usize,
    lay: &Layout,
    foh: &Foh,
    limits: &Limits,
) -> (CscMatrix<f64>, CscMatrix<f64>, [SupportedConeT<f64>; 2]) {
    let nu = n + 1;
    let nvar = lay.nv;
    let colptr: Vec<usize> = (0..=nvar).collect();
    let rowval: Vec<usize> = (0..nvar).collect();
    let p = CscMatrix::new(nvar, nvar, colptr, rowval, vec![1.0; nvar]);

    let m = lay.n_eq_axis + lay.n_ineq_axis;
    let mut ti = Vec::new();
    let mut tj = Vec::new();
    let mut tv = Vec::new();
    let mut push = |r: usize, c: usize, v: f64| {
        ti.push(r);
        tj.push(c);
        tv.push(v);
    };
    {
        let base = 0;
        let mut row = 0;
        // Model rows: x_{i+1} − Φ x_i − b0 u_i − b1 u_{i+1} = (Φ x_0 for i = 0).
        for i in 0..n {
            for c in lay.comps() {
                push(row, lay.x(base, i + 1, c), 1.0);
                if i > 0 {
                    for k in lay.comps() {
                        if foh.phi[c][k] != 0.0 {
                            push(row, lay.x(base, i, k), -foh.phi[c][k]);
                        }
                    }
                }
                push(row, base + i, -foh.b0[c]);
                push(row, base + i + 1, -foh.b1[c]);
                row += 1;
            }
        }
        // Terminal state.
        for c in lay.comps() {
            push(row, lay.x(base, n, c), 1.0);
            row += 1;
        }
        if !lay.pos_vars {
            // p̃_N − p̃_0 = Σ_{i<N} (h̃ ṽ_i + h̃²/2 ã_i) + Σ_j coef_j ũ_j.
            for i in 1..n {
                push(row, lay.x(base, i, VEL), foh.phi[POS][VEL]);
                push(row, lay.x(base, i, ACC), foh.phi[POS][ACC]);
            }
            for j in 0..nu {
                push(row, base + j, lay.pos_u_coef(foh, j));
            }
        }
    }
    {
        // Inequalities: condensed row k of [`AxisQp`] (limited states, then
        // jerks) is `+x ≤ hi` at row n_eq + 2k and `−x ≤ −lo` at n_eq + 2k + 1.
        let base = 0;
        let mut row = lay.n_eq_axis;
        for i in 1..n {
            for c in HorizonSolver::limited(limits) {
                for sign in [1.0, -1.0] {
                    push(row, lay.x(base, i, c), sign);
                    row += 1;
                }
            }
        }
        for j in 0..nu {
            for sign in [1.0, -1.0] {
                push(row, base + j, sign);
                row += 1;
            }
        }
    }
    let a = CscMatrix::new_from_triplets(m, nvar, ti, tj, tv);
    let cones = [
        SupportedConeT::ZeroConeT(lay.n_eq_axis),
        SupportedConeT::NonnegativeConeT(lay.n_ineq_axis),
    ];
    (p, a, cones)
}

/// One axis in scaled units (see the module docs).
#[derive(Debug, Clone, Copy)]
struct AxisData {
    /// Length scale L.
    l: f64,
    p0: f64,
    xt0: [f64; 3],
    xt_target: [f64; 3],
    /// Cost weights of p̃, ṽ, ã and ũ, normalised so the largest is 1.
    wc: [f64; 3],
    wu: f64,
    /// Bounds: p̃ ∈ [pos_lo, pos_hi] (if limited), |ṽ| ≤ vb, |ã| ≤ ab, |ũ| ≤ jb.
    pos_lo: f64,
    pos_hi: f64,
    vb: f64,
    ab: f64,
    jb: f64,
}

impl HorizonSolver {
    /// Builds the QP structure for N intervals. `limits.s_max` being `Some` or
    /// `None` fixes whether position rows exist; its values may change later
    /// through [`HorizonSolver::set_limits`].
    pub fn new(n: usize, weights: Weights, limits: Limits) -> Result<Self, QpError> {
        if n < 2 {
            return Err(QpError::HorizonTooShort(n));
        }
        validate_limits(&limits)?;
        validate_weights(&weights)?;
        let nu = n + 1;
        let lay = Layout::new(n, &limits, &weights);
        let nvar = lay.nv;
        let foh = Foh::new(1.0 / n as f64);

        // Condensed rows: E = S_N; C = the limited states at i = 1…N−1, then
        // the jerks.
        let condensed = Condensed::new(
            n,
            &foh,
            [
                weights.q_pos > 0.0,
                weights.q_vel > 0.0,
                weights.q_acc > 0.0,
            ],
        );
        let mut e = Vec::with_capacity(3 * nu);
        for c in 0..3 {
            e.extend_from_slice(condensed.row(n, c));
        }
        let mut crow = Vec::new();
        for i in 1..n {
            for c in Self::limited(&limits) {
                crow.extend_from_slice(condensed.row(i, c));
            }
        }
        for j in 0..nu {
            crow.extend((0..nu).map(|k| if k == j { 1.0 } else { 0.0 }));
        }
        let axis_qp = AxisQp::new(nu, e, crow);
        let dual = DualActiveSet::new(nu, axis_qp.m);

        Ok(HorizonSolver {
            n,
            nu,
            weights,
            limits,
            condensed,
            axis_qp,
            dual,
            warm: std::array::from_fn(|_| Vec::with_capacity(nu)),
            methods: Methods::default(),
            scaled_u: vec![0.0; 3 * nu],
            foh,
            layout: lay,
            clarabel: Clarabel {
                reference: false,
                solver: None,
            },
            p_vals: vec![1.0; nvar],
            q: vec![0.0; nvar],
            b: vec![1.0; lay.n_eq_axis + lay.n_ineq_axis],
            axis_x: vec![[0.0; 3]; nu],
            axis_u: vec![0.0; nu],
            t: vec![0.0; nu],
            x: vec![[0.0; STATE_DIM]; nu],
            u: vec![[0.0; 3]; nu],
            report: SolveReport {
                status: SolveStatus::NumericalFailure,
                cost: f64::NAN,
                iterations: 0,
                active_set_steps: 0,
                max_violation: f64::NAN,
                method: SolveMethod::Clarabel,
                axis_methods: [None; 3],
            },
        })
    }

    /// State components with bounds.
    fn limited(limits: &Limits) -> std::ops::Range<usize> {
        if limits.s_max.is_some() {
            POS..ACC + 1
        } else {
            VEL..ACC + 1
        }
    }

    pub fn n(&self) -> usize {
        self.n
    }

    /// Enables or disables both exact dense methods (equality KKT and active
    /// set; default on); off, every axis goes through Clarabel.
    pub fn set_fast_path(&mut self, on: bool) {
        self.methods.equality_kkt = on;
        self.methods.active_set = on;
    }

    /// Chooses which methods may answer (default: all, cheapest first).
    pub fn set_methods(&mut self, methods: Methods) {
        self.methods = methods;
    }

    pub fn methods(&self) -> Methods {
        self.methods
    }

    /// Runs Clarabel at tolerance 1e-10 with iterative refinement instead of
    /// its defaults (1e-8, no refinement), for reference answers: the
    /// benchmark catalogue, tests, comparisons. With the defaults Clarabel's
    /// jerks can differ from the exact optimum by ~1e-5 relative on long
    /// bound-active horizons (flat directions of the cost).
    pub fn set_reference_accuracy(&mut self, on: bool) {
        if self.clarabel.reference != on {
            self.clarabel.reference = on;
            self.clarabel.solver = None;
        }
    }

    /// Forgets the warm-start active sets (the next solve starts cold).
    pub fn reset_warm_start(&mut self) {
        self.warm.iter_mut().for_each(Vec::clear);
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Changes limit values; whether a position limit exists cannot change.
    pub fn set_limits(&mut self, limits: Limits) -> Result<(), QpError> {
        validate_limits(&limits)?;
        if limits.s_max.is_some() != self.limits.s_max.is_some() {
            return Err(QpError::Setup(
                "s_max presence is fixed when the solver is built".into(),
            ));
        }
        self.limits = limits;
        Ok(())
    }

    /// Scaled data of axis `ax`.
    fn axis_data(&self, pb: &HorizonProblem, ax: usize) -> AxisData {
        let big_t = pb.t_n - pb.t0;
        let lim = &self.limits;
        let w = &self.weights;
        let p0 = pb.x0[3 * ax];
        let v0 = pb.x0[3 * ax + 1];
        let a0 = pb.x0[3 * ax + 2];
        // Length scale of the axis: what it must travel, or what its initial
        // motion would carry it over the horizon; floored so a still axis is
        // well defined (its solution is then zero anyway).
        let l = (pb.target[ax] - p0)
            .abs()
            .max(v0.abs() * big_t)
            .max(a0.abs() * big_t * big_t)
            .max(lim.v_max[ax] * big_t * 1e-6)
            .max(1e-9);
        // Cost weights of each scaled component, normalised per axis (the
        // axes are independent, so this leaves the minimiser unchanged). The
        // common factor l² cancels in the normalisation and is left out, so
        // the three axes of a horizon get the same H, bit for bit (factored
        // once).
        let cscale = [1.0, 1.0 / big_t, 1.0 / (big_t * big_t)];
        let qw = [w.q_pos, w.q_vel, w.q_acc];
        let wc = [
            qw[0] * cscale[0] * cscale[0],
            qw[1] * cscale[1] * cscale[1],
            qw[2] * cscale[2] * cscale[2],
        ];
        let uscale = l / (big_t * big_t * big_t);
        let wu = w.r / (big_t * big_t * big_t * big_t * big_t * big_t);
        let norm = wc.iter().copied().fold(wu, f64::max);
        let s = lim.s_max.map_or(f64::INFINITY, |s| s[ax]);
        AxisData {
            l,
            p0,
            xt0: [0.0, v0 * big_t / l, a0 * big_t * big_t / l],
            xt_target: [(pb.target[ax] - p0) / l, 0.0, 0.0],
            wc: [wc[0] / norm, wc[1] / norm, wc[2] / norm],
            wu: wu / norm,
            pos_lo: -(s + p0) / l,
            pos_hi: (s - p0) / l,
            vb: lim.v_max[ax] * big_t / l,
            ab: lim.a_max[ax] * big_t * big_t / l,
            jb: lim.j_max[ax] / uscale,
        }
    }

    /// Solves one horizon. Bad input is an `Err`; infeasibility and numerical
    /// trouble are a [`SolveStatus`] in the report.
    pub fn solve(&mut self, pb: &HorizonProblem) -> Result<SolveReport, QpError> {
        pb.validate()?;
        let mut lscale = [0.0; 3];
        let mut status = SolveStatus::Solved;
        let mut iterations = 0;
        let mut steps = 0;
        let mut axis_methods = [None; 3];
        let methods = self.methods;
        for ax in 0..3 {
            let d = self.axis_data(pb, ax);
            lscale[ax] = d.l;
            if methods.equality_kkt || methods.active_set {
                self.condensed
                    .prepare(d.xt0, d.wc, d.wu, [d.p0 / d.l, 0.0, 0.0]);
            }
            // A previous answer with active bounds predicts that the
            // equality-constrained optimum violates one: the active set, warm
            // started from those bounds, goes first then.
            let predicted_active = methods.active_set && !self.warm[ax].is_empty();
            if methods.equality_kkt && !predicted_active && self.equality_kkt(ax, &d) {
                axis_methods[ax] = Some(SolveMethod::EqualityKkt);
                continue;
            }
            if methods.active_set {
                let (ok, s) = self.active_set(ax, &d);
                steps += s;
                if ok {
                    // No bound active in the end (a stale warm start): the
                    // fast path gives that point, and so the same bits as
                    // without the warm start.
                    let free = self.warm[ax].is_empty() && methods.equality_kkt;
                    axis_methods[ax] = Some(if free && self.equality_kkt(ax, &d) {
                        SolveMethod::EqualityKkt
                    } else {
                        let nu = self.nu;
                        self.scaled_u[ax * nu..(ax + 1) * nu].copy_from_slice(self.dual.x());
                        SolveMethod::ActiveSet
                    });
                    continue;
                }
            }
            self.warm[ax].clear();
            if !methods.clarabel {
                status = SolveStatus::NumericalFailure;
                continue;
            }
            let (st, it) = self.clarabel(ax, &d)?;
            iterations += it;
            match st {
                SolverStatus::Solved | SolverStatus::AlmostSolved => {
                    axis_methods[ax] = Some(SolveMethod::Clarabel);
                }
                SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                    // One infeasible axis makes the horizon infeasible.
                    status = SolveStatus::Infeasible;
                    break;
                }
                _ => status = SolveStatus::NumericalFailure,
            }
        }
        Ok(self.finish(pb, &lscale, status, iterations, steps, axis_methods))
    }

    /// The equality-constrained optimum of axis `ax` (already prepared), into
    /// `scaled_u`; `true` if it satisfies every bound of the full QP.
    fn equality_kkt(&mut self, ax: usize, d: &AxisData) -> bool {
        let nu = self.nu;
        let n = self.n;
        let u = &mut self.scaled_u[ax * nu..(ax + 1) * nu];
        if !self.condensed.solve_equality(d.xt_target, u) {
            return false;
        }
        let cd = &self.condensed;
        let pos = self.limits.s_max.is_some();
        u.iter().all(|x| x.abs() <= d.jb)
            && (1..n).all(|i| {
                let pos_ok = !pos || {
                    let p = cd.state(i, POS, u);
                    p <= d.pos_hi && p >= d.pos_lo
                };
                pos_ok && cd.state(i, VEL, u).abs() <= d.vb && cd.state(i, ACC, u).abs() <= d.ab
            })
    }

    /// The dual active-set method on axis `ax` (already prepared), warm-started
    /// from the axis' previous active set, into `scaled_u`: `(certified,
    /// steps)`.
    fn active_set(&mut self, ax: usize, d: &AxisData) -> (bool, u32) {
        let (n, nu) = (self.n, self.nu);
        // H's factor, shared with the equality fast path (none if H is not
        // positive definite, which the active set then finds itself).
        self.condensed.factor();
        let cd = &self.condensed;
        let qp = &mut self.axis_qp;
        qp.h.copy_from_slice(cd.hess());
        qp.g.copy_from_slice(cd.grad());
        for c in 0..3 {
            qp.r[c] = d.xt_target[c] - cd.free(n, c);
        }
        // Rows in the order built in `new`: limited states, then jerks.
        let mut k = 0;
        for i in 1..n {
            for c in Self::limited(&self.limits) {
                let (lo, hi) = match c {
                    POS => (d.pos_lo, d.pos_hi),
                    VEL => (-d.vb, d.vb),
                    _ => (-d.ab, d.ab),
                };
                let f = cd.free(i, c);
                qp.lo[k] = lo - f;
                qp.hi[k] = hi - f;
                k += 1;
            }
        }
        for _ in 0..nu {
            qp.lo[k] = -d.jb;
            qp.hi[k] = d.jb;
            k += 1;
        }
        let outcome = self.dual.solve(qp, cd.factored(), &self.warm[ax]);
        let steps = self.dual.steps();
        if outcome != Outcome::Optimal || !self.dual.certify(qp) {
            return (false, steps);
        }
        self.scaled_u[ax * nu..(ax + 1) * nu].copy_from_slice(self.dual.x());
        self.dual.active_into(&mut self.warm[ax]);
        (true, steps)
    }

    /// Clarabel's data of one axis in scaled units: P's diagonal, q and b
    /// (the structure is [`clarabel_structure`]'s).
    fn fill_clarabel_data(&mut self, d: &AxisData) {
        let n = self.n;
        let nu = self.nu;
        let lay = self.layout;
        let base = 0;
        for j in 0..nu {
            self.p_vals[base + j] = 2.0 * d.wu;
            self.q[base + j] = 0.0;
        }
        for i in 1..=n {
            for c in lay.comps() {
                let k = lay.x(base, i, c);
                // x_N is fixed by the terminal constraint and not in eq. (9).
                let wgt = if i < n { d.wc[c] } else { 0.0 };
                self.p_vals[k] = 2.0 * wgt;
                // Position is weighted in absolute terms: (p̃ + p₀/L)².
                self.q[k] = if c == POS {
                    2.0 * wgt * d.p0 / d.l
                } else {
                    0.0
                };
            }
        }
        // b: model rows (x̃_0 enters the first), terminal, inequalities.
        let phi = &self.foh.phi;
        let xt0 = d.xt0;
        let mut row = 0;
        for i in 0..n {
            for c in lay.comps() {
                self.b[row] = if i == 0 {
                    (0..3).map(|k| phi[c][k] * xt0[k]).sum()
                } else {
                    0.0
                };
                row += 1;
            }
        }
        for c in lay.comps() {
            self.b[row] = d.xt_target[c];
            row += 1;
        }
        if !lay.pos_vars {
            // The i = 0 terms of the position row are data.
            self.b[row] = d.xt_target[POS] - phi[POS][VEL] * xt0[VEL] - phi[POS][ACC] * xt0[ACC];
        }
        let mut row = lay.n_eq_axis;
        for _ in 1..n {
            for c in Self::limited(&self.limits) {
                let (hi, lo) = match c {
                    POS => (d.pos_hi, -d.pos_lo),
                    VEL => (d.vb, d.vb),
                    _ => (d.ab, d.ab),
                };
                self.b[row] = hi;
                self.b[row + 1] = lo;
                row += 2;
            }
        }
        for _ in 0..nu {
            self.b[row] = d.jb;
            self.b[row + 1] = d.jb;
            row += 2;
        }
    }

    /// Clarabel on axis `ax`: fills P, q, b, solves, copies the jerks into
    /// `scaled_u` and records the active rows as the next warm start.
    fn clarabel(&mut self, ax: usize, d: &AxisData) -> Result<(SolverStatus, u32), QpError> {
        let n = self.n;
        let nu = self.nu;
        let lay = self.layout;
        self.fill_clarabel_data(d);
        let cl = &mut self.clarabel;
        let solver = match &mut cl.solver {
            Some(s) => s,
            slot => {
                let (p, a, cones) = clarabel_structure(n, &lay, &self.foh, &self.limits);
                let s =
                    DefaultSolver::new(&p, &self.q, &a, &self.b, &cones, settings(cl.reference))
                        .map_err(|e| QpError::Setup(e.to_string()))?;
                slot.insert(s)
            }
        };
        solver
            .update_P(&self.p_vals)
            .and_then(|_| solver.update_q(&self.q))
            .and_then(|_| solver.update_b(&self.b))
            .map_err(|e| QpError::Setup(e.to_string()))?;
        solver.solve();
        let sol = &solver.solution;
        self.scaled_u[ax * nu..(ax + 1) * nu].copy_from_slice(&sol.x[..nu]);
        // Active rows (z > s) in the condensed numbering: row k is Clarabel's
        // rows n_eq + 2k (upper) and n_eq + 2k + 1 (lower).
        let warm = &mut self.warm[ax];
        warm.clear();
        if matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) {
            let ineq = lay.n_eq_axis..lay.n_eq_axis + lay.n_ineq_axis;
            for (r, (z, s)) in sol.z[ineq.clone()].iter().zip(&sol.s[ineq]).enumerate() {
                if z > s && warm.len() < warm.capacity() {
                    warm.push(Bound {
                        k: (r / 2) as u32,
                        upper: r % 2 == 0,
                    });
                }
            }
        }
        Ok((sol.status, sol.iterations))
    }

    /// Re-propagates the scaled jerks in physical units, checks bounds and
    /// terminal state, computes the cost of eq. (9) and records the report.
    fn finish(
        &mut self,
        pb: &HorizonProblem,
        lscale: &[f64; 3],
        status: SolveStatus,
        iterations: u32,
        active_set_steps: u32,
        axis_methods: [Option<SolveMethod>; 3],
    ) -> SolveReport {
        let method = axis_methods
            .iter()
            .flatten()
            .copied()
            .max()
            .unwrap_or(SolveMethod::Clarabel);
        let n = self.n;
        let nu = self.nu;
        let big_t = pb.t_n - pb.t0;
        let h = big_t / n as f64;
        let lim = self.limits;
        let w = self.weights;

        // Physical trajectory from the jerks, and the checks.
        for i in 0..nu {
            self.t[i] = pb.t0 + h * i as f64;
        }
        let foh = Foh::new(h);
        let mut max_violation: f64 = 0.0;
        let mut terminal_ok = true;
        let mut cost = 0.0;
        for ax in 0..3 {
            let uscale = lscale[ax] / (big_t * big_t * big_t);
            for j in 0..nu {
                let uj = if status == SolveStatus::Solved {
                    self.scaled_u[ax * nu + j] * uscale
                } else {
                    0.0
                };
                self.axis_u[j] = uj;
                self.u[j][ax] = uj;
            }
            let x0 = [pb.x0[3 * ax], pb.x0[3 * ax + 1], pb.x0[3 * ax + 2]];
            propagate_axis(&foh, x0, &self.axis_u, &mut self.axis_x);
            for i in 0..nu {
                for c in 0..3 {
                    self.x[i][3 * ax + c] = self.axis_x[i][c];
                }
            }
            let viol = |val: f64, bound: f64| ((val.abs() - bound) / bound).max(0.0);
            for i in 1..n {
                let [p, v, a] = self.axis_x[i];
                max_violation = max_violation
                    .max(viol(v, lim.v_max[ax] + 1e-9))
                    .max(viol(a, lim.a_max[ax] + 1e-9));
                if let Some(s) = lim.s_max {
                    max_violation = max_violation.max(viol(p, s[ax] + 1e-9));
                }
                cost += w.q_pos * p * p + w.q_vel * v * v + w.q_acc * a * a;
            }
            for j in 0..nu {
                max_violation = max_violation.max(viol(self.axis_u[j], lim.j_max[ax] + 1e-9));
                cost += w.r * self.axis_u[j] * self.axis_u[j];
            }
            let [pn, vn, an] = self.axis_x[n];
            let l = lscale[ax];
            let tol = TERMINAL_TOL_REL * l + 1e-12;
            if (pn - pb.target[ax]).abs() > tol
                || (vn * big_t).abs() > tol
                || (an * big_t * big_t).abs() > tol
            {
                terminal_ok = false;
            }
        }
        let status = if status == SolveStatus::Solved
            && (max_violation > BOUND_TOL_REL || !terminal_ok || !cost.is_finite())
        {
            SolveStatus::NumericalFailure
        } else {
            status
        };
        self.report = SolveReport {
            status,
            cost: if status == SolveStatus::Solved {
                cost
            } else {
                f64::NAN
            },
            iterations,
            active_set_steps,
            max_violation,
            method,
            axis_methods,
        };
        self.report
    }

    /// The QPs Clarabel solves for `pb`, one per axis, exactly as this solver
    /// builds them (scaled units, see the module docs), for solving the same
    /// problems elsewhere (`dtp-bench` feeds them to Clarabel's and cvxpy's
    /// Python APIs). The solution's first N+1 entries times
    /// [`ExportedQp::u_scale`] are the axis' jerks in physical units.
    pub fn export_qps(&mut self, pb: &HorizonProblem) -> Result<[ExportedQp; 3], QpError> {
        pb.validate()?;
        let (p, a, _) = clarabel_structure(self.n, &self.layout, &self.foh, &self.limits);
        let mut out = Vec::with_capacity(3);
        for ax in 0..3 {
            let d = self.axis_data(pb, ax);
            self.fill_clarabel_data(&d);
            let big_t = pb.t_n - pb.t0;
            out.push(ExportedQp {
                n_vars: p.n,
                n_zero: self.layout.n_eq_axis,
                n_nonneg: self.layout.n_ineq_axis,
                p: Csc::of(&p, Some(&self.p_vals)),
                q: self.q.clone(),
                a: Csc::of(&a, None),
                b: self.b.clone(),
                n_jerks: self.nu,
                u_scale: d.l / (big_t * big_t * big_t),
            });
        }
        out.try_into()
            .map_err(|_| QpError::Setup("three axes expected".into()))
    }

    /// Sample times `t_0 … t_N` of the last solve.
    pub fn times(&self) -> &[f64] {
        &self.t
    }

    /// States `x_0 … x_N` of the last solve (physical units).
    pub fn states(&self) -> &[CartState] {
        &self.x
    }

    /// Jerks `u_0 … u_N` of the last solve (physical units).
    pub fn inputs(&self) -> &[[f64; 3]] {
        &self.u
    }

    pub fn report(&self) -> SolveReport {
        self.report
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests: a panic is the failure report
mod tests {
    use super::*;

    /// What a solver reuses between solves (the factor of H shared by the
    /// axes, the equalities' working set, the warm start) never changes an
    /// answer: every problem of a re-plan sequence, solved in turn by one
    /// solver, gives the bits a fresh solver gives for it alone.
    #[test]
    fn reused_factorisations_and_warm_starts_give_a_fresh_solvers_bits() {
        for name in [
            "free",
            "velocity_limited",
            "acceleration_limited",
            "jerk_limited",
            "position_limited",
        ] {
            let set = crate::cases::case_set(name).unwrap();
            let mut seq = HorizonSolver::new(11, Weights::default(), set.limits).unwrap();
            let mut active = 0;
            for pb in &set.problems {
                let r = seq.solve(pb).unwrap();
                let mut fresh = HorizonSolver::new(11, Weights::default(), set.limits).unwrap();
                let rf = fresh.solve(pb).unwrap();
                assert_eq!(r.status, rf.status, "{name}");
                let bits = |s: &HorizonSolver| -> Vec<u64> {
                    s.inputs().iter().flatten().map(|v| v.to_bits()).collect()
                };
                assert_eq!(bits(&seq), bits(&fresh), "{name}: t0 {}", pb.t0);
                active += r
                    .axis_methods
                    .iter()
                    .filter(|m| **m == Some(SolveMethod::ActiveSet))
                    .count();
            }
            if name != "free" {
                assert!(active > 0, "{name}: no axis took the active set");
            }
        }
    }

    /// The exported QPs, solved on their own by Clarabel, give the jerks the
    /// solver answers (free and bound-active horizons, with and without
    /// position rows).
    #[test]
    fn exported_qps_solved_alone_give_the_solvers_jerks() {
        for set in ["free", "velocity_limited", "position_limited"] {
            let set = crate::cases::case_set(set).unwrap();
            let mut s = HorizonSolver::new(11, Weights::default(), set.limits).unwrap();
            for pb in set.problems.iter().step_by(7) {
                let r = s.solve(pb).unwrap();
                assert_eq!(r.status, SolveStatus::Solved);
                let want = s.inputs().to_vec();
                let scale = want.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
                for (ax, e) in s.export_qps(pb).unwrap().iter().enumerate() {
                    let csc = |c: &Csc| {
                        CscMatrix::new(
                            c.m,
                            c.n,
                            c.colptr.clone(),
                            c.rowval.clone(),
                            c.nzval.clone(),
                        )
                    };
                    let cones = [
                        SupportedConeT::ZeroConeT(e.n_zero),
                        SupportedConeT::NonnegativeConeT(e.n_nonneg),
                    ];
                    let mut c = DefaultSolver::new(
                        &csc(&e.p),
                        &e.q,
                        &csc(&e.a),
                        &e.b,
                        &cones,
                        settings(true),
                    )
                    .unwrap();
                    c.solve();
                    assert_eq!(c.solution.status, SolverStatus::Solved);
                    for j in 0..e.n_jerks {
                        let u = c.solution.x[j] * e.u_scale;
                        assert!(
                            (u - want[j][ax]).abs() <= 1e-5 * scale,
                            "{} axis {ax} u_{j}: {u} vs {}",
                            set.name,
                            want[j][ax]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn an_active_set_stopped_by_its_step_cap_falls_back_to_clarabel() {
        // The paper's motion in 1.3 s: velocity-limited on X and Y.
        let pb = HorizonProblem {
            x0: [0.0; 9],
            t0: 0.0,
            t_n: 1.3,
            target: [0.2, -0.2, 0.05],
        };
        let mut s = HorizonSolver::new(11, Weights::default(), Limits::default()).unwrap();
        let r = s.solve(&pb).unwrap();
        assert_eq!(r.method, SolveMethod::ActiveSet);
        let u = s.inputs().to_vec();
        s.reset_warm_start();
        s.dual.set_max_steps(1);
        let r = s.solve(&pb).unwrap();
        assert_eq!(r.status, SolveStatus::Solved);
        assert_eq!(
            r.axis_methods,
            [
                Some(SolveMethod::Clarabel),
                Some(SolveMethod::Clarabel),
                Some(SolveMethod::EqualityKkt)
            ]
        );
        let scale = u.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        for (a, b) in s.inputs().iter().flatten().zip(u.iter().flatten()) {
            assert!((a - b).abs() <= 1e-4 * scale);
        }
    }
}
