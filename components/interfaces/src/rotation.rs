//! Orientation arithmetic shared by the planner and the selector: unit
//! quaternions `[x, y, z, w]` (Hamilton, as on the wire) and rotation
//! vectors φ (axis × angle, rad) in the base frame.
//!
//! An orientation plan is `q(t) = exp(φ(t)) ⊗ q_0` (the rotation φ applied
//! in the base frame after `q_0`). Its angular velocity in the base frame is
//! `ω = J_l(φ) φ̇` with the left Jacobian of SO(3)
//! `J_l(φ) = I + (1 − cos θ)/θ² [φ]× + (θ − sin θ)/θ³ [φ]×²`, θ = |φ|, and
//! its angular acceleration `α = J_l(φ) φ̈ + (d/dt J_l(φ)) φ̇`, both here in
//! closed form (series near θ = 0). Nothing allocates.

// Index loops mirror the vector formulas.
#![allow(clippy::needless_range_loop)]

/// A unit quaternion `[x, y, z, w]`.
pub type Quat = [f64; 4];
/// A 3-vector.
pub type V3 = [f64; 3];

/// Below this angle `exp` uses its Taylor series, rad.
const SMALL: f64 = 1e-4;
/// Below this angle the Jacobian coefficients use theirs (their closed forms
/// lose up to `60 ε/θ⁴` to cancellation: 2e-12 here).
const SERIES: f64 = 0.25;

pub const IDENTITY: Quat = [0.0, 0.0, 0.0, 1.0];

/// Hamilton product `a ⊗ b`.
pub fn mul(a: &Quat, b: &Quat) -> Quat {
    let [ax, ay, az, aw] = *a;
    let [bx, by, bz, bw] = *b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// The inverse of a unit quaternion.
pub fn conj(q: &Quat) -> Quat {
    [-q[0], -q[1], -q[2], q[3]]
}

/// `q / |q|` (the identity for a zero or non-finite `q`).
pub fn normalize(q: &Quat) -> Quat {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n.is_finite() && n > 0.0 {
        q.map(|v| v / n)
    } else {
        IDENTITY
    }
}

fn norm3(v: &V3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn dot(a: &V3, b: &V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: &V3, b: &V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The unit quaternion of rotation vector φ.
pub fn exp(phi: &V3) -> Quat {
    let th = norm3(phi);
    // sin(θ/2)/θ and cos(θ/2).
    let (s, c) = if th < SMALL {
        (0.5 - th * th / 48.0, 1.0 - th * th / 8.0)
    } else {
        ((0.5 * th).sin() / th, (0.5 * th).cos())
    };
    [s * phi[0], s * phi[1], s * phi[2], c]
}

/// The rotation vector of `q` (the shortest: |φ| ≤ π).
pub fn log(q: &Quat) -> V3 {
    let q = if q[3] < 0.0 { q.map(|v| -v) } else { *q };
    let v = [q[0], q[1], q[2]];
    let n = norm3(&v);
    // θ = 2 atan2(|v|, w); φ = θ v / |v|.
    let f = if n < 1e-12 {
        2.0 / q[3].max(f64::MIN_POSITIVE)
    } else {
        2.0 * n.atan2(q[3]) / n
    };
    [f * v[0], f * v[1], f * v[2]]
}

/// The rotation vector of `q` on the branch nearest `hint`: `log(q)` or
/// `log(q)·(1 − 2π/θ)` (the same rotation the other way round), so that a
/// rotation vector followed along a plan does not jump where θ passes π.
pub fn log_near(q: &Quat, hint: &V3) -> V3 {
    let phi = log(q);
    let th = norm3(&phi);
    if th < 1e-9 {
        return phi;
    }
    let alt = phi.map(|v| v * (1.0 - 2.0 * std::f64::consts::PI / th));
    let d = |a: &V3| {
        let e = [a[0] - hint[0], a[1] - hint[1], a[2] - hint[2]];
        dot(&e, &e)
    };
    if d(&alt) < d(&phi) {
        alt
    } else {
        phi
    }
}

/// The angle of the rotation between two orientations, rad, in [0, π].
pub fn angle_between(a: &Quat, b: &Quat) -> f64 {
    norm3(&log(&mul(a, &conj(b))))
}

/// Polynomial `Σ c_k x^k` (Horner).
fn poly(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, ck| acc * x + ck)
}

/// Coefficients `a = (1 − cos θ)/θ²`, `b = (θ − sin θ)/θ³` of `J_l` and
/// `c1 = a'(θ)/θ`, `c2 = b'(θ)/θ` of its time derivative.
fn coefficients(th: f64) -> (f64, f64, f64, f64) {
    let t2 = th * th;
    if th < SERIES {
        // Taylor series in θ² up to θ⁸ (first omitted term < 1e-13 relative).
        (
            poly(
                &[
                    1.0 / 2.0,
                    -1.0 / 24.0,
                    1.0 / 720.0,
                    -1.0 / 40320.0,
                    1.0 / 3628800.0,
                ],
                t2,
            ),
            poly(
                &[
                    1.0 / 6.0,
                    -1.0 / 120.0,
                    1.0 / 5040.0,
                    -1.0 / 362880.0,
                    1.0 / 39916800.0,
                ],
                t2,
            ),
            poly(
                &[
                    -1.0 / 12.0,
                    1.0 / 180.0,
                    -1.0 / 6720.0,
                    1.0 / 453600.0,
                    -1.0 / 47900160.0,
                ],
                t2,
            ),
            poly(
                &[
                    -1.0 / 60.0,
                    1.0 / 1260.0,
                    -1.0 / 60480.0,
                    1.0 / 4989600.0,
                    -1.0 / 622702080.0,
                ],
                t2,
            ),
        )
    } else {
        let s = th.sin();
        // 1 − cos θ without cancellation.
        let omc = 2.0 * (0.5 * th).sin().powi(2);
        let a = omc / t2;
        let b = (th - s) / (t2 * th);
        let c1 = (th * s - 2.0 * omc) / (t2 * t2);
        let c2 = (omc * th - 3.0 * (th - s)) / (t2 * t2 * th);
        (a, b, c1, c2)
    }
}

/// `J_l(φ) v`.
pub fn left_jacobian_mul(phi: &V3, v: &V3) -> V3 {
    let (a, b, _, _) = coefficients(norm3(phi));
    let pv = cross(phi, v);
    let ppv = cross(phi, &pv);
    [
        v[0] + a * pv[0] + b * ppv[0],
        v[1] + a * pv[1] + b * ppv[1],
        v[2] + a * pv[2] + b * ppv[2],
    ]
}

/// `J_l(φ)⁻¹ w` (`J_l⁻¹ = I − ½[φ]× + (1/θ² − (1 + cos θ)/(2θ sin θ)) [φ]×²`),
/// for |φ| < 2π (near 2π, where J_l is singular, the result is unbounded).
pub fn left_jacobian_inv_mul(phi: &V3, w: &V3) -> V3 {
    let th = norm3(phi);
    let k = if th < SERIES {
        poly(
            &[
                1.0 / 12.0,
                1.0 / 720.0,
                1.0 / 30240.0,
                1.0 / 1209600.0,
                1.0 / 47900160.0,
            ],
            th * th,
        )
    } else {
        1.0 / (th * th) - (1.0 + th.cos()) / (2.0 * th * th.sin())
    };
    let pw = cross(phi, w);
    let ppw = cross(phi, &pw);
    [
        w[0] - 0.5 * pw[0] + k * ppw[0],
        w[1] - 0.5 * pw[1] + k * ppw[1],
        w[2] - 0.5 * pw[2] + k * ppw[2],
    ]
}

/// Angular velocity and acceleration (base frame) of `exp(φ) ⊗ q_0` for
/// rotation-vector rates `φ̇`, `φ̈`:
/// `ω = J_l φ̇`, `α = J_l φ̈ + c1 (φ·φ̇)(φ × φ̇) + c2 (φ·φ̇)(φ × (φ × φ̇)) + b φ̇ × (φ × φ̇)`.
pub fn angular_rates(phi: &V3, dphi: &V3, ddphi: &V3) -> (V3, V3) {
    let (_, b, c1, c2) = coefficients(norm3(phi));
    let w = left_jacobian_mul(phi, dphi);
    let j_dd = left_jacobian_mul(phi, ddphi);
    let pd = cross(phi, dphi);
    let ppd = cross(phi, &pd);
    let dpd = cross(dphi, &pd);
    let s = dot(phi, dphi);
    let mut alpha = [0.0; 3];
    for r in 0..3 {
        alpha[r] = j_dd[r] + c1 * s * pd[r] + c2 * s * ppd[r] + b * dpd[r];
    }
    (w, alpha)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    fn rv(seed: &mut u64, scale: f64) -> V3 {
        [lcg(seed), lcg(seed), lcg(seed)].map(|v| v * scale)
    }

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    /// Rotation matrix of a quaternion (independent of `exp`/`log`).
    fn matrix(q: &Quat) -> [[f64; 3]; 3] {
        let [x, y, z, w] = *q;
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }

    #[test]
    fn exp_is_rodrigues_and_log_inverts_it() {
        let mut seed = 3;
        for k in 0..500 {
            // |φ| < π: log returns the shortest rotation.
            let scale = [1e-7, 1e-3, 0.5, 2.0, 3.1][k % 5] / 3f64.sqrt();
            let phi = rv(&mut seed, scale);
            let q = exp(&phi);
            // Rodrigues: R = I + sin θ [u]× + (1 − cos θ) [u]×².
            let th = norm3(&phi);
            let r = matrix(&q);
            if th > 1e-6 {
                let u = phi.map(|v| v / th);
                let x = |i: usize, j: usize| -> f64 {
                    let k = [[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]];
                    let mut kk = 0.0;
                    for m in 0..3 {
                        kk += k[i][m] * k[m][j];
                    }
                    f64::from(u8::from(i == j)) + th.sin() * k[i][j] + (1.0 - th.cos()) * kk
                };
                for i in 0..3 {
                    for j in 0..3 {
                        assert!((r[i][j] - x(i, j)).abs() < 1e-12);
                    }
                }
            }
            let back = log(&q);
            assert!(close(&back, &phi, 1e-12 * (1.0 + th)), "{phi:?} {back:?}");
            // The antipodal quaternion is the same rotation.
            let back = log(&q.map(|v| -v));
            assert!(close(&back, &phi, 1e-12 * (1.0 + th)));
        }
    }

    #[test]
    fn products_compose_rotations_and_angles_measure_them() {
        let mut seed = 5;
        for _ in 0..200 {
            let a = exp(&rv(&mut seed, 1.5));
            let b = exp(&rv(&mut seed, 1.5));
            let (ra, rb, rab) = (matrix(&a), matrix(&b), matrix(&mul(&a, &b)));
            for i in 0..3 {
                for j in 0..3 {
                    let m: f64 = (0..3).map(|k| ra[i][k] * rb[k][j]).sum();
                    assert!((m - rab[i][j]).abs() < 1e-12);
                }
            }
            assert!((angle_between(&a, &a)).abs() < 1e-12);
            let phi = rv(&mut seed, 1.0);
            let c = mul(&exp(&phi), &a);
            assert!((angle_between(&c, &a) - norm3(&phi)).abs() < 1e-12);
        }
        let quarter = normalize(&[0.0, 0.0, 1.0, 1.0]);
        assert!((angle_between(&IDENTITY, &quarter) - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    }

    #[test]
    fn series_and_closed_forms_agree_at_the_switch() {
        for th in [SERIES, SMALL] {
            let (lo, hi) = (th * (1.0 - 1e-13), th * (1.0 + 1e-13));
            let (a, b) = (coefficients(lo), coefficients(hi));
            for (x, y) in [(a.0, b.0), (a.1, b.1), (a.2, b.2), (a.3, b.3)] {
                assert!((x - y).abs() < 1e-11 * x.abs(), "{th}: {x} vs {y}");
            }
            let (p, q) = (exp(&[lo, 0.0, 0.0]), exp(&[hi, 0.0, 0.0]));
            assert!(close(&p, &q, 1e-13), "{th}: {p:?} vs {q:?}");
            let w = [0.0, 1.0, 0.0];
            let (u, v) = (
                left_jacobian_inv_mul(&[lo, 0.0, 0.0], &w),
                left_jacobian_inv_mul(&[hi, 0.0, 0.0], &w),
            );
            assert!(close(&u, &v, 1e-12));
        }
    }

    #[test]
    fn log_near_follows_the_branch_past_pi() {
        let u = [0.0, 0.0, 1.0];
        let phi = u.map(|v| v * 3.3); // past π: log gives −(2π − 3.3) u
        let q = exp(&phi);
        assert!(norm3(&log(&q)) < std::f64::consts::PI);
        let near = log_near(&q, &u.map(|v| v * 3.2));
        assert!(close(&near, &phi, 1e-12), "{near:?}");
        assert!(close(&log_near(&q, &[0.0; 3]), &log(&q), 0.0));
    }

    /// ω and α against finite differences of the orientation along a smooth
    /// rotation-vector path (ω from `q̇ q⁻¹ = ½ ω`), and `J_l⁻¹` against `J_l`.
    #[test]
    fn angular_rates_match_finite_differences() {
        let mut seed = 9;
        for k in 0..100 {
            let scale = [1e-5, 5e-3, 0.1, 0.3, 2.0, 3.0][k % 6];
            let (p0, p1, p2) = (rv(&mut seed, scale), rv(&mut seed, 1.0), rv(&mut seed, 1.0));
            // φ(t) = p0 + p1 t + p2 t²/2 at t = 0.
            let phi = |t: f64| [0, 1, 2].map(|i| p0[i] + p1[i] * t + 0.5 * p2[i] * t * t);
            let omega = |t: f64| {
                let h = 1e-6;
                let dq: Quat = {
                    let (a, b) = (exp(&phi(t + h)), exp(&phi(t - h)));
                    [0, 1, 2, 3].map(|i| (a[i] - b[i]) / (2.0 * h))
                };
                let w = mul(&dq, &conj(&exp(&phi(t))));
                [2.0 * w[0], 2.0 * w[1], 2.0 * w[2]]
            };
            let dphi = |t: f64| [0, 1, 2].map(|i| p1[i] + p2[i] * t);
            let (w, alpha) = angular_rates(&phi(0.0), &dphi(0.0), &p2);
            assert!(close(&w, &omega(0.0), 1e-7), "{w:?} vs {:?}", omega(0.0));
            let h = 1e-4;
            let (wp, _) = angular_rates(&phi(h), &dphi(h), &p2);
            let (wm, _) = angular_rates(&phi(-h), &dphi(-h), &p2);
            let fd = [0, 1, 2].map(|i| (wp[i] - wm[i]) / (2.0 * h));
            assert!(close(&alpha, &fd, 1e-6), "{alpha:?} vs {fd:?}");
            let back = left_jacobian_inv_mul(&phi(0.0), &w);
            assert!(close(&back, &dphi(0.0), 1e-10), "{back:?}");
        }
    }
}
