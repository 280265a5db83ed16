//! Cartesian impedance controller core (transport-free), after Albu-Schäffer,
//! Ott, Frese & Hirzinger, ICRA 2003 (the paper's [23]).
//!
//! ```text
//! τ = Jᵀ (K e + D ė) + g(q)            (+ C(q, q̇) q̇ when coriolis_compensation)
//! e = [p_ref − p ; e_o],   e_o = 2 sgn(η) ε  of  q_ref ⊗ q⁻¹ = (η, ε)   (base frame)
//! ė = [v_ref − v ; ω_ref − ω]
//! ```
//!
//! The orientation reference is the selector's (the planned orientation, or
//! the one held), tracked with the rotational stiffness of Table I
//! (150 N·m/rad) and its angular velocity `ω_ref` (zero while it is held).
//!
//! `e_o` equals the rotation vector θ·u of the error rotation to first order and
//! is bounded (|e_o| ≤ 2) for large errors; the shortest rotation is taken.
//!
//! **Damping by double diagonalisation.** With the Cartesian inertia
//! `Λ = (J M⁻¹ Jᵀ)⁻¹` the generalised eigenproblem of (K, Λ) gives `Q` with
//! `Λ = Q Qᵀ`, `K = Q K₀ Qᵀ` (K₀ diagonal) and `D = 2 Q diag(ξ) K₀^{1/2} Qᵀ`.
//! It is computed without ever inverting `Λ⁻¹` (which is singular at
//! kinematic singularities): with `S = K^{1/2}` and the symmetric eigen
//! decomposition `S Λ⁻¹ S = W Ω² Wᵀ`, `Q = S W Ω⁻¹`, `K₀ = Ω²` (ωᵢ are the
//! modal natural frequencies, rad/s) and
//!
//! ```text
//! D = 2 S W diag(ξᵢ / ωᵢ) Wᵀ S.
//! ```
//!
//! Near a singularity a modal inertia becomes unbounded, ωᵢ → 0; ωᵢ is then
//! replaced by `max(ωᵢ, min_natural_frequency)` (a damped inverse with a
//! physical threshold; exact away from singularities). The same clipped modes
//! give the regularised Λ returned by [`Controller::cartesian_inertia`].
//! Modes are matched to the configured per-axis ratios ξ by their dominant
//! axis (largest |Wᵢⱼ|); with equal ratios (the paper's 0.7 everywhere) the
//! matching is irrelevant.
//!
//! **Acceleration estimate.** The measured linear and angular accelerations
//! are a first-order low-pass filtered finite difference of the measured
//! twist `J q̇` between successive joint states (cut-off
//! `acceleration_cutoff_hz`).
//! A model-based estimate from the applied torque would be wrong during a hold
//! (it does not see the external force); the filtered difference is not.
//!
//! **Feed-forward of the reference motion** (`feed_forward`, default off).
//! Ott's tracking law (Albu-Schäffer, Ott et al.; Ott, *Cartesian Impedance
//! Control of Redundant and Flexible-Joint Robots*, 2008) adds
//! `Jᵀ (Λ ẍ_d + μ ẋ_d)`, with the task-space Coriolis/centrifugal matrix
//! `μ = Λ (J M⁻¹ C − J̇) J⁻¹`, so that the closed loop is
//! `Λ ë + (μ + D) ė + K e = −F_ext` and tracks exactly on an exact model.
//! Here `ẋ_d = [v_ref; ω_ref]`, `ẍ_d = [a_ref; α_ref]`, `q̇_d = J^# ẋ_d` with the dynamically consistent inverse
//! `J^# = M⁻¹ Jᵀ Λ` (= J⁻¹ for a square non-singular J; near singularities
//! Λ is the regularised one, so q̇_d stays bounded), and μ is evaluated at the
//! reference velocity. What is added:
//! * with `coriolis_compensation` (default): `Jᵀ Λ (ẍ_d − J̇(q, q̇_d) q̇_d)`.
//!   The joint-space `C(q, q̇) q̇` already applied supplies the `J⁻ᵀ C` part of
//!   `μ ẋ`, with the measured velocity; the feed-forward adds `Λ ẍ_d` and the
//!   remaining `−Λ J̇ J⁻¹ ẋ_d` part of `μ ẋ_d`.
//! * without: the same, and the gravity compensation `g(q)` is replaced by
//!   `g(q) + C(q, q̇_d) q̇_d` (RNEA at `q̇_d`), which is `Jᵀ (Λ ẍ_d + μ(q̇_d) ẋ_d)`
//!   in full.
//!
//! In both cases, on the reference, the torque equals the inverse dynamics
//! `M q̈_d + C q̇_d + g` of the reference motion, so `e ≡ 0` is a solution. A
//! reference at rest adds nothing: the torque is today's law's.
//!
//! Torques are saturated at the URDF effort limits. No allocation per step.

// Index loops mirror the matrix formulas of the docs; keep them.
#![allow(clippy::needless_range_loop)]

use dtp_interfaces::{EeState, JointState, Reference};
use dtp_robot::linalg::{cholesky_in_place, cholesky_substitute};
use dtp_robot::{na, RobotData, RobotError, RobotModel};
use serde::{Deserialize, Serialize};

pub mod observer;
pub use observer::{MomentumObserver, ObserverConfig};

/// Table I of the paper: translational N/m, rotational N·m/rad.
pub const PAPER_STIFFNESS: [f64; 6] = [900.0, 900.0, 900.0, 150.0, 150.0, 150.0];
/// Damping ratio of every axis in the paper (Sec. V).
pub const PAPER_DAMPING_RATIO: f64 = 0.7;

/// Errors of the controller.
#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error("invalid config field `{field}`: {reason}")]
    InvalidConfig { field: String, reason: String },
    #[error("{what}: got {got} values, expected {expected}")]
    SizeMismatch {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("{what} is not finite")]
    NonFinite { what: &'static str },
    #[error("reference quaternion has zero norm")]
    ZeroQuaternion,
    #[error("mass matrix is not positive definite")]
    MassMatrixNotPd,
    #[error("time step {dt} s must be finite and > 0")]
    InvalidTimeStep { dt: f64 },
    #[error(transparent)]
    Robot(#[from] RobotError),
}

/// Controller configuration with documented defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Diagonal Cartesian stiffness [x, y, z, roll, pitch, yaw]; N/m and N·m/rad.
    /// Default [`PAPER_STIFFNESS`] (Table I). Must be finite and > 0.
    pub stiffness: [f64; 6],
    /// Modal damping ratios ξ. Default 0.7 on every axis. Must be finite, in [0, 10].
    pub damping_ratio: [f64; 6],
    /// Add C(q, q̇) q̇ to the gravity compensation. Default true.
    pub coriolis_compensation: bool,
    /// Lower bound on the modal natural frequencies used for the damping and
    /// for Λ (singularity regularisation), rad/s. Default 0.5. Must be > 0.
    pub min_natural_frequency: f64,
    /// Cut-off of the low-pass filter of the acceleration estimate, Hz.
    /// Default 30. Must be finite and > 0.
    pub acceleration_cutoff_hz: f64,
    /// Feed the reference acceleration and the task-space Coriolis force of
    /// the reference velocity forward (see the crate docs). Default false.
    pub feed_forward: bool,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            stiffness: PAPER_STIFFNESS,
            damping_ratio: [PAPER_DAMPING_RATIO; 6],
            coriolis_compensation: true,
            min_natural_frequency: 0.5,
            acceleration_cutoff_hz: 30.0,
            feed_forward: false,
        }
    }
}

impl ControllerConfig {
    /// Checks every field; the error names the bad field.
    pub fn validate(&self) -> Result<(), ControllerError> {
        let bad = |field: String, reason: &str| ControllerError::InvalidConfig {
            field,
            reason: reason.to_string(),
        };
        for (i, k) in self.stiffness.iter().enumerate() {
            if !(k.is_finite() && *k > 0.0) {
                return Err(bad(format!("stiffness[{i}]"), "must be finite and > 0"));
            }
        }
        for (i, x) in self.damping_ratio.iter().enumerate() {
            if !(x.is_finite() && (0.0..=10.0).contains(x)) {
                return Err(bad(format!("damping_ratio[{i}]"), "must be in [0, 10]"));
            }
        }
        if !(self.min_natural_frequency.is_finite() && self.min_natural_frequency > 0.0) {
            return Err(bad(
                "min_natural_frequency".into(),
                "must be finite and > 0",
            ));
        }
        if !(self.acceleration_cutoff_hz.is_finite() && self.acceleration_cutoff_hz > 0.0) {
            return Err(bad(
                "acceleration_cutoff_hz".into(),
                "must be finite and > 0",
            ));
        }
        Ok(())
    }
}

/// The Cartesian impedance controller core.
pub struct Controller {
    model: RobotModel,
    data: RobotData,
    cfg: ControllerConfig,
    /// S = K^{1/2} (diagonal).
    sqrt_k: na::Vector6<f64>,
    effort: Vec<f64>,
    // Last measurement.
    jac: na::Matrix6xX<f64>,
    pos: na::Vector3<f64>,
    rot: na::UnitQuaternion<f64>,
    twist: na::Vector6<f64>,
    /// Filtered linear and angular acceleration.
    acc: na::Vector6<f64>,
    last_vel: Option<(f64, na::Vector6<f64>)>,
    // Last computed matrices.
    damping: na::Matrix6<f64>,
    lambda: na::Matrix6<f64>,
    // Scratch.
    mass: na::DMatrix<f64>,
    minv_jt: na::MatrixXx6<f64>,
    qd_des: Vec<f64>,
}

impl Controller {
    /// Builds a controller for `model` (validated config).
    pub fn new(cfg: &ControllerConfig, model: RobotModel) -> Result<Self, ControllerError> {
        cfg.validate()?;
        let n = model.dof();
        let effort = model
            .joints()
            .iter()
            .map(|j| {
                if j.effort_limit.is_finite() && j.effort_limit > 0.0 {
                    j.effort_limit
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        Ok(Self {
            data: model.new_data(),
            cfg: cfg.clone(),
            sqrt_k: na::Vector6::from_iterator(cfg.stiffness.iter().map(|k| k.sqrt())),
            effort,
            jac: na::Matrix6xX::zeros(n),
            pos: na::Vector3::zeros(),
            rot: na::UnitQuaternion::identity(),
            twist: na::Vector6::zeros(),
            acc: na::Vector6::zeros(),
            last_vel: None,
            damping: na::Matrix6::zeros(),
            lambda: na::Matrix6::zeros(),
            mass: na::DMatrix::zeros(n, n),
            minv_jt: na::MatrixXx6::zeros(n),
            qd_des: vec![0.0; n],
            model,
        })
    }

    fn check_joint_state(&self, js: &JointState) -> Result<(), ControllerError> {
        let n = self.model.dof();
        for (what, v) in [("q", &js.q), ("qd", &js.qd)] {
            observer::check(what, v, n)?;
        }
        if !js.t.is_finite() {
            return Err(ControllerError::NonFinite { what: "t" });
        }
        Ok(())
    }

    /// Measured end-effector state from a joint state: position and
    /// orientation by FK, velocity `J q̇`, acceleration the filtered difference
    /// of the velocity (see the crate docs; zero on the first call, unchanged
    /// when called twice for the same `t`, reset when `t` goes backwards).
    pub fn measure(&mut self, js: &JointState) -> Result<EeState, ControllerError> {
        self.check_joint_state(js)?;
        let pose = self.model.tip_pose(&mut self.data, &js.q)?;
        let jac = self.model.tip_jacobian(&mut self.data, &js.q)?;
        self.jac.copy_from(jac);
        self.pos = pose.translation.vector;
        self.rot = pose.rotation;
        let qd = na::DVectorSlice::from_slice(&js.qd, js.qd.len());
        self.jac.mul_to(&qd, &mut self.twist);
        let v = self.twist;
        match self.last_vel {
            Some((t_prev, v_prev)) if js.t > t_prev => {
                let dt = js.t - t_prev;
                let tau = 1.0 / (2.0 * std::f64::consts::PI * self.cfg.acceleration_cutoff_hz);
                let alpha = dt / (dt + tau);
                let raw = (v - v_prev) / dt;
                self.acc += alpha * (raw - self.acc);
                self.last_vel = Some((js.t, v));
            }
            Some((t_prev, _)) if js.t == t_prev => {}
            _ => {
                self.acc = na::Vector6::zeros();
                self.last_vel = Some((js.t, v));
            }
        }
        let q = self.rot.quaternion();
        let a = &self.acc;
        Ok(EeState {
            t: js.t,
            position: [self.pos.x, self.pos.y, self.pos.z],
            velocity: [v[0], v[1], v[2]],
            acceleration: [a[0], a[1], a[2]],
            quaternion_xyzw: [q.i, q.j, q.k, q.w],
            angular_velocity: [v[3], v[4], v[5]],
            angular_acceleration: [a[3], a[4], a[5]],
            estimated_force: None,
        })
    }

    /// Torque for this joint state and reference, written to `tau_out`
    /// (saturated at the effort limits); returns the measured EE state.
    /// On `Err` `tau_out` is left untouched.
    pub fn step(
        &mut self,
        js: &JointState,
        reference: &Reference,
        tau_out: &mut [f64],
    ) -> Result<EeState, ControllerError> {
        let n = self.model.dof();
        if tau_out.len() != n {
            return Err(ControllerError::SizeMismatch {
                what: "tau_out",
                got: tau_out.len(),
                expected: n,
            });
        }
        let q_ref = check_reference(reference)?;
        let ee = self.measure(js)?;
        self.update_damping(&js.q)?;

        // Error e and its rate ė.
        let mut e = na::Vector6::zeros();
        let mut ed = na::Vector6::zeros();
        for r in 0..3 {
            e[r] = reference.position[r] - self.pos[r];
            ed[r] = reference.velocity[r] - self.twist[r];
            ed[r + 3] = reference.angular_velocity[r] - self.twist[r + 3];
        }
        let qe = q_ref * self.rot.inverse();
        let s = if qe.w >= 0.0 { 2.0 } else { -2.0 };
        e[3] = s * qe.i;
        e[4] = s * qe.j;
        e[5] = s * qe.k;
        let mut f = self.damping * ed;
        for r in 0..6 {
            f[r] += self.cfg.stiffness[r] * e[r];
        }
        if self.cfg.feed_forward {
            f += self.feed_forward_force(reference, &js.q)?;
        }
        let comp = if self.cfg.coriolis_compensation {
            self.model
                .nonlinear_effects(&mut self.data, &js.q, &js.qd)?
        } else if self.cfg.feed_forward {
            // g(q) + C(q, q̇_d) q̇_d (crate docs); g(q) for a reference at rest.
            self.model
                .nonlinear_effects(&mut self.data, &js.q, &self.qd_des)?
        } else {
            self.model.gravity_torques(&mut self.data, &js.q)?
        };
        for i in 0..n {
            let mut t = comp[i];
            for r in 0..6 {
                t += self.jac[(r, i)] * f[r];
            }
            if !t.is_finite() {
                return Err(ControllerError::NonFinite { what: "tau" });
            }
            tau_out[i] = t.clamp(-self.effort[i], self.effort[i]);
        }
        Ok(ee)
    }

    /// `Λ (ẍ_d − J̇(q, q̇_d) q̇_d)` with `q̇_d = M⁻¹ Jᵀ Λ ẋ_d` left in `qd_des`
    /// (after `update_damping`, which leaves `M⁻¹ Jᵀ` and Λ).
    fn feed_forward_force(
        &mut self,
        reference: &Reference,
        q: &[f64],
    ) -> Result<na::Vector6<f64>, ControllerError> {
        let mut xd = na::Vector6::zeros();
        let mut xdd = na::Vector6::zeros();
        for r in 0..3 {
            xd[r] = reference.velocity[r];
            xdd[r] = reference.acceleration[r];
            xd[r + 3] = reference.angular_velocity[r];
            xdd[r + 3] = reference.angular_acceleration[r];
        }
        let w = self.lambda * xd;
        for i in 0..self.qd_des.len() {
            let mut s = 0.0;
            for c in 0..6 {
                s += self.minv_jt[(i, c)] * w[c];
            }
            self.qd_des[i] = s;
        }
        let jdot_qd = self.model.tip_jdot_qdot(&mut self.data, q, &self.qd_des)?;
        Ok(self.lambda * (xdd - jdot_qd))
    }

    /// Λ⁻¹ = J M⁻¹ Jᵀ at `q` (uses the Jacobian of the last measurement), then
    /// the double-diagonalisation damping and the regularised Λ.
    fn update_damping(&mut self, q: &[f64]) -> Result<(), ControllerError> {
        let n = self.model.dof();
        let m = self.model.mass_matrix(&mut self.data, q)?;
        self.mass.copy_from(m);
        if !cholesky_in_place(&mut self.mass) {
            return Err(ControllerError::MassMatrixNotPd);
        }
        for c in 0..6 {
            for i in 0..n {
                self.minv_jt[(i, c)] = self.jac[(c, i)];
            }
            // Column c of the column-major n×6 buffer is contiguous.
            cholesky_substitute(
                &self.mass,
                &mut self.minv_jt.as_mut_slice()[c * n..(c + 1) * n],
            );
        }
        let mut b = na::Matrix6::zeros();
        for r in 0..6 {
            for c in r..6 {
                let mut s = 0.0;
                for i in 0..n {
                    s += self.jac[(r, i)] * self.minv_jt[(i, c)];
                }
                s *= self.sqrt_k[r] * self.sqrt_k[c];
                b[(r, c)] = s;
                b[(c, r)] = s;
            }
        }
        let eig = na::SymmetricEigen::new(b);
        let w = eig.eigenvectors;
        let xi = self.modal_ratios(&w);
        let wmin = self.cfg.min_natural_frequency;
        let mut dmode = na::Vector6::zeros();
        let mut lmode = na::Vector6::zeros();
        for i in 0..6 {
            let om = eig.eigenvalues[i].max(0.0).sqrt().max(wmin);
            dmode[i] = 2.0 * xi[i] / om;
            lmode[i] = 1.0 / (om * om);
        }
        let sw = na::Matrix6::from_diagonal(&self.sqrt_k) * w;
        self.damping = sw * na::Matrix6::from_diagonal(&dmode) * sw.transpose();
        self.lambda = sw * na::Matrix6::from_diagonal(&lmode) * sw.transpose();
        Ok(())
    }

    /// Damping ratio of each mode (columns of `w`), matched to axes by dominance.
    fn modal_ratios(&self, w: &na::Matrix6<f64>) -> [f64; 6] {
        let r = self.cfg.damping_ratio;
        if r.iter().all(|x| *x == r[0]) {
            return [r[0]; 6];
        }
        // Greedy: repeatedly take the largest |w_ij| among free modes and axes.
        let mut out = [0.0; 6];
        let mut mode_done = [false; 6];
        let mut axis_done = [false; 6];
        for _ in 0..6 {
            let mut best = (0, 0, -1.0);
            for (m, md) in mode_done.iter().enumerate() {
                if *md {
                    continue;
                }
                for (a, ad) in axis_done.iter().enumerate() {
                    if !*ad && w[(a, m)].abs() > best.2 {
                        best = (m, a, w[(a, m)].abs());
                    }
                }
            }
            let (m, a, _) = best;
            mode_done[m] = true;
            axis_done[a] = true;
            out[m] = r[a];
        }
        out
    }

    /// Last computed damping matrix D (N·s/m, N·m·s/rad blocks).
    pub fn damping_matrix(&self) -> na::Matrix6<f64> {
        self.damping
    }

    /// Last computed (regularised) Cartesian inertia Λ.
    pub fn cartesian_inertia(&self) -> na::Matrix6<f64> {
        self.lambda
    }

    /// The configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// The robot model in use.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }
}

/// Validates a reference and returns its normalised orientation.
fn check_reference(r: &Reference) -> Result<na::UnitQuaternion<f64>, ControllerError> {
    let fields: [(&'static str, &[f64]); 7] = [
        ("reference.t", std::slice::from_ref(&r.t)),
        ("reference.position", &r.position),
        ("reference.velocity", &r.velocity),
        ("reference.acceleration", &r.acceleration),
        ("reference.quaternion_xyzw", &r.quaternion_xyzw),
        ("reference.angular_velocity", &r.angular_velocity),
        ("reference.angular_acceleration", &r.angular_acceleration),
    ];
    for (what, v) in fields {
        if !v.iter().all(|x| x.is_finite()) {
            return Err(ControllerError::NonFinite { what });
        }
    }
    let [x, y, z, w] = r.quaternion_xyzw;
    let q = na::Quaternion::new(w, x, y, z);
    if q.norm() < 1e-9 {
        return Err(ControllerError::ZeroQuaternion);
    }
    Ok(na::UnitQuaternion::from_quaternion(q))
}

pub mod peer;

#[cfg(test)]
mod tests;
