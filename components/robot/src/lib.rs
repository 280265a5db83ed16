//! URDF -> serial kinematic chain + rigid-body dynamics (API stubs; the
//! implementation follows).

pub use k::nalgebra as na;

/// Kind of a movable joint of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Continuous,
    Prismatic,
}

/// A movable joint of the chain with its URDF limits.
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
    #[error("not implemented yet")]
    NotImplemented,
    #[error("{what}: got {input} values, expected {required}")]
    SizeMismatch {
        what: &'static str,
        input: usize,
        required: usize,
    },
}

/// Immutable robot model.
#[derive(Debug, Clone)]
pub struct RobotModel {
    joints: Vec<JointInfo>,
    gravity: [f64; 3],
}

/// Scratch buffers for one user of a model.
#[derive(Debug, Clone)]
pub struct RobotData {
    jac: na::Matrix6xX<f64>,
    tau: na::DVector<f64>,
    m: na::DMatrix<f64>,
}

impl RobotModel {
    pub fn from_urdf_file(
        _path: impl AsRef<std::path::Path>,
        _base: &str,
        _tip: &str,
    ) -> Result<Self, RobotError> {
        Err(RobotError::NotImplemented)
    }
    pub fn from_urdf_str(_xml: &str, _base: &str, _tip: &str) -> Result<Self, RobotError> {
        Err(RobotError::NotImplemented)
    }
    pub fn dof(&self) -> usize {
        self.joints.len()
    }
    pub fn joints(&self) -> &[JointInfo] {
        &self.joints
    }
    pub fn gravity(&self) -> [f64; 3] {
        self.gravity
    }
    pub fn set_gravity(&mut self, g: [f64; 3]) {
        self.gravity = g;
    }
    pub fn new_data(&self) -> RobotData {
        let n = self.dof();
        RobotData {
            jac: na::Matrix6xX::zeros(n),
            tau: na::DVector::zeros(n),
            m: na::DMatrix::zeros(n, n),
        }
    }
    /// Pose of the tip link frame in the base frame.
    pub fn tip_pose(
        &self,
        _d: &mut RobotData,
        _q: &[f64],
    ) -> Result<na::Isometry3<f64>, RobotError> {
        Err(RobotError::NotImplemented)
    }
    /// Geometric Jacobian: rows 0..3 linear velocity of the tip origin, rows 3..6 angular velocity, base frame.
    pub fn tip_jacobian<'d>(
        &self,
        _d: &'d mut RobotData,
        _q: &[f64],
    ) -> Result<&'d na::Matrix6xX<f64>, RobotError> {
        Err(RobotError::NotImplemented)
    }
    /// J̇(q, q̇) q̇ in the same frame/convention (classical tip acceleration at q̈ = 0).
    pub fn tip_jdot_qdot(
        &self,
        _d: &mut RobotData,
        _q: &[f64],
        _qd: &[f64],
    ) -> Result<na::Vector6<f64>, RobotError> {
        Err(RobotError::NotImplemented)
    }
    pub fn rnea<'d>(
        &self,
        _d: &'d mut RobotData,
        _q: &[f64],
        _qd: &[f64],
        _qdd: &[f64],
    ) -> Result<&'d na::DVector<f64>, RobotError> {
        Err(RobotError::NotImplemented)
    }
    pub fn mass_matrix<'d>(
        &self,
        _d: &'d mut RobotData,
        _q: &[f64],
    ) -> Result<&'d na::DMatrix<f64>, RobotError> {
        Err(RobotError::NotImplemented)
    }
    pub fn gravity_torques<'d>(
        &self,
        _d: &'d mut RobotData,
        _q: &[f64],
    ) -> Result<&'d na::DVector<f64>, RobotError> {
        Err(RobotError::NotImplemented)
    }
    /// Coriolis, centrifugal and gravity torques h(q, q̇) = rnea(q, q̇, 0).
    pub fn nonlinear_effects<'d>(
        &self,
        _d: &'d mut RobotData,
        _q: &[f64],
        _qd: &[f64],
    ) -> Result<&'d na::DVector<f64>, RobotError> {
        Err(RobotError::NotImplemented)
    }
    /// q̈ = M⁻¹(τ − h).
    pub fn forward_dynamics<'d>(
        &self,
        _d: &'d mut RobotData,
        _q: &[f64],
        _qd: &[f64],
        _tau: &[f64],
    ) -> Result<&'d na::DVector<f64>, RobotError> {
        Err(RobotError::NotImplemented)
    }
}

/// The arm shipped with the project (`urdf/dtp_arm6.urdf`).
pub mod arm6 {
    /// Path of the URDF relative to the repository root.
    pub const URDF_PATH: &str = "urdf/dtp_arm6.urdf";
    /// Base link name.
    pub const BASE_LINK: &str = "base_link";
    /// Tip link name.
    pub const TIP_LINK: &str = "tool0";
    /// Home configuration (rad); see `urdf/README.md`.
    pub const HOME_Q: [f64; 6] = [0.0, -1.9, 1.9, -1.57, -1.57, 0.0];
}

fn _assert_send_sync() {
    fn s<T: Send + Sync + Clone>() {}
    fn t<T: Send>() {}
    s::<RobotModel>();
    t::<RobotData>();
}
