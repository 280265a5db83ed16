//! Small dense kernels for the condensed per-axis problems (n = N + 1 = 12):
//! row-major storage, no allocation.

/// Cholesky factor `H = LLᵀ` of the symmetric `n × n` matrix `h` (only its
/// lower triangle is read) into `l` (lower, row-major, upper part zeroed).
/// `false` unless H is numerically positive definite.
pub(crate) fn cholesky(h: &[f64], l: &mut [f64], n: usize) -> bool {
    let scale = (0..n).fold(0.0f64, |m, i| m.max(h[i * n + i]));
    if !(scale.is_finite() && scale > 0.0) {
        return false;
    }
    for i in 0..n {
        for k in 0..=i {
            let s = h[i * n + k] - dot(&l[i * n..i * n + k], &l[k * n..k * n + k]);
            if i == k {
                // Also false for NaN.
                if s.is_nan() || s <= 1e-14 * scale {
                    return false;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + k] = s / l[k * n + k];
            }
        }
        l[i * n + i + 1..(i + 1) * n].fill(0.0);
    }
    true
}

/// Solves `L y = b` in place (`b` becomes y).
pub(crate) fn forward(l: &[f64], b: &mut [f64], n: usize) {
    for i in 0..n {
        let s = b[i] - dot(&l[i * n..i * n + i], &b[..i]);
        b[i] = s / l[i * n + i];
    }
}

/// Solves `Lᵀ x = y` in place (`y` becomes x).
pub(crate) fn backward(l: &[f64], y: &mut [f64], n: usize) {
    backward_leading(l, y, n, n);
}

/// [`backward`] for a `y` whose entries from `m` on are zero (so are x's):
/// solves the leading `m × m` block only.
pub(crate) fn backward_leading(l: &[f64], y: &mut [f64], n: usize, m: usize) {
    for i in (0..m).rev() {
        let mut s = y[i];
        for k in i + 1..m {
            s -= l[k * n + i] * y[k];
        }
        y[i] = s / l[i * n + i];
    }
}

pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_and_triangular_solves_invert_a_spd_matrix() {
        let n = 4;
        // H = AᵀA + I for a fixed A.
        let a = [
            1.0, 2.0, 0.5, -1.0, 0.0, 1.0, 3.0, 2.0, 4.0, -2.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0,
        ];
        let mut h = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                h[i * n + j] = (0..n).map(|k| a[k * n + i] * a[k * n + j]).sum::<f64>()
                    + if i == j { 1.0 } else { 0.0 };
            }
        }
        let mut l = vec![9.0; n * n];
        assert!(cholesky(&h, &mut l, n));
        let b = [1.0, -2.0, 0.25, 3.0];
        let mut x = b;
        forward(&l, &mut x, n);
        backward(&l, &mut x, n);
        for i in 0..n {
            let hx: f64 = (0..n).map(|j| h[i * n + j] * x[j]).sum();
            assert!((hx - b[i]).abs() < 1e-12);
        }
        // With trailing zeros in y, the leading block's solve is the full one.
        for m in 1..=n {
            let mut full = [0.0; 4];
            full[..m].copy_from_slice(&b[..m]);
            let mut lead = full;
            backward(&l, &mut full, n);
            backward_leading(&l, &mut lead, n, m);
            assert_eq!(lead, full, "m = {m}");
            assert!(full[m..].iter().all(|v| *v == 0.0));
        }
        // Indefinite and NaN matrices are refused.
        h[0] = -1.0;
        assert!(!cholesky(&h, &mut l, n));
        h[0] = f64::NAN;
        assert!(!cholesky(&h, &mut l, n));
    }
}
