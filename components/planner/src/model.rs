//! Decoupled Cartesian triple integrator with jerk input, discretised with the
//! predictive first-order hold (paper Sec. III, eqs. 1–4).
//!
//! Per axis the state is `x = [p, v, a]` and the input is the jerk `u`, taken
//! linear between samples: `u(t_i + s) = u_i + s (u_{i+1} − u_i) / h`.
//! Integrating `ẋ = A x + B u` exactly over one interval gives
//!
//! ```text
//! x_{i+1} = Φ x_i + (Γ − Γ₁/h) u_i + (Γ₁/h) u_{i+1}
//! Φ = [[1, h, h²/2], [0, 1, h], [0, 0, 1]],  Γ = [h³/6, h²/2, h],  Γ₁/h = [h³/24, h²/6, h/2]
//! ```
//!
//! With the auxiliary state `ξ_i = x_i − (Γ₁/h) u_i` this is the paper's eq. (1)
//! `ξ_{i+1} = Φ ξ_i + (Γ + (Φ − I) Γ₁/h) u_i` and eq. (2) `x_i = ξ_i + (Γ₁/h) u_i`.
//! The extracted eq. (3) reads `ξ = x + Γ₁u/h`; the sign must be minus for
//! (1)–(2) to hold, which `tests::xi_form_matches_paper_eq_1_2` proves.

/// Per-axis discretisation matrices for one sampling period `h`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Foh {
    pub h: f64,
    /// State transition Φ.
    pub phi: [[f64; 3]; 3],
    /// Coefficient of `u_i`: Γ − Γ₁/h.
    pub b0: [f64; 3],
    /// Coefficient of `u_{i+1}`: Γ₁/h.
    pub b1: [f64; 3],
}

impl Foh {
    pub fn new(h: f64) -> Self {
        let h2 = h * h;
        let h3 = h2 * h;
        let gamma = [h3 / 6.0, h2 / 2.0, h];
        let gamma1_h = [h3 / 24.0, h2 / 6.0, h / 2.0];
        Foh {
            h,
            phi: [[1.0, h, h2 / 2.0], [0.0, 1.0, h], [0.0, 0.0, 1.0]],
            b0: [
                gamma[0] - gamma1_h[0],
                gamma[1] - gamma1_h[1],
                gamma[2] - gamma1_h[2],
            ],
            b1: gamma1_h,
        }
    }

    /// `x_{i+1}` from `x_i` and the jerk samples `u_i`, `u_{i+1}`.
    pub fn step(&self, x: [f64; 3], u0: f64, u1: f64) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (r, o) in out.iter_mut().enumerate() {
            *o = self.phi[r][0] * x[0]
                + self.phi[r][1] * x[1]
                + self.phi[r][2] * x[2]
                + self.b0[r] * u0
                + self.b1[r] * u1;
        }
        out
    }

    /// Input matrix of the paper's eq. (1): Γ + (Φ − I) Γ₁/h.
    pub fn xi_input(&self) -> [f64; 3] {
        let g1 = self.b1;
        let mut out = [0.0; 3];
        for (r, o) in out.iter_mut().enumerate() {
            let gamma_r = self.b0[r] + self.b1[r];
            let mut phi_minus_i_g1 = 0.0;
            for (c, g) in g1.iter().enumerate() {
                let e = self.phi[r][c] - if r == c { 1.0 } else { 0.0 };
                phi_minus_i_g1 += e * g;
            }
            *o = gamma_r + phi_minus_i_g1;
        }
        out
    }
}

/// Propagates one axis over a horizon: `x[0] = x0`, `x[i+1]` from `u[i], u[i+1]`.
pub fn propagate_axis(foh: &Foh, x0: [f64; 3], u: &[f64], out: &mut [[f64; 3]]) {
    debug_assert_eq!(u.len(), out.len());
    out[0] = x0;
    for i in 0..u.len() - 1 {
        out[i + 1] = foh.step(out[i], u[i], u[i + 1]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact state after time `s` from `x` under jerk `j0 + s·dj`, by the Taylor
    /// series of a quartic (independent of the matrices above).
    fn exact(x: [f64; 3], j0: f64, dj: f64, s: f64) -> [f64; 3] {
        let [p, v, a] = x;
        [
            p + v * s + a * s * s / 2.0 + j0 * s.powi(3) / 6.0 + dj * s.powi(4) / 24.0,
            v + a * s + j0 * s * s / 2.0 + dj * s.powi(3) / 6.0,
            a + j0 * s + dj * s * s / 2.0,
        ]
    }

    /// Fine RK4 integration of the continuous triple integrator (second check).
    fn rk4(x: [f64; 3], j0: f64, dj: f64, h: f64, steps: usize) -> [f64; 3] {
        let f = |t: f64, x: [f64; 3]| [x[1], x[2], j0 + dj * t];
        let dt = h / steps as f64;
        let mut x = x;
        for k in 0..steps {
            let t = k as f64 * dt;
            let add = |x: [f64; 3], d: [f64; 3], s: f64| {
                [x[0] + s * d[0], x[1] + s * d[1], x[2] + s * d[2]]
            };
            let k1 = f(t, x);
            let k2 = f(t + dt / 2.0, add(x, k1, dt / 2.0));
            let k3 = f(t + dt / 2.0, add(x, k2, dt / 2.0));
            let k4 = f(t + dt, add(x, k3, dt));
            for i in 0..3 {
                x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        x
    }

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    #[test]
    fn discrete_model_matches_exact_integration_of_piecewise_linear_jerk() {
        let mut seed = 7;
        for &h in &[1e-3, 0.05, 0.4, 1.0, 3.0] {
            let foh = Foh::new(h);
            let n = 11;
            let u: Vec<f64> = (0..=n).map(|_| 100.0 * lcg(&mut seed)).collect();
            let x0 = [lcg(&mut seed), lcg(&mut seed), lcg(&mut seed)];
            let mut xs = vec![[0.0; 3]; n + 1];
            propagate_axis(&foh, x0, &u, &mut xs);
            let mut xe = x0;
            for i in 0..n {
                let dj = (u[i + 1] - u[i]) / h;
                let x_taylor = exact(xe, u[i], dj, h);
                let x_rk = rk4(xe, u[i], dj, h, 50);
                for c in 0..3 {
                    let scale = 1.0 + x_taylor[c].abs();
                    assert!((x_taylor[c] - x_rk[c]).abs() < 1e-9 * scale);
                }
                xe = x_taylor;
                for c in 0..3 {
                    let scale = 1.0 + xe[c].abs();
                    assert!(
                        (xs[i + 1][c] - xe[c]).abs() < 1e-11 * scale,
                        "h={h} i={i} c={c}: {} vs {}",
                        xs[i + 1][c],
                        xe[c]
                    );
                }
            }
        }
    }

    #[test]
    fn xi_form_matches_paper_eq_1_2() {
        // ξ = x − Γ₁u/h evolves by eq. (1) and gives x back by eq. (2).
        let mut seed = 11;
        let h = 0.37;
        let foh = Foh::new(h);
        let gx = foh.xi_input();
        let u: Vec<f64> = (0..12).map(|_| 50.0 * lcg(&mut seed)).collect();
        let mut x = [0.3, -0.2, 1.5];
        let mut xi = [0.0; 3];
        for c in 0..3 {
            xi[c] = x[c] - foh.b1[c] * u[0];
        }
        for i in 0..11 {
            x = foh.step(x, u[i], u[i + 1]);
            let mut xi_next = [0.0; 3];
            for r in 0..3 {
                xi_next[r] = (0..3).map(|c| foh.phi[r][c] * xi[c]).sum::<f64>() + gx[r] * u[i];
            }
            xi = xi_next;
            for c in 0..3 {
                let y = xi[c] + foh.b1[c] * u[i + 1];
                assert!((y - x[c]).abs() < 1e-12 * (1.0 + x[c].abs()));
            }
        }
        // With the extracted sign (ξ = x + Γ₁u/h) eq. (2) would not give x back.
        let xi_wrong = [x[0] + foh.b1[0] * u[11], 0.0, 0.0];
        assert!((xi_wrong[0] + foh.b1[0] * u[11] - x[0]).abs() > 1e-6);
    }
}
