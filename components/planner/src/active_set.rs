//! Exact dual active-set method for one axis of the condensed horizon QP, and
//! the KKT certificate that decides whether its answer is accepted.
//!
//! With the states eliminated ([`crate::kkt`]) one axis is
//!
//! ```text
//! min ½ũᵀHũ + gᵀũ   s.t.  Eũ = r (terminal state, 3 rows),  lo ≤ Cũ ≤ hi
//! ```
//!
//! with 12 jerks, H positive definite (R > 0), and two-sided rows for the
//! jerks and for v, a (and p) at i = 1…N−1. This is solved by the dual method
//! of Goldfarb and Idnani (Math. Programming 27, 1983): it starts from the
//! optimum of a subset of the constraints (the equalities, or those plus a
//! guessed working set), which need not be feasible, and adds violated rows
//! one at a time, dropping rows whose multiplier would turn negative, so every
//! iterate is optimal for its working set and the dual objective grows. The
//! working set is kept as a QR factorisation of `L⁻¹N` (`H = LLᵀ`, N the
//! active normals) through `J = L⁻ᵀQ`: `JᵀN = [R; 0]`, updated by Givens
//! rotations in O(n²) per step, so a step costs about as much as one dense
//! matrix-vector product.
//!
//! **Warm start.** The MPC re-plans a similar problem every 0.2 s, so the
//! previous solve's active set is a good guess: its rows are put into the
//! factorisation with the equalities, the optimum on that set is computed
//! directly, and rows with a negative multiplier are dropped until the point
//! is dual feasible, which is a valid start for the method above.
//!
//! **Certificate.** `certify` checks the KKT conditions of the answer
//! against the problem data, not the factorisation: primal feasibility of
//! every row, stationarity `Hũ + g = Eᵀλ + Σ σ_k μ_k c_k`, multiplier signs
//! `μ_k ≥ 0` and complementarity (rows with a multiplier are on their bound).
//! For a convex QP these are sufficient for global optimality. The caller
//! falls back to Clarabel when the method stops (iteration cap, a singular
//! factor, what looks like infeasibility — the method cannot prove it
//! reliably in floating point) or the certificate fails.

use crate::dense::{self, dot};

/// Relative tolerance of the certificate (primal rows, complementarity,
/// stationarity), against the magnitudes in each sum.
pub(crate) const CERT_TOL: f64 = 1e-9;
/// The method stops when no row is violated by more than this (relative to
/// the magnitudes in the row's sum).
const VIOL_TOL: f64 = 1e-11;
/// A new normal is taken as dependent on the working set when the part of it
/// the set cannot represent is this small relative to the whole.
const DEP_TOL: f64 = 1e-10;

/// A two-sided row at one of its bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Bound {
    /// Row of `C`.
    pub k: u32,
    /// At `hi` (else at `lo`).
    pub upper: bool,
}

impl Bound {
    /// Its place in the canonical order of a working set.
    fn order(&self) -> (u32, bool) {
        (self.k, self.upper)
    }
}

/// A row of the working set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Row {
    Eq(u32),
    Ineq(Bound),
}

/// One axis' condensed QP. The rows `E`, `C` are fixed at construction (the
/// scaled model is the same for every horizon); H, g, r, lo, hi change per
/// solve.
#[derive(Debug, Clone)]
pub(crate) struct AxisQp {
    pub n: usize,
    pub neq: usize,
    pub m: usize,
    /// `n × n` row-major.
    pub h: Vec<f64>,
    pub g: Vec<f64>,
    /// `neq × n` row-major.
    pub e: Vec<f64>,
    pub r: Vec<f64>,
    /// `m × n` row-major.
    pub c: Vec<f64>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    /// Euclidean norms of the rows of C (to compare violations).
    c_norm: Vec<f64>,
    /// Per row of C, the columns from its first to its last non-zero
    /// (a state at sample i depends on ũ_0 … ũ_i only, a jerk
    /// row on one jerk): the products outside add exact zeros.
    c_span: Vec<(usize, usize)>,
}

impl AxisQp {
    pub(crate) fn new(n: usize, e: Vec<f64>, c: Vec<f64>) -> Self {
        let neq = e.len() / n;
        let m = c.len() / n;
        let c_norm = c
            .chunks(n)
            .map(|row| {
                row.iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt()
                    .max(f64::MIN_POSITIVE)
            })
            .collect();
        let c_span = c
            .chunks(n)
            .map(|row| match row.iter().position(|v| *v != 0.0) {
                Some(a) => (a, n - row.iter().rev().position(|v| *v != 0.0).unwrap_or(0)),
                None => (0, 0),
            })
            .collect();
        AxisQp {
            n,
            neq,
            m,
            h: vec![0.0; n * n],
            g: vec![0.0; n],
            e,
            r: vec![0.0; neq],
            c,
            lo: vec![0.0; m],
            hi: vec![0.0; m],
            c_norm,
            c_span,
        }
    }

    /// [`dot_mag`] of row k of C with `x`, over the row's non-zeros.
    #[inline]
    fn c_dot_mag(&self, k: usize, x: &[f64]) -> (f64, f64) {
        let (a, b) = self.c_span[k];
        dot_mag(&self.c_row(k)[a..b], &x[a..b])
    }

    fn c_row(&self, k: usize) -> &[f64] {
        &self.c[k * self.n..(k + 1) * self.n]
    }

    fn e_row(&self, i: usize) -> &[f64] {
        &self.e[i * self.n..(i + 1) * self.n]
    }
}

/// `(Σ a_j b_j, Σ |a_j b_j|)`: the value and the magnitude its rounding
/// error scales with.
#[inline]
fn dot_mag(a: &[f64], b: &[f64]) -> (f64, f64) {
    a.iter().zip(b).fold((0.0, 0.0), |(s, m), (x, y)| {
        let p = x * y;
        (s + p, m + p.abs())
    })
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Outcome {
    /// No row violated: the answer is in [`DualActiveSet::x`] (still to be
    /// certified).
    Optimal,
    /// A violated row that no step can satisfy (infeasible, or too
    /// degenerate to tell).
    Infeasible,
    /// More add/drop steps than the cap (degeneracy, cycling).
    StepLimit,
    /// H not positive definite or dependent equality rows.
    Singular,
}

/// Workspace of the dual active-set method; all buffers are allocated in
/// [`DualActiveSet::new`].
#[derive(Debug, Clone)]
pub(crate) struct DualActiveSet {
    n: usize,
    /// Cholesky factor of H (lower, row-major).
    l: Vec<f64>,
    /// `J = L⁻ᵀQ` by columns: `jt[k * n + r] = J[r][k]`, so that the basis
    /// vectors (columns of J) are contiguous for dot products and rotations.
    jt: Vec<f64>,
    /// `L⁻ᵀ` (J with no row in the working set), to restart from.
    jt0: Vec<f64>,
    /// Upper-triangular R of `JᵀN = [R; 0]`, `rr[i * n + k]`, first q columns.
    rr: Vec<f64>,
    act: Vec<Row>,
    /// The final active rows in canonical order (scratch).
    canon: Vec<Bound>,
    mult: Vec<f64>,
    x: Vec<f64>,
    // Scratch.
    np: Vec<f64>,
    d: Vec<f64>,
    z: Vec<f64>,
    rv: Vec<f64>,
    alpha: Vec<f64>,
    /// Add and drop steps of the last solve.
    steps: u32,
    max_steps: u32,
    /// What the last factorisation and the working set of the equalities
    /// alone were computed from (H, then E, bit for bit): the three axes of a
    /// horizon share H, and E never changes, so most solves reuse both. A
    /// reused state is the one recomputing would give, to the bit.
    reuse: Reuse,
}

#[derive(Debug, Clone, Default)]
struct Reuse {
    /// H of `l`, `jt0` (empty: nothing factored yet).
    h: Vec<u64>,
    /// E of `jt_eq`, `rr_eq` (empty: not taken since `h`).
    e: Vec<u64>,
    jt_eq: Vec<f64>,
    rr_eq: Vec<f64>,
}

fn same_bits(key: &[u64], x: &[f64]) -> bool {
    key.len() == x.len() && key.iter().zip(x).all(|(k, v)| *k == v.to_bits())
}

fn set_bits(key: &mut Vec<u64>, x: &[f64]) {
    key.clear();
    key.extend(x.iter().map(|v| v.to_bits()));
}

impl DualActiveSet {
    /// Workspace for `n` variables and `m` two-sided rows.
    pub(crate) fn new(n: usize, m: usize) -> Self {
        DualActiveSet {
            n,
            l: vec![0.0; n * n],
            jt: vec![0.0; n * n],
            jt0: vec![0.0; n * n],
            rr: vec![0.0; n * n],
            act: Vec::with_capacity(n),
            canon: Vec::with_capacity(n),
            mult: vec![0.0; n],
            x: vec![0.0; n],
            np: vec![0.0; n],
            d: vec![0.0; n],
            z: vec![0.0; n],
            rv: vec![0.0; n],
            alpha: vec![0.0; n],
            steps: 0,
            // Far above what non-degenerate problems need (each row enters
            // about once), low enough to bound the time spent on a cycling one.
            max_steps: (2 * (n + m) + 10) as u32,
            reuse: Reuse {
                h: Vec::with_capacity(n * n),
                e: Vec::with_capacity(n * n),
                jt_eq: vec![0.0; n * n],
                rr_eq: vec![0.0; n * n],
            },
        }
    }

    /// The answer of the last [`DualActiveSet::solve`].
    pub(crate) fn x(&self) -> &[f64] {
        &self.x
    }

    pub(crate) fn steps(&self) -> u32 {
        self.steps
    }

    /// Lowers the step cap (tests of the fallback).
    #[cfg(test)]
    pub(crate) fn set_max_steps(&mut self, n: u32) {
        self.max_steps = n;
    }

    /// Inequality rows of the final working set, for the next warm start.
    pub(crate) fn active_into(&self, out: &mut Vec<Bound>) {
        out.clear();
        for row in &self.act {
            if let Row::Ineq(b) = row {
                if out.len() < out.capacity() {
                    out.push(*b);
                }
            }
        }
    }

    /// Solves `qp` from the working set `warm` (may be empty or stale);
    /// `l` is H's Cholesky factor (lower, row-major) when the caller has it
    /// (the axes' condensed problem factors the same H), else it is computed.
    ///
    /// The answer is then recomputed from the final active rows alone, put
    /// into a fresh factorisation in the order of their row numbers, so that
    /// it does not depend on the path (warm start, order of adds and drops):
    /// the same problem gives the same bits whatever was solved before.
    pub(crate) fn solve(&mut self, qp: &AxisQp, l: Option<&[f64]>, warm: &[Bound]) -> Outcome {
        debug_assert_eq!(qp.n, self.n);
        self.steps = 0;
        if !self.factor(&qp.h, l) {
            return Outcome::Singular;
        }
        if !self.start(qp, warm.iter().copied()) {
            return Outcome::Singular;
        }
        // Optimum on the working set; drop rows until it is dual feasible.
        let mut first = true;
        loop {
            self.optimum_on_working_set(qp);
            let guessed = qp.neq..self.act.len();
            if first && !guessed.is_empty() && guessed.clone().all(|k| self.mult[k] < 0.0) {
                // Every guessed row has the wrong sign: the guess (another
                // motion's active set, after a new goal) says nothing about
                // this problem. Start from the equalities, as a new solver
                // would, rather than drop the rows one at a time.
                self.jt.copy_from_slice(&self.jt0);
                if !self.start(qp, std::iter::empty()) {
                    return Outcome::Singular;
                }
                self.steps += 1;
                first = false;
                continue;
            }
            first = false;
            let worst = (qp.neq..self.act.len())
                .filter(|&k| self.mult[k] < 0.0)
                .min_by(|&a, &b| self.mult[a].total_cmp(&self.mult[b]));
            match worst {
                Some(k) => {
                    self.drop_row(k);
                    self.steps += 1;
                }
                None => break,
            }
        }
        let outcome = self.iterate(qp);
        // A warm start in canonical order that took no step and kept every
        // row already is the recomputation below, bit for bit (the same rows
        // added in the same order to the same factorisation): the steady
        // state of a re-plan, skipped.
        let neq = qp.neq;
        let canonical_warm = self.steps == 0
            && self.act.len() == neq + warm.len()
            && self.act[neq..]
                .iter()
                .zip(warm)
                .all(|(r, b)| *r == Row::Ineq(*b))
            && warm.windows(2).all(|w| w[0].order() < w[1].order());
        if outcome == Outcome::Optimal && !canonical_warm {
            // Canonical order: the inequality rows sorted (equalities first,
            // as they were).
            self.act[neq..].sort_unstable_by_key(|r| match r {
                Row::Ineq(b) => b.order(),
                Row::Eq(i) => (*i, false),
            });
            let mut rows = std::mem::take(&mut self.canon);
            self.active_into(&mut rows);
            self.jt.copy_from_slice(&self.jt0);
            let ok = self.start(qp, rows.iter().copied());
            self.canon = rows;
            if !ok {
                return Outcome::Singular;
            }
            self.optimum_on_working_set(qp);
        }
        outcome
    }

    /// Empties the working set (J must be `L⁻ᵀ`), then adds the equalities
    /// and the rows of `warm` that are independent of those before them.
    /// `false` if the equalities are dependent.
    fn start(&mut self, qp: &AxisQp, warm: impl Iterator<Item = Bound>) -> bool {
        self.act.clear();
        let e = &qp.e[..qp.neq * qp.n];
        if same_bits(&self.reuse.e, e) {
            self.jt.copy_from_slice(&self.reuse.jt_eq);
            self.rr.copy_from_slice(&self.reuse.rr_eq);
            self.act.extend((0..qp.neq).map(|i| Row::Eq(i as u32)));
            self.mult[..qp.neq].fill(0.0);
        } else {
            for i in 0..qp.neq {
                self.load(qp, Row::Eq(i as u32));
                if !self.add(Row::Eq(i as u32), 0.0) {
                    return false;
                }
            }
            set_bits(&mut self.reuse.e, e);
            self.reuse.jt_eq.copy_from_slice(&self.jt);
            self.reuse.rr_eq.copy_from_slice(&self.rr);
        }
        for b in warm {
            if (b.k as usize) < qp.m && self.act.len() < self.n {
                self.load(qp, Row::Ineq(b));
                self.add(Row::Ineq(b), 0.0);
            }
        }
        true
    }

    /// The primal-dual iterations of Goldfarb–Idnani from a dual-feasible
    /// working set.
    fn iterate(&mut self, qp: &AxisQp) -> Outcome {
        let n = self.n;
        loop {
            if self.steps > self.max_steps {
                return Outcome::StepLimit;
            }
            // Step 1: the most violated row (violation over the row's norm).
            let Some(p) = self.most_violated(qp) else {
                return Outcome::Optimal;
            };
            let b_p = self.load(qp, p);
            let mut up = 0.0; // multiplier of p
            loop {
                if self.steps > self.max_steps {
                    return Outcome::StepLimit;
                }
                let q = self.act.len();
                // Step 2a: primal direction z = J₂J₂ᵀn_p, dual direction r = R⁻¹J₁ᵀn_p.
                self.project_normal();
                let d_norm = self.d.iter().map(|v| v * v).sum::<f64>().sqrt();
                let d2_norm = self.d[q..].iter().map(|v| v * v).sum::<f64>().sqrt();
                self.z.fill(0.0);
                for k in q..n {
                    let dk = self.d[k];
                    for (z, j) in self.z.iter_mut().zip(&self.jt[k * n..(k + 1) * n]) {
                        *z += dk * j;
                    }
                }
                self.back_substitute(q);
                // Step 2b: partial (dual) step length t1 and its blocking row.
                let mut t1 = f64::INFINITY;
                let mut block = usize::MAX;
                let r_scale = self.rv[..q].iter().fold(0.0f64, |m, v| m.max(v.abs()));
                for k in qp.neq..q {
                    if self.rv[k] > 1e-14 * r_scale {
                        let t = self.mult[k] / self.rv[k];
                        if t < t1 {
                            t1 = t;
                            block = k;
                        }
                    }
                }
                // Full (primal) step length t2 that puts p on its bound.
                let s_p = dot(&self.np, &self.x) - b_p;
                let t2 = if d2_norm <= DEP_TOL * d_norm || d2_norm == 0.0 {
                    f64::INFINITY
                } else {
                    -s_p / (d2_norm * d2_norm)
                };
                let t = t1.min(t2);
                if !t.is_finite() {
                    return Outcome::Infeasible;
                }
                // Step 2c.
                for k in 0..q {
                    self.mult[k] -= t * self.rv[k];
                }
                up += t;
                if t2.is_finite() {
                    for r in 0..n {
                        self.x[r] += t * self.z[r];
                    }
                }
                self.steps += 1;
                if t2 <= t1 {
                    // Full step: p joins the working set (d is still Jᵀn_p:
                    // only x and the multipliers moved).
                    if !self.add_projected(p, up) {
                        return Outcome::Singular;
                    }
                    break;
                }
                // Partial step: the blocking row leaves, p is tried again.
                self.mult[block] = 0.0;
                self.drop_row(block);
            }
        }
    }

    /// The row of `qp` most violated at `x` beyond the tolerance, if any.
    fn most_violated(&self, qp: &AxisQp) -> Option<Row> {
        let mut worst: Option<Row> = None;
        let mut worst_v = 0.0;
        for k in 0..qp.m {
            let (v, mag) = qp.c_dot_mag(k, &self.x);
            let (lo, hi) = (qp.lo[k], qp.hi[k]);
            let over = v - hi;
            let under = lo - v;
            let (viol, upper, bound) = if over > under {
                (over, true, hi)
            } else {
                (under, false, lo)
            };
            if viol > VIOL_TOL * (mag + bound.abs()) {
                let norm_viol = viol / qp.c_norm[k];
                if norm_viol > worst_v {
                    worst_v = norm_viol;
                    worst = Some(Row::Ineq(Bound { k: k as u32, upper }));
                }
            }
        }
        worst
    }

    /// Writes the normal of `row` (oriented so the row reads `nᵀx ≥ b`, or
    /// `= b`) into `np` and returns b.
    fn load(&mut self, qp: &AxisQp, row: Row) -> f64 {
        match row {
            Row::Eq(i) => {
                self.np.copy_from_slice(qp.e_row(i as usize));
                qp.r[i as usize]
            }
            Row::Ineq(Bound { k, upper: false }) => {
                self.np.copy_from_slice(qp.c_row(k as usize));
                qp.lo[k as usize]
            }
            Row::Ineq(Bound { k, upper: true }) => {
                for (o, v) in self.np.iter_mut().zip(qp.c_row(k as usize)) {
                    *o = -v;
                }
                -qp.hi[k as usize]
            }
        }
    }

    /// `b` of a working-set row (see [`DualActiveSet::load`]).
    fn rhs(qp: &AxisQp, row: Row) -> f64 {
        match row {
            Row::Eq(i) => qp.r[i as usize],
            Row::Ineq(Bound { k, upper: false }) => qp.lo[k as usize],
            Row::Ineq(Bound { k, upper: true }) => -qp.hi[k as usize],
        }
    }

    /// H = LLᵀ (`given`, or computed) and J = L⁻ᵀ. `false` unless H is
    /// numerically positive definite.
    fn factor(&mut self, h: &[f64], given: Option<&[f64]>) -> bool {
        let n = self.n;
        if same_bits(&self.reuse.h, h) {
            self.jt.copy_from_slice(&self.jt0);
            return true;
        }
        self.reuse.h.clear();
        self.reuse.e.clear();
        match given {
            Some(l) => self.l.copy_from_slice(l),
            None => {
                if !dense::cholesky(h, &mut self.l, n) {
                    return false;
                }
            }
        }
        // Column k of J = L⁻ᵀe_k: L⁻ᵀ is upper triangular, so only its first
        // k + 1 entries are non-zero, and the back substitution of e_k runs
        // over those rows alone (the rows below only subtract exact zeros:
        // the full solve's values at a third of the work).
        for k in 0..n {
            let col = &mut self.jt[k * n..(k + 1) * n];
            col.fill(0.0);
            col[k] = 1.0;
            dense::backward_leading(&self.l, col, n, k + 1);
        }
        self.jt0.copy_from_slice(&self.jt);
        let ok = self.jt.iter().all(|v| v.is_finite());
        if ok {
            set_bits(&mut self.reuse.h, h);
        }
        ok
    }

    /// d = Jᵀ n_p.
    fn project_normal(&mut self) {
        let n = self.n;
        for k in 0..n {
            self.d[k] = dot(&self.jt[k * n..(k + 1) * n], &self.np);
        }
    }

    /// rv[..q] = R⁻¹ d[..q].
    fn back_substitute(&mut self, q: usize) {
        let n = self.n;
        for i in (0..q).rev() {
            let mut s = self.d[i];
            for k in i + 1..q {
                s -= self.rr[i * n + k] * self.rv[k];
            }
            self.rv[i] = s / self.rr[i * n + i];
        }
    }

    /// Rotates columns `a < b` of J: `(J_a, J_b) ← (cJ_a + sJ_b, −sJ_a + cJ_b)`.
    fn rotate_j(&mut self, a: usize, b: usize, c: f64, s: f64) {
        let n = self.n;
        let (head, tail) = self.jt.split_at_mut(b * n);
        let ja = &mut head[a * n..(a + 1) * n];
        let jb = &mut tail[..n];
        for (x, y) in ja.iter_mut().zip(jb.iter_mut()) {
            let (u, v) = (*x, *y);
            *x = c * u + s * v;
            *y = -s * u + c * v;
        }
    }

    /// Adds the row whose normal is in `np` with multiplier `mult`.
    /// `false` (and nothing added) if it depends on the working set.
    fn add(&mut self, row: Row, mult: f64) -> bool {
        self.project_normal();
        self.add_projected(row, mult)
    }

    /// [`DualActiveSet::add`] with `d = Jᵀn_p` already computed (J unchanged
    /// since).
    fn add_projected(&mut self, row: Row, mult: f64) -> bool {
        let n = self.n;
        let q = self.act.len();
        if q >= n {
            return false;
        }
        let d_norm = self.d.iter().map(|v| v * v).sum::<f64>().sqrt();
        // Zero d[q+1..] into d[q] by rotations of J's columns q.., which keeps
        // JᵀN = [R; 0] for the rows already in.
        for k in (q + 1..n).rev() {
            let (a, b) = (self.d[k - 1], self.d[k]);
            if b == 0.0 {
                continue;
            }
            let h = (a * a + b * b).sqrt();
            let (c, s) = (a / h, b / h);
            self.d[k - 1] = h;
            self.d[k] = 0.0;
            self.rotate_j(k - 1, k, c, s);
        }
        if self.d[q].is_nan() || self.d[q].abs() <= DEP_TOL * d_norm {
            return false;
        }
        for i in 0..=q {
            self.rr[i * n + q] = self.d[i];
        }
        self.act.push(row);
        self.mult[q] = mult;
        true
    }

    /// Removes working-set row `l` and restores R to triangular form.
    fn drop_row(&mut self, l: usize) {
        let n = self.n;
        let q = self.act.len();
        self.act.remove(l);
        for k in l..q - 1 {
            self.mult[k] = self.mult[k + 1];
            for i in 0..=k + 1 {
                self.rr[i * n + k] = self.rr[i * n + k + 1];
            }
        }
        // Columns l..q−1 now have one sub-diagonal entry each.
        for k in l..q - 1 {
            let (a, b) = (self.rr[k * n + k], self.rr[(k + 1) * n + k]);
            if b == 0.0 {
                continue;
            }
            let h = (a * a + b * b).sqrt();
            let (c, s) = (a / h, b / h);
            for col in k..q - 1 {
                let (ra, rb) = (self.rr[k * n + col], self.rr[(k + 1) * n + col]);
                self.rr[k * n + col] = c * ra + s * rb;
                self.rr[(k + 1) * n + col] = -s * ra + c * rb;
            }
            self.rr[(k + 1) * n + k] = 0.0;
            self.rotate_j(k, k + 1, c, s);
        }
    }

    /// x and the multipliers of the optimum with the working set as equalities:
    /// with `x = J₁α + J₂β`, `α = R⁻ᵀb`, `β = −J₂ᵀg` and `Rμ = α + J₁ᵀg`.
    fn optimum_on_working_set(&mut self, qp: &AxisQp) {
        let n = self.n;
        let q = self.act.len();
        for i in 0..q {
            let mut s = Self::rhs(qp, self.act[i]);
            for k in 0..i {
                s -= self.rr[k * n + i] * self.alpha[k];
            }
            self.alpha[i] = s / self.rr[i * n + i];
        }
        // d = Jᵀg.
        for k in 0..n {
            self.d[k] = dot(&self.jt[k * n..(k + 1) * n], &qp.g);
        }
        self.x.fill(0.0);
        for k in 0..n {
            let w = if k < q { self.alpha[k] } else { -self.d[k] };
            for (x, j) in self.x.iter_mut().zip(&self.jt[k * n..(k + 1) * n]) {
                *x += w * j;
            }
        }
        for k in 0..q {
            self.d[k] += self.alpha[k];
        }
        self.back_substitute(q);
        self.mult[..q].copy_from_slice(&self.rv[..q]);
    }

    /// Checks the KKT conditions of the last answer against `qp` (see
    /// [`certify`]).
    pub(crate) fn certify(&mut self, qp: &AxisQp) -> bool {
        // Reuse z as the residual buffer.
        let mut res = std::mem::take(&mut self.z);
        let ok = certify(qp, &self.x, &self.act, &self.mult, &mut res);
        self.z = res;
        ok
    }
}

/// The KKT certificate of `x` with working set `act` and multipliers `mult`
/// for `qp`, computed from the problem data alone. `res` is scratch of length n.
fn certify(qp: &AxisQp, x: &[f64], act: &[Row], mult: &[f64], res: &mut [f64]) -> bool {
    let n = qp.n;
    if x.iter().any(|v| !v.is_finite()) {
        return false;
    }
    // Primal feasibility: every equality and both sides of every row.
    for i in 0..qp.neq {
        let (v, mag) = dot_mag(qp.e_row(i), x);
        if (v - qp.r[i]).abs() > CERT_TOL * (mag + qp.r[i].abs()) {
            return false;
        }
    }
    for k in 0..qp.m {
        let (v, mag) = qp.c_dot_mag(k, x);
        let tol = CERT_TOL * (mag + qp.lo[k].abs().max(qp.hi[k].abs()));
        if v > qp.hi[k] + tol || v < qp.lo[k] - tol {
            return false;
        }
    }
    // Stationarity Hx + g − Σ (oriented normal) μ = 0, with dual feasibility
    // (μ ≥ 0 on inequalities) and complementarity (μ only on rows at their
    // bound, already within tolerance by the primal check; checked here as
    // equality).
    let mut scale = 0.0f64;
    for r in 0..n {
        let (hx, mag) = dot_mag(&qp.h[r * n..(r + 1) * n], x);
        res[r] = hx + qp.g[r];
        scale = scale.max(mag).max(qp.g[r].abs());
    }
    for (row, &mu) in act.iter().zip(mult) {
        if !mu.is_finite() {
            return false;
        }
        let (normal, sign) = match *row {
            Row::Eq(i) => (qp.e_row(i as usize), 1.0),
            Row::Ineq(Bound { k, upper }) => {
                let k = k as usize;
                if mu < 0.0 {
                    return false;
                }
                let (v, mag) = qp.c_dot_mag(k, x);
                let bound = if upper { qp.hi[k] } else { qp.lo[k] };
                if (v - bound).abs() > CERT_TOL * (mag + bound.abs()) {
                    return false;
                }
                (qp.c_row(k), if upper { -1.0 } else { 1.0 })
            }
        };
        for r in 0..n {
            let t = sign * mu * normal[r];
            res[r] -= t;
            scale = scale.max(t.abs());
        }
    }
    res.iter().all(|v| v.abs() <= CERT_TOL * scale)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small QP with a known answer: min ½‖x − t‖² s.t. x₀ + x₁ + x₂ = 1,
    /// −0.1 ≤ x_k ≤ 0.5 (k = 0, 1, 2), 0 ≤ x₀ − x₁ ≤ 10.
    fn toy(t: [f64; 3]) -> AxisQp {
        let n = 3;
        let e = vec![1.0, 1.0, 1.0];
        let mut c = vec![0.0; 4 * n];
        for k in 0..3 {
            c[k * n + k] = 1.0;
        }
        c[9] = 1.0;
        c[10] = -1.0;
        let mut qp = AxisQp::new(n, e, c);
        for i in 0..n {
            qp.h[i * n + i] = 1.0;
            qp.g[i] = -t[i];
        }
        qp.r[0] = 1.0;
        qp.lo[..3].fill(-0.1);
        qp.hi[..3].fill(0.5);
        qp.lo[3] = 0.0;
        qp.hi[3] = 10.0;
        qp
    }

    #[test]
    fn solves_a_toy_qp_cold_and_warm() {
        // By hand: x = (0.5, 0.5, 0) with x₀ ≤ 0.5 and x₁ ≤ 0.5 on their
        // bounds (x₀ − x₁ ≥ 0 too, with a zero multiplier: degenerate).
        let qp = toy([2.0, 1.0, -1.0]);
        let mut s = DualActiveSet::new(3, qp.m);
        assert_eq!(s.solve(&qp, None, &[]), Outcome::Optimal);
        assert!(s.certify(&qp));
        let x = s.x().to_vec();
        let want = [0.5, 0.5, 0.0];
        for i in 0..3 {
            assert!((x[i] - want[i]).abs() < 1e-12, "{x:?}");
        }
        let mut warm = Vec::with_capacity(3);
        s.active_into(&mut warm);
        assert!(!warm.is_empty());
        assert_eq!(s.solve(&qp, None, &warm), Outcome::Optimal);
        assert!(s.certify(&qp));
        assert!(
            s.steps() <= 1,
            "warm start from the answer: {} steps",
            s.steps()
        );
        // A wrong warm start still ends at the optimum.
        let bad = [Bound { k: 2, upper: true }, Bound { k: 1, upper: false }];
        assert_eq!(s.solve(&qp, None, &bad), Outcome::Optimal);
        assert!(s.certify(&qp));
        for i in 0..3 {
            assert!((s.x()[i] - want[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn the_certificate_rejects_wrong_answers() {
        let qp = toy([2.0, 1.0, -1.0]);
        let mut s = DualActiveSet::new(3, qp.m);
        assert_eq!(s.solve(&qp, None, &[]), Outcome::Optimal);
        let mut res = vec![0.0; 3];
        let (x, act, mult) = (s.x.clone(), s.act.clone(), s.mult.clone());
        assert!(certify(&qp, &x, &act, &mult, &mut res));
        // Infeasible point, wrong multiplier sign, missing active row.
        let mut x_bad = x.clone();
        x_bad[0] += 1e-3;
        x_bad[1] -= 1e-3;
        assert!(!certify(&qp, &x_bad, &act, &mult, &mut res));
        let mut m_bad = mult.clone();
        let last = act.len() - 1;
        m_bad[last] = -m_bad[last].abs() - 1.0;
        assert!(!certify(&qp, &x, &act, &m_bad, &mut res));
        assert!(!certify(&qp, &x, &act[..last], &mult[..last], &mut res));
    }

    #[test]
    fn the_step_cap_stops_the_method() {
        let qp = toy([2.0, 1.0, -1.0]);
        let mut s = DualActiveSet::new(3, qp.m);
        s.set_max_steps(0);
        assert_eq!(s.solve(&qp, None, &[]), Outcome::StepLimit);
    }

    #[test]
    fn infeasible_rows_are_reported() {
        // x₀ + x₁ + x₂ = 1 with every x_k ≤ 0.2 cannot hold.
        let mut qp = toy([0.0; 3]);
        qp.hi[..3].fill(0.2);
        let mut s = DualActiveSet::new(3, qp.m);
        assert_ne!(s.solve(&qp, None, &[]), Outcome::Optimal);
    }
}
