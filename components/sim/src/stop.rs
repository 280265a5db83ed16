//! The protective stop of the arm's driver (as UR's protective stop or
//! libfranka's reflex): every joint brakes to rest along a constant
//! deceleration profile — `a_i = min(max_deceleration, |q̇_i| / brake_time)`,
//! so a joint at up to `max_deceleration · brake_time` rad/s stops within
//! `brake_time` and a faster one with the bounded deceleration — and then the
//! joints are held where they came to rest. The joint torque is computed
//! torque on the driver's model, tracking that profile with a stiff
//! joint-space PD:
//!
//! ```text
//! q̈_d = q̈_ref + kd (q̇_ref − q̇) + kp (q_ref − q),   τ = M(q) q̈_d + h(q, q̇)
//! ```
//!
//! (saturated at the effort limits by the simulator, as every command).

use serde::{Deserialize, Serialize};

use crate::{Sim, SimError};

/// Protective-stop parameters; documented defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StopConfig {
    /// Time to brake a joint to rest when the deceleration bound allows, s.
    /// Default 0.04.
    pub brake_time: f64,
    /// Bound on each joint's braking deceleration, rad/s². Default 50 (a
    /// joint at 2 rad/s stops within 40 ms).
    pub max_deceleration: f64,
    /// Hold stiffness, 1/s² (joint-space, times the inertia). Default 900
    /// (30 rad/s).
    pub hold_stiffness: f64,
    /// Hold damping, 1/s. Default 60 (critically damped).
    pub hold_damping: f64,
}

impl Default for StopConfig {
    fn default() -> Self {
        StopConfig {
            brake_time: 0.04,
            max_deceleration: 50.0,
            hold_stiffness: 900.0,
            hold_damping: 60.0,
        }
    }
}

impl StopConfig {
    pub fn validate(&self) -> Result<(), SimError> {
        for (field, v) in [
            ("stop.brake_time", self.brake_time),
            ("stop.max_deceleration", self.max_deceleration),
            ("stop.hold_stiffness", self.hold_stiffness),
            ("stop.hold_damping", self.hold_damping),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::InvalidConfig {
                    field: field.into(),
                    reason: format!("must be finite and > 0 (got {v})"),
                });
            }
        }
        Ok(())
    }
}

/// An engaged (or idle) protective stop; buffers allocated once.
#[derive(Debug, Clone)]
pub struct ProtectiveStop {
    cfg: StopConfig,
    engaged_at: Option<f64>,
    q0: Vec<f64>,
    v0: Vec<f64>,
    /// Signed braking acceleration per joint (opposite to v0).
    a: Vec<f64>,
    qdd: Vec<f64>,
}

impl ProtectiveStop {
    pub fn new(cfg: StopConfig, dof: usize) -> Self {
        ProtectiveStop {
            cfg,
            engaged_at: None,
            q0: vec![0.0; dof],
            v0: vec![0.0; dof],
            a: vec![0.0; dof],
            qdd: vec![0.0; dof],
        }
    }

    pub fn engaged(&self) -> bool {
        self.engaged_at.is_some()
    }

    /// Engages at time `t` from the state `q`, `q̇`.
    pub fn engage(&mut self, t: f64, q: &[f64], qd: &[f64]) {
        self.engaged_at = Some(t);
        self.q0.copy_from_slice(q);
        self.v0.copy_from_slice(qd);
        for i in 0..q.len() {
            let mag = (qd[i].abs() / self.cfg.brake_time).min(self.cfg.max_deceleration);
            self.a[i] = -qd[i].signum() * mag;
        }
    }

    pub fn release(&mut self) {
        self.engaged_at = None;
    }

    /// The braking profile of joint `i` at `t`: position, velocity, acceleration.
    pub fn profile(&self, i: usize, t: f64) -> (f64, f64, f64) {
        let s = (t - self.engaged_at.unwrap_or(t)).max(0.0);
        let (q0, v0, a) = (self.q0[i], self.v0[i], self.a[i]);
        let stop = if a == 0.0 { 0.0 } else { -v0 / a };
        if s < stop {
            (q0 + v0 * s + 0.5 * a * s * s, v0 + a * s, a)
        } else {
            (q0 + 0.5 * v0 * stop, 0.0, 0.0)
        }
    }

    /// When every joint's profile is at rest, s after engaging.
    pub fn rest_after(&self) -> f64 {
        (0..self.v0.len())
            .map(|i| {
                if self.a[i] == 0.0 {
                    0.0
                } else {
                    -self.v0[i] / self.a[i]
                }
            })
            .fold(0.0, f64::max)
    }

    /// The stop's torque for the simulator's current state, into `out`.
    pub fn torque(&mut self, sim: &mut Sim, out: &mut [f64]) -> Result<(), SimError> {
        let t = sim.state().t;
        let (kp, kd) = (self.cfg.hold_stiffness, self.cfg.hold_damping);
        for i in 0..self.qdd.len() {
            let (qr, vr, ar) = self.profile(i, t);
            let st = sim.state();
            self.qdd[i] = ar + kd * (vr - st.qd[i]) + kp * (qr - st.q[i]);
        }
        sim.inverse_dynamics(&self.qdd, out)
    }
}
