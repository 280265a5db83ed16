//! `dtp-robot`: a URDF serial chain (base link -> tip link) with forward
//! kinematics, the tip Jacobian and rigid-body dynamics (RNEA, CRBA, ABA).
//!
//! The model is immutable ([`RobotModel`], `Clone + Send + Sync`); every call
//! writes into caller-owned scratch buffers ([`RobotData`], one per user /
//! thread, from [`RobotModel::new_data`]) and does not allocate.
//!
//! Conventions (those of Featherstone and Pinocchio): spatial vectors are
//! ordered (angular, linear); body `i` is the child link of the `i`-th movable
//! joint on the path; joints off the path are frozen at zero and the inertia of
//! every link rigidly attached to body `i` at that configuration (fixed
//! children, frozen branches, links below the tip) is lumped into body `i`.
//! Links attached to the base do not move and do not count.

pub use k::nalgebra as na;

mod chain;
mod inertial;
pub mod linalg;

pub use inertial::Inertial;

use na::{Matrix3, Matrix6, Vector3, Vector6};
use std::ops::AddAssign;

/// Kind of a movable joint of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Continuous,
    Prismatic,
}

impl JointKind {
    /// URDF spelling.
    pub fn as_str(&self) -> &'static str {
        match self {
            JointKind::Revolute => "revolute",
            JointKind::Continuous => "continuous",
            JointKind::Prismatic => "prismatic",
        }
    }
}

/// A movable joint of the chain with its URDF limits (rad, rad/s, N m for
/// revolute; m, m/s, N for prismatic). Continuous joints have
/// `lower = -inf`, `upper = +inf`. A missing `<limit>` reads as zeros.
#[derive(Debug, Clone, PartialEq)]
pub struct JointInfo {
    pub name: String,
    pub kind: JointKind,
    pub lower: f64,
    pub upper: f64,
    pub velocity_limit: f64,
    pub effort_limit: f64,
}

/// Errors of the robot model.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The URDF could not be read or parsed.
    #[error("cannot read URDF{}: {message}", path.as_ref().map(|p| format!(" '{}'", p.display())).unwrap_or_default())]
    Urdf {
        path: Option<std::path::PathBuf>,
        message: String,
    },
    /// The URDF parsed but is not a valid tree / has invalid values.
    #[error("invalid URDF: {reason}")]
    InvalidUrdf { reason: String },
    /// `role` is "base" or "tip".
    #[error("unknown {role} link '{name}'")]
    UnknownLink { role: &'static str, name: String },
    /// The tip is not below the base in the URDF tree (the path would branch).
    #[error("link '{tip}' is not below link '{base}': no serial chain between them")]
    NotAChain { base: String, tip: String },
    /// There is no movable joint between base and tip.
    #[error("no movable joint between '{base}' and '{tip}'")]
    NoMovableJoint { base: String, tip: String },
    /// A floating, planar or spherical joint lies between base and tip.
    #[error("joint '{joint}' of type {kind} on the chain is not supported")]
    UnsupportedJoint { joint: String, kind: String },
    /// A moving body has no mass (nothing with positive mass lumped into it).
    #[error("moving link '{link}' has no inertia (lumped mass {mass})")]
    MissingInertia { link: String, mass: f64 },
    #[error("{what}: got {input} values, expected {required}")]
    SizeMismatch {
        what: &'static str,
        input: usize,
        required: usize,
    },
    #[error("{what}[{index}] is not finite")]
    NonFinite { what: &'static str, index: usize },
    /// Mass properties that do not describe a physical body (payload, scale).
    #[error("invalid inertial field `{field}`: {reason}")]
    InvalidInertial { field: String, reason: String },
}

/// One moving body of the chain.
#[derive(Debug, Clone)]
pub(crate) struct Body {
    /// Joint frame in the previous body's (or base) frame at q = 0.
    pub rot_tree: Matrix3<f64>,
    pub pos_tree: Vector3<f64>,
    /// Unit joint axis in the joint frame.
    pub axis: Vector3<f64>,
    pub prismatic: bool,
    /// `rot_tree·[axis]×` and `rot_tree·[axis]×²`: with Rodrigues' formula the
    /// joint rotation is `rot_tree + sin q · rk + (1 − cos q) · rkk`.
    pub rk: Matrix3<f64>,
    pub rkk: Matrix3<f64>,
    /// Lumped inertia in the body frame: mass, first moment m·c, and
    /// rotational inertia about the body origin.
    pub mass: f64,
    pub h: Vector3<f64>,
    pub i_o: Matrix3<f64>,
}

/// What [`RobotModel::momentum_terms`] computes (borrowed from the data).
#[derive(Debug, Clone, Copy)]
pub struct MomentumTerms<'d> {
    /// `p = M(q) q̇`.
    pub momentum: &'d na::DVector<f64>,
    /// `Cᵀ(q, q̇) q̇ = ∂T/∂q` (Christoffel-consistent C, `Ṁ = C + Cᵀ`).
    pub coriolis_transpose_qd: &'d na::DVector<f64>,
    /// `g(q)`.
    pub gravity: &'d na::DVector<f64>,
}

/// A ball the tip of an arm never leaves ([`RobotModel::reach`]), base
/// frame, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    pub center: [f64; 3],
    pub radius: f64,
}

impl Reach {
    /// How far `p` is from the centre.
    pub fn distance(&self, p: &[f64; 3]) -> f64 {
        (0..3)
            .map(|i| (p[i] - self.center[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    }
}

/// Immutable robot model (a serial chain extracted from a URDF).
#[derive(Debug, Clone)]
pub struct RobotModel {
    joints: Vec<JointInfo>,
    bodies: Vec<Body>,
    link_names: Vec<String>,
    lumped: Vec<Vec<String>>,
    base: String,
    tip: String,
    tip_rot: Matrix3<f64>,
    tip_pos: Vector3<f64>,
    gravity: [f64; 3],
    /// Identifies the chain's geometry (joint placements, axes, tip frame),
    /// fixed at construction and shared by clones: a [`RobotData`] reuses its
    /// forward kinematics only for the model that computed them.
    kinematics_id: u64,
}

/// A fresh [`RobotModel::kinematics_id`] per model built.
pub(crate) fn next_kinematics_id() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// Scratch buffers for one user of a model (allocated once by
/// [`RobotModel::new_data`]).
#[derive(Debug, Clone)]
pub struct RobotData {
    // The q (bit for bit) and model whose placements `rot`/`pos` hold, and
    // whether `rot0`/`pos0` are up to date with them: one forward kinematics
    // per state however many quantities a caller asks for at it.
    fk_q: Vec<u64>,
    fk_model: u64,
    fk_world_valid: bool,
    // joint placement of body i in body i-1 (parent) frame
    rot: Vec<Matrix3<f64>>,
    pos: Vec<Vector3<f64>>,
    // body poses in the base frame
    rot0: Vec<Matrix3<f64>>,
    pos0: Vec<Vector3<f64>>,
    // spatial velocity / acceleration / force per body, body frame
    w: Vec<Vector3<f64>>,
    v: Vec<Vector3<f64>>,
    aw: Vec<Vector3<f64>>,
    av: Vec<Vector3<f64>>,
    fn_: Vec<Vector3<f64>>,
    ff: Vec<Vector3<f64>>,
    // composite inertias (CRBA)
    cm: Vec<f64>,
    ch: Vec<Vector3<f64>>,
    ci: Vec<Matrix3<f64>>,
    // ABA
    ia: Vec<Matrix6<f64>>,
    pa: Vec<Vector6<f64>>,
    uu: Vec<Vector6<f64>>,
    cc: Vec<Vector6<f64>>,
    dd: Vec<f64>,
    ui: Vec<f64>,
    // outputs
    jac: na::Matrix6xX<f64>,
    tau: na::DVector<f64>,
    g: na::DVector<f64>,
    nle: na::DVector<f64>,
    qdd: na::DVector<f64>,
    m: na::DMatrix<f64>,
    momentum: na::DVector<f64>,
    coriolis_t: na::DVector<f64>,
}

impl RobotModel {
    /// Loads `path` and extracts the chain `base` -> `tip`.
    pub fn from_urdf_file(
        path: impl AsRef<std::path::Path>,
        base: &str,
        tip: &str,
    ) -> Result<Self, RobotError> {
        let path = path.as_ref();
        let xml = std::fs::read_to_string(path).map_err(|e| RobotError::Urdf {
            path: Some(path.to_path_buf()),
            message: e.to_string(),
        })?;
        let robot = urdf_rs::read_from_string(&xml).map_err(|e| RobotError::Urdf {
            path: Some(path.to_path_buf()),
            message: e.to_string(),
        })?;
        chain::build(&robot, base, tip)
    }

    /// Parses URDF text and extracts the chain `base` -> `tip`.
    pub fn from_urdf_str(xml: &str, base: &str, tip: &str) -> Result<Self, RobotError> {
        let robot = urdf_rs::read_from_string(xml).map_err(|e| RobotError::Urdf {
            path: None,
            message: e.to_string(),
        })?;
        chain::build(&robot, base, tip)
    }

    /// A ball, in the base frame, that the tip never leaves whatever the
    /// joint positions: centred on the first joint's origin (fixed in the
    /// base frame when that joint is revolute), its radius the sum of the
    /// distances between successive joint origins and to the tip, plus each
    /// prismatic joint's travel. A target outside it is out of the arm's
    /// reach; one inside may still be.
    pub fn reach(&self) -> Reach {
        let travel = |i: usize| {
            let j = &self.joints[i];
            match j.kind {
                JointKind::Prismatic => j.lower.abs().max(j.upper.abs()),
                _ => 0.0,
            }
        };
        let (center, first) = match self.bodies.first() {
            Some(b) if !b.prismatic => (b.pos_tree, 1),
            _ => (Vector3::zeros(), 0),
        };
        let links: f64 = (first..self.bodies.len())
            .map(|i| self.bodies[i].pos_tree.norm() + travel(i))
            .sum();
        Reach {
            center: [center.x, center.y, center.z],
            radius: links + self.tip_pos.norm(),
        }
    }

    /// Number of movable joints between base and tip.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The movable joints, base to tip.
    pub fn joints(&self) -> &[JointInfo] {
        &self.joints
    }

    /// Child link of each movable joint (the moving bodies), base to tip.
    pub fn link_names(&self) -> &[String] {
        &self.link_names
    }

    /// URDF links whose inertia is lumped into moving body `i` (the body's
    /// own link first). Empty for an out-of-range `i`.
    pub fn lumped_links(&self, i: usize) -> &[String] {
        self.lumped.get(i).map(|v| v.as_slice()).unwrap_or(&[])
    }

    /// Lumped mass of moving body `i` (kg); `None` if out of range.
    pub fn body_mass(&self, i: usize) -> Option<f64> {
        self.bodies.get(i).map(|b| b.mass)
    }

    pub fn base_link(&self) -> &str {
        &self.base
    }

    pub fn tip_link(&self) -> &str {
        &self.tip
    }

    /// Gravity acceleration in the base frame (default `[0, 0, -9.81]`).
    pub fn gravity(&self) -> [f64; 3] {
        self.gravity
    }

    /// Sets gravity (base frame). A non-finite value makes every dynamics
    /// result non-finite; callers validate it.
    pub fn set_gravity(&mut self, g: [f64; 3]) {
        self.gravity = g;
    }

    /// Scratch buffers sized for this model.
    pub fn new_data(&self) -> RobotData {
        let n = self.dof();
        let z3 = vec![Vector3::zeros(); n];
        RobotData {
            fk_q: vec![0; n],
            fk_model: 0,
            fk_world_valid: false,
            rot: vec![Matrix3::identity(); n],
            pos: z3.clone(),
            rot0: vec![Matrix3::identity(); n],
            pos0: z3.clone(),
            w: z3.clone(),
            v: z3.clone(),
            aw: z3.clone(),
            av: z3.clone(),
            fn_: z3.clone(),
            ff: z3.clone(),
            cm: vec![0.0; n],
            ch: z3,
            ci: vec![Matrix3::zeros(); n],
            ia: vec![Matrix6::zeros(); n],
            pa: vec![Vector6::zeros(); n],
            uu: vec![Vector6::zeros(); n],
            cc: vec![Vector6::zeros(); n],
            dd: vec![0.0; n],
            ui: vec![0.0; n],
            jac: na::Matrix6xX::zeros(n),
            tau: na::DVector::zeros(n),
            g: na::DVector::zeros(n),
            nle: na::DVector::zeros(n),
            qdd: na::DVector::zeros(n),
            m: na::DMatrix::zeros(n, n),
            momentum: na::DVector::zeros(n),
            coriolis_t: na::DVector::zeros(n),
        }
    }

    fn check(&self, what: &'static str, x: &[f64]) -> Result<(), RobotError> {
        if x.len() != self.dof() {
            return Err(RobotError::SizeMismatch {
                what,
                input: x.len(),
                required: self.dof(),
            });
        }
        match x.iter().position(|v| !v.is_finite()) {
            Some(index) => Err(RobotError::NonFinite { what, index }),
            None => Ok(()),
        }
    }

    fn check_data(&self, d: &RobotData) -> Result<(), RobotError> {
        if d.rot.len() != self.dof() {
            return Err(RobotError::SizeMismatch {
                what: "data (from another model)",
                input: d.rot.len(),
                required: self.dof(),
            });
        }
        Ok(())
    }

    /// Joint placements of each body in its parent frame (kept when `d`
    /// already holds them for this model and bit-identical `q`).
    fn fk_local(&self, d: &mut RobotData, q: &[f64]) {
        if d.fk_model == self.kinematics_id && d.fk_q.iter().zip(q).all(|(a, b)| *a == b.to_bits())
        {
            return;
        }
        d.fk_model = self.kinematics_id;
        d.fk_world_valid = false;
        for (k, x) in d.fk_q.iter_mut().zip(q) {
            *k = x.to_bits();
        }
        for (i, b) in self.bodies.iter().enumerate() {
            if b.prismatic {
                d.rot[i] = b.rot_tree;
                d.pos[i] = b.pos_tree + b.rot_tree * (b.axis * q[i]);
            } else {
                let (sn, cs) = q[i].sin_cos();
                d.rot[i] = b.rot_tree + b.rk * sn + b.rkk * (1.0 - cs);
                d.pos[i] = b.pos_tree;
            }
        }
    }

    /// Body poses in the base frame (after `fk_local`).
    fn fk_world(&self, d: &mut RobotData) {
        if d.fk_world_valid {
            return;
        }
        d.fk_world_valid = true;
        for i in 0..self.dof() {
            if i == 0 {
                d.rot0[0] = d.rot[0];
                d.pos0[0] = d.pos[0];
            } else {
                d.pos0[i] = d.rot0[i - 1] * d.pos[i] + d.pos0[i - 1];
                d.rot0[i] = d.rot0[i - 1] * d.rot[i];
            }
        }
    }

    fn tip_world(&self, d: &RobotData) -> (Matrix3<f64>, Vector3<f64>) {
        let n = self.dof() - 1;
        (
            d.rot0[n] * self.tip_rot,
            d.rot0[n] * self.tip_pos + d.pos0[n],
        )
    }

    /// Pose of the tip link frame in the base frame.
    pub fn tip_pose(&self, d: &mut RobotData, q: &[f64]) -> Result<na::Isometry3<f64>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.fk_local(d, q);
        self.fk_world(d);
        let (r, p) = self.tip_world(d);
        Ok(na::Isometry3::from_parts(
            na::Translation3::from(p),
            na::UnitQuaternion::from_rotation_matrix(&na::Rotation3::from_matrix_unchecked(r)),
        ))
    }

    /// Geometric Jacobian: rows 0..3 linear velocity of the tip origin, rows 3..6 angular velocity, base frame.
    pub fn tip_jacobian<'d>(
        &self,
        d: &'d mut RobotData,
        q: &[f64],
    ) -> Result<&'d na::Matrix6xX<f64>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.fk_local(d, q);
        self.fk_world(d);
        let (_, pt) = self.tip_world(d);
        for (i, b) in self.bodies.iter().enumerate() {
            let z = d.rot0[i] * b.axis;
            let (lin, ang) = if b.prismatic {
                (z, Vector3::zeros())
            } else {
                (z.cross(&(pt - d.pos0[i])), z)
            };
            let mut col = d.jac.column_mut(i);
            col.fixed_rows_mut::<3>(0).copy_from(&lin);
            col.fixed_rows_mut::<3>(3).copy_from(&ang);
        }
        Ok(&d.jac)
    }

    /// J̇(q, q̇) q̇ in the same frame/convention (classical tip acceleration at q̈ = 0).
    pub fn tip_jdot_qdot(
        &self,
        d: &mut RobotData,
        q: &[f64],
        qd: &[f64],
    ) -> Result<na::Vector6<f64>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.check("qd", qd)?;
        self.fk_local(d, q);
        self.fk_world(d);
        self.forward_pass(d, Some(qd), None, &Vector3::zeros());
        let n = self.dof() - 1;
        let r = self.tip_pos;
        let vp = d.v[n] + d.w[n].cross(&r);
        let ap = d.av[n] + d.aw[n].cross(&r) + d.w[n].cross(&vp);
        let mut out = Vector6::zeros();
        out.fixed_rows_mut::<3>(0).copy_from(&(d.rot0[n] * ap));
        out.fixed_rows_mut::<3>(3).copy_from(&(d.rot0[n] * d.aw[n]));
        Ok(out)
    }

    /// RNEA forward pass (after `fk_local`): body velocities and spatial
    /// accelerations with the base accelerating at `a0` (−g for gravity).
    fn forward_pass(
        &self,
        d: &mut RobotData,
        qd: Option<&[f64]>,
        qdd: Option<&[f64]>,
        a0: &Vector3<f64>,
    ) {
        for (i, b) in self.bodies.iter().enumerate() {
            let r = d.rot[i];
            let p = d.pos[i];
            let rt = r.transpose();
            let (mut w, mut v, mut aw, mut av) = if i == 0 {
                (
                    Vector3::zeros(),
                    Vector3::zeros(),
                    Vector3::zeros(),
                    rt * a0,
                )
            } else {
                let (wp, vp, awp, avp) = (d.w[i - 1], d.v[i - 1], d.aw[i - 1], d.av[i - 1]);
                (
                    rt * wp,
                    rt * (vp + wp.cross(&p)),
                    rt * awp,
                    rt * (avp + awp.cross(&p)),
                )
            };
            let (sw, sv) = if b.prismatic {
                (Vector3::zeros(), b.axis)
            } else {
                (b.axis, Vector3::zeros())
            };
            if let Some(qd) = qd {
                let (wj, vj) = (sw * qd[i], sv * qd[i]);
                // a += v × (S q̇)
                aw += w.cross(&wj);
                av += w.cross(&vj) + v.cross(&wj);
                w += wj;
                v += vj;
            }
            if let Some(qdd) = qdd {
                aw += sw * qdd[i];
                av += sv * qdd[i];
            }
            d.w[i] = w;
            d.v[i] = v;
            d.aw[i] = aw;
            d.av[i] = av;
        }
    }

    /// Full RNEA into `d.tau` (after `fk_local`).
    fn rnea_core(&self, d: &mut RobotData, qd: Option<&[f64]>, qdd: Option<&[f64]>) {
        let a0 = -Vector3::from(self.gravity);
        self.forward_pass(d, qd, qdd, &a0);
        for (i, b) in self.bodies.iter().enumerate() {
            let (w, v, aw, av) = (d.w[i], d.v[i], d.aw[i], d.av[i]);
            // I a
            let mut f = b.mass * av + aw.cross(&b.h);
            let mut n = b.i_o * aw + b.h.cross(&av);
            // v ×* (I v)
            let big_l = b.i_o * w + b.h.cross(&v);
            let big_p = b.mass * v + w.cross(&b.h);
            n += w.cross(&big_l) + v.cross(&big_p);
            f += w.cross(&big_p);
            d.fn_[i] = n;
            d.ff[i] = f;
        }
        for i in (0..self.dof()).rev() {
            let b = &self.bodies[i];
            let (n, f) = (d.fn_[i], d.ff[i]);
            d.tau[i] = if b.prismatic {
                b.axis.dot(&f)
            } else {
                b.axis.dot(&n)
            };
            if i > 0 {
                let rf = d.rot[i] * f;
                let rn = d.rot[i] * n + d.pos[i].cross(&rf);
                d.ff[i - 1] += rf;
                d.fn_[i - 1] += rn;
            }
        }
    }

    /// Inverse dynamics τ = M(q) q̈ + h(q, q̇).
    pub fn rnea<'d>(
        &self,
        d: &'d mut RobotData,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
    ) -> Result<&'d na::DVector<f64>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.check("qd", qd)?;
        self.check("qdd", qdd)?;
        self.fk_local(d, q);
        self.rnea_core(d, Some(qd), Some(qdd));
        Ok(&d.tau)
    }

    /// CRBA into `d.m` (after `fk_local`).
    fn crba_core(&self, d: &mut RobotData) {
        let n = self.dof();
        for (i, b) in self.bodies.iter().enumerate() {
            d.cm[i] = b.mass;
            d.ch[i] = b.h;
            d.ci[i] = b.i_o;
        }
        for i in (1..n).rev() {
            let (r, p) = (d.rot[i], d.pos[i]);
            let m = d.cm[i];
            let rh = r * d.ch[i];
            let (hp, hrh) = (chain::hat(&p), chain::hat(&rh));
            let i_par = r * d.ci[i] * r.transpose() - (hrh * hp + hp * hrh) - m * hp * hp;
            d.cm[i - 1] += m;
            d.ch[i - 1] += rh + m * p;
            d.ci[i - 1] += i_par;
        }
        for i in 0..n {
            let b = &self.bodies[i];
            let (sw, sv) = if b.prismatic {
                (Vector3::zeros(), b.axis)
            } else {
                (b.axis, Vector3::zeros())
            };
            // F = Ic S
            let mut fnn = d.ci[i] * sw + d.ch[i].cross(&sv);
            let mut ff = d.cm[i] * sv + sw.cross(&d.ch[i]);
            d.m[(i, i)] = sw.dot(&fnn) + sv.dot(&ff);
            let mut j = i;
            while j > 0 {
                let rf = d.rot[j] * ff;
                fnn = d.rot[j] * fnn + d.pos[j].cross(&rf);
                ff = rf;
                j -= 1;
                let bj = &self.bodies[j];
                let mij = if bj.prismatic {
                    bj.axis.dot(&ff)
                } else {
                    bj.axis.dot(&fnn)
                };
                d.m[(i, j)] = mij;
                d.m[(j, i)] = mij;
            }
        }
    }

    /// Joint-space mass matrix M(q) (symmetric positive definite).
    pub fn mass_matrix<'d>(
        &self,
        d: &'d mut RobotData,
        q: &[f64],
    ) -> Result<&'d na::DMatrix<f64>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.fk_local(d, q);
        self.crba_core(d);
        Ok(&d.m)
    }

    /// Gravity torques g(q) = rnea(q, 0, 0).
    pub fn gravity_torques<'d>(
        &self,
        d: &'d mut RobotData,
        q: &[f64],
    ) -> Result<&'d na::DVector<f64>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.fk_local(d, q);
        self.rnea_core(d, None, None);
        d.g.copy_from(&d.tau);
        Ok(&d.g)
    }

    /// Coriolis, centrifugal and gravity torques h(q, q̇) = rnea(q, q̇, 0).
    pub fn nonlinear_effects<'d>(
        &self,
        d: &'d mut RobotData,
        q: &[f64],
        qd: &[f64],
    ) -> Result<&'d na::DVector<f64>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.check("qd", qd)?;
        self.fk_local(d, q);
        self.rnea_core(d, Some(qd), None);
        d.nle.copy_from(&d.tau);
        Ok(&d.nle)
    }

    /// M(q) and h(q, q̇) in one call (one forward-kinematics pass).
    pub fn mass_matrix_and_nle<'d>(
        &self,
        d: &'d mut RobotData,
        q: &[f64],
        qd: &[f64],
    ) -> Result<(&'d na::DMatrix<f64>, &'d na::DVector<f64>), RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.check("qd", qd)?;
        self.fk_local(d, q);
        self.crba_core(d);
        self.rnea_core(d, Some(qd), None);
        d.nle.copy_from(&d.tau);
        Ok((&d.m, &d.nle))
    }

    /// The generalised momentum `p = M(q) q̇`, `Cᵀ(q, q̇) q̇` and the gravity
    /// torques `g(q)` in one recursive pass, without forming `M` (what a
    /// momentum observer needs at every step).
    ///
    /// With the kinetic energy `T = ½ q̇ᵀ M q̇ = Σ_b ½ v_bᵀ I_b v_b` (spatial
    /// velocities and inertias, base frame), `p_i = ∂T/∂q̇_i = S_iᵀ H_i` with
    /// `H_i = Σ I_b v_b` the momentum of the bodies from `i` to the tip; and
    /// since `Ṁ = C + Cᵀ`, Lagrange's equations give `Cᵀ q̇ = ∂T/∂q`. Turning
    /// joint `i` moves every later axis (`∂S_j/∂q_i = S_i × S_j`) and every
    /// later inertia (`∂I_b/∂q_i = S_i ×* I_b − I_b S_i ×`), which leaves
    /// `∂T/∂q_i = −S_iᵀ (v_i ×* H_i)` (`×*` the force cross product). `g` is
    /// RNEA's at rest.
    pub fn momentum_terms<'d>(
        &self,
        d: &'d mut RobotData,
        q: &[f64],
        qd: &[f64],
    ) -> Result<MomentumTerms<'d>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.check("qd", qd)?;
        self.fk_local(d, q);
        let n = self.dof();
        // Base to tip: velocities and the gravity acceleration (base
        // accelerating at −g, as in RNEA), body frames.
        let a0 = -Vector3::from(self.gravity);
        for (i, qd_i) in qd.iter().enumerate() {
            let rt = d.rot[i].transpose();
            let ag = if i == 0 { rt * a0 } else { rt * d.av[i - 1] };
            let (w, v) = self.body_velocity(d, i, *qd_i);
            d.w[i] = w;
            d.v[i] = v;
            d.av[i] = ag;
        }
        // Tip to base: H (momentum) and W (gravity wrench I a_g), each about
        // the body origin (angular, linear).
        let z = Vector3::zeros();
        let (mut hn, mut hf, mut wn, mut wf) = (z, z, z, z);
        for i in (0..n).rev() {
            let b = &self.bodies[i];
            if i + 1 < n {
                let (r, p) = (&d.rot[i + 1], &d.pos[i + 1]);
                for (an, af) in [(&mut hn, &mut hf), (&mut wn, &mut wf)] {
                    let rf = r * *af;
                    *an = r * *an + p.cross(&rf);
                    *af = rf;
                }
            }
            let (w, v, ag) = (d.w[i], d.v[i], d.av[i]);
            hn += b.i_o * w + b.h.cross(&v);
            hf += b.mass * v + w.cross(&b.h);
            wn += b.h.cross(&ag);
            wf += b.mass * ag;
            // v_i ×* H_i
            let xn = w.cross(&hn) + v.cross(&hf);
            let xf = w.cross(&hf);
            let (p, ct, g) = if b.prismatic {
                (b.axis.dot(&hf), -b.axis.dot(&xf), b.axis.dot(&wf))
            } else {
                (b.axis.dot(&hn), -b.axis.dot(&xn), b.axis.dot(&wn))
            };
            d.momentum[i] = p;
            d.coriolis_t[i] = ct;
            d.g[i] = g;
        }
        Ok(MomentumTerms {
            momentum: &d.momentum,
            coriolis_transpose_qd: &d.coriolis_t,
            gravity: &d.g,
        })
    }

    /// Forward dynamics q̈ = M⁻¹(τ − h), by the articulated-body algorithm.
    pub fn forward_dynamics<'d>(
        &self,
        d: &'d mut RobotData,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
    ) -> Result<&'d na::DVector<f64>, RobotError> {
        self.check_data(d)?;
        self.check("q", q)?;
        self.check("qd", qd)?;
        self.check("tau", tau)?;
        self.fk_local(d, q);
        // Pass 1: velocities (the RNEA forward pass without its
        // accelerations, which ABA does not use), bias accelerations
        // c = v × S q̇ and bias forces.
        let n = self.dof();
        for (i, b) in self.bodies.iter().enumerate() {
            let (w, v) = self.body_velocity(d, i, qd[i]);
            d.w[i] = w;
            d.v[i] = v;
            // Bias acceleration c_i = v_i × S q̇_i (the velocity-product term;
            // pass 1's accelerations also carry the parent's, so not reused).
            let (sw, sv) = if b.prismatic {
                (Vector3::zeros(), b.axis * qd[i])
            } else {
                (b.axis * qd[i], Vector3::zeros())
            };
            let cw = w.cross(&sw);
            let cv = w.cross(&sv) + v.cross(&sw);
            d.cc[i] = Vector6::new(cw.x, cw.y, cw.z, cv.x, cv.y, cv.z);
            let hx = chain::hat(&b.h);
            let mut ia = Matrix6::zeros();
            ia.fixed_slice_mut::<3, 3>(0, 0).copy_from(&b.i_o);
            ia.fixed_slice_mut::<3, 3>(0, 3).copy_from(&hx);
            ia.fixed_slice_mut::<3, 3>(3, 0).copy_from(&hx.transpose());
            ia.fixed_slice_mut::<3, 3>(3, 3)
                .copy_from(&(Matrix3::identity() * b.mass));
            d.ia[i] = ia;
            let big_l = b.i_o * w + b.h.cross(&v);
            let big_p = b.mass * v + w.cross(&b.h);
            let pn = w.cross(&big_l) + v.cross(&big_p);
            let pf = w.cross(&big_p);
            d.pa[i] = Vector6::new(pn.x, pn.y, pn.z, pf.x, pf.y, pf.z);
        }
        // Pass 2: articulated inertias, tip to base.
        for i in (0..n).rev() {
            let b = &self.bodies[i];
            let u6 = if b.prismatic {
                d.ia[i].fixed_columns::<3>(3) * b.axis
            } else {
                d.ia[i].fixed_columns::<3>(0) * b.axis
            };
            let s6 = self.s6(i);
            let dd = s6.dot(&u6);
            let ui = tau[i] - s6.dot(&d.pa[i]);
            d.uu[i] = u6;
            d.dd[i] = dd;
            d.ui[i] = ui;
            if i > 0 {
                // One division per body (a 6×6 one is 36).
                let u_dd = u6 * (1.0 / dd);
                let ia = d.ia[i] - u_dd * u6.transpose();
                let pa = d.pa[i] + ia * d.cc[i] + u_dd * ui;
                let (r, p) = (d.rot[i], d.pos[i]);
                d.ia[i - 1] += inertia_to_parent(&r, &p, &ia);
                let (fn_, ff) = (
                    pa.fixed_rows::<3>(0).into_owned(),
                    pa.fixed_rows::<3>(3).into_owned(),
                );
                let rf = r * ff;
                let rn = r * fn_ + p.cross(&rf);
                let mut pp = d.pa[i - 1];
                pp.fixed_rows_mut::<3>(0).add_assign(&rn);
                pp.fixed_rows_mut::<3>(3).add_assign(&rf);
                d.pa[i - 1] = pp;
            }
        }
        // Pass 3: accelerations, base to tip.
        let g = Vector3::from(self.gravity);
        let mut a = Vector6::new(0.0, 0.0, 0.0, -g.x, -g.y, -g.z);
        for i in 0..n {
            let rt = d.rot[i].transpose();
            let (aw, av) = (
                a.fixed_rows::<3>(0).into_owned(),
                a.fixed_rows::<3>(3).into_owned(),
            );
            let xw = rt * aw;
            let xv = rt * (av + aw.cross(&d.pos[i]));
            let ap = Vector6::new(xw.x, xw.y, xw.z, xv.x, xv.y, xv.z) + d.cc[i];
            let qdd = (d.ui[i] - d.uu[i].dot(&ap)) / d.dd[i];
            d.qdd[i] = qdd;
            a = ap + self.s6(i) * qdd;
        }
        Ok(&d.qdd)
    }

    /// Spatial velocity (ω, v) of body `i` in its frame: its parent's (in
    /// `d`, after `fk_local`) carried over the joint placement, plus the
    /// joint's own `S q̇_i`.
    fn body_velocity(&self, d: &RobotData, i: usize, qd_i: f64) -> (Vector3<f64>, Vector3<f64>) {
        let b = &self.bodies[i];
        let (mut w, mut v) = if i == 0 {
            (Vector3::zeros(), Vector3::zeros())
        } else {
            let rt = d.rot[i].transpose();
            let (wp, vp) = (d.w[i - 1], d.v[i - 1]);
            (rt * wp, rt * (vp + wp.cross(&d.pos[i])))
        };
        if b.prismatic {
            v += b.axis * qd_i;
        } else {
            w += b.axis * qd_i;
        }
        (w, v)
    }

    fn s6(&self, i: usize) -> Vector6<f64> {
        let b = &self.bodies[i];
        let a = b.axis;
        if b.prismatic {
            Vector6::new(0.0, 0.0, 0.0, a.x, a.y, a.z)
        } else {
            Vector6::new(a.x, a.y, a.z, 0.0, 0.0, 0.0)
        }
    }
}

/// Xᵀ I X for the motion transform X from the parent frame to a child placed
/// at (r, p): the child's spatial inertia `ia` = [[A, B], [Bᵀ, C]] expressed in
/// the parent frame, by 3×3 blocks: rotate (A', B', C' = R · Rᵀ), then shift
/// by P = [p]×: [[A' + P B'ᵀ − (B' + P C') P, B' + P C'], [B'ᵀ − C' P, C']].
fn inertia_to_parent(r: &Matrix3<f64>, p: &Vector3<f64>, ia: &Matrix6<f64>) -> Matrix6<f64> {
    let rt = r.transpose();
    let a = r * ia.fixed_slice::<3, 3>(0, 0) * rt;
    let b = r * ia.fixed_slice::<3, 3>(0, 3) * rt;
    let c = r * ia.fixed_slice::<3, 3>(3, 3) * rt;
    let pm = chain::hat(p);
    let b2 = b + pm * c;
    let a2 = a + pm * b.transpose() - b2 * pm;
    let bl = b.transpose() - c * pm;
    let mut out = Matrix6::zeros();
    out.fixed_slice_mut::<3, 3>(0, 0).copy_from(&a2);
    out.fixed_slice_mut::<3, 3>(0, 3).copy_from(&b2);
    out.fixed_slice_mut::<3, 3>(3, 0).copy_from(&bl);
    out.fixed_slice_mut::<3, 3>(3, 3).copy_from(&c);
    out
}

/// The 6-DoF arm shipped with the project (`urdf/dtp_arm6.urdf`).
pub mod arm6 {
    /// Base link name.
    pub const BASE_LINK: &str = "base_link";
    /// Tip link name.
    pub const TIP_LINK: &str = "tool0";
    /// Home configuration (rad); see `urdf/README.md`. Elbow bent (q3 = 2.0),
    /// wrist 2 at −π/2 (far from the wrist singularity q5 = 0), and
    /// q2 + q3 + q4 = −π/2 so the tool z axis points straight down. The tip is
    /// at (−0.4956, −0.1333, 0.2603) m in the base frame.
    pub const HOME_Q: [f64; 6] = [
        0.0,
        -1.4,
        2.0,
        -std::f64::consts::FRAC_PI_2 - 0.6,
        -std::f64::consts::FRAC_PI_2,
        0.0,
    ];

    /// The shipped URDF, embedded in every binary (so `dtp` runs from any
    /// directory; nothing is looked up next to the sources at run time).
    pub const URDF: &str = include_str!("../../../urdf/dtp_arm6.urdf");

    /// The shipped arm, base_link -> tool0.
    pub fn load() -> Result<super::RobotModel, super::RobotError> {
        super::RobotModel::from_urdf_str(URDF, BASE_LINK, TIP_LINK)
    }
}

#[cfg(test)]
mod tests;

#[allow(dead_code)]
fn assert_send_sync() {
    fn s<T: Send + Sync + Clone>() {}
    fn t<T: Send>() {}
    s::<RobotModel>();
    t::<RobotData>();
}
