//! Rigid-body arm simulator core (transport-free).
//!
//! [`Sim`] integrates the joint-space dynamics of a URDF serial arm
//!
//! ```text
//! M(q) q̈ + h(q, q̇) = τ_sat + J_tipᵀ F_ext − B q̇ − τ_c ⊙ tanh(q̇ / v_s)
//! ```
//!
//! with a fixed step `dt` (default 1 ms) advanced by [`Sim::step`]. Time is the
//! simulator's own: `t = seq · dt`; nothing here reads a clock or touches a
//! transport. The zenoh peer shell and the scenario runner drive it.
//!
//! # Integrator
//!
//! Default: classical RK4 on (q, q̇) with the command held over the step
//! ([`Integrator::Rk4`]), each stage `q̈ = M⁻¹(τ − h(q, q̇) − B q̇ + Jᵀ F)` from
//! the robot crate's forward dynamics. Why: the joint-space dynamics have a
//! configuration-dependent `M(q)` and velocity-dependent Coriolis terms, so the
//! cheap "symplectic" semi-implicit Euler is not symplectic here and measurably
//! dissipates energy (≈ 28 % of the kinetic energy lost over 60 s of free
//! swinging of the shipped arm at 1 kHz), whereas RK4 keeps the error at
//! 2e-8 J (test `energy_drift_free_motion`; numbers in the crate README).
//!
//! RK4's stability limit (|λ h| ≲ 2.8) leaves a margin at 1 kHz for holder
//! stiffnesses up to ~1e6 N/m on the shipped arm with the default friction (at
//! 1e7 N/m it diverges, test `very_stiff_hold_is_stable_with_semi_implicit_euler`).
//! For stiffer contacts raise `substeps` or choose
//! [`Integrator::SemiImplicitEuler`], a linearly-implicit Euler per substep
//! `h = dt / substeps`:
//!
//! ```text
//! (M + h B + h Jᵀ(D_h + h K_h)J) q̇⁺ = M q̇ + h (τ − h(q, q̇) + Jᵀ(K_h (a − p(q)) + F_push))
//! q⁺ = q + h q̇⁺
//! ```
//! (with the rotational hold's terms on the angular rows likewise).
//!
//! which treats friction, the holder damper and the (linearised) holder spring
//! implicitly and is unconditionally stable for them.
//!
//! # Disturbances
//!
//! A script of [`Disturbance`]s is set with [`Sim::set_disturbances`]. A
//! disturbance acts during the step starting at `t` when `t_start ≤ t < t_end`
//! (compared with a 1 ns tolerance, so scripted times on the `dt` grid are hit
//! exactly): disturbances switch on the `dt` grid.
//! * *Hold*: a spring-damper anchoring the tip position at the point where the
//!   tip is in the first state whose time is ≥ `t_start`: `F = K_h (a − p) − D_h ṗ`.
//!   With `rot_stiffness`/`rot_damping` (default 0: the orientation is free)
//!   it anchors the tip orientation there too, with the moment
//!   `M = K_r log(q_a ⊗ q⁻¹) − D_r ω` (rotation vector, base frame), applied
//!   through the angular rows of the tip Jacobian: `τ += J_ωᵀ M`. It is
//!   released (F = 0, M = 0) from `t_end` on.
//! * *Push*: `F = force · min(1, (t − t_start)/ramp)` (`ramp = 0` is a step).
//!
//! Forces of simultaneously active disturbances add up.
//! [`JointState::interaction_force`] of [`Sim::state`] is the force the
//! environment applies on the tip at the state's time, evaluated from that
//! state with the laws above (the arm pushes the holder with its negative);
//! [`JointState::interaction_torque`] is the moment `M`.
//!
//! The semi-implicit Euler takes the rotational damper and the linearised
//! rotational spring implicitly too (`h (D_r + h K_r) J_ωᵀ J_ω`, the
//! linearisation `d log(q_a q⁻¹) ≈ −ω dt` of small errors).
//!
//! # A plant that is not the model
//!
//! The arm simulated is the `RobotModel` handed to [`Sim::new`], which the
//! controller may share; [`SimConfig`] makes the plant differ from it, so a
//! controller or observer built on the nominal model meets model error:
//! * `plant_urdf`: another URDF (file or text) for the plant, same base and
//!   tip link names and the same number of joints; gravity is the given
//!   model's. It is the only file the core reads, once, in `new`.
//! * `link_mass_scale`, `link_inertia_scale`: per moving body, the lumped
//!   mass (centre of mass fixed) and the rotational inertia about the centre
//!   of mass are multiplied by these ([`RobotModel::with_scaled_body`]).
//! * `payload`: mass, centre of mass and central inertia in the tip frame,
//!   rigidly attached to the last body, exactly as an `<inertial>` on the tip
//!   link ([`RobotModel::with_tip_payload`]); applied after the scales.
//! * Friction: viscous `B q̇` (as before) plus Coulomb friction made smooth,
//!   `τ_c tanh(q̇ / v_s)` (`coulomb_friction`, `coulomb_velocity` = v_s). It is
//!   within 1 % of `τ_c sgn(q̇)` for |q̇| > 2.65 v_s, and has slope `τ_c / v_s`
//!   at rest: a stiff term. With an effective inertia I the linearised pole is
//!   `λ = τ_c / (v_s I)`, and `h λ` (h = dt / substeps) must stay below the
//!   integrator's limit or the friction chatters instead of sticking (the
//!   velocity overshoots zero every step). `new` refuses a config with
//!   `h λ_max > 2.5` for RK4 (λ from `M(q0)⁻¹ diag(B + τ_c / v_s)`; RK4's real
//!   stability limit is 2.785) or `> 5` for the semi-implicit Euler (λ from
//!   the Coulomb slope only: that scheme linearises the friction and takes it
//!   implicitly, and a scalar analysis of its map shows a 2-cycle from
//!   `h λ ≈ 6`). Raise `coulomb_velocity` or `substeps`, or use the
//!   semi-implicit scheme.
//!
//! Scales and payload are baked into the plant model in `new`, so they cost
//! nothing per step; Coulomb friction costs one `tanh` per joint and stage.
//! With every field at its default the simulator is bit for bit what it was.
//!
//! # Limits
//! * Commanded torques are saturated at the URDF effort limits (a limit that is
//!   not finite or not positive means "no limit").
//! * Joint position limits (revolute and prismatic joints with finite
//!   `lower < upper`) act as a perfectly inelastic stop: the position is clamped
//!   and the velocity into the limit is zeroed.
//! * A non-finite or wrong-size command is an `Err` and leaves the state as it
//!   was; so does a step whose result is not finite ([`SimError::Diverged`]).

// Index loops mirror the matrix formulas of the docs; keep them.
#![allow(clippy::needless_range_loop)]

use dtp_interfaces::{Disturbance, DisturbanceKind, JointState, JointVec};
use dtp_robot::linalg::{cholesky_in_place, cholesky_substitute};
use dtp_robot::{na, Inertial, JointKind, RobotData, RobotError, RobotModel};
use serde::{Deserialize, Serialize};

/// Default step of the simulator, s (1 kHz).
pub const DEFAULT_DT: f64 = 0.001;
/// Default viscous joint friction, N·m·s/rad (or N·s/m for prismatic joints).
pub const DEFAULT_VISCOUS_FRICTION: f64 = 0.05;
/// Default velocity scale v_s of the smooth Coulomb friction, rad/s (m/s).
pub const DEFAULT_COULOMB_VELOCITY: f64 = 0.05;
/// Largest `h λ` of the friction accepted with RK4 (stability limit 2.785).
pub const RK4_FRICTION_LIMIT: f64 = 2.5;
/// Largest `h λ` of the Coulomb friction accepted with the semi-implicit Euler.
pub const EULER_FRICTION_LIMIT: f64 = 5.0;
/// Tolerance used when comparing the simulated time with scripted times, s.
pub const TIME_TOLERANCE: f64 = 1e-9;

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid config field `{field}`: {reason}")]
    InvalidConfig { field: String, reason: String },
    #[error("{what}: got {got} values, expected {expected}")]
    SizeMismatch {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("{what}[{index}] is not finite")]
    NonFinite { what: &'static str, index: usize },
    #[error("disturbance {index}, field `{field}`: {reason}")]
    InvalidDisturbance {
        index: usize,
        field: &'static str,
        reason: String,
    },
    #[error("integration diverged at t = {t} s (non-finite state); state left unchanged")]
    Diverged { t: f64 },
    #[error("mass matrix not positive definite at t = {t} s")]
    Singular { t: f64 },
    #[error(transparent)]
    Robot(#[from] RobotError),
}

/// Integration scheme of [`Sim::step`] (see the crate docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// Classical 4th-order Runge–Kutta on (q, q̇), all forces explicit. Default.
    #[default]
    Rk4,
    /// Linearly-implicit Euler: friction, holder damper and (linearised)
    /// holder spring implicit. One dynamics evaluation per substep; for very
    /// stiff holders, but it dissipates energy at high joint speeds.
    SemiImplicitEuler,
}

/// Configuration of the simulator. Vectors left empty take their documented
/// per-joint default, so a config file may omit them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Step of [`Sim::step`], s. Default [`DEFAULT_DT`] = 0.001. Must be in (0, 0.01].
    pub dt: f64,
    /// Integration scheme. Default [`Integrator::Rk4`].
    pub integrator: Integrator,
    /// Integrator substeps per step (the command is held over all of them).
    /// Default 1. Must be in 1..=1000.
    pub substeps: u32,
    /// Viscous friction per joint, N·m·s/rad; empty = [`DEFAULT_VISCOUS_FRICTION`]
    /// on every joint. Must be finite and ≥ 0.
    pub viscous_friction: Vec<f64>,
    /// Initial joint positions; empty = all zero. Must lie within the joint limits.
    pub q0: Vec<f64>,
    /// Initial joint velocities; empty = all zero.
    pub qd0: Vec<f64>,
    /// Enforce the URDF joint position limits as inelastic stops. Default true.
    pub enforce_joint_limits: bool,
    /// Coulomb friction per joint, N·m (N for prismatic joints), applied as
    /// `τ_c tanh(q̇ / v_s)`; empty = none. Must be finite and ≥ 0.
    pub coulomb_friction: Vec<f64>,
    /// v_s of the smooth Coulomb friction, rad/s (m/s). Default
    /// [`DEFAULT_COULOMB_VELOCITY`] = 0.05. Must be finite and > 0; see the
    /// crate docs for the stability condition `new` checks.
    pub coulomb_velocity: f64,
    /// Payload rigidly attached at the tip: mass (kg), `com` (m) and `inertia`
    /// about it (`[ixx, ixy, ixz, iyy, iyz, izz]`, kg·m²), tip frame.
    /// Default none (all zero).
    pub payload: Inertial,
    /// Plant / model mass of each moving body (centre of mass fixed); empty =
    /// 1 each. Must be finite and > 0.
    pub link_mass_scale: Vec<f64>,
    /// Plant / model rotational inertia about each moving body's centre of
    /// mass; empty = 1 each. Must be finite and > 0.
    pub link_inertia_scale: Vec<f64>,
    /// URDF of the plant instead of the model given to [`Sim::new`]: a file
    /// path (relative: from the working directory, then the repository root)
    /// or URDF text (starts with `<`). Same base and tip links, same number of
    /// joints. Default empty = the given model.
    pub plant_urdf: String,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            dt: DEFAULT_DT,
            integrator: Integrator::Rk4,
            substeps: 1,
            viscous_friction: Vec::new(),
            q0: Vec::new(),
            qd0: Vec::new(),
            enforce_joint_limits: true,
            coulomb_friction: Vec::new(),
            coulomb_velocity: DEFAULT_COULOMB_VELOCITY,
            payload: Inertial::default(),
            link_mass_scale: Vec::new(),
            link_inertia_scale: Vec::new(),
            plant_urdf: String::new(),
        }
    }
}

impl SimConfig {
    /// Defaults with the given initial configuration.
    pub fn with_q0(q0: &[f64]) -> Self {
        Self {
            q0: q0.to_vec(),
            ..Self::default()
        }
    }

    /// Checks every field for a robot with `dof` joints; the error names the bad field.
    pub fn validate(&self, dof: usize) -> Result<(), SimError> {
        let bad = |field: String, reason: &str| SimError::InvalidConfig {
            field,
            reason: reason.to_string(),
        };
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= 0.01) {
            return Err(bad("dt".into(), "must be finite and in (0, 0.01] s"));
        }
        if !(1..=1000).contains(&self.substeps) {
            return Err(bad("substeps".into(), "must be in 1..=1000"));
        }
        for (name, v) in [
            ("viscous_friction", &self.viscous_friction),
            ("q0", &self.q0),
            ("qd0", &self.qd0),
            ("coulomb_friction", &self.coulomb_friction),
            ("link_mass_scale", &self.link_mass_scale),
            ("link_inertia_scale", &self.link_inertia_scale),
        ] {
            if !v.is_empty() && v.len() != dof {
                return Err(bad(
                    name.into(),
                    &format!("has {} values, expected {dof} (or none)", v.len()),
                ));
            }
            for (i, x) in v.iter().enumerate() {
                if !x.is_finite() {
                    return Err(bad(format!("{name}[{i}]"), "must be finite"));
                }
                match name {
                    "viscous_friction" | "coulomb_friction" if *x < 0.0 => {
                        return Err(bad(format!("{name}[{i}]"), "must be >= 0"));
                    }
                    "link_mass_scale" | "link_inertia_scale" if *x <= 0.0 => {
                        return Err(bad(format!("{name}[{i}]"), "must be > 0"));
                    }
                    _ => {}
                }
            }
        }
        if !(self.coulomb_velocity.is_finite() && self.coulomb_velocity > 0.0) {
            return Err(bad("coulomb_velocity".into(), "must be finite and > 0"));
        }
        self.payload.validate().map_err(|e| match e {
            RobotError::InvalidInertial { field, reason } => SimError::InvalidConfig {
                field: format!("payload.{field}"),
                reason,
            },
            other => SimError::Robot(other),
        })?;
        Ok(())
    }

    /// The plant: `nominal` (or `plant_urdf`, with `nominal`'s links and
    /// gravity) with the link scales and then the payload applied.
    /// `validate` must have passed.
    fn plant_model(&self, nominal: RobotModel) -> Result<RobotModel, SimError> {
        let mut plant = if self.plant_urdf.is_empty() {
            nominal
        } else {
            let bad = |reason: String| SimError::InvalidConfig {
                field: "plant_urdf".into(),
                reason,
            };
            let (base, tip) = (nominal.base_link(), nominal.tip_link());
            let text = self.plant_urdf.trim_start();
            let loaded = if text.starts_with('<') {
                RobotModel::from_urdf_str(text, base, tip)
            } else {
                RobotModel::from_urdf_file(resolve_path(&self.plant_urdf), base, tip)
            };
            let mut plant = loaded.map_err(|e| bad(e.to_string()))?;
            if plant.dof() != nominal.dof() {
                return Err(bad(format!(
                    "has {} joints between '{base}' and '{tip}', the model {}",
                    plant.dof(),
                    nominal.dof()
                )));
            }
            plant.set_gravity(nominal.gravity());
            plant
        };
        for i in 0..plant.dof() {
            let sm = self.link_mass_scale.get(i).copied().unwrap_or(1.0);
            let si = self.link_inertia_scale.get(i).copied().unwrap_or(1.0);
            plant = plant.with_scaled_body(i, sm, si)?;
        }
        Ok(plant.with_tip_payload(&self.payload)?)
    }
}

/// Run-time state of one scripted disturbance.
#[derive(Debug, Clone, Copy)]
struct ScriptedDisturbance {
    d: Disturbance,
    /// Anchor of a hold, captured when the hold is first seen active.
    anchor: Option<[f64; 3]>,
    /// Orientation anchor of a hold, captured with `anchor`.
    anchor_rot: Option<na::UnitQuaternion<f64>>,
}

/// Contribution of the active disturbances at one time.
#[derive(Debug, Clone, Copy, Default)]
struct ExtTerms {
    /// Sum of the active holds' stiffnesses (isotropic), N/m.
    k: f64,
    /// Sum of the active holds' dampings (isotropic), N·s/m.
    d: f64,
    /// Force without the damper term: Σ K_h (a − p) + Σ F_push, N.
    f_explicit: [f64; 3],
    /// Sum of the active holds' rotational stiffnesses and dampings
    /// (isotropic), N·m/rad and N·m·s/rad.
    k_rot: f64,
    d_rot: f64,
    /// Moment without the damper term: Σ K_r log(q_a ⊗ q⁻¹), N·m.
    m_explicit: [f64; 3],
}

/// Rotational stiffness and damping of a disturbance (0 unless a hold
/// anchoring the orientation).
fn rot_gains(kind: &DisturbanceKind) -> (f64, f64) {
    match *kind {
        DisturbanceKind::Hold {
            rot_stiffness,
            rot_damping,
            ..
        } => (rot_stiffness.unwrap_or(0.0), rot_damping.unwrap_or(0.0)),
        DisturbanceKind::Push { .. } => (0.0, 0.0),
    }
}

/// The arm simulator core. See the crate docs for the model and integrator.
pub struct Sim {
    model: RobotModel,
    data: RobotData,
    dt: f64,
    substeps: u32,
    friction: Vec<f64>,
    /// Coulomb friction τ_c per joint and 1 / v_s; `coulomb_on` = any τ_c > 0.
    coulomb: Vec<f64>,
    inv_vs: f64,
    coulomb_on: bool,
    /// Effort limit per joint (∞ = none).
    effort: Vec<f64>,
    /// Position limits per joint (±∞ = none).
    lower: Vec<f64>,
    upper: Vec<f64>,
    integrator: Integrator,
    script: Vec<ScriptedDisturbance>,
    /// Which scripted disturbances act during the current step.
    active: Vec<bool>,
    any_active: bool,
    /// An active disturbance holds the orientation (the angular rows are needed).
    rot_active: bool,
    state: JointState,
    // Scratch, allocated in `new`.
    a: na::DMatrix<f64>,
    rhs: na::DVector<f64>,
    jac: na::Matrix6xX<f64>,
    q_new: Vec<f64>,
    qd_new: Vec<f64>,
    tau_sat: Vec<f64>,
    tau_eff: Vec<f64>,
    acc: Vec<f64>,
    stage_q: Vec<f64>,
    stage_v: Vec<f64>,
    sum_q: Vec<f64>,
    sum_v: Vec<f64>,
}

impl Sim {
    /// Builds a simulator for `model` from `cfg` (validated; `q0` must respect the joint limits).
    ///
    /// `model` is the plant unless `cfg.plant_urdf` names another URDF; the
    /// link scales and the payload of `cfg` are then applied to it (see the
    /// crate docs). [`Sim::model`] returns the plant actually simulated.
    pub fn new(cfg: &SimConfig, model: RobotModel) -> Result<Self, SimError> {
        let n = model.dof();
        cfg.validate(n)?;
        let model = cfg.plant_model(model)?;
        let fill = |v: &Vec<f64>, default: f64| {
            if v.is_empty() {
                vec![default; n]
            } else {
                v.clone()
            }
        };
        let friction = fill(&cfg.viscous_friction, DEFAULT_VISCOUS_FRICTION);
        let coulomb = fill(&cfg.coulomb_friction, 0.0);
        let coulomb_on = coulomb.iter().any(|c| *c > 0.0);
        let q0 = fill(&cfg.q0, 0.0);
        let qd0 = fill(&cfg.qd0, 0.0);
        let mut effort = Vec::with_capacity(n);
        let mut lower = Vec::with_capacity(n);
        let mut upper = Vec::with_capacity(n);
        for j in model.joints() {
            effort.push(if j.effort_limit.is_finite() && j.effort_limit > 0.0 {
                j.effort_limit
            } else {
                f64::INFINITY
            });
            let limited = cfg.enforce_joint_limits
                && j.kind != JointKind::Continuous
                && j.lower.is_finite()
                && j.upper.is_finite()
                && j.lower < j.upper;
            lower.push(if limited { j.lower } else { f64::NEG_INFINITY });
            upper.push(if limited { j.upper } else { f64::INFINITY });
        }
        for i in 0..n {
            if q0[i] < lower[i] || q0[i] > upper[i] {
                return Err(SimError::InvalidConfig {
                    field: format!("q0[{i}]"),
                    reason: format!(
                        "{} is outside the joint limits [{}, {}]",
                        q0[i], lower[i], upper[i]
                    ),
                });
            }
        }
        let mut data = model.new_data();
        if coulomb_on {
            check_friction_stiffness(cfg, &model, &mut data, &q0, &friction, &coulomb)?;
        }
        let mut sim = Self {
            data,
            dt: cfg.dt,
            substeps: cfg.substeps,
            friction,
            coulomb,
            inv_vs: 1.0 / cfg.coulomb_velocity,
            coulomb_on,
            effort,
            lower,
            upper,
            integrator: cfg.integrator,
            script: Vec::new(),
            active: Vec::new(),
            any_active: false,
            rot_active: false,
            state: JointState {
                t: 0.0,
                seq: 0,
                q: q0.into(),
                qd: qd0.into(),
                tau: JointVec::from_elem(0.0, n),
                interaction_force: [0.0; 3],
                interaction_torque: [0.0; 3],
            },
            a: na::DMatrix::zeros(n, n),
            rhs: na::DVector::zeros(n),
            jac: na::Matrix6xX::zeros(n),
            q_new: vec![0.0; n],
            qd_new: vec![0.0; n],
            tau_sat: vec![0.0; n],
            tau_eff: vec![0.0; n],
            acc: vec![0.0; n],
            stage_q: vec![0.0; n],
            stage_v: vec![0.0; n],
            sum_q: vec![0.0; n],
            sum_v: vec![0.0; n],
            model,
        };
        sim.refresh_output()?;
        Ok(sim)
    }

    /// Replaces the disturbance script (validated: finite times, `t_end > t_start`,
    /// finite non-negative stiffness, damping and ramp, finite force). Holds
    /// already active at the current time anchor at the current tip position.
    pub fn set_disturbances(&mut self, script: &[Disturbance]) -> Result<(), SimError> {
        for (index, d) in script.iter().enumerate() {
            let bad = |field: &'static str, reason: &str| SimError::InvalidDisturbance {
                index,
                field,
                reason: reason.to_string(),
            };
            if !d.t_start.is_finite() {
                return Err(bad("t_start", "must be finite"));
            }
            if !d.t_end.is_finite() {
                return Err(bad("t_end", "must be finite"));
            }
            if d.t_end <= d.t_start {
                return Err(bad("t_end", "must be greater than t_start"));
            }
            match d.kind {
                DisturbanceKind::Hold {
                    stiffness,
                    damping,
                    rot_stiffness,
                    rot_damping,
                } => {
                    if !(stiffness.is_finite() && stiffness >= 0.0) {
                        return Err(bad("stiffness", "must be finite and >= 0"));
                    }
                    if !(damping.is_finite() && damping >= 0.0) {
                        return Err(bad("damping", "must be finite and >= 0"));
                    }
                    let k = rot_stiffness.unwrap_or(0.0);
                    if !(k.is_finite() && k >= 0.0) {
                        return Err(bad("rot_stiffness", "must be finite and >= 0"));
                    }
                    let d = rot_damping.unwrap_or(0.0);
                    if !(d.is_finite() && d >= 0.0) {
                        return Err(bad("rot_damping", "must be finite and >= 0"));
                    }
                }
                DisturbanceKind::Push { force, ramp } => {
                    if !force.iter().all(|f| f.is_finite()) {
                        return Err(bad("force", "must be finite"));
                    }
                    if !(ramp.is_finite() && ramp >= 0.0) {
                        return Err(bad("ramp", "must be finite and >= 0"));
                    }
                }
            }
        }
        self.script.clear();
        self.active.clear();
        self.active.resize(script.len(), false);
        self.script
            .extend(script.iter().map(|&d| ScriptedDisturbance {
                d,
                anchor: None,
                anchor_rot: None,
            }));
        self.refresh_output()
    }

    /// Advances one step of `dt` with `tau_cmd` held (saturated at the effort
    /// limits) and returns the new state. On `Err` the state is unchanged.
    pub fn step(&mut self, tau_cmd: &[f64]) -> Result<&JointState, SimError> {
        let n = self.model.dof();
        if tau_cmd.len() != n {
            return Err(SimError::SizeMismatch {
                what: "tau_cmd",
                got: tau_cmd.len(),
                expected: n,
            });
        }
        if let Some(index) = tau_cmd.iter().position(|x| !x.is_finite()) {
            return Err(SimError::NonFinite {
                what: "tau_cmd",
                index,
            });
        }
        for i in 0..n {
            let lim = self.effort[i];
            self.tau_sat[i] = tau_cmd[i].clamp(-lim, lim);
        }
        let h = self.dt / f64::from(self.substeps);
        let t0 = self.state.t;
        // The set of active disturbances (and the hold anchors) is that of the
        // step's start: disturbances switch on the dt grid.
        for (k, s) in self.script.iter().enumerate() {
            self.active[k] = Self::is_active(&s.d, t0);
        }
        self.update_active_flags();
        self.q_new.copy_from_slice(&self.state.q);
        self.qd_new.copy_from_slice(&self.state.qd);
        for s in 0..self.substeps {
            let t = t0 + f64::from(s) * h;
            match self.integrator {
                Integrator::Rk4 => self.substep_rk4(t, h)?,
                Integrator::SemiImplicitEuler => self.substep_euler(t, h)?,
            }
            self.apply_joint_stops();
        }
        if self
            .q_new
            .iter()
            .chain(self.qd_new.iter())
            .any(|x| !x.is_finite())
        {
            return Err(SimError::Diverged { t: t0 });
        }
        self.state.q.copy_from_slice(&self.q_new);
        self.state.qd.copy_from_slice(&self.qd_new);
        self.state.tau.copy_from_slice(&self.tau_sat);
        self.state.seq += 1;
        self.state.t = self.state.seq as f64 * self.dt;
        self.refresh_output()?;
        Ok(&self.state)
    }

    /// Inelastic joint stops on (`q_new`, `qd_new`).
    fn apply_joint_stops(&mut self) {
        for i in 0..self.q_new.len() {
            if self.q_new[i] > self.upper[i] {
                self.q_new[i] = self.upper[i];
                self.qd_new[i] = self.qd_new[i].min(0.0);
            } else if self.q_new[i] < self.lower[i] {
                self.q_new[i] = self.lower[i];
                self.qd_new[i] = self.qd_new[i].max(0.0);
            }
        }
    }

    /// `any_active` and `rot_active` from `active`.
    fn update_active_flags(&mut self) {
        self.any_active = self.active.iter().any(|a| *a);
        self.rot_active = self.script.iter().zip(&self.active).any(|(s, a)| {
            let (k, d) = rot_gains(&s.d.kind);
            *a && (k > 0.0 || d > 0.0)
        });
    }

    /// External force and moment on the tip at time `t` for tip position `p`
    /// and orientation `rot`, from the disturbances active in this step
    /// (without the damper terms, which need the tip's velocity).
    fn ext_terms(&self, t: f64, p: &[f64; 3], rot: &na::UnitQuaternion<f64>) -> ExtTerms {
        let mut e = ExtTerms::default();
        for (s, active) in self.script.iter().zip(&self.active) {
            if !*active {
                continue;
            }
            match s.d.kind {
                DisturbanceKind::Hold {
                    stiffness, damping, ..
                } => {
                    // Anchors of active holds are captured in `refresh_output`.
                    let a = s.anchor.unwrap_or(*p);
                    e.k += stiffness;
                    e.d += damping;
                    for r in 0..3 {
                        e.f_explicit[r] += stiffness * (a[r] - p[r]);
                    }
                    let (kr, dr) = rot_gains(&s.d.kind);
                    if kr > 0.0 || dr > 0.0 {
                        e.k_rot += kr;
                        e.d_rot += dr;
                        if kr > 0.0 {
                            let qa = s.anchor_rot.unwrap_or(*rot);
                            let err = (qa * rot.inverse()).scaled_axis();
                            for r in 0..3 {
                                e.m_explicit[r] += kr * err[r];
                            }
                        }
                    }
                }
                DisturbanceKind::Push { force, ramp } => {
                    let f = push_factor(t - s.d.t_start, ramp);
                    for r in 0..3 {
                        e.f_explicit[r] += f * force[r];
                    }
                }
            }
        }
        e
    }

    /// q̈ at (`t`, `q`, `qd`) into `self.acc`: M⁻¹(τ − h − B q̇ + Jᵀ F).
    fn accel(&mut self, t: f64, q: &[f64], qd: &[f64]) -> Result<(), SimError> {
        let n = q.len();
        for i in 0..n {
            self.tau_eff[i] = self.tau_sat[i] - self.friction[i] * qd[i];
        }
        if self.coulomb_on {
            for i in 0..n {
                self.tau_eff[i] -= self.coulomb[i] * (qd[i] * self.inv_vs).tanh();
            }
        }
        if self.any_active {
            let pose = self.model.tip_pose(&mut self.data, q)?;
            let p = pose.translation.vector;
            let jac = self.model.tip_jacobian(&mut self.data, q)?;
            self.jac.copy_from(jac);
            let ext = self.ext_terms(t, &[p.x, p.y, p.z], &pose.rotation);
            let mut f = ext.f_explicit;
            for (r, fr) in f.iter_mut().enumerate() {
                let mut v = 0.0;
                for (i, qdi) in qd.iter().enumerate() {
                    v += self.jac[(r, i)] * qdi;
                }
                *fr -= ext.d * v;
            }
            for i in 0..n {
                self.tau_eff[i] += (0..3).map(|r| self.jac[(r, i)] * f[r]).sum::<f64>();
            }
            if self.rot_active {
                let mut m = ext.m_explicit;
                for (r, mr) in m.iter_mut().enumerate() {
                    let mut w = 0.0;
                    for (i, qdi) in qd.iter().enumerate() {
                        w += self.jac[(r + 3, i)] * qdi;
                    }
                    *mr -= ext.d_rot * w;
                }
                for i in 0..n {
                    self.tau_eff[i] += (0..3).map(|r| self.jac[(r + 3, i)] * m[r]).sum::<f64>();
                }
            }
        }
        let a = self
            .model
            .forward_dynamics(&mut self.data, q, qd, &self.tau_eff)?;
        self.acc.copy_from_slice(a.as_slice());
        Ok(())
    }

    /// One classical RK4 substep on (`q_new`, `qd_new`) in place.
    fn substep_rk4(&mut self, t: f64, h: f64) -> Result<(), SimError> {
        let n = self.q_new.len();
        // Stage weights and time offsets of classical RK4.
        const C: [f64; 4] = [0.0, 0.5, 0.5, 1.0];
        const W: [f64; 4] = [1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0];
        self.sum_q.fill(0.0);
        self.sum_v.fill(0.0);
        // Stage state y_s = y_0 + c_s h k_{s-1}; k = (q̇, q̈).
        self.stage_q.copy_from_slice(&self.q_new);
        self.stage_v.copy_from_slice(&self.qd_new);
        for s in 0..4 {
            if self
                .stage_q
                .iter()
                .chain(self.stage_v.iter())
                .any(|x| !x.is_finite())
            {
                return Err(SimError::Diverged { t });
            }
            let (sq, sv) = (
                std::mem::take(&mut self.stage_q),
                std::mem::take(&mut self.stage_v),
            );
            let r = self.accel(t + C[s] * h, &sq, &sv);
            self.stage_q = sq;
            self.stage_v = sv;
            r?;
            for i in 0..n {
                let kq = self.stage_v[i];
                let kv = self.acc[i];
                self.sum_q[i] += W[s] * kq;
                self.sum_v[i] += W[s] * kv;
                if s < 3 {
                    let c = C[s + 1] * h;
                    self.stage_q[i] = self.q_new[i] + c * kq;
                    self.stage_v[i] = self.qd_new[i] + c * kv;
                }
            }
        }
        for i in 0..n {
            self.q_new[i] += h * self.sum_q[i];
            self.qd_new[i] += h * self.sum_v[i];
        }
        Ok(())
    }

    /// One linearly-implicit Euler substep on (`q_new`, `qd_new`) in place.
    fn substep_euler(&mut self, t: f64, h: f64) -> Result<(), SimError> {
        let n = self.model.dof();
        let ext = if self.any_active {
            let pose = self.model.tip_pose(&mut self.data, &self.q_new)?;
            let p = pose.translation.vector;
            let jac = self.model.tip_jacobian(&mut self.data, &self.q_new)?;
            self.jac.copy_from(jac);
            self.ext_terms(t, &[p.x, p.y, p.z], &pose.rotation)
        } else {
            ExtTerms::default()
        };
        // A = M + h B + h (D + h K) Jᵣᵀ Jᵣ (linear rows; isotropic holder),
        // rhs = M q̇ + h (τ − h(q, q̇) + Jᵣᵀ F_explicit).
        let m = self.model.mass_matrix(&mut self.data, &self.q_new)?;
        self.a.copy_from(m);
        for i in 0..n {
            let mut s = 0.0;
            for j in 0..n {
                s += self.a[(i, j)] * self.qd_new[j];
            }
            self.rhs[i] = s;
        }
        let nle = self
            .model
            .nonlinear_effects(&mut self.data, &self.q_new, &self.qd_new)?;
        for i in 0..n {
            self.rhs[i] += h * (self.tau_sat[i] - nle[i]);
            self.a[(i, i)] += h * self.friction[i];
        }
        if self.coulomb_on {
            // τ_c tanh(q̇⁺/v_s) linearised at q̇: f + f' (q̇⁺ − q̇), f' taken implicitly.
            for i in 0..n {
                let th = (self.qd_new[i] * self.inv_vs).tanh();
                let slope = self.coulomb[i] * self.inv_vs * (1.0 - th * th);
                self.rhs[i] += h * (slope * self.qd_new[i] - self.coulomb[i] * th);
                self.a[(i, i)] += h * slope;
            }
        }
        if self.any_active {
            let c = h * (ext.d + h * ext.k);
            let cr = h * (ext.d_rot + h * ext.k_rot);
            for i in 0..n {
                let mut f = 0.0;
                for r in 0..3 {
                    f += self.jac[(r, i)] * ext.f_explicit[r];
                    f += self.jac[(r + 3, i)] * ext.m_explicit[r];
                }
                self.rhs[i] += h * f;
                if c != 0.0 || cr != 0.0 {
                    for j in 0..n {
                        let mut jj = 0.0;
                        let mut ww = 0.0;
                        for r in 0..3 {
                            jj += self.jac[(r, i)] * self.jac[(r, j)];
                            ww += self.jac[(r + 3, i)] * self.jac[(r + 3, j)];
                        }
                        self.a[(i, j)] += c * jj + cr * ww;
                    }
                }
            }
        }
        if !cholesky_in_place(&mut self.a) {
            return Err(SimError::Singular { t });
        }
        cholesky_substitute(&self.a, self.rhs.as_mut_slice());
        for i in 0..n {
            self.qd_new[i] = self.rhs[i];
            self.q_new[i] += h * self.rhs[i];
        }
        Ok(())
    }

    fn is_active(d: &Disturbance, t: f64) -> bool {
        t >= d.t_start - TIME_TOLERANCE && t < d.t_end - TIME_TOLERANCE
    }

    /// Marks the disturbances active at the current time and, while any is,
    /// captures the anchors of new holds and recomputes the interaction
    /// force of the state (zero in free motion).
    fn refresh_output(&mut self) -> Result<(), SimError> {
        let t = self.state.t;
        for (k, s) in self.script.iter().enumerate() {
            self.active[k] = Self::is_active(&s.d, t);
        }
        self.update_active_flags();
        let mut f = [0.0; 3];
        let mut m = [0.0; 3];
        // The tip's pose is needed only while a disturbance acts on it (and
        // for a hold's anchor): free motion skips a forward kinematics per
        // step. `tip_position` computes it when asked.
        if self.any_active {
            let pose = self.model.tip_pose(&mut self.data, &self.state.q)?;
            let p = pose.translation.vector;
            let tip = [p.x, p.y, p.z];
            for (k, s) in self.script.iter_mut().enumerate() {
                if self.active[k]
                    && matches!(s.d.kind, DisturbanceKind::Hold { .. })
                    && s.anchor.is_none()
                {
                    s.anchor = Some(tip);
                    s.anchor_rot = Some(pose.rotation);
                }
            }
            let ext = self.ext_terms(t, &tip, &pose.rotation);
            let jac = self.model.tip_jacobian(&mut self.data, &self.state.q)?;
            for r in 0..3 {
                let (mut v, mut w) = (0.0, 0.0);
                for i in 0..self.state.qd.len() {
                    v += jac[(r, i)] * self.state.qd[i];
                    w += jac[(r + 3, i)] * self.state.qd[i];
                }
                f[r] = ext.f_explicit[r] - ext.d * v;
                m[r] = ext.m_explicit[r] - ext.d_rot * w;
            }
        }
        self.state.interaction_force = f;
        self.state.interaction_torque = m;
        Ok(())
    }

    /// Inverse dynamics of the driver's model at the current state:
    /// `τ = M(q) q̈ + h(q, q̇) + B q̇ + τ_c tanh(q̇ / v_s)` for the joint
    /// accelerations `qdd`, into `out` (the protective stop's computed
    /// torque; the driver knows its joints' friction, and without it a light
    /// wrist overshoots its braking profile by ~15 mrad).
    pub fn inverse_dynamics(&mut self, qdd: &[f64], out: &mut [f64]) -> Result<(), SimError> {
        let n = self.model.dof();
        if out.len() != n {
            return Err(SimError::SizeMismatch {
                what: "tau_out",
                got: out.len(),
                expected: n,
            });
        }
        let tau = self
            .model
            .rnea(&mut self.data, &self.state.q, &self.state.qd, qdd)?;
        out.copy_from_slice(tau.as_slice());
        for (i, o) in out.iter_mut().enumerate() {
            let qd = self.state.qd[i];
            *o += self.friction[i] * qd;
            if self.coulomb_on {
                *o += self.coulomb[i] * (qd * self.inv_vs).tanh();
            }
        }
        Ok(())
    }

    /// The current state (time, seq, q, q̇, last applied torque, interaction force).
    pub fn state(&self) -> &JointState {
        &self.state
    }

    /// Tip position of the current state, base frame, m (for inspection:
    /// computed here, with scratch of its own; the step computes the tip only
    /// while a disturbance acts on it).
    pub fn tip_position(&self) -> [f64; 3] {
        let mut data = self.model.new_data();
        match self.model.tip_pose(&mut data, &self.state.q) {
            Ok(pose) => {
                let p = pose.translation.vector;
                [p.x, p.y, p.z]
            }
            // The state is always one the model took.
            Err(_) => [f64::NAN; 3],
        }
    }

    /// The robot model being simulated.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Step of the simulator, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Anchor of scripted disturbance `index` if it is a hold that has started.
    pub fn hold_anchor(&self, index: usize) -> Option<[f64; 3]> {
        self.script.get(index).and_then(|s| s.anchor)
    }

    /// Orientation anchor (xyzw) of scripted disturbance `index` if it is a
    /// hold that has started.
    pub fn hold_anchor_orientation(&self, index: usize) -> Option<[f64; 4]> {
        self.script
            .get(index)
            .and_then(|s| s.anchor_rot)
            .map(|q| [q.i, q.j, q.k, q.w])
    }
}

/// Refuses friction too stiff for the integrator at `q0` (see the crate docs):
/// `h λ_max` with λ the eigenvalues of `M(q0)⁻¹ D`, `D = diag(B + τ_c / v_s)`
/// for RK4 and `diag(τ_c / v_s)` for the semi-implicit Euler (viscous
/// friction is implicit there). Runs once in `new`; it allocates.
fn check_friction_stiffness(
    cfg: &SimConfig,
    model: &RobotModel,
    data: &mut RobotData,
    q0: &[f64],
    viscous: &[f64],
    coulomb: &[f64],
) -> Result<(), SimError> {
    let n = q0.len();
    let h = cfg.dt / f64::from(cfg.substeps);
    let (limit, with_viscous) = match cfg.integrator {
        Integrator::Rk4 => (RK4_FRICTION_LIMIT, 1.0),
        Integrator::SemiImplicitEuler => (EULER_FRICTION_LIMIT, 0.0),
    };
    let m = model.mass_matrix(data, q0)?.clone();
    let l = m.cholesky().ok_or(SimError::Singular { t: 0.0 })?.l();
    let linv = l.try_inverse().ok_or(SimError::Singular { t: 0.0 })?;
    let d = na::DMatrix::from_diagonal(&na::DVector::from_iterator(
        n,
        (0..n).map(|i| with_viscous * viscous[i] + coulomb[i] / cfg.coulomb_velocity),
    ));
    let a = &linv * d * linv.transpose();
    let lambda = na::SymmetricEigen::new((&a + a.transpose()) * 0.5)
        .eigenvalues
        .max();
    if h * lambda > limit {
        return Err(SimError::InvalidConfig {
            field: "coulomb_velocity".into(),
            reason: format!(
                "{} is too small for this coulomb_friction: the friction would chatter \
                 (h λ_max = {:.2} > {limit} at q0, λ_max = {lambda:.0} 1/s, h = dt / substeps = {h} s); \
                 raise coulomb_velocity, or substeps to at least {}{}",
                cfg.coulomb_velocity,
                h * lambda,
                (f64::from(cfg.substeps) * h * lambda / limit).ceil(),
                if cfg.integrator == Integrator::Rk4 {
                    ", or use the semi_implicit_euler integrator"
                } else {
                    ""
                }
            ),
        });
    }
    Ok(())
}

/// A relative path that does not exist from the working directory is taken
/// from the repository root (as the peers resolve `robot.urdf`).
fn resolve_path(p: &str) -> std::path::PathBuf {
    let path = std::path::Path::new(p);
    if path.is_relative() && !path.exists() {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(path)
    } else {
        path.to_path_buf()
    }
}

/// Ramp factor of a push `elapsed` seconds after its start.
fn push_factor(elapsed: f64, ramp: f64) -> f64 {
    if ramp <= 0.0 {
        1.0
    } else {
        (elapsed / ramp).clamp(0.0, 1.0)
    }
}

pub mod peer;
pub mod stop;

#[cfg(test)]
mod tests;
