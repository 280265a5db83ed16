//! Mass properties of the moving bodies, and the two ways a plant may differ
//! from its URDF that the simulator needs: a payload rigidly attached at the
//! tip, and scaled mass properties of a body.
//!
//! Both return a new model (the original is never changed) in which the
//! lumped inertia of one body is replaced, so every dynamics call of the new
//! model sees the change at no extra cost per call.

use crate::chain::hat;
use crate::na::{Matrix3, Vector3};
use crate::{RobotError, RobotModel};
use serde::{Deserialize, Serialize};

/// Mass properties of a rigid body in a given frame: mass (kg), centre of
/// mass (m) and the rotational inertia about the centre of mass (kg·m²),
/// as the URDF writes it: `[ixx, ixy, ixz, iyy, iyz, izz]`, axes of that frame.
///
/// The default (all zero) is "nothing".
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Inertial {
    pub mass: f64,
    pub com: [f64; 3],
    pub inertia: [f64; 6],
}

impl Inertial {
    /// True when it has no mass and no inertia (adding it changes nothing).
    pub fn is_zero(&self) -> bool {
        self.mass == 0.0 && self.inertia.iter().all(|x| *x == 0.0)
    }

    /// The rotational inertia about the centre of mass as a matrix.
    pub fn inertia_matrix(&self) -> Matrix3<f64> {
        let [ixx, ixy, ixz, iyy, iyz, izz] = self.inertia;
        Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz)
    }

    /// Checks that the values describe a physical body: finite, mass ≥ 0,
    /// inertia positive semi-definite and satisfying the triangle inequality
    /// of its principal moments (each ≤ the sum of the other two). The error
    /// names the field (`mass`, `com[i]`, `inertia[i]` or `inertia`).
    pub fn validate(&self) -> Result<(), RobotError> {
        let bad = |field: String, reason: &str| RobotError::InvalidInertial {
            field,
            reason: reason.to_string(),
        };
        if !(self.mass.is_finite() && self.mass >= 0.0) {
            return Err(bad("mass".into(), "must be finite and >= 0"));
        }
        if let Some(i) = self.com.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!("com[{i}]"), "must be finite"));
        }
        if let Some(i) = self.inertia.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!("inertia[{i}]"), "must be finite"));
        }
        let e = self.inertia_matrix().symmetric_eigen().eigenvalues;
        let tol = 1e-12 * (1.0 + e.amax());
        if e.min() < -tol {
            return Err(bad(
                "inertia".into(),
                "must be positive semi-definite (principal moments >= 0)",
            ));
        }
        for k in 0..3 {
            if e[k] > e[(k + 1) % 3] + e[(k + 2) % 3] + tol {
                return Err(bad(
                    "inertia".into(),
                    "principal moments violate the triangle inequality",
                ));
            }
        }
        Ok(())
    }
}

impl RobotModel {
    /// Lumped mass properties of moving body `i` in its own frame (the frame
    /// of joint `i` after its motion, which is the URDF child link frame);
    /// `None` if out of range.
    pub fn body_inertial(&self, i: usize) -> Option<Inertial> {
        let b = self.bodies.get(i)?;
        let c = if b.mass > 0.0 {
            b.h / b.mass
        } else {
            Vector3::zeros()
        };
        let hc = hat(&c);
        // I_o = I_c − m [c]×²  ⇒  I_c = I_o + m [c]×².
        let ic = b.i_o + b.mass * hc * hc;
        Some(Inertial {
            mass: b.mass,
            com: [c.x, c.y, c.z],
            inertia: [
                ic[(0, 0)],
                ic[(0, 1)],
                ic[(0, 2)],
                ic[(1, 1)],
                ic[(1, 2)],
                ic[(2, 2)],
            ],
        })
    }

    /// A copy of the model with body `i`'s lumped mass multiplied by
    /// `mass_scale` (centre of mass unchanged) and its rotational inertia
    /// about the centre of mass by `inertia_scale`. With equal scales this is
    /// the same as scaling the mass and inertia of every URDF link lumped into
    /// the body. Scales must be finite and > 0; both 1 returns an exact copy.
    pub fn with_scaled_body(
        &self,
        i: usize,
        mass_scale: f64,
        inertia_scale: f64,
    ) -> Result<RobotModel, RobotError> {
        if i >= self.dof() {
            return Err(RobotError::SizeMismatch {
                what: "body index",
                input: i,
                required: self.dof(),
            });
        }
        for (field, s) in [("mass_scale", mass_scale), ("inertia_scale", inertia_scale)] {
            if !(s.is_finite() && s > 0.0) {
                return Err(RobotError::InvalidInertial {
                    field: field.into(),
                    reason: "must be finite and > 0".into(),
                });
            }
        }
        let mut out = self.clone();
        if mass_scale == 1.0 && inertia_scale == 1.0 {
            return Ok(out);
        }
        let b = &mut out.bodies[i];
        let c = b.h / b.mass;
        let hc = hat(&c);
        let ic = b.i_o + b.mass * hc * hc;
        b.mass *= mass_scale;
        b.h = b.mass * c;
        b.i_o = ic * inertia_scale - b.mass * hc * hc;
        Ok(out)
    }

    /// A copy of the model with `payload` (mass properties in the tip frame)
    /// rigidly attached to the last moving body, exactly as if the tip link
    /// carried that `<inertial>` in the URDF. A zero payload returns an exact
    /// copy. The payload is validated ([`Inertial::validate`]).
    pub fn with_tip_payload(&self, payload: &Inertial) -> Result<RobotModel, RobotError> {
        payload.validate()?;
        let mut out = self.clone();
        if payload.is_zero() {
            return Ok(out);
        }
        let (r, p) = (self.tip_rot, self.tip_pos);
        let b = out
            .bodies
            .last_mut()
            .expect("a model has at least one body");
        let m = payload.mass;
        // Centre of mass and central inertia in the body frame, then shifted
        // to the body origin (parallel axes), as the URDF lumping does.
        let c = r * Vector3::from(payload.com) + p;
        let ic = r * payload.inertia_matrix() * r.transpose();
        let hc = hat(&c);
        b.mass += m;
        b.h += m * c;
        b.i_o += ic - m * hc * hc;
        Ok(out)
    }
}
