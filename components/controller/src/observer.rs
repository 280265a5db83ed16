//! Generalised-momentum observer of external joint torques (De Luca &
//! Mattone, ICRA 2003; Haddadin, De Luca & Albu-Schäffer, "Robot Collisions:
//! A Survey on Detection, Isolation, and Identification", T-RO 2017).
//!
//! With the generalised momentum `p = M(q) q̇` and `Ṁ = C + Cᵀ`, the dynamics
//! `M q̈ + C q̇ + g + τ_f = τ + τ_ext` read `ṗ = τ − β(q, q̇) + τ_ext` with
//! `β = g − Cᵀ q̇ + τ_f`, free of accelerations. The residual
//!
//! ```text
//! r(t) = K_O ( p(t) − p(0) − ∫₀ᵗ (τ − β + r) ds )
//! ```
//!
//! obeys `ṙ = K_O (τ_ext − r)`: each component of `r` is `τ_ext` through a
//! first-order low-pass with time constant `1 / K_O`. Only the commanded
//! torque, the measured `q`, `q̇` and the model are needed.
//!
//! **Discretisation.** At each update (state `k`, torque `τ` held over the
//! interval `dt` that led to it, as the simulator applies it) the integral
//! advances with the exact `τ dt`, the trapezoid for `β`, and the trapezoid
//! for `r` solved for the new `r` (the bilinear transform of the low-pass:
//! stable for every `K_O dt`, pole `(1 − K_O dt/2)/(1 + K_O dt/2) ≈ e^{−K_O dt}`).
//!
//! **`p`, `Cᵀ q̇` and `g`** come from one recursive pass over the chain
//! ([`RobotModel::momentum_terms`]: `p_i = S_iᵀ H_i` and `Cᵀ q̇ = ∂T/∂q` from
//! the bodies' momenta), without forming `M` (the observer used to take three
//! mass matrices per step: `M q̇` and a central difference for `Ṁ q̇`).
//!
//! **Friction.** The model's friction `τ_f = B q̇ + τ_c tanh(q̇ / v_s)` (the
//! simulator's law, `viscous_friction`, `coulomb_friction`,
//! `coulomb_velocity`) is part of `β`; friction that is not modelled shows up
//! in `r` as an external torque, as does every other model error.
//!
//! **Tip force.** Assuming the environment pushes the tip point with a force
//! only, `τ_ext = J_vᵀ F` (J_v: the 3 × n linear rows of the tip Jacobian). The
//! estimate is the damped least-squares solution
//! `F̂ = (J_v J_vᵀ + λ² I)⁻¹ J_v r` (`force_damping` = λ, m). With the
//! singular values σᵢ of J_v, the component of F along the i-th left singular
//! vector is recovered times `σᵢ² / (σᵢ² + λ²)` (1 − 3e-4 for the shipped arm at
//! home, σ_min = 0.30 m, λ = 5 mm), and a torque error δτ produces at most
//! `σᵢ / (σᵢ² + λ²) · |δτ|`, i.e. `1/(2λ) = 100 /m` at a singularity instead of
//! an unbounded `1/σᵢ`. So near a singularity the force along the lost
//! direction is under-estimated (it does no work on the joints and cannot be
//! observed), and model errors are amplified by up to `1/(2λ)`. A force that
//! does not pass through the tip, or an external moment, is projected onto
//! the nearest tip force.

// Index loops mirror the matrix formulas of the docs; keep them.
#![allow(clippy::needless_range_loop)]

use crate::ControllerError;
use dtp_interfaces::JointState;
use dtp_robot::{na, RobotData, RobotModel};
use serde::{Deserialize, Serialize};

/// Default observer gain K_O, 1/s (time constant 20 ms).
pub const DEFAULT_OBSERVER_GAIN: f64 = 50.0;
/// Default damping λ of the least-squares tip force, m.
pub const DEFAULT_FORCE_DAMPING: f64 = 0.005;

/// Configuration of the [`MomentumObserver`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverConfig {
    /// K_O, 1/s: the bandwidth of the estimate. Default
    /// [`DEFAULT_OBSERVER_GAIN`] = 50. Must be finite and > 0.
    pub gain: f64,
    /// Modelled viscous friction per joint, N·m·s/rad; empty = none. Finite, ≥ 0.
    pub viscous_friction: Vec<f64>,
    /// Modelled Coulomb friction per joint, N·m (`τ_c tanh(q̇ / v_s)`); empty =
    /// none. Finite, ≥ 0.
    pub coulomb_friction: Vec<f64>,
    /// v_s of the modelled Coulomb friction, rad/s. Default 0.05. Finite, > 0.
    pub coulomb_velocity: f64,
    /// λ of the damped least-squares tip force, m. Default
    /// [`DEFAULT_FORCE_DAMPING`] = 0.005. Finite, ≥ 0.
    pub force_damping: f64,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            gain: DEFAULT_OBSERVER_GAIN,
            viscous_friction: Vec::new(),
            coulomb_friction: Vec::new(),
            coulomb_velocity: 0.05,
            force_damping: DEFAULT_FORCE_DAMPING,
        }
    }
}

impl ObserverConfig {
    /// Checks every field for a robot with `dof` joints; the error names the bad field.
    pub fn validate(&self, dof: usize) -> Result<(), ControllerError> {
        let bad = |field: String, reason: &str| ControllerError::InvalidConfig {
            field,
            reason: reason.to_string(),
        };
        if !(self.gain.is_finite() && self.gain > 0.0) {
            return Err(bad("gain".into(), "must be finite and > 0"));
        }
        for (name, v) in [
            ("viscous_friction", &self.viscous_friction),
            ("coulomb_friction", &self.coulomb_friction),
        ] {
            if !v.is_empty() && v.len() != dof {
                return Err(bad(
                    name.into(),
                    &format!("has {} values, expected {dof} (or none)", v.len()),
                ));
            }
            if let Some(i) = v.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
                return Err(bad(format!("{name}[{i}]"), "must be finite and >= 0"));
            }
        }
        if !(self.coulomb_velocity.is_finite() && self.coulomb_velocity > 0.0) {
            return Err(bad("coulomb_velocity".into(), "must be finite and > 0"));
        }
        if !(self.force_damping.is_finite() && self.force_damping >= 0.0) {
            return Err(bad("force_damping".into(), "must be finite and >= 0"));
        }
        Ok(())
    }
}

/// The generalised-momentum observer core (see the module docs).
pub struct MomentumObserver {
    model: RobotModel,
    data: RobotData,
    gain: f64,
    viscous: Vec<f64>,
    coulomb: Vec<f64>,
    inv_vs: f64,
    damping2: f64,
    started: bool,
    /// p(0) + ∫ (τ − β + r): the momentum the model predicts.
    predicted: Vec<f64>,
    beta_prev: Vec<f64>,
    r: Vec<f64>,
    force: [f64; 3],
    // Scratch.
    p: Vec<f64>,
    beta: Vec<f64>,
}

impl MomentumObserver {
    /// An observer on `model` (the controller's, nominal model).
    pub fn new(cfg: &ObserverConfig, model: RobotModel) -> Result<Self, ControllerError> {
        let n = model.dof();
        cfg.validate(n)?;
        let fill = |v: &Vec<f64>| {
            if v.is_empty() {
                vec![0.0; n]
            } else {
                v.clone()
            }
        };
        Ok(Self {
            data: model.new_data(),
            gain: cfg.gain,
            viscous: fill(&cfg.viscous_friction),
            coulomb: fill(&cfg.coulomb_friction),
            inv_vs: 1.0 / cfg.coulomb_velocity,
            damping2: cfg.force_damping * cfg.force_damping,
            started: false,
            predicted: vec![0.0; n],
            beta_prev: vec![0.0; n],
            r: vec![0.0; n],
            force: [0.0; 3],
            p: vec![0.0; n],
            beta: vec![0.0; n],
            model,
        })
    }

    /// Forgets the history: the next [`update`](Self::update) starts again
    /// from that state with a zero estimate (no jump on a restart).
    pub fn reset(&mut self) {
        self.started = false;
        self.r.fill(0.0);
        self.force = [0.0; 3];
    }

    /// Advances the observer to the measured state `js`, reached after
    /// `tau_cmd` was applied for `dt` seconds. The first call (or the first
    /// after [`reset`](Self::reset)) only initialises `p(0)`; `tau_cmd` and `dt`
    /// are then checked but not used. On `Err` nothing changes.
    pub fn update(
        &mut self,
        js: &JointState,
        tau_cmd: &[f64],
        dt: f64,
    ) -> Result<(), ControllerError> {
        let n = self.model.dof();
        check("q", &js.q, n)?;
        check("qd", &js.qd, n)?;
        check("tau_cmd", tau_cmd, n)?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ControllerError::InvalidTimeStep { dt });
        }
        self.momentum_and_beta(&js.q, &js.qd)?;
        if !self.started {
            self.predicted.copy_from_slice(&self.p);
            self.beta_prev.copy_from_slice(&self.beta);
            self.r.fill(0.0);
            self.started = true;
        } else {
            let k = self.gain;
            let c = 1.0 + 0.5 * k * dt;
            for i in 0..n {
                let drift = tau_cmd[i] - 0.5 * (self.beta_prev[i] + self.beta[i]);
                let open = self.p[i] - self.predicted[i] - dt * drift - 0.5 * dt * self.r[i];
                let r_new = k * open / c;
                self.predicted[i] = self.p[i] - r_new / k;
                self.r[i] = r_new;
            }
            self.beta_prev.copy_from_slice(&self.beta);
        }
        self.tip_force(&js.q)?;
        Ok(())
    }

    /// `p = M q̇` and `β = g − Cᵀ q̇ + τ_f` into scratch.
    fn momentum_and_beta(&mut self, q: &[f64], qd: &[f64]) -> Result<(), ControllerError> {
        let t = self.model.momentum_terms(&mut self.data, q, qd)?;
        self.p.copy_from_slice(t.momentum.as_slice());
        for i in 0..q.len() {
            let friction = self.viscous[i] * qd[i] + self.coulomb[i] * (qd[i] * self.inv_vs).tanh();
            self.beta[i] = t.gravity[i] - t.coriolis_transpose_qd[i] + friction;
        }
        Ok(())
    }

    /// `F̂ = (J_v J_vᵀ + λ² I)⁻¹ J_v r` at `q`.
    fn tip_force(&mut self, q: &[f64]) -> Result<(), ControllerError> {
        let n = q.len();
        let jac = self.model.tip_jacobian(&mut self.data, q)?;
        let mut a = na::Matrix3::zeros();
        let mut b = na::Vector3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                a[(r, c)] = (0..n).map(|i| jac[(r, i)] * jac[(c, i)]).sum();
            }
            a[(r, r)] += self.damping2;
            b[r] = (0..n).map(|i| jac[(r, i)] * self.r[i]).sum();
        }
        // Zero at an exact singularity with λ = 0: no force is observable along it.
        let f = a
            .try_inverse()
            .map(|ai| ai * b)
            .unwrap_or_else(na::Vector3::zeros);
        self.force = [f.x, f.y, f.z];
        Ok(())
    }

    /// β(q, q̇) (test access).
    #[cfg(test)]
    pub(crate) fn beta_at(&mut self, q: &[f64], qd: &[f64]) -> Vec<f64> {
        self.momentum_and_beta(q, qd).expect("beta");
        self.beta.clone()
    }

    /// The estimated external joint torques r, N·m (zero before two updates).
    pub fn external_torque(&self) -> &[f64] {
        &self.r
    }

    /// The estimated external force on the tip point, base frame, N.
    pub fn external_force(&self) -> [f64; 3] {
        self.force
    }

    /// The observer gain K_O, 1/s.
    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// The model the observer uses.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }
}

/// `v` has `n` values, all finite.
pub(crate) fn check(what: &'static str, v: &[f64], n: usize) -> Result<(), ControllerError> {
    if v.len() != n {
        return Err(ControllerError::SizeMismatch {
            what,
            got: v.len(),
            expected: n,
        });
    }
    if !v.iter().all(|x| x.is_finite()) {
        return Err(ControllerError::NonFinite { what });
    }
    Ok(())
}
