"""Rigid-body arm simulator core on Pinocchio (transport-free).

Mirror of the Rust core ``components/sim/src/lib.rs`` (read its docs for the
reasons); same model, same integrators, same disturbance semantics, so runs
with either simulator agree to round-off:

    M(q) q'' + h(q, q') = tau_sat + J_tip^T F_ext - B q' - tau_c tanh(q' / v_s)

* Fixed step ``dt`` (default 1 ms); ``t = seq * dt``; nothing here reads a clock.
* Integrator: classical RK4 on (q, q') with the command held over the step
  (default), each stage ``q'' = aba(q, q', tau - B q' + J^T F)``; or the
  linearly-implicit Euler (friction, holder damper and linearised holder
  spring implicit) for very stiff holders. ``substeps`` split the step.
* Disturbances act during the step starting at ``t`` when
  ``t_start <= t < t_end`` (1 ns tolerance): they switch on the dt grid.
  Hold: ``F = K (a - p) - D p'`` with the anchor ``a`` the tip position of the
  first state whose time is >= t_start; with ``rot_stiffness``/``rot_damping``
  (default 0) also ``M = K_r log(R_a R^T) - D_r w`` on the orientation
  anchored there (rotation vector, base frame), through the angular Jacobian
  rows; released from t_end on.
  Push: ``F = force * min(1, (t - t_start) / ramp)`` (ramp 0 = step).
  Forces of simultaneous disturbances add up.
* ``JointState.interaction_force`` (``interaction_torque``) is the force
  (moment) of the environment on the tip at the state's time, evaluated from
  that state with those laws.
* Torques saturate at the URDF effort limits; finite position limits are
  inelastic stops (clamp, zero the velocity into the limit).
* A plant that is not the model (same fields and meaning as the Rust
  ``SimConfig``): ``plant_urdf`` (another URDF, path or text, same base/tip
  links and joint count, the given model's gravity), ``link_mass_scale`` /
  ``link_inertia_scale`` per moving body (mass with the centre of mass fixed;
  inertia about the centre of mass), then ``payload`` (mass, com, inertia
  about the com, tip frame) rigidly attached at the tip, all applied once to a
  copy of the model; smooth Coulomb friction ``tau_c tanh(q' / v_s)``
  (``coulomb_friction``, ``coulomb_velocity`` = v_s), refused when
  ``h lambda_max`` exceeds 2.5 (RK4, lambda of ``M(q0)^-1 diag(B + tau_c/v_s)``)
  or 5 (semi-implicit Euler, Coulomb slope only, linearised and implicit).
* A wrong-size or non-finite command raises and leaves the state unchanged;
  so does a step whose result is not finite (:class:`Diverged`).

The model is the reduced Pinocchio model of the base -> tip chain (joints
off the path locked at zero, exactly what dtp-robot extracts), with gravity
``[0, 0, -9.81]`` in the base frame; positions, Jacobians and forces are in
the base frame.
"""

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from . import codec

#: The viscous friction of a joint the ``sim`` section leaves empty (as
#: ``dtp_sim::DEFAULT_VISCOUS_FRICTION``).
DEFAULT_VISCOUS_FRICTION = 0.05
#: Largest h * lambda of the friction accepted with RK4 (stability limit 2.785).
RK4_FRICTION_LIMIT = 2.5
#: Largest h * lambda of the Coulomb friction accepted with the semi-implicit Euler.
EULER_FRICTION_LIMIT = 5.0
TIME_TOLERANCE = 1e-9
GRAVITY_BASE = (0.0, 0.0, -9.81)

#: Repository root (the package lives in components/pysim/dtp_pysim).
REPO_ROOT = Path(__file__).resolve().parents[3]
ARM6_URDF = "urdf/dtp_arm6.urdf"
ARM6_BASE = "base_link"
ARM6_TIP = "tool0"
#: Home configuration of the shipped arm (``dtp_robot::arm6::HOME_Q``).
ARM6_HOME_Q = (0.0, -1.4, 2.0, -math.pi / 2 - 0.6, -math.pi / 2, 0.0)


# ------------------------------------------------------------------ errors


class SimError(Exception):
    """Base of the simulator's errors."""


class InvalidConfig(SimError):
    def __init__(self, field_, reason):
        super().__init__(f"invalid config field `{field_}`: {reason}")
        self.field = field_


class SizeMismatch(SimError):
    def __init__(self, what, got, expected):
        super().__init__(f"{what}: got {got} values, expected {expected}")
        self.what, self.got, self.expected = what, got, expected


class NonFinite(SimError):
    def __init__(self, what, index):
        super().__init__(f"{what}[{index}] is not finite")
        self.what, self.index = what, index


class InvalidDisturbance(SimError):
    def __init__(self, index, field_, reason):
        super().__init__(f"disturbance {index}, field `{field_}`: {reason}")
        self.index, self.field = index, field_


class Diverged(SimError):
    def __init__(self, t):
        super().__init__(f"integration diverged at t = {t} s (non-finite state); state left unchanged")
        self.t = t


class Singular(SimError):
    def __init__(self, t):
        super().__init__(f"mass matrix not positive definite at t = {t} s")
        self.t = t


class RobotError(SimError):
    pass


# ------------------------------------------------------------------ config

INTEGRATORS = ("rk4", "semi_implicit_euler")


@dataclass
class Inertial:
    """Mass properties in a given frame: mass (kg), centre of mass (m) and the
    inertia about it ``[ixx, ixy, ixz, iyy, iyz, izz]`` (kg m^2). All zero = nothing."""

    mass: float = 0.0
    com: tuple = (0.0, 0.0, 0.0)
    inertia: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    FIELDS = ("mass", "com", "inertia")

    @classmethod
    def from_dict(cls, d, prefix="payload"):
        if not isinstance(d, dict):
            raise InvalidConfig(prefix, "must be a table/object")
        p = cls()
        for k, v in d.items():
            if k not in cls.FIELDS:
                raise InvalidConfig(f"{prefix}.{k}", f"unknown field, expected one of {', '.join(cls.FIELDS)}")
            if k == "mass":
                if not _is_num(v):
                    raise InvalidConfig(f"{prefix}.{k}", "must be a number")
                p.mass = float(v)
            else:
                size = 3 if k == "com" else 6
                if not (isinstance(v, (list, tuple)) and len(v) == size and all(_is_num(x) for x in v)):
                    raise InvalidConfig(f"{prefix}.{k}", f"must be a list of {size} numbers")
                setattr(p, k, tuple(float(x) for x in v))
        return p

    def is_zero(self):
        return self.mass == 0.0 and all(x == 0.0 for x in self.inertia)

    def inertia_matrix(self):
        ixx, ixy, ixz, iyy, iyz, izz = self.inertia
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], float)

    def validate(self, prefix="payload"):
        """Finite, mass >= 0, inertia positive semi-definite with the triangle
        inequality of its principal moments; the error names the field."""
        if not (math.isfinite(self.mass) and self.mass >= 0.0):
            raise InvalidConfig(f"{prefix}.mass", "must be finite and >= 0")
        if len(self.com) != 3:
            raise InvalidConfig(f"{prefix}.com", "must have 3 values")
        if len(self.inertia) != 6:
            raise InvalidConfig(f"{prefix}.inertia", "must have 6 values")
        for name in ("com", "inertia"):
            for i, x in enumerate(getattr(self, name)):
                if not math.isfinite(x):
                    raise InvalidConfig(f"{prefix}.{name}[{i}]", "must be finite")
        e = np.linalg.eigvalsh(self.inertia_matrix())
        tol = 1e-12 * (1.0 + np.abs(e).max())
        if e.min() < -tol:
            raise InvalidConfig(f"{prefix}.inertia", "must be positive semi-definite (principal moments >= 0)")
        for k in range(3):
            if e[k] > e[(k + 1) % 3] + e[(k + 2) % 3] + tol:
                raise InvalidConfig(f"{prefix}.inertia", "principal moments violate the triangle inequality")

    def to_dict(self):
        return {"mass": self.mass, "com": list(self.com), "inertia": list(self.inertia)}


def _default(name):
    """A field whose default is ``sim.<name>`` of the protocol file's
    parameters (the Rust sim's)."""
    return field(default_factory=lambda: codec.parameter_default("sim", name))


@dataclass
class SimConfig:
    """Simulator settings (the ``sim`` section of the parameter file); empty
    vectors take their per-joint default."""

    dt: float = _default("dt")
    integrator: str = _default("integrator")
    substeps: int = _default("substeps")
    viscous_friction: list = field(default_factory=list)
    q0: list = field(default_factory=list)
    qd0: list = field(default_factory=list)
    enforce_joint_limits: bool = _default("enforce_joint_limits")
    coulomb_friction: list = field(default_factory=list)
    coulomb_velocity: float = _default("coulomb_velocity")
    payload: Inertial = field(default_factory=Inertial)
    link_mass_scale: list = field(default_factory=list)
    link_inertia_scale: list = field(default_factory=list)
    plant_urdf: str = ""

    FIELDS = (
        "dt",
        "integrator",
        "substeps",
        "viscous_friction",
        "q0",
        "qd0",
        "enforce_joint_limits",
        "coulomb_friction",
        "coulomb_velocity",
        "payload",
        "link_mass_scale",
        "link_inertia_scale",
        "plant_urdf",
    )
    VECTORS = ("viscous_friction", "q0", "qd0", "coulomb_friction", "link_mass_scale", "link_inertia_scale")

    @classmethod
    def from_dict(cls, d: dict) -> "SimConfig":
        """From a parsed ``sim`` section; unknown fields and wrong types are refused, naming the field."""
        if not isinstance(d, dict):
            raise InvalidConfig("sim", "must be a table/object")
        c = cls()
        for k, v in d.items():
            if k not in cls.FIELDS:
                raise InvalidConfig(k, f"unknown field, expected one of {', '.join(cls.FIELDS)}")
            if k == "integrator":
                if v not in INTEGRATORS:
                    raise InvalidConfig(k, f"must be one of {', '.join(INTEGRATORS)}")
            elif k == "substeps":
                if not (isinstance(v, int) and not isinstance(v, bool)):
                    raise InvalidConfig(k, "must be an integer")
            elif k == "enforce_joint_limits":
                if not isinstance(v, bool):
                    raise InvalidConfig(k, "must be true or false")
            elif k in ("dt", "coulomb_velocity"):
                if not _is_num(v):
                    raise InvalidConfig(k, "must be a number")
                v = float(v)
            elif k == "payload":
                v = Inertial.from_dict(v)
            elif k == "plant_urdf":
                if not isinstance(v, str):
                    raise InvalidConfig(k, "must be a string (a path or URDF text)")
            else:
                if not isinstance(v, list) or not all(_is_num(x) for x in v):
                    raise InvalidConfig(k, "must be a list of numbers")
                v = [float(x) for x in v]
            setattr(c, k, v)
        return c

    def validate(self, dof: int) -> None:
        """Checks every field for a robot with ``dof`` joints; the error names the bad field."""
        if not (math.isfinite(self.dt) and 0.0 < self.dt <= 0.01):
            raise InvalidConfig("dt", "must be finite and in (0, 0.01] s")
        if not (1 <= self.substeps <= 1000):
            raise InvalidConfig("substeps", "must be in 1..=1000")
        if self.integrator not in INTEGRATORS:
            raise InvalidConfig("integrator", f"must be one of {', '.join(INTEGRATORS)}")
        for name in self.VECTORS:
            v = getattr(self, name)
            if v and len(v) != dof:
                raise InvalidConfig(name, f"has {len(v)} values, expected {dof} (or none)")
            for i, x in enumerate(v):
                if not math.isfinite(x):
                    raise InvalidConfig(f"{name}[{i}]", "must be finite")
                if name in ("viscous_friction", "coulomb_friction") and x < 0.0:
                    raise InvalidConfig(f"{name}[{i}]", "must be >= 0")
                if name in ("link_mass_scale", "link_inertia_scale") and x <= 0.0:
                    raise InvalidConfig(f"{name}[{i}]", "must be > 0")
        if not (math.isfinite(self.coulomb_velocity) and self.coulomb_velocity > 0.0):
            raise InvalidConfig("coulomb_velocity", "must be finite and > 0")
        self.payload.validate()

    def plant_model(self, nominal: "RobotModel") -> "RobotModel":
        """The plant: ``nominal`` (or ``plant_urdf`` with its links and
        gravity) with the link scales and then the payload applied (a copy)."""
        if self.plant_urdf:
            text = self.plant_urdf.lstrip()
            try:
                if text.startswith("<"):
                    plant = RobotModel.from_xml(text, nominal.base_link, nominal.tip_link, nominal.gravity)
                else:
                    plant = RobotModel(find_urdf(self.plant_urdf), nominal.base_link, nominal.tip_link, nominal.gravity)
            except RobotError as e:
                raise InvalidConfig("plant_urdf", str(e)) from None
            if plant.dof != nominal.dof:
                raise InvalidConfig(
                    "plant_urdf",
                    f"has {plant.dof} joints between '{nominal.base_link}' and '{nominal.tip_link}', "
                    f"the model {nominal.dof}",
                )
        else:
            plant = nominal
        sm = self.link_mass_scale or [1.0] * plant.dof
        si = self.link_inertia_scale or [1.0] * plant.dof
        if any(x != 1.0 for x in sm) or any(x != 1.0 for x in si) or not self.payload.is_zero():
            plant = plant.with_mismatch(sm, si, self.payload)
        return plant


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# ------------------------------------------------------------ disturbances


@dataclass
class Disturbance:
    """A scripted disturbance active on ``[t_start, t_end)``.

    ``kind`` is ``"hold"`` (``stiffness`` N/m, ``damping`` N s/m, and for the
    orientation ``rot_stiffness`` N m/rad, ``rot_damping`` N m s/rad, default
    0) or ``"push"`` (``force`` N in the base frame, ``ramp`` s)."""

    t_start: float
    t_end: float
    kind: str
    stiffness: float = 0.0
    damping: float = 0.0
    force: tuple = (0.0, 0.0, 0.0)
    ramp: float = 0.0
    rot_stiffness: float = 0.0
    rot_damping: float = 0.0

    @classmethod
    def hold(cls, t_start, t_end, stiffness, damping, rot_stiffness=0.0, rot_damping=0.0):
        return cls(
            float(t_start),
            float(t_end),
            "hold",
            stiffness=float(stiffness),
            damping=float(damping),
            rot_stiffness=float(rot_stiffness),
            rot_damping=float(rot_damping),
        )

    @classmethod
    def push(cls, t_start, t_end, force, ramp=0.0):
        return cls(float(t_start), float(t_end), "push", force=tuple(float(f) for f in force), ramp=float(ramp))

    @classmethod
    def from_msg(cls, m: dict) -> "Disturbance":
        """From a decoded Disturbance message (``{"t_start", "t_end", "kind": {"hold": {...}}}``)."""
        (k, v), = m["kind"].items()
        if k == "hold":
            # Absent or null rotational gains are 0 (the orientation is free).
            return cls.hold(
                m["t_start"],
                m["t_end"],
                v["stiffness"],
                v["damping"],
                v.get("rot_stiffness") or 0.0,
                v.get("rot_damping") or 0.0,
            )
        return cls.push(m["t_start"], m["t_end"], v["force"], v["ramp"])

    def to_msg(self) -> dict:
        if self.kind == "hold":
            kind = {"hold": {"stiffness": self.stiffness, "damping": self.damping}}
            if self.rot_stiffness or self.rot_damping:
                kind["hold"].update(rot_stiffness=self.rot_stiffness, rot_damping=self.rot_damping)
        else:
            kind = {"push": {"force": list(self.force), "ramp": self.ramp}}
        return {"t_start": self.t_start, "t_end": self.t_end, "kind": kind}

    def shifted(self, dt: float) -> "Disturbance":
        """The same disturbance with both times moved by ``dt``."""
        d = Disturbance(**{k: getattr(self, k) for k in self.__dataclass_fields__})
        d.t_start += dt
        d.t_end += dt
        return d


def push_factor(elapsed: float, ramp: float) -> float:
    """Ramp factor of a push ``elapsed`` seconds after its start."""
    if ramp <= 0.0:
        return 1.0
    return min(1.0, max(0.0, elapsed / ramp))


def is_active(d: Disturbance, t: float) -> bool:
    return t >= d.t_start - TIME_TOLERANCE and t < d.t_end - TIME_TOLERANCE


# ------------------------------------------------------------------- model


@dataclass
class JointInfo:
    name: str
    kind: str  # revolute, continuous, prismatic
    lower: float
    upper: float
    effort_limit: float
    #: rad/s (m/s); ``inf`` where the URDF gives none (as the Rust model).
    velocity_limit: float = math.inf


class RobotModel:
    """Pinocchio reduced model of the chain ``base -> tip`` of a URDF, with
    its scratch data (one per user: do not share between threads)."""

    def __init__(self, urdf, base: str, tip: str, gravity=GRAVITY_BASE):
        urdf = Path(urdf)
        if not urdf.is_file():
            raise RobotError(f"cannot read {urdf}")
        try:
            full = pin.buildModelFromUrdf(str(urdf))
        except Exception as e:  # Pinocchio raises plain RuntimeError/ValueError
            raise RobotError(f"{urdf}: {e}") from None
        self._build(full, base, tip, gravity)

    @classmethod
    def from_xml(cls, xml: str, base: str, tip: str, gravity=GRAVITY_BASE) -> "RobotModel":
        """The same from URDF text."""
        try:
            full = pin.buildModelFromXML(xml)
        except Exception as e:
            raise RobotError(f"URDF text: {e}") from None
        self = cls.__new__(cls)
        self._build(full, base, tip, gravity)
        return self

    def _build(self, full, base, tip, gravity):
        fb = full.getFrameId(base, pin.BODY)
        ft = full.getFrameId(tip, pin.BODY)
        if fb >= len(full.frames):
            raise RobotError(f"unknown base link '{base}'")
        if ft >= len(full.frames):
            raise RobotError(f"unknown tip link '{tip}'")
        jb = full.frames[fb].parentJoint
        j = full.frames[ft].parentJoint
        path = []
        while j != jb:
            if j == 0:
                raise RobotError(f"tip link '{tip}' is not below base link '{base}'")
            path.append(j)
            j = full.parents[j]
        keep = set(path)
        lock = [i for i in range(1, full.njoints) if i not in keep]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        self.data = self.model.createData()
        self.base_f = self.model.getFrameId(base, pin.BODY)
        self.tip_f = self.model.getFrameId(tip, pin.BODY)
        self.base_link, self.tip_link = base, tip
        self.dof = self.model.nv
        # Base placement in the model's world (constant: joints above it are locked).
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        ob = self.data.oMf[self.base_f]
        self._r_ob = ob.rotation.copy()
        self._p_ob = ob.translation.copy()
        self._r_bo = self._r_ob.T.copy()
        # Gravity is given in the base frame (as dtp-robot); Pinocchio wants it in the world.
        self.gravity = tuple(float(g) for g in gravity)
        self.model.gravity.linear = self._r_ob @ np.asarray(gravity, float)
        self._continuous = []
        self.joints = []
        for i in range(1, self.model.njoints):
            jm = self.model.joints[i]
            iq, iv = jm.idx_q, jm.idx_v
            if jm.nv != 1 or jm.nq not in (1, 2):
                raise RobotError(f"joint {self.model.names[i]}: only 1-DoF joints are supported")
            kind = "continuous" if jm.nq == 2 else ("prismatic" if jm.shortname().startswith("JointModelP") else "revolute")
            if jm.nq == 2:
                self._continuous.append((iq, iv))
                lo, hi = -math.inf, math.inf
            else:
                lo, hi = float(self.model.lowerPositionLimit[iq]), float(self.model.upperPositionLimit[iq])
            vmax = float(self.model.velocityLimit[iv])
            if not (math.isfinite(vmax) and 0.0 < vmax < 1e10):
                vmax = math.inf  # no limit in the URDF (Pinocchio gives 0 or the largest double)
            self.joints.append(JointInfo(self.model.names[i], kind, lo, hi, float(self.model.effortLimit[iv]), vmax))
        self._simple = not self._continuous
        self._qp = pin.neutral(self.model)

    def with_mismatch(self, mass_scale, inertia_scale, payload: Inertial) -> "RobotModel":
        """A copy whose body ``i`` (Pinocchio joint ``i + 1``, its lumped
        inertia) has its mass times ``mass_scale[i]`` (centre of mass fixed) and
        its inertia about the centre of mass times ``inertia_scale[i]``, then
        ``payload`` (tip frame) added to the last body."""
        out = copy.copy(self)
        out.model = self.model.copy()
        m = out.model
        for i in range(self.dof):
            if mass_scale[i] != 1.0 or inertia_scale[i] != 1.0:
                y = m.inertias[i + 1]
                m.inertias[i + 1] = pin.Inertia(
                    y.mass * mass_scale[i], y.lever.copy(), y.inertia.copy() * inertia_scale[i]
                )
        if not payload.is_zero():
            f = m.frames[self.tip_f]
            y = pin.Inertia(payload.mass, np.asarray(payload.com, float), payload.inertia_matrix())
            m.inertias[f.parentJoint] = m.inertias[f.parentJoint] + f.placement.act(y)
        out.data = m.createData()
        return out

    def q_pin(self, q):
        """dtp joint positions -> Pinocchio configuration (continuous joints are (cos, sin))."""
        if self._simple:
            return q
        qp = self._qp.copy()
        idx = 0
        cont = dict(self._continuous)
        for i in range(1, self.model.njoints):
            jm = self.model.joints[i]
            if jm.idx_q in cont:
                qp[jm.idx_q], qp[jm.idx_q + 1] = math.cos(q[idx]), math.sin(q[idx])
            else:
                qp[jm.idx_q] = q[idx]
            idx += 1
        return qp

    def tip_position_and_jacobian(self, q):
        """Tip position (base frame, m) and linear 3 x n Jacobian (base frame) at ``q``."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, self.q_pin(q))
        pin.updateFramePlacement(m, d, self.tip_f)
        p = self._r_bo @ (d.oMf[self.tip_f].translation - self._p_ob)
        j = pin.getFrameJacobian(m, d, self.tip_f, pin.LOCAL_WORLD_ALIGNED)
        return p, self._r_bo @ j[:3]

    def tip_pose_and_jacobian(self, q):
        """Tip position (m), rotation matrix and the 6 x n Jacobian (linear
        rows, then angular; base frame) at ``q``."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, self.q_pin(q))
        pin.updateFramePlacement(m, d, self.tip_f)
        o = d.oMf[self.tip_f]
        p = self._r_bo @ (o.translation - self._p_ob)
        r = self._r_bo @ o.rotation
        j = pin.getFrameJacobian(m, d, self.tip_f, pin.LOCAL_WORLD_ALIGNED)
        return p, r, np.vstack((self._r_bo @ j[:3], self._r_bo @ j[3:]))

    def tip_position(self, q):
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, self.q_pin(q))
        pin.updateFramePlacement(m, d, self.tip_f)
        return self._r_bo @ (d.oMf[self.tip_f].translation - self._p_ob)

    def forward_dynamics(self, q, qd, tau):
        """q'' = M^-1 (tau - h(q, q')) by the articulated-body algorithm."""
        return pin.aba(self.model, self.data, self.q_pin(q), qd, tau)

    def inverse_dynamics(self, q, qd, qdd):
        """tau = M(q) q'' + h(q, q') by the recursive Newton-Euler algorithm."""
        return pin.rnea(self.model, self.data, self.q_pin(q), np.asarray(qd, float), np.asarray(qdd, float))

    def mass_matrix(self, q):
        mm = pin.crba(self.model, self.data, self.q_pin(q))
        return np.triu(mm) + np.triu(mm, 1).T

    def nonlinear_effects(self, q, qd):
        return pin.nonLinearEffects(self.model, self.data, self.q_pin(q), qd)


def find_urdf(path) -> Path:
    """A relative URDF path is tried from the working directory, then from the repository root."""
    p = Path(path)
    if not p.is_absolute() and not p.exists():
        return REPO_ROOT / p
    return p


def load_arm6() -> RobotModel:
    """The arm shipped with the project, base_link -> tool0."""
    return RobotModel(REPO_ROOT / ARM6_URDF, ARM6_BASE, ARM6_TIP)


# ------------------------------------------------------------------- state


@dataclass
class JointState:
    """The ``JointState`` message: time, step counter, q, q', last applied
    torque, interaction force and moment."""

    t: float
    seq: int
    q: list
    qd: list
    tau: list
    interaction_force: list
    interaction_torque: list = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def to_msg(self) -> dict:
        return {
            "t": self.t,
            "seq": self.seq,
            "q": list(self.q),
            "qd": list(self.qd),
            "tau": list(self.tau),
            "interaction_force": list(self.interaction_force),
            "interaction_torque": list(self.interaction_torque),
        }

    def copy(self) -> "JointState":
        return JointState(
            self.t,
            self.seq,
            list(self.q),
            list(self.qd),
            list(self.tau),
            list(self.interaction_force),
            list(self.interaction_torque),
        )


class _Scripted:
    __slots__ = ("d", "anchor", "anchor_rot")

    def __init__(self, d):
        self.d = d
        self.anchor = None
        self.anchor_rot = None


def _rotates(d) -> bool:
    return d.kind == "hold" and (d.rot_stiffness > 0.0 or d.rot_damping > 0.0)


class Sim:
    """The arm simulator core (see the module docs)."""

    def __init__(self, cfg: SimConfig, model: RobotModel):
        n = model.dof
        cfg.validate(n)
        model = cfg.plant_model(model)
        self.model = model
        self.dt = float(cfg.dt)
        self.substeps = int(cfg.substeps)
        self.integrator = cfg.integrator
        self.friction = np.array(cfg.viscous_friction or [DEFAULT_VISCOUS_FRICTION] * n, float)
        self.coulomb = np.array(cfg.coulomb_friction or [0.0] * n, float)
        self.coulomb_on = bool((self.coulomb > 0.0).any())
        self.inv_vs = 1.0 / cfg.coulomb_velocity
        q0 = np.array(cfg.q0 or [0.0] * n, float)
        qd0 = np.array(cfg.qd0 or [0.0] * n, float)
        self.effort = np.array(
            [j.effort_limit if math.isfinite(j.effort_limit) and j.effort_limit > 0 else math.inf for j in model.joints]
        )
        lower, upper = [], []
        for j in model.joints:
            limited = (
                cfg.enforce_joint_limits
                and j.kind != "continuous"
                and math.isfinite(j.lower)
                and math.isfinite(j.upper)
                and j.lower < j.upper
            )
            lower.append(j.lower if limited else -math.inf)
            upper.append(j.upper if limited else math.inf)
        self.lower, self.upper = np.array(lower), np.array(upper)
        for i in range(n):
            if q0[i] < self.lower[i] or q0[i] > self.upper[i]:
                raise InvalidConfig(
                    f"q0[{i}]", f"{q0[i]} is outside the joint limits [{self.lower[i]}, {self.upper[i]}]"
                )
        if self.coulomb_on:
            self._check_friction_stiffness(cfg, q0)
        self.script = []
        self.active = []
        self.any_active = False
        self._seq = 0
        self._t = 0.0
        self._q = q0
        self._qd = qd0
        self._tau = np.zeros(n)
        self._tau_sat = np.zeros(n)
        self._force = np.zeros(3)
        self._moment = np.zeros(3)
        self.tip = np.zeros(3)
        self.rot_active = False
        self._refresh_output()

    # -- public API --------------------------------------------------------

    @property
    def state(self) -> JointState:
        """The current state (a fresh copy)."""
        return JointState(
            self._t,
            self._seq,
            self._q.tolist(),
            self._qd.tolist(),
            self._tau.tolist(),
            self._force.tolist(),
            self._moment.tolist(),
        )

    def tip_position(self):
        """Tip position of the current state, base frame, m."""
        return self.tip.copy()

    def inverse_dynamics(self, qdd):
        """The joint torque that gives ``qdd`` at the current state on the plant's model
        with its joint friction (no disturbance), as the Rust ``Sim::inverse_dynamics``."""
        tau = np.asarray(self.model.inverse_dynamics(self._q, self._qd, qdd), float) + self.friction * self._qd
        if self.coulomb_on:
            tau = tau + self.coulomb * np.tanh(self._qd * self.inv_vs)
        return tau

    def hold_anchor(self, index: int):
        """Anchor of scripted disturbance ``index`` if it is a hold that has started."""
        if 0 <= index < len(self.script) and self.script[index].anchor is not None:
            return self.script[index].anchor.copy()
        return None

    def hold_anchor_rotation(self, index: int):
        """Orientation anchor (rotation matrix, base frame) of hold ``index`` once started."""
        if 0 <= index < len(self.script) and self.script[index].anchor_rot is not None:
            return self.script[index].anchor_rot.copy()
        return None

    def set_disturbances(self, script) -> None:
        """Replaces the disturbance script (validated). Holds already active
        at the current time anchor at the current tip position."""
        for index, d in enumerate(script):
            if not math.isfinite(d.t_start):
                raise InvalidDisturbance(index, "t_start", "must be finite")
            if not math.isfinite(d.t_end):
                raise InvalidDisturbance(index, "t_end", "must be finite")
            if d.t_end <= d.t_start:
                raise InvalidDisturbance(index, "t_end", "must be greater than t_start")
            if d.kind == "hold":
                if not (math.isfinite(d.stiffness) and d.stiffness >= 0.0):
                    raise InvalidDisturbance(index, "stiffness", "must be finite and >= 0")
                if not (math.isfinite(d.damping) and d.damping >= 0.0):
                    raise InvalidDisturbance(index, "damping", "must be finite and >= 0")
                if not (math.isfinite(d.rot_stiffness) and d.rot_stiffness >= 0.0):
                    raise InvalidDisturbance(index, "rot_stiffness", "must be finite and >= 0")
                if not (math.isfinite(d.rot_damping) and d.rot_damping >= 0.0):
                    raise InvalidDisturbance(index, "rot_damping", "must be finite and >= 0")
            elif d.kind == "push":
                if len(d.force) != 3 or not all(math.isfinite(f) for f in d.force):
                    raise InvalidDisturbance(index, "force", "must be finite")
                if not (math.isfinite(d.ramp) and d.ramp >= 0.0):
                    raise InvalidDisturbance(index, "ramp", "must be finite and >= 0")
            else:
                raise InvalidDisturbance(index, "kind", "must be hold or push")
        self.script = [_Scripted(d) for d in script]
        self.active = [False] * len(script)
        self._refresh_output()

    def step(self, tau_cmd) -> JointState:
        """Advances one step of ``dt`` with ``tau_cmd`` held (saturated at the
        effort limits) and returns the new state. On error the state is unchanged."""
        n = self.model.dof
        if len(tau_cmd) != n:
            raise SizeMismatch("tau_cmd", len(tau_cmd), n)
        tau = np.array(tau_cmd, float)
        if not math.isfinite(tau.sum()):
            bad = np.flatnonzero(~np.isfinite(tau))
            if bad.size:
                raise NonFinite("tau_cmd", int(bad[0]))
        self._tau_sat = np.clip(tau, -self.effort, self.effort)
        h = self.dt / self.substeps
        t0 = self._t
        # Disturbances switch on the dt grid: the active set is the step's start's.
        self.active = [is_active(s.d, t0) for s in self.script]
        self._update_active_flags()
        q, qd = self._q.copy(), self._qd.copy()
        for s in range(self.substeps):
            t = t0 + s * h
            if self.integrator == "rk4":
                q, qd = self._substep_rk4(t, h, q, qd)
            else:
                q, qd = self._substep_euler(t, h, q, qd)
            q, qd = self._joint_stops(q, qd)
        self._finite(t0, q, qd)
        self._q, self._qd = q, qd
        self._tau = self._tau_sat.copy()
        self._seq += 1
        self._t = self._seq * self.dt
        self._refresh_output()
        return self.state

    # -- internals ---------------------------------------------------------

    def _check_friction_stiffness(self, cfg, q0):
        """Refuses friction too stiff for the integrator at q0 (module docs)."""
        h = cfg.dt / cfg.substeps
        rk4 = cfg.integrator == "rk4"
        limit = RK4_FRICTION_LIMIT if rk4 else EULER_FRICTION_LIMIT
        d = (self.friction if rk4 else 0.0) + self.coulomb / cfg.coulomb_velocity
        linv = np.linalg.inv(np.linalg.cholesky(self.model.mass_matrix(q0)))
        a = linv @ np.diag(d) @ linv.T
        lam = float(np.linalg.eigvalsh(0.5 * (a + a.T)).max())
        if h * lam > limit:
            raise InvalidConfig(
                "coulomb_velocity",
                f"{cfg.coulomb_velocity} is too small for this coulomb_friction: the friction would chatter "
                f"(h lambda_max = {h * lam:.2f} > {limit} at q0, lambda_max = {lam:.0f} 1/s, "
                f"h = dt / substeps = {h} s); "
                f"raise coulomb_velocity, or substeps to at least {math.ceil(cfg.substeps * h * lam / limit)}"
                + (", or use the semi_implicit_euler integrator" if rk4 else ""),
            )

    def _joint_stops(self, q, qd):
        hi = q > self.upper
        lo = q < self.lower
        if hi.any() | lo.any():
            q = np.where(hi, self.upper, np.where(lo, self.lower, q))
            qd = np.where(hi, np.minimum(qd, 0.0), np.where(lo, np.maximum(qd, 0.0), qd))
        return q, qd

    def _update_active_flags(self):
        self.any_active = any(self.active)
        self.rot_active = any(a and _rotates(s.d) for s, a in zip(self.script, self.active))

    def _ext_terms(self, t, p, r):
        """At ``t``, tip ``p`` and orientation ``r``: (sum of hold stiffnesses,
        sum of dampings, force without the damper term, sum of rotational
        stiffnesses, sum of rotational dampings, moment without the damper term)."""
        k = d = kr = dr = 0.0
        f = np.zeros(3)
        m = np.zeros(3)
        for s, active in zip(self.script, self.active):
            if not active:
                continue
            if s.d.kind == "hold":
                a = s.anchor if s.anchor is not None else p
                k += s.d.stiffness
                d += s.d.damping
                f += s.d.stiffness * (a - p)
                if _rotates(s.d):
                    kr += s.d.rot_stiffness
                    dr += s.d.rot_damping
                    if s.d.rot_stiffness > 0.0:
                        ra = s.anchor_rot if s.anchor_rot is not None else r
                        m += s.d.rot_stiffness * pin.log3(ra @ r.T)
            else:
                f += push_factor(t - s.d.t_start, s.d.ramp) * np.asarray(s.d.force)
        return k, d, f, kr, dr, m

    def _accel(self, t, q, qd):
        tau_eff = self._tau_sat - self.friction * qd
        if self.coulomb_on:
            tau_eff = tau_eff - self.coulomb * np.tanh(qd * self.inv_vs)
        if self.any_active:
            if self.rot_active:
                p, r, j6 = self.model.tip_pose_and_jacobian(q)
                jac = j6[:3]
            else:
                p, jac = self.model.tip_position_and_jacobian(q)
                r = None
            _, dmp, f, _, dr, m = self._ext_terms(t, p, r)
            f = f - dmp * (jac @ qd)
            tau_eff = tau_eff + jac.T @ f
            if self.rot_active:
                jw = j6[3:]
                tau_eff = tau_eff + jw.T @ (m - dr * (jw @ qd))
        return self.model.forward_dynamics(q, qd, tau_eff)

    def _substep_rk4(self, t, h, q, qd):
        k1q, k1v = qd, self._accel(t, q, qd)
        q2, v2 = q + 0.5 * h * k1q, qd + 0.5 * h * k1v
        self._finite(t, q2, v2)
        k2q, k2v = v2, self._accel(t + 0.5 * h, q2, v2)
        q3, v3 = q + 0.5 * h * k2q, qd + 0.5 * h * k2v
        self._finite(t, q3, v3)
        k3q, k3v = v3, self._accel(t + 0.5 * h, q3, v3)
        q4, v4 = q + h * k3q, qd + h * k3v
        self._finite(t, q4, v4)
        k4q, k4v = v4, self._accel(t + h, q4, v4)
        sq = k1q / 6.0 + k2q / 3.0 + k3q / 3.0 + k4q / 6.0
        sv = k1v / 6.0 + k2v / 3.0 + k3v / 3.0 + k4v / 6.0
        return q + h * sq, qd + h * sv

    @staticmethod
    def _finite(t, q, v):
        # A sum is non-finite iff a term is (or it overflows past 1e308: diverged too).
        if not math.isfinite(q.sum() + v.sum()):
            raise Diverged(t)

    def _substep_euler(self, t, h, q, qd):
        if self.any_active:
            p, r, j6 = self.model.tip_pose_and_jacobian(q)
            jac, jw = j6[:3], j6[3:]
            k, dmp, f_explicit, kr, dr, m_explicit = self._ext_terms(t, p, r)
        a = self.model.mass_matrix(q)
        rhs = a @ qd + h * (self._tau_sat - self.model.nonlinear_effects(q, qd))
        a = a + np.diag(h * self.friction)
        if self.coulomb_on:
            # tau_c tanh(q'+ / v_s) linearised at q': f + f' (q'+ - q'), f' implicit.
            th = np.tanh(qd * self.inv_vs)
            slope = self.coulomb * self.inv_vs * (1.0 - th * th)
            rhs = rhs + h * (slope * qd - self.coulomb * th)
            a = a + np.diag(h * slope)
        if self.any_active:
            c = h * (dmp + h * k)
            cr = h * (dr + h * kr)
            rhs = rhs + h * (jac.T @ f_explicit)
            if self.rot_active:
                rhs = rhs + h * (jw.T @ m_explicit)
            if c != 0.0:
                a = a + c * (jac.T @ jac)
            if cr != 0.0:
                a = a + cr * (jw.T @ jw)
        try:
            chol = np.linalg.cholesky(a)
        except np.linalg.LinAlgError:
            raise Singular(t) from None
        y = np.linalg.solve(chol, rhs)
        v = np.linalg.solve(chol.T, y)
        return q + h * v, v

    def _refresh_output(self):
        """Captures the anchors of holds active now, then recomputes the tip
        position and the interaction force of the state."""
        self.tip = self.model.tip_position(self._q)
        t = self._t
        self.active = [is_active(s.d, t) for s in self.script]
        self._update_active_flags()
        f = np.zeros(3)
        m = np.zeros(3)
        if self.any_active:
            _, rot, j6 = self.model.tip_pose_and_jacobian(self._q)
            for s, a in zip(self.script, self.active):
                if a and s.d.kind == "hold" and s.anchor is None:
                    s.anchor = self.tip.copy()
                    s.anchor_rot = rot.copy()
            _, dmp, fe, _, dr, me = self._ext_terms(t, self.tip, rot)
            f = fe - dmp * (j6[:3] @ self._qd)
            m = me - dr * (j6[3:] @ self._qd)
        self._force = f
        self._moment = m
