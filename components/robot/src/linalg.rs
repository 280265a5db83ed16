//! Small dense Cholesky routines on preallocated buffers, shared by the
//! simulator and the controller (no allocation, unlike nalgebra's
//! `cholesky()`, which takes its matrix by value).

use crate::na;

/// Factorises a symmetric positive definite `a = L Lᵀ` in place: the lower
/// triangle then holds L (the strict upper triangle is left untouched).
/// Returns `false` if `a` is not positive definite or not finite.
pub fn cholesky_in_place(a: &mut na::DMatrix<f64>) -> bool {
    let n = a.nrows();
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in (j + 1)..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / d;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` in place (`x` holds b on entry) for a factor from
/// [`cholesky_in_place`]; `x.len()` must equal the matrix size.
pub fn cholesky_substitute(l: &na::DMatrix<f64>, x: &mut [f64]) {
    let n = l.nrows();
    for i in 0..n {
        let mut s = x[i];
        for k in 0..i {
            s -= l[(i, k)] * x[k];
        }
        x[i] = s / l[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in (i + 1)..n {
            s -= l[(k, i)] * x[k];
        }
        x[i] = s / l[(i, i)];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_positive_definite_system_and_refuses_an_indefinite_one() {
        let a = na::DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let b = [1.0, -2.0, 0.5];
        let mut l = a.clone();
        assert!(cholesky_in_place(&mut l));
        let mut x = b;
        cholesky_substitute(&l, &mut x);
        let r = &a * na::DVector::from_column_slice(&x) - na::DVector::from_column_slice(&b);
        assert!(r.amax() < 1e-14);
        let mut bad = na::DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(!cholesky_in_place(&mut bad));
    }
}
