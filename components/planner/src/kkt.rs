//! Exact fast path of the horizon QP: the equality-constrained optimum.
//!
//! Dropping the inequality rows (v, a, jerk, position bounds) leaves, per
//! axis, `min ½ũᵀHũ + gᵀũ s.t. Eũ = r` with 12 jerks and 3 terminal rows,
//! solved directly from its KKT system. If that optimum satisfies every bound
//! it is also the optimum of the full QP (it is feasible for it, and no
//! feasible point of the full QP can do better than the relaxed optimum), so
//! the active-set method ([`crate::active_set`]) or Clarabel is only needed
//! when a bound would be active. Far from the limits — most of a motion — this
//! takes about a microsecond per axis.
//!
//! Works in the same scaled units as [`crate::qp`]: h̃ = 1/N, so the affine
//! maps `x̃_i = Φ̃^i x̃_0 + S_i ũ` are built once.

use crate::dense;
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
    /// Condensed cost of the current axis (see [`Condensed::prepare`]).
    hess: Vec<f64>,
    grad: Vec<f64>,
    /// The (wc, wu) that `hess` was built from, bit for bit, and whether
    /// `chol` is its factor: the axes of a horizon share them.
    hess_key: Option<[u64; 4]>,
    chol_ok: bool,
    // Scratch of `solve_equality`: L, Y = L⁻¹Eᵀ (by columns), w = L⁻¹g.
    chol: Vec<f64>,
    y: Vec<f64>,
    w: Vec<f64>,
    free: Vec<[f64; 3]>,
}

impl Condensed {
    /// The maps for N = `n` intervals of `foh`; Gram matrices only for the
    /// `weighted` components (the others have weight 0 in every solve).
    pub(crate) fn new(n: usize, foh: &Foh, weighted: [bool; 3]) -> Self {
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
            if !weighted[c] {
                continue;
            }
            for i in 1..n {
                let row = &s[(i * 3 + c) * nu..(i * 3 + c + 1) * nu];
                for a in 0..nu {
                    for b in 0..=a {
                        g[a * nu + b] += row[a] * row[b];
                    }
                }
            }
            for a in 0..nu {
                for b in 0..a {
                    g[b * nu + a] = g[a * nu + b];
                }
            }
        }
        Condensed {
            n,
            nu,
            phi_pow,
            s,
            gram,
            hess: vec![0.0; nu * nu],
            hess_key: None,
            chol_ok: false,
            grad: vec![0.0; nu],
            chol: vec![0.0; nu * nu],
            y: vec![0.0; 3 * nu],
            w: vec![0.0; nu],
            free: vec![[0.0; 3]; nu],
        }
    }

    /// Sets the data of one axis: the free response `Φ̃^i x̃_0` and the
    /// condensed cost `½ũᵀHũ + gᵀũ` of
    /// `Σ_{i=1}^{N−1} Σ_c wc[c] (x̃_i[c] + off[c])² + wu Σ ũ_j²` (halved: the
    /// common factor 2 of H and g does not move the minimiser).
    pub(crate) fn prepare(&mut self, xt0: [f64; 3], wc: [f64; 3], wu: f64, off: [f64; 3]) {
        let (n, nu) = (self.n, self.nu);
        for i in 0..nu {
            for r in 0..3 {
                self.free[i][r] = (0..3).map(|k| self.phi_pow[i][r][k] * xt0[k]).sum();
            }
        }
        let key = [
            wc[0].to_bits(),
            wc[1].to_bits(),
            wc[2].to_bits(),
            wu.to_bits(),
        ];
        if self.hess_key != Some(key) {
            self.hess_key = Some(key);
            self.chol_ok = false;
            for a in 0..nu {
                for b in 0..nu {
                    let mut v = if a == b { wu } else { 0.0 };
                    for c in 0..3 {
                        if wc[c] > 0.0 {
                            v += wc[c] * self.gram[c][a * nu + b];
                        }
                    }
                    self.hess[a * nu + b] = v;
                }
            }
        }
        // g = Σ_c Σ_i wc[c] (x̃_i[c] + off[c]) S_{c,i}ᵀ, row by row of S.
        self.grad.fill(0.0);
        for c in 0..3 {
            if wc[c] > 0.0 {
                for i in 1..n {
                    let w = wc[c] * (self.free[i][c] + off[c]);
                    let row = &self.s[(i * 3 + c) * nu..(i * 3 + c + 1) * nu];
                    for (g, s) in self.grad.iter_mut().zip(row) {
                        *g += w * s;
                    }
                }
            }
        }
    }

    /// Equality-constrained optimum of the axis set by [`Condensed::prepare`]:
    /// minimises its cost subject to `x̃_N = xt_target`, writing ũ into `u`.
    /// Returns `false` if H is not positive definite or the terminal rows are
    /// dependent (then the caller uses another method).
    ///
    /// Range-space form of the KKT system `[H Eᵀ; E 0][ũ; −λ] = [−g; r]`
    /// (E = S_N): with `H = LLᵀ`, `Y = L⁻¹Eᵀ`, `w = L⁻¹g`, the multipliers
    /// solve the 3 × 3 system `YᵀY λ = r + Yᵀw` and `ũ = L⁻ᵀ(Yλ − w)`.
    pub(crate) fn solve_equality(&mut self, xt_target: [f64; 3], u: &mut [f64]) -> bool {
        let (n, nu) = (self.n, self.nu);
        if self.factor().is_none() {
            return false;
        }
        for c in 0..3 {
            let y = &mut self.y[c * nu..(c + 1) * nu];
            y.copy_from_slice(&self.s[(n * 3 + c) * nu..(n * 3 + c + 1) * nu]);
            dense::forward(&self.chol, y, nu);
        }
        self.w.copy_from_slice(&self.grad);
        dense::forward(&self.chol, &mut self.w, nu);
        let mut schur = [0.0; 9];
        let mut lam = [0.0; 3];
        for a in 0..3 {
            let ya = &self.y[a * nu..(a + 1) * nu];
            for b in 0..3 {
                schur[a * 3 + b] = dense::dot(ya, &self.y[b * nu..(b + 1) * nu]);
            }
            lam[a] = xt_target[a] - self.free[n][a] + dense::dot(ya, &self.w);
        }
        let mut l3 = [0.0; 9];
        if !dense::cholesky(&schur, &mut l3, 3) {
            return false;
        }
        dense::forward(&l3, &mut lam, 3);
        dense::backward(&l3, &mut lam, 3);
        let out = &mut u[..nu];
        for j in 0..nu {
            out[j] = (0..3).map(|c| self.y[c * nu + j] * lam[c]).sum::<f64>() - self.w[j];
        }
        dense::backward(&self.chol, out, nu);
        out.iter().all(|v| v.is_finite())
    }

    /// The Cholesky factor L of H (`H = LLᵀ`, lower, row-major), computed
    /// once per H; `None` unless H is numerically positive definite.
    pub(crate) fn factor(&mut self) -> Option<&[f64]> {
        if !self.chol_ok {
            if !dense::cholesky(&self.hess, &mut self.chol, self.nu) {
                return None;
            }
            self.chol_ok = true;
        }
        Some(&self.chol)
    }

    /// The factor of the last [`Condensed::factor`] if it is H's.
    pub(crate) fn factored(&self) -> Option<&[f64]> {
        self.chol_ok.then_some(&self.chol[..])
    }

    /// H of the last [`Condensed::prepare`], `nu × nu` row-major.
    pub(crate) fn hess(&self) -> &[f64] {
        &self.hess
    }

    /// g of the last [`Condensed::prepare`].
    pub(crate) fn grad(&self) -> &[f64] {
        &self.grad
    }

    /// Row `S_{c,i}`: the effect of each ũ_j on x̃_i[c].
    pub(crate) fn row(&self, i: usize, c: usize) -> &[f64] {
        &self.s[(i * 3 + c) * self.nu..(i * 3 + c + 1) * self.nu]
    }

    /// Free response x̃_i[c] (ũ = 0) of the last [`Condensed::prepare`].
    pub(crate) fn free(&self, i: usize, c: usize) -> f64 {
        self.free[i][c]
    }

    /// x̃_i[c] for jerks `u` (from the last [`Condensed::prepare`] initial state).
    pub(crate) fn state(&self, i: usize, c: usize, u: &[f64]) -> f64 {
        self.free[i][c]
            + self
                .row(i, c)
                .iter()
                .zip(u)
                .map(|(a, b)| a * b)
                .sum::<f64>()
    }
}
