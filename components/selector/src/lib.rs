//! Target selector core of dtp (paper Sec. IV-A, eqs. 11–14), transport-free.
//!
//! At each tick (320 Hz or faster) the selector interpolates the newest
//! predictive horizon at `t_m = t − t_cum` (eqs. 11, 14) and *locks* — holds the
//! reference still — while the end-effector is `d_max` or more away from it
//! (eq. 13). The time spent locked, `t_cum`, accumulates per horizon and
//! restarts when a newer horizon is adopted, because the planner has already
//! accounted for it (Sec. IV-B).
//!
//! **The locking rule** ([`Selector::step`]): the reference the selector would
//! output at this tick (the horizon at `t − t_cum`) is compared with the
//! measured position. If `‖p_ref − p_actual‖ ≥ d_max`, the tick's elapsed time
//! is added to `t_cum` instead, so `t_m` — and the reference position — stay
//! where they were at the previous tick. While locked the reference velocity
//! and acceleration are zero: the reference is standing still, waiting.

use dtp_interfaces::{CartState, EeState, Horizon, LockState, Reference, STATE_DIM};
use serde::{Deserialize, Serialize};

/// Selector parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectorConfig {
    /// Locking threshold d_max of eq. (13), metres. Paper: 0.05.
    pub d_max: f64,
    /// `false` disables locking (the baseline scheme of Sec. V-A).
    pub locking: bool,
}

impl Default for SelectorConfig {
    fn default() -> Self {
        SelectorConfig {
            d_max: 0.05,
            locking: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SelectorError {
    #[error("d_max must be a finite number > 0 (got {0})")]
    DMax(f64),
    #[error("horizon {id}: {reason}")]
    BadHorizon { id: u64, reason: String },
    #[error("horizon has {got} points, the selector was built for at most {max}")]
    HorizonTooLong { got: usize, max: usize },
    #[error("safety.selector.{field}: must be finite and > 0 (got {value})")]
    Safety { field: &'static str, value: f64 },
}

impl SelectorConfig {
    pub fn validate(&self) -> Result<(), SelectorError> {
        if !(self.d_max.is_finite() && self.d_max > 0.0) {
            return Err(SelectorError::DMax(self.d_max));
        }
        Ok(())
    }
}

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

/// Checks a horizon's shape and numbers (strictly increasing finite times,
/// finite states, as many states as times).
pub fn check_horizon(h: &Horizon) -> Result<(), SelectorError> {
    let bad = |reason: &str| SelectorError::BadHorizon {
        id: h.id,
        reason: reason.to_string(),
    };
    if h.t.is_empty() {
        return Err(bad("no points"));
    }
    if h.t.len() != h.x.len() {
        return Err(bad("t and x lengths differ"));
    }
    if h.t.iter().any(|t| !t.is_finite()) || h.x.iter().flatten().any(|v| !v.is_finite()) {
        return Err(bad("non-finite number"));
    }
    if h.t.windows(2).any(|w| w[1] <= w[0]) {
        return Err(bad("times not strictly increasing"));
    }
    Ok(())
}

/// The selector. Buffers for the horizon are allocated in [`Selector::new`].
#[derive(Debug, Clone)]
pub struct Selector {
    cfg: SelectorConfig,
    t: Vec<f64>,
    x: Vec<CartState>,
    horizon_id: u64,
    has_horizon: bool,
    t_cum: f64,
    /// Horizon time of the last reference (t_m of eq. 14); `None` until the
    /// first tick on the current horizon.
    t_m: Option<f64>,
    locked: bool,
    last_tick: Option<f64>,
    /// Position held before the first horizon (the first measured position).
    hold: Option<[f64; 3]>,
    quaternion: Option<[f64; 4]>,
    last_ref: Option<Reference>,
}

impl Selector {
    /// `max_points` bounds the horizon length accepted (N + 1).
    pub fn new(cfg: &SelectorConfig, max_points: usize) -> Result<Self, SelectorError> {
        cfg.validate()?;
        Ok(Selector {
            cfg: *cfg,
            t: Vec::with_capacity(max_points),
            x: Vec::with_capacity(max_points),
            horizon_id: 0,
            has_horizon: false,
            t_cum: 0.0,
            t_m: None,
            locked: false,
            last_tick: None,
            hold: None,
            quaternion: None,
            last_ref: None,
        })
    }

    pub fn config(&self) -> &SelectorConfig {
        &self.cfg
    }

    /// Adopts `h` if it is newer than the current horizon; returns whether it
    /// was adopted. `t_cum` restarts at zero on adoption (Sec. IV-A). A `Hold`
    /// horizon is adopted like any other (its states stand still).
    pub fn set_horizon(&mut self, h: &Horizon) -> Result<bool, SelectorError> {
        if self.has_horizon && h.id <= self.horizon_id {
            return Ok(false);
        }
        check_horizon(h)?;
        if h.t.len() > self.t.capacity() {
            return Err(SelectorError::HorizonTooLong {
                got: h.t.len(),
                max: self.t.capacity(),
            });
        }
        self.t.clear();
        self.t.extend_from_slice(&h.t);
        self.x.clear();
        self.x.extend_from_slice(&h.x);
        self.horizon_id = h.id;
        self.has_horizon = true;
        self.t_cum = 0.0;
        self.t_m = None;
        Ok(true)
    }

    /// One selector tick at time `t` with the measured end-effector state.
    /// Ticks must come with non-decreasing `t`; an older `t` is taken as the
    /// newest time seen (no time elapsed).
    pub fn step(&mut self, t: f64, ee: &EeState) -> Reference {
        self.tick(t, ee, false)
    }

    /// A tick that holds the reference where it is, whatever the distance
    /// (the locked branch of the locking rule, forced): the elapsed time is
    /// locked time. The peer machine uses it when the EE state is stale, so
    /// the reference waits for the arm instead of running away from it, and
    /// the planner re-plans from the measured state once it is back. `ee`
    /// is the newest (stale) EE state.
    pub fn hold(&mut self, t: f64, ee: &EeState) -> Reference {
        self.tick(t, ee, true)
    }

    fn tick(&mut self, t: f64, ee: &EeState, force_lock: bool) -> Reference {
        // Time never runs backwards for the selector.
        let t = self.last_tick.map_or(t, |t_prev| t.max(t_prev));
        self.last_tick = Some(t);
        let q = *self.quaternion.get_or_insert(ee.quaternion_xyzw);
        let hold = *self.hold.get_or_insert(ee.position);

        if !self.has_horizon {
            self.locked = false;
            let r = Reference {
                t,
                horizon_id: 0,
                position: hold,
                velocity: [0.0; 3],
                acceleration: [0.0; 3],
                quaternion_xyzw: q,
                locked: false,
                t_cum: 0.0,
            };
            self.last_ref = Some(r);
            return r;
        }

        let candidate_tm = t - self.t_cum;
        let candidate = interpolate(&self.t, &self.x, candidate_tm);
        let dist = distance(&candidate, &ee.position);
        let lock = force_lock || (self.cfg.locking && dist >= self.cfg.d_max);
        let (state, moving) = match (lock, self.t_m) {
            (true, Some(t_m)) => {
                // Eq. (14): the reference waits at the t_m of the previous
                // tick; all time since then is locked time.
                self.t_cum = t - t_m;
                (interpolate(&self.t, &self.x, t_m), false)
            }
            (true, None) => {
                // Locked on the very first tick of a horizon (e.g. one a
                // restarted selector picked up while the arm was held): the
                // reference waits at the horizon's start x_{k,0} instead of
                // jumping to where the horizon is now; the time since
                // t_{k,0} is locked time.
                let t_m = candidate_tm.min(self.t[0]);
                self.t_m = Some(t_m);
                self.t_cum = t - t_m;
                (interpolate(&self.t, &self.x, t_m), false)
            }
            (false, _) => {
                self.t_m = Some(candidate_tm);
                (candidate, true)
            }
        };
        self.locked = lock;
        let mut r = Reference {
            t,
            horizon_id: self.horizon_id,
            position: [state[0], state[3], state[6]],
            velocity: [0.0; 3],
            acceleration: [0.0; 3],
            quaternion_xyzw: q,
            locked: lock,
            t_cum: self.t_cum,
        };
        if moving {
            r.velocity = [state[1], state[4], state[7]];
            r.acceleration = [state[2], state[5], state[8]];
        }
        self.last_ref = Some(r);
        r
    }

    /// What the planner needs from the selector (Sec. IV-B).
    pub fn lock_state(&self) -> LockState {
        LockState {
            t: self.last_tick.unwrap_or(0.0),
            horizon_id: self.horizon_id,
            locked: self.locked,
            t_cum: self.t_cum,
        }
    }

    pub fn last_reference(&self) -> Option<&Reference> {
        self.last_ref.as_ref()
    }
}

fn distance(x: &CartState, p: &[f64; 3]) -> f64 {
    let dx = x[0] - p[0];
    let dy = x[3] - p[1];
    let dz = x[6] - p[2];
    (dx * dx + dy * dy + dz * dz).sqrt()
}

pub mod peer;

#[cfg(test)]
mod tests;
