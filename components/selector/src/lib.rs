//! Target selector core of dtp (paper Sec. IV-A, eqs. 11–14), transport-free.
//!
//! At each tick (320 Hz or faster) the selector interpolates the newest
//! predictive horizon at `t_m = t − t_cum` (eqs. 11, 14) and *locks* — holds the
//! reference still — while the end-effector is `d_max` or more away from it
//! (eq. 13), or its orientation `theta_max` or more from the reference
//! orientation. The time spent locked, `t_cum`, accumulates per horizon and
//! restarts when a newer horizon is adopted, because the planner has already
//! accounted for it (Sec. IV-B).
//!
//! **The locking rule** ([`Selector::step`]): the reference the selector would
//! output at this tick (the horizon at `t − t_cum`) is compared with the
//! measured pose. If `‖p_ref − p_actual‖ ≥ d_max` or the angle between the
//! reference and measured orientations is `≥ theta_max`, the tick's elapsed
//! time is added to `t_cum` instead, so `t_m` — and the reference pose — stay
//! where they were at the previous tick. One `t_cum` serves both. While
//! locked the reference velocity and acceleration (linear and angular) are
//! zero: the reference is standing still, waiting.
//!
//! **Orientation.** A horizon with a rotation plan ([`RotationPlan`]) carries
//! rotation-vector states φ on the same times; the reference orientation is
//! `exp(φ(t_m)) ⊗ q_0` with φ interpolated as the positions are (eq. 11), its
//! angular velocity `J_l(φ) φ̇` and acceleration as in [`rotation`]. A
//! horizon without one keeps the orientation the reference had (the first
//! measured orientation before any rotation plan).
//!
//! **Contact as the trigger** ([`Trigger`], the paper's Sec. I names
//! collision detection as another way to lock). The EE state may carry the
//! external tip force the controller's momentum observer estimates from
//! joint torques (`estimated_force`). With `trigger = contact` the selector
//! locks while that force is in *contact*: contact begins when `‖F̂‖ ≥
//! f_contact` and ends when `‖F̂‖ < f_release` (hysteresis, default
//! [`DEFAULT_RELEASE_FRACTION`] × `f_contact`), so a force hovering at the
//! threshold does not make the reference stutter; the distance and
//! orientation rules are off. `either` locks on either rule. `distance`
//! (the default) is eq. 13 and ignores the estimate. An EE state without an
//! estimate is no contact.
//!
//! **Thresholds from forces** ([`SelectorParams`], eqs. 21–22): `d_max` may be
//! given as the largest admissible force `f_max` instead, `d_max =
//! √3 F_max / √(K_X² + K_Y² + K_Z²)` with the controller's translational
//! stiffness (= F_max / K for an isotropic K), and `theta_max` as a torque
//! `tau_max` with the rotational stiffness.

use dtp_interfaces::interpolate;
use dtp_interfaces::rotation;
use dtp_interfaces::{CartState, EeState, Horizon, LockState, Reference, RotationPlan};
use serde::{Deserialize, Serialize};

/// What makes the selector lock (see the crate docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// Eq. (13): the end-effector `d_max` (or `theta_max`) from the
    /// reference. Default.
    #[default]
    Distance,
    /// The estimated external force in contact (`f_contact` / `f_release`).
    Contact,
    /// Either of the two.
    Either,
}

impl Trigger {
    fn distance(self) -> bool {
        matches!(self, Trigger::Distance | Trigger::Either)
    }

    fn contact(self) -> bool {
        matches!(self, Trigger::Contact | Trigger::Either)
    }
}

/// Selector parameters (resolved thresholds; see [`SelectorParams`] for the
/// file form).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectorConfig {
    /// Locking threshold d_max of eq. (13), metres. Paper: 0.05.
    pub d_max: f64,
    /// Locking threshold on the orientation error, rad. Default 0.1.
    pub theta_max: f64,
    /// `false` disables locking (the baseline scheme of Sec. V-A).
    pub locking: bool,
    /// What locks: [`Trigger::Distance`] (default), `Contact` or `Either`.
    pub trigger: Trigger,
    /// Contact begins at this estimated force, N. Default
    /// [`DEFAULT_F_CONTACT`].
    pub f_contact: f64,
    /// Contact ends below this estimated force, N; in (0, f_contact].
    pub f_release: f64,
}

/// Default `d_max`, m (the paper's).
pub const DEFAULT_D_MAX: f64 = 0.05;
/// Default `theta_max`, rad (≈ 5.7°; 15 N·m with Table I's 150 N·m/rad).
pub const DEFAULT_THETA_MAX: f64 = 0.1;
/// Default `f_contact`, N: above the observer's false force on the
/// `free-mismatch` plant (0.5 kg payload and unmodelled friction, peak
/// 8.6 N), below the 45 N that d_max stands for.
pub const DEFAULT_F_CONTACT: f64 = 15.0;
/// Default `f_release` as a fraction of `f_contact`.
pub const DEFAULT_RELEASE_FRACTION: f64 = 0.6;

impl Default for SelectorConfig {
    fn default() -> Self {
        SelectorConfig {
            d_max: DEFAULT_D_MAX,
            theta_max: DEFAULT_THETA_MAX,
            locking: true,
            trigger: Trigger::Distance,
            f_contact: DEFAULT_F_CONTACT,
            f_release: DEFAULT_RELEASE_FRACTION * DEFAULT_F_CONTACT,
        }
    }
}

/// The selector section of a parameter or scenario file: each threshold as a
/// distance/angle or as the force/torque it stands for (eqs. 21–22), at most
/// one of each pair. [`SelectorParams::resolve`] gives the
/// [`SelectorConfig`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectorParams {
    /// d_max, m; null: from `f_max`, or [`DEFAULT_D_MAX`] (0.05).
    pub d_max: Option<f64>,
    /// Largest admissible force F_max, N (eq. 22): d_max = √3 F_max / ‖K_xyz‖.
    /// Null (default): d_max is given (or its default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f_max: Option<f64>,
    /// theta_max, rad; null: from `tau_max`, or [`DEFAULT_THETA_MAX`] (0.1).
    pub theta_max: Option<f64>,
    /// Largest admissible torque, N·m: theta_max = √3 tau_max / ‖K_rpy‖.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tau_max: Option<f64>,
    /// `false` disables locking (the baseline scheme of Sec. V-A). Default true.
    pub locking: bool,
    /// What locks: `distance` (default, eq. 13), `contact` (the observer's
    /// force estimate) or `either`.
    pub trigger: Trigger,
    /// Contact begins when the estimated external force reaches this, N.
    /// Default [`DEFAULT_F_CONTACT`] = 15.
    pub f_contact: f64,
    /// Contact ends when the estimate falls below this, N; null (default):
    /// [`DEFAULT_RELEASE_FRACTION`] × `f_contact` (0.6 × 15 = 9 N).
    pub f_release: Option<f64>,
}

impl Default for SelectorParams {
    fn default() -> Self {
        SelectorParams {
            d_max: None,
            f_max: None,
            theta_max: None,
            tau_max: None,
            locking: true,
            trigger: Trigger::Distance,
            f_contact: DEFAULT_F_CONTACT,
            f_release: None,
        }
    }
}

impl SelectorParams {
    /// Explicit thresholds (no forces).
    pub fn from_config(c: &SelectorConfig) -> Self {
        SelectorParams {
            d_max: Some(c.d_max),
            theta_max: Some(c.theta_max),
            locking: c.locking,
            trigger: c.trigger,
            f_contact: c.f_contact,
            f_release: Some(c.f_release),
            ..SelectorParams::default()
        }
    }

    /// The thresholds, with forces turned into distances by eq. (22) for the
    /// controller's diagonal `stiffness` `[K_X, K_Y, K_Z, K_roll, K_pitch,
    /// K_yaw]` (N/m, N·m/rad). Errors name the field: both of a pair given,
    /// or a bad value.
    pub fn resolve(&self, stiffness: &[f64; 6]) -> Result<SelectorConfig, SelectorError> {
        let pick = |dist: Option<f64>,
                    force: Option<f64>,
                    k: &[f64],
                    names: (&'static str, &'static str),
                    default: f64|
         -> Result<f64, SelectorError> {
            match (dist, force) {
                (Some(_), Some(_)) => Err(SelectorError::BothGiven {
                    field: names.0,
                    alternative: names.1,
                }),
                (Some(d), None) => Ok(d),
                (None, Some(f)) => {
                    if !(f.is_finite() && f > 0.0) {
                        return Err(SelectorError::NotPositive {
                            field: names.1,
                            value: f,
                        });
                    }
                    let kn = k.iter().map(|v| v * v).sum::<f64>().sqrt();
                    Ok(3f64.sqrt() * f / kn)
                }
                (None, None) => Ok(default),
            }
        };
        let cfg = SelectorConfig {
            d_max: pick(
                self.d_max,
                self.f_max,
                &stiffness[..3],
                ("d_max", "f_max"),
                DEFAULT_D_MAX,
            )?,
            theta_max: pick(
                self.theta_max,
                self.tau_max,
                &stiffness[3..],
                ("theta_max", "tau_max"),
                DEFAULT_THETA_MAX,
            )?,
            locking: self.locking,
            trigger: self.trigger,
            f_contact: self.f_contact,
            f_release: self
                .f_release
                .unwrap_or(DEFAULT_RELEASE_FRACTION * self.f_contact),
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SelectorError {
    #[error("d_max must be a finite number > 0 (got {0})")]
    DMax(f64),
    #[error("{field} must be a finite number > 0 (got {value})")]
    NotPositive { field: &'static str, value: f64 },
    #[error("{field} and {alternative} are both given: give one (the other follows from the controller's stiffness, eq. 22)")]
    BothGiven {
        field: &'static str,
        alternative: &'static str,
    },
    #[error("f_release must be in (0, f_contact = {f_contact}] (got {f_release})")]
    Release { f_contact: f64, f_release: f64 },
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
        if !(self.theta_max.is_finite() && self.theta_max > 0.0) {
            return Err(SelectorError::NotPositive {
                field: "theta_max",
                value: self.theta_max,
            });
        }
        if !(self.f_contact.is_finite() && self.f_contact > 0.0) {
            return Err(SelectorError::NotPositive {
                field: "f_contact",
                value: self.f_contact,
            });
        }
        if !(self.f_release.is_finite() && self.f_release > 0.0 && self.f_release <= self.f_contact)
        {
            return Err(SelectorError::Release {
                f_contact: self.f_contact,
                f_release: self.f_release,
            });
        }
        Ok(())
    }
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
    if let Some(r) = &h.rotation {
        if r.x.len() != h.t.len() {
            return Err(bad("rotation.x and t lengths differ"));
        }
        if r.x
            .iter()
            .flatten()
            .chain(&r.origin_xyzw)
            .any(|v| !v.is_finite())
        {
            return Err(bad("non-finite number in the rotation plan"));
        }
    }
    Ok(())
}

/// The selector. Buffers for the horizon are allocated in [`Selector::new`].
#[derive(Debug, Clone)]
pub struct Selector {
    cfg: SelectorConfig,
    t: Vec<f64>,
    x: Vec<CartState>,
    /// Rotation-vector states of the current horizon (empty: none) and
    /// their origin q_0.
    rot_x: Vec<CartState>,
    rot_origin: Option<[f64; 4]>,
    horizon_id: u64,
    has_horizon: bool,
    t_cum: f64,
    /// Horizon time of the last reference (t_m of eq. 14); `None` until the
    /// first tick on the current horizon.
    t_m: Option<f64>,
    locked: bool,
    /// The contact state of the force trigger (with hysteresis).
    contact: bool,
    last_tick: Option<f64>,
    /// Position held before the first horizon (the first measured position).
    hold: Option<[f64; 3]>,
    /// Orientation held while the horizon has no rotation plan (the first
    /// measured one, then the last reference orientation).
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
            rot_x: Vec::with_capacity(max_points),
            rot_origin: None,
            horizon_id: 0,
            has_horizon: false,
            t_cum: 0.0,
            t_m: None,
            locked: false,
            contact: false,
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
        self.rot_x.clear();
        match &h.rotation {
            Some(RotationPlan { origin_xyzw, x }) => {
                self.rot_x.extend_from_slice(x);
                self.rot_origin = Some(rotation::normalize(origin_xyzw));
            }
            None => {
                // Keep the orientation the reference has.
                if let Some(r) = &self.last_ref {
                    self.quaternion = Some(r.quaternion_xyzw);
                }
                self.rot_origin = None;
            }
        }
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
        self.update_contact(ee);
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
                angular_velocity: [0.0; 3],
                angular_acceleration: [0.0; 3],
                locked: false,
                t_cum: 0.0,
            };
            self.last_ref = Some(r);
            return r;
        }

        let candidate_tm = t - self.t_cum;
        let candidate = interpolate(&self.t, &self.x, candidate_tm);
        let dist = distance(&candidate, &ee.position);
        let q_candidate = self.orientation_at(candidate_tm).unwrap_or(q);
        let angle =
            rotation::angle_between(&q_candidate, &rotation::normalize(&ee.quaternion_xyzw));
        let far = dist >= self.cfg.d_max || angle >= self.cfg.theta_max;
        let trig = self.cfg.trigger;
        let lock = force_lock
            || (self.cfg.locking && ((trig.distance() && far) || (trig.contact() && self.contact)));
        let (t_m, state, moving) = match (lock, self.t_m) {
            (true, Some(t_m)) => {
                // Eq. (14): the reference waits at the t_m of the previous
                // tick; all time since then is locked time.
                self.t_cum = t - t_m;
                (t_m, interpolate(&self.t, &self.x, t_m), false)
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
                (t_m, interpolate(&self.t, &self.x, t_m), false)
            }
            (false, _) => {
                self.t_m = Some(candidate_tm);
                (candidate_tm, candidate, true)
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
            angular_velocity: [0.0; 3],
            angular_acceleration: [0.0; 3],
            locked: lock,
            t_cum: self.t_cum,
        };
        if moving {
            r.velocity = [state[1], state[4], state[7]];
            r.acceleration = [state[2], state[5], state[8]];
        }
        if let Some(origin) = self.rot_origin {
            let phi = interpolate(&self.t, &self.rot_x, t_m);
            let v = [phi[0], phi[3], phi[6]];
            r.quaternion_xyzw = rotation::mul(&rotation::exp(&v), &origin);
            if moving {
                let (w, a) = rotation::angular_rates(
                    &v,
                    &[phi[1], phi[4], phi[7]],
                    &[phi[2], phi[5], phi[8]],
                );
                r.angular_velocity = w;
                r.angular_acceleration = a;
            }
        }
        self.last_ref = Some(r);
        r
    }

    /// The force trigger's contact state from the EE state's estimate:
    /// begins at `f_contact`, ends below `f_release`; no estimate, no contact.
    fn update_contact(&mut self, ee: &EeState) {
        let f = ee
            .estimated_force
            .map_or(0.0, |f| (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt());
        self.contact = if self.contact {
            f >= self.cfg.f_release
        } else {
            f >= self.cfg.f_contact
        };
    }

    /// Whether the force trigger sees contact (whatever the trigger).
    pub fn in_contact(&self) -> bool {
        self.contact
    }

    /// The planned orientation at horizon time `t_m`, if the horizon has a
    /// rotation plan.
    fn orientation_at(&self, t_m: f64) -> Option<[f64; 4]> {
        let origin = self.rot_origin?;
        let phi = interpolate(&self.t, &self.rot_x, t_m);
        Some(rotation::mul(
            &rotation::exp(&[phi[0], phi[3], phi[6]]),
            &origin,
        ))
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
