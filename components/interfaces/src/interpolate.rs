//! Interpolation of a horizon, shared by the planner (which checks its
//! horizons between samples) and the selector (which follows them).

use crate::{CartState, STATE_DIM};

/// Piecewise-linear interpolation of a horizon at `t` (eq. 11), clamped to the
/// first state before `t_0` and to the last from `t_N` on.
pub fn interpolate(t_k: &[f64], x_k: &[CartState], t: f64) -> CartState {
    let n = t_k.len();
    if n == 0 {
        return [0.0; STATE_DIM];
    }
    if t < t_k[0] || n == 1 {
        return x_k[0];
    }
    if t >= t_k[n - 1] {
        return x_k[n - 1];
    }
    // First j with t_k[j+1] > t; horizons are short (N + 1 = 12), so a linear
    // scan is as fast as a bisection and obviously right.
    let mut j = 0;
    while j + 2 < n && t_k[j + 1] <= t {
        j += 1;
    }
    let s = (t - t_k[j]) / (t_k[j + 1] - t_k[j]);
    let mut out = [0.0; STATE_DIM];
    for (c, o) in out.iter_mut().enumerate() {
        *o = x_k[j][c] + (x_k[j + 1][c] - x_k[j][c]) * s;
    }
    out
}
