//! Exact fast path of the horizon QP: the equality-constrained optimum.
//!
//! Dropping the inequality rows (v, a, jerk, position bounds) leaves, per
//! axis, `min ½ũᵀHũ + gᵀũ s.t. Eũ = r` with 12 jerks and 3 terminal rows,
//! solved directly from its KKT system. If that optimum satisfies every bound
//! it is also the optimum of the full QP (it is feasible for it, and no
//! feasible point of the full QP can do better than the relaxed optimum), so
//! Clarabel is only needed when a bound would be active. Far from the limits —
//! most of a motion — this takes microseconds.
//!
//! Works in the same scaled units as [`crate::qp`]: h̃ = 1/N, so the affine
//! maps `x̃_i = Φ̃^i x̃_0 + S_i ũ` are built once.

use crate::model::Foh;

#[derive(Debug, Clone)]
pub(crate) struct Condensed {
    n: usize,
    nu: usize,
    phi_pow: Vec<[[f64; 3]; 3]>,
    /// `s[(i*3 + c)*nu + j]`: effect of ũ_j on x̃_i[c].
    s: Vec<f64>,
    /// Σ_{i=1}^{N−1} S_{c,i}ᵀ S_{c,i} per component, dense nu×nu.
    gram: [Vec<f64>; 3],
    kkt: Vec<f64>,
    rhs: Vec<f64>,
    free: Vec<[f64; 3]>,
}

impl Condensed {
    pub(crate) fn new(n: usize, foh: &Foh) -> Self {
        let nu = n + 1;
        let mut phi_pow = vec![[[0.0; 3]; 3]; nu];
        phi_pow[0] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for i in 1..nu {
            for r in 0..3 {
                for c in 0..3 {
                    phi_pow[i][r][c] = (0..3).map(|k| foh.phi[r][k] * phi_pow[i - 1][k][c]).sum();
                }
            }
        }
        // S by the model's recursion x_{i+1} = Φx_i + b0 u_i + b1 u_{i+1}.
        let mut s = vec![0.0; nu * 3 * nu];
        for i in 0..n {
            for c in 0..3 {
                for j in 0..nu {
                    let mut v: f64 = (0..3)
                        .map(|k| foh.phi[c][k] * s[(i * 3 + k) * nu + j])
                        .sum();
                    if j == i {
                        v += foh.b0[c];
                    }
                    if j == i + 1 {
                        v += foh.b1[c];
                    }
                    s[((i + 1) * 3 + c) * nu + j] = v;
                }
            }
        }
        let mut gram = [vec![0.0; nu * nu], vec![0.0; nu * nu], vec![0.0; nu * nu]];
        for (c, g) in gram.iter_mut().enumerate() {
            for i in 1..n {
                let row = &s[(i * 3 + c) * nu..(i * 3 + c + 1) * nu];
                for a in 0..nu {
                    for b in 0..nu {
                        g[a * nu + b] += row[a] * row[b];
                    }
                }
            }
        }
        let dim = nu + 3;
        Condensed {
            n,
            nu,
            phi_pow,
            s,
            gram,
            kkt: vec![0.0; dim * dim],
            rhs: vec![0.0; dim],
            free: vec![[0.0; 3]; nu],
        }
    }

    /// Equality-constrained optimum of one axis: minimises
    /// `Σ_{i=1}^{N−1} Σ_c wc[c] (x̃_i[c] + off[c])² + wu Σ ũ_j²` subject to
    /// `x̃_N = xt_target`, writing ũ into `u`. Returns `false` if the KKT
    /// matrix is singular (then the caller uses Clarabel).
    pub(crate) fn solve_axis(
        &mut self,
        xt0: [f64; 3],
        xt_target: [f64; 3],
        wc: [f64; 3],
        wu: f64,
        off: [f64; 3],
        u: &mut [f64],
    ) -> bool {
        let (n, nu) = (self.n, self.nu);
        let dim = nu + 3;
        for i in 0..nu {
            for r in 0..3 {
                self.free[i][r] = (0..3).map(|k| self.phi_pow[i][r][k] * xt0[k]).sum();
            }
        }
        // [H Eᵀ; E 0] [ũ; λ] = [−g; r] with H = Σ wc G_c + wu I (the common
        // factor 2 of H and g cancels), E = S_N.
        self.kkt.iter_mut().for_each(|v| *v = 0.0);
        for a in 0..nu {
            for b in 0..nu {
                let mut v = if a == b { wu } else { 0.0 };
                for c in 0..3 {
                    if wc[c] > 0.0 {
                        v += wc[c] * self.gram[c][a * nu + b];
                    }
                }
                self.kkt[a * dim + b] = v;
            }
            let mut g = 0.0;
            for c in 0..3 {
                if wc[c] > 0.0 {
                    for i in 1..n {
                        g += wc[c] * self.s[(i * 3 + c) * nu + a] * (self.free[i][c] + off[c]);
                    }
                }
            }
            self.rhs[a] = -g;
        }
        for c in 0..3 {
            for j in 0..nu {
                let e = self.s[(n * 3 + c) * nu + j];
                self.kkt[(nu + c) * dim + j] = e;
                self.kkt[j * dim + nu + c] = e;
            }
            self.rhs[nu + c] = xt_target[c] - self.free[n][c];
        }
        if !gauss_solve(&mut self.kkt, &mut self.rhs, dim) {
            return false;
        }
        u[..nu].copy_from_slice(&self.rhs[..nu]);
        true
    }

    /// x̃_i[c] for jerks `u` (from the last `solve_axis` initial state).
    pub(crate) fn state(&self, i: usize, c: usize, u: &[f64]) -> f64 {
        let row = &self.s[(i * 3 + c) * self.nu..(i * 3 + c + 1) * self.nu];
        self.free[i][c] + row.iter().zip(u).map(|(a, b)| a * b).sum::<f64>()
    }
}

/// Solves `A x = b` in place (row-major `dim × dim`), Gaussian elimination
/// with partial pivoting; the solution overwrites `b`. `false` if singular.
fn gauss_solve(a: &mut [f64], b: &mut [f64], dim: usize) -> bool {
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if scale == 0.0 || !scale.is_finite() {
        return false;
    }
    for k in 0..dim {
        let (mut p, mut best) = (k, a[k * dim + k].abs());
        for r in k + 1..dim {
            let v = a[r * dim + k].abs();
            if v > best {
                p = r;
                best = v;
            }
        }
        if best <= 1e-14 * scale {
            return false;
        }
        if p != k {
            for c in 0..dim {
                a.swap(k * dim + c, p * dim + c);
            }
            b.swap(k, p);
        }
        let piv = a[k * dim + k];
        for r in k + 1..dim {
            let f = a[r * dim + k] / piv;
            if f != 0.0 {
                for c in k..dim {
                    a[r * dim + c] -= f * a[k * dim + c];
                }
                b[r] -= f * b[k];
            }
        }
    }
    for k in (0..dim).rev() {
        let mut v = b[k];
        for c in k + 1..dim {
            v -= a[k * dim + c] * b[c];
        }
        b[k] = v / a[k * dim + k];
    }
    b.iter().all(|v| v.is_finite())
}
