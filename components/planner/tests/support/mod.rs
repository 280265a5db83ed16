//! Independent truth for the horizon QP tests, built in physical units
//! straight from the exact integration of a piecewise-linear jerk: no scaling,
//! no condensed maps, no solver of the crate.

#![allow(dead_code, clippy::unwrap_used)]
// shared by several test files
// Index loops mirror the equations (x_i[c], axis ax), as in the crate.
#![allow(clippy::needless_range_loop)]

use dtp_planner::{HorizonProblem, Limits, Weights};
use nalgebra::{DMatrix, DVector};

pub const N: usize = 11;

/// Exact state after `s` under jerk `j0 + s·dj` (Taylor series of a quartic).
pub fn exact(x: [f64; 3], j0: f64, dj: f64, s: f64) -> [f64; 3] {
    let [p, v, a] = x;
    [
        p + v * s + a * s * s / 2.0 + j0 * s.powi(3) / 6.0 + dj * s.powi(4) / 24.0,
        v + a * s + j0 * s * s / 2.0 + dj * s.powi(3) / 6.0,
        a + j0 * s + dj * s * s / 2.0,
    ]
}

pub fn propagate(x0: [f64; 3], u: &[f64], h: f64) -> Vec<[f64; 3]> {
    let mut xs = vec![x0];
    for i in 0..u.len() - 1 {
        let next = exact(xs[i], u[i], (u[i + 1] - u[i]) / h, h);
        xs.push(next);
    }
    xs
}

/// Affine map u ↦ x_i[c] = base[i][c] + Σ_j m[i][c][j] u_j for one axis, by
/// propagating unit jerk vectors exactly.
pub struct Affine {
    pub base: Vec<[f64; 3]>,
    pub m: Vec<[Vec<f64>; 3]>,
}

pub fn affine(x0: [f64; 3], h: f64) -> Affine {
    let zeros = vec![0.0; N + 1];
    let base = propagate(x0, &zeros, h);
    let mut m: Vec<[Vec<f64>; 3]> = (0..=N)
        .map(|_| [vec![0.0; N + 1], vec![0.0; N + 1], vec![0.0; N + 1]])
        .collect();
    for j in 0..=N {
        let mut e = zeros.clone();
        e[j] = 1.0;
        let xs = propagate([0.0; 3], &e, h);
        for i in 0..=N {
            for c in 0..3 {
                m[i][c][j] = xs[i][c];
            }
        }
    }
    Affine { base, m }
}

/// An active row of one axis: `sign · x_i[c] = bound`, component 3 meaning
/// the jerk u_i.
pub type ActiveRow = (usize, usize, f64, f64);

/// The dense problem of one axis in physical units: cost `½uᵀHu + gᵀu`
/// (`Σ_{i=1}^{N-1} (q_p p_i² + q_v v_i² + q_a a_i²) + r Σ u_i²` up to a
/// constant), terminal rows `E u = r` and the rows of `active` as `A u = b`
/// (oriented so that the bound reads `A u ≤ b`).
pub struct AxisProblem {
    pub hess: DMatrix<f64>,
    pub grad: DVector<f64>,
    pub e: DMatrix<f64>,
    pub r: DVector<f64>,
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
}

pub fn axis_problem(
    x0: [f64; 3],
    target: f64,
    h: f64,
    w: &Weights,
    active: &[ActiveRow],
) -> AxisProblem {
    let af = affine(x0, h);
    let nu = N + 1;
    let mut hess = DMatrix::<f64>::identity(nu, nu) * (2.0 * w.r);
    let mut grad = DVector::<f64>::zeros(nu);
    let qw = [w.q_pos, w.q_vel, w.q_acc];
    for i in 1..N {
        for c in 0..3 {
            if qw[c] == 0.0 {
                continue;
            }
            let row = DVector::from_vec(af.m[i][c].clone());
            hess += &row * row.transpose() * (2.0 * qw[c]);
            grad += &row * (2.0 * qw[c] * af.base[i][c]);
        }
    }
    let mut e = DMatrix::<f64>::zeros(3, nu);
    let mut r = DVector::<f64>::zeros(3);
    let goal = [target, 0.0, 0.0];
    for c in 0..3 {
        for j in 0..nu {
            e[(c, j)] = af.m[N][c][j];
        }
        r[c] = goal[c] - af.base[N][c];
    }
    let mut a = DMatrix::<f64>::zeros(active.len(), nu);
    let mut b = DVector::<f64>::zeros(active.len());
    for (k, &(i, c, sign, bound)) in active.iter().enumerate() {
        for j in 0..nu {
            a[(k, j)] = if c == 3 {
                if j == i {
                    sign
                } else {
                    0.0
                }
            } else {
                sign * af.m[i][c][j]
            };
        }
        b[k] = if c == 3 {
            bound
        } else {
            bound - sign * af.base[i][c]
        };
    }
    AxisProblem {
        hess,
        grad,
        e,
        r,
        a,
        b,
    }
}

/// One axis: minimise its cost subject to x_N = [target, 0, 0] and the rows in
/// `active` as equalities. Returns u and the multipliers of `active`, or
/// `None` if the KKT matrix is singular (dependent rows, see [`independent`]).
pub fn kkt_axis(
    x0: [f64; 3],
    target: f64,
    h: f64,
    w: &Weights,
    active: &[ActiveRow],
) -> Option<(DVector<f64>, DVector<f64>)> {
    let pr = axis_problem(x0, target, h, w, active);
    let nu = N + 1;
    let n_eq = 3 + active.len();
    let dim = nu + n_eq;
    // Constraint rows scaled to unit norm (the jerks do not change, the
    // multipliers scale back below): in physical units a position row of a
    // 0.05 s horizon is ~h³ ≈ 1e-7 against a jerk row's 1.
    let mut cons = DMatrix::<f64>::zeros(n_eq, nu);
    let mut crhs = DVector::<f64>::zeros(n_eq);
    cons.rows_mut(0, 3).copy_from(&pr.e);
    cons.rows_mut(3, active.len()).copy_from(&pr.a);
    crhs.rows_mut(0, 3).copy_from(&pr.r);
    crhs.rows_mut(3, active.len()).copy_from(&pr.b);
    let norms: Vec<f64> = (0..n_eq).map(|k| cons.row(k).norm()).collect();
    for k in 0..n_eq {
        cons.row_mut(k).scale_mut(1.0 / norms[k]);
        crhs[k] /= norms[k];
    }
    let mut k = DMatrix::<f64>::zeros(dim, dim);
    k.slice_mut((0, 0), (nu, nu)).copy_from(&pr.hess);
    k.slice_mut((nu, 0), (n_eq, nu)).copy_from(&cons);
    k.slice_mut((0, nu), (nu, n_eq))
        .copy_from(&cons.transpose());
    let mut rhs = DVector::<f64>::zeros(dim);
    rhs.rows_mut(0, nu).copy_from(&(-&pr.grad));
    rhs.rows_mut(nu, n_eq).copy_from(&crhs);
    let lu = k.clone().lu();
    let mut sol = lu.solve(&rhs)?;
    // One step of iterative refinement.
    let corr = lu.solve(&(&rhs - &k * &sol))?;
    sol += corr;
    let lambda = DVector::from_fn(active.len(), |i, _| sol[nu + 3 + i] / norms[3 + i]);
    Some((sol.rows(0, nu).into_owned(), lambda))
}

/// The rows of `active` that are linearly independent of the terminal rows
/// and of the rows kept before them (Gram–Schmidt on unit rows). A dependent
/// active row is implied by the others, so dropping it leaves the solution of
/// [`kkt_axis`] unchanged and its matrix regular.
pub fn independent(x0: [f64; 3], target: f64, h: f64, active: &[ActiveRow]) -> Vec<ActiveRow> {
    let pr = axis_problem(x0, target, h, &Weights::default(), active);
    let mut basis: Vec<DVector<f64>> = Vec::new();
    let mut add = |row: DVector<f64>| -> bool {
        let mut v = &row / row.norm();
        for b in &basis {
            v -= b * b.dot(&v);
        }
        let n = v.norm();
        if n > 1e-9 {
            basis.push(v / n);
            true
        } else {
            false
        }
    };
    for c in 0..3 {
        add(pr.e.row(c).transpose());
    }
    active
        .iter()
        .enumerate()
        .filter(|(k, _)| add(pr.a.row(*k).transpose()))
        .map(|(_, r)| *r)
        .collect()
}

/// Lawson–Hanson non-negative least squares: `argmin ‖Mx − b‖, x ≥ 0`.
pub fn nnls(m: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
    let k = m.ncols();
    let mut x = DVector::<f64>::zeros(k);
    let mut passive = vec![false; k];
    let tol = 1e-14 * m.amax().max(1e-300) * b.amax().max(1e-300) * (k as f64 + 1.0);
    for _ in 0..3 * k + 3 {
        let w = m.transpose() * (b - m * &x);
        let next = (0..k)
            .filter(|&j| !passive[j] && w[j] > tol)
            .max_by(|&i, &j| w[i].total_cmp(&w[j]));
        let Some(t) = next else { break };
        passive[t] = true;
        loop {
            let cols: Vec<usize> = (0..k).filter(|&j| passive[j]).collect();
            let mp = m.select_columns(&cols);
            let sp = mp
                .svd(true, true)
                .solve(b, 1e-14)
                .unwrap_or_else(|_| DVector::zeros(cols.len()));
            if sp.iter().all(|v| *v > 0.0) {
                x.fill(0.0);
                for (i, &j) in cols.iter().enumerate() {
                    x[j] = sp[i];
                }
                break;
            }
            // Step toward s until the first passive entry reaches zero.
            let mut alpha = 1.0f64;
            for (i, &j) in cols.iter().enumerate() {
                if sp[i] <= 0.0 {
                    alpha = alpha.min(x[j] / (x[j] - sp[i]));
                }
            }
            for (i, &j) in cols.iter().enumerate() {
                x[j] += alpha * (sp[i] - x[j]);
                if x[j] <= 1e-300 {
                    x[j] = 0.0;
                    passive[j] = false;
                }
            }
        }
    }
    x
}

/// Whether multipliers exist that make `u` a KKT point of the axis: free ones
/// μ for the terminal rows and λ ≥ 0 for the rows of `active` (on their
/// bounds) with `Hu + g + Eᵀμ + Aᵀλ = 0` to `rel` of the gradient's size.
/// Returns the relative residual of the best such multipliers.
pub fn nonnegative_multipliers_exist(pr: &AxisProblem, u: &DVector<f64>) -> f64 {
    let grad = &pr.hess * u + &pr.grad;
    // One NNLS over unit-norm rows: the terminal rows twice, with either sign
    // (μ free), and the active rows (λ ≥ 0). Unit rows keep the multipliers of
    // the very differently scaled physical rows moderate.
    let k = pr.a.nrows();
    let mut m = DMatrix::<f64>::zeros(N + 1, 6 + k);
    for c in 0..3 {
        let row = pr.e.row(c).transpose();
        let unit = &row / row.norm();
        m.set_column(c, &unit);
        m.set_column(3 + c, &(-&unit));
    }
    for r in 0..k {
        let row = pr.a.row(r).transpose();
        m.set_column(6 + r, &(&row / row.norm()));
    }
    let x = nnls(&m, &(-&grad));
    // Rounding in the gradient scales with its terms.
    let scale = ((&pr.hess * u).norm() + pr.grad.norm()).max(1e-300);
    (&m * &x + &grad).norm() / scale
}

/// Rows of one axis on their bounds at jerks `u`: those whose hyperplane in
/// jerk space is within `rel · ‖u‖∞` of u (gap over the row's norm; a gap
/// relative to the bound would misjudge rows with tiny coefficients, such as
/// p_1 of a short horizon, which is almost all data).
pub fn active_rows(
    x0: [f64; 3],
    h: f64,
    u: &[f64],
    l: &Limits,
    ax: usize,
    rel: f64,
) -> Vec<ActiveRow> {
    let af = affine(x0, h);
    let xs = propagate(x0, u, h);
    let reach = rel * u.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    let mut rows = Vec::new();
    for i in 1..N {
        let mut bounds = vec![(1, l.v_max[ax]), (2, l.a_max[ax])];
        if let Some(s) = l.s_max {
            bounds.push((0, s[ax]));
        }
        for (c, b) in bounds {
            let norm = af.m[i][c].iter().map(|v| v * v).sum::<f64>().sqrt();
            if (xs[i][c].abs() - b).abs() <= reach * norm {
                rows.push((i, c, xs[i][c].signum(), b));
            }
        }
    }
    for (j, &uj) in u.iter().enumerate() {
        if (uj.abs() - l.j_max[ax]).abs() <= reach {
            rows.push((j, 3, uj.signum(), l.j_max[ax]));
        }
    }
    rows
}

/// Every bound and the terminal state hold, within the solver's tolerances,
/// under exact integration of jerks `u` (physical units, `[sample][axis]`).
pub fn feasible(pb: &HorizonProblem, limits: &Limits, u: &[[f64; 3]]) -> Result<(), String> {
    let h = (pb.t_n - pb.t0) / N as f64;
    let tol = |b: f64| b * (1.0 + 1e-6) + 1e-9;
    for ax in 0..3 {
        let ua: Vec<f64> = u.iter().map(|v| v[ax]).collect();
        let x0 = [pb.x0[3 * ax], pb.x0[3 * ax + 1], pb.x0[3 * ax + 2]];
        let xs = propagate(x0, &ua, h);
        for i in 1..N {
            if xs[i][1].abs() > tol(limits.v_max[ax]) || xs[i][2].abs() > tol(limits.a_max[ax]) {
                return Err(format!(
                    "axis {ax}: v or a bound violated at {i}: {:?}",
                    xs[i]
                ));
            }
            if let Some(s) = limits.s_max {
                if xs[i][0].abs() > tol(s[ax]) {
                    return Err(format!("axis {ax}: position bound violated at {i}"));
                }
            }
        }
        if ua.iter().any(|x| x.abs() > tol(limits.j_max[ax])) {
            return Err(format!("axis {ax}: jerk bound violated"));
        }
        let l = (pb.target[ax] - x0[0]).abs().max(1e-9);
        let [p, v, a] = xs[N];
        if (p - pb.target[ax]).abs() > 1e-6 * l + 1e-9 || v.abs() > 1e-5 || a.abs() > 1e-4 {
            return Err(format!("axis {ax}: terminal state {:?}", xs[N]));
        }
    }
    Ok(())
}

/// Checks jerks `u` (physical units, `[sample][axis]`) of `pb` against the
/// independent certificate, per axis:
/// - they are [`feasible`];
/// - with the rows on their bounds (see [`active_rows`], 1e-9), multipliers ≥ 0 exist that
///   satisfy stationarity at u to 1e-9 of the gradient's terms (NNLS, so that
///   dependent rows with non-unique multipliers are judged right): with
///   feasibility these are the KKT conditions, sufficient for optimality;
/// - a dense KKT solve in physical units with those rows (an independent
///   subset of them) as equalities gives the same jerks to `rel`.
///
/// Returns the number of active rows.
pub fn certify(
    pb: &HorizonProblem,
    limits: &Limits,
    u: &[[f64; 3]],
    rel: f64,
) -> Result<usize, String> {
    feasible(pb, limits, u)?;
    let h = (pb.t_n - pb.t0) / N as f64;
    let mut n_active = 0;
    for ax in 0..3 {
        let ua: Vec<f64> = u.iter().map(|v| v[ax]).collect();
        let x0 = [pb.x0[3 * ax], pb.x0[3 * ax + 1], pb.x0[3 * ax + 2]];
        let active = active_rows(x0, h, &ua, limits, ax, 1e-9);
        n_active += active.len();
        let pr = axis_problem(x0, pb.target[ax], h, &Weights::default(), &active);
        let res = nonnegative_multipliers_exist(&pr, &DVector::from_vec(ua.clone()));
        if res.is_nan() || res > 1e-9 {
            return Err(format!(
                "axis {ax}: no multipliers ≥ 0 for the {} active rows {active:?} (residual {res:.1e})",
                active.len()
            ));
        }
        let basis = independent(x0, pb.target[ax], h, &active);
        let (u_kkt, _) = kkt_axis(x0, pb.target[ax], h, &Weights::default(), &basis)
            .ok_or_else(|| format!("axis {ax}: singular KKT matrix for {basis:?}"))?;
        let scale = u_kkt.amax().max(1e-12);
        for j in 0..=N {
            if (ua[j] - u_kkt[j]).abs() > rel * scale {
                return Err(format!(
                    "axis {ax} u[{j}] = {} but the KKT solve with {} active rows gives {} (rel {:.1e})",
                    ua[j],
                    active.len(),
                    u_kkt[j],
                    (ua[j] - u_kkt[j]).abs() / scale
                ));
            }
        }
    }
    Ok(n_active)
}
