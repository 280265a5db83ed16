"""Rigid-body arm simulator core on Pinocchio (transport-free).

Mirror of the Rust core ``components/sim/src/lib.rs`` (read its docs for the
reasons); same model, same integrators, same disturbance semantics, so runs
with either simulator agree to round-off:

    M(q) q'' + h(q, q') = tau_sat + J_tip^T F_ext - B q'

* Fixed step ``dt`` (default 1 ms); ``t = seq * dt``; nothing here reads a clock.
* Integrator: classical RK4 on (q, q') with the command held over the step
  (default), each stage ``q'' = aba(q, q', tau - B q' + J^T F)``; or the
  linearly-implicit Euler (friction, holder damper and linearised holder
  spring implicit) for very stiff holders. ``substeps`` split the step.
* Disturbances act during the step starting at ``t`` when
  ``t_start <= t < t_end`` (1 ns tolerance): they switch on the dt grid.
  Hold: ``F = K (a - p) - D p'`` with the anchor ``a`` the tip position of the
  first state whose time is >= t_start; released from t_end on.
  Push: ``F = force * min(1, (t - t_start) / ramp)`` (ramp 0 = step).
  Forces of simultaneous disturbances add up.
* ``JointState.interaction_force`` is the force of the environment on the
  tip at the state's time, evaluated from that state with those laws.
* Torques saturate at the URDF effort limits; finite position limits are
  inelastic stops (clamp, zero the velocity into the limit).
* A wrong-size or non-finite command raises and leaves the state unchanged;
  so does a step whose result is not finite (:class:`Diverged`).

The model is the reduced Pinocchio model of the base -> tip chain (joints
off the path locked at zero, exactly what dtp-robot extracts), with gravity
``[0, 0, -9.81]`` in the base frame; positions, Jacobians and forces are in
the base frame.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

DEFAULT_DT = 0.001
DEFAULT_VISCOUS_FRICTION = 0.05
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
class SimConfig:
    """Simulator settings (the ``sim`` section of the parameter file); empty
    vectors take their per-joint default."""

    dt: float = DEFAULT_DT
    integrator: str = "rk4"
    substeps: int = 1
    viscous_friction: list = field(default_factory=list)
    q0: list = field(default_factory=list)
    qd0: list = field(default_factory=list)
    enforce_joint_limits: bool = True

    FIELDS = ("dt", "integrator", "substeps", "viscous_friction", "q0", "qd0", "enforce_joint_limits")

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
            elif k == "dt":
                if not _is_num(v):
                    raise InvalidConfig(k, "must be a number")
                v = float(v)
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
        for name in ("viscous_friction", "q0", "qd0"):
            v = getattr(self, name)
            if v and len(v) != dof:
                raise InvalidConfig(name, f"has {len(v)} values, expected {dof} (or none)")
            for i, x in enumerate(v):
                if not math.isfinite(x):
                    raise InvalidConfig(f"{name}[{i}]", "must be finite")
                if name == "viscous_friction" and x < 0.0:
                    raise InvalidConfig(f"{name}[{i}]", "must be >= 0")


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# ------------------------------------------------------------ disturbances


@dataclass
class Disturbance:
    """A scripted disturbance active on ``[t_start, t_end)``.

    ``kind`` is ``"hold"`` (``stiffness`` N/m, ``damping`` N s/m) or ``"push"``
    (``force`` N in the base frame, ``ramp`` s)."""

    t_start: float
    t_end: float
    kind: str
    stiffness: float = 0.0
    damping: float = 0.0
    force: tuple = (0.0, 0.0, 0.0)
    ramp: float = 0.0

    @classmethod
    def hold(cls, t_start, t_end, stiffness, damping):
        return cls(float(t_start), float(t_end), "hold", stiffness=float(stiffness), damping=float(damping))

    @classmethod
    def push(cls, t_start, t_end, force, ramp=0.0):
        return cls(float(t_start), float(t_end), "push", force=tuple(float(f) for f in force), ramp=float(ramp))

    @classmethod
    def from_msg(cls, m: dict) -> "Disturbance":
        """From a decoded Disturbance message (``{"t_start", "t_end", "kind": {"hold": {...}}}``)."""
        (k, v), = m["kind"].items()
        if k == "hold":
            return cls.hold(m["t_start"], m["t_end"], v["stiffness"], v["damping"])
        return cls.push(m["t_start"], m["t_end"], v["force"], v["ramp"])

    def to_msg(self) -> dict:
        if self.kind == "hold":
            kind = {"hold": {"stiffness": self.stiffness, "damping": self.damping}}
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
            self.joints.append(JointInfo(self.model.names[i], kind, lo, hi, float(self.model.effortLimit[iv])))
        self._simple = not self._continuous
        self._qp = pin.neutral(self.model)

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

    def tip_position(self, q):
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, self.q_pin(q))
        pin.updateFramePlacement(m, d, self.tip_f)
        return self._r_bo @ (d.oMf[self.tip_f].translation - self._p_ob)

    def forward_dynamics(self, q, qd, tau):
        """q'' = M^-1 (tau - h(q, q')) by the articulated-body algorithm."""
        return pin.aba(self.model, self.data, self.q_pin(q), qd, tau)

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
    """The ``JointState`` message: time, step counter, q, q', last applied torque, interaction force."""

    t: float
    seq: int
    q: list
    qd: list
    tau: list
    interaction_force: list

    def to_msg(self) -> dict:
        return {
            "t": self.t,
            "seq": self.seq,
            "q": list(self.q),
            "qd": list(self.qd),
            "tau": list(self.tau),
            "interaction_force": list(self.interaction_force),
        }

    def copy(self) -> "JointState":
        return JointState(self.t, self.seq, list(self.q), list(self.qd), list(self.tau), list(self.interaction_force))


class _Scripted:
    __slots__ = ("d", "anchor")

    def __init__(self, d):
        self.d = d
        self.anchor = None


class Sim:
    """The arm simulator core (see the module docs)."""

    def __init__(self, cfg: SimConfig, model: RobotModel):
        n = model.dof
        cfg.validate(n)
        self.model = model
        self.dt = float(cfg.dt)
        self.substeps = int(cfg.substeps)
        self.integrator = cfg.integrator
        self.friction = np.array(cfg.viscous_friction or [DEFAULT_VISCOUS_FRICTION] * n, float)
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
        self.tip = np.zeros(3)
        self._refresh_output()

    # -- public API --------------------------------------------------------

    @property
    def state(self) -> JointState:
        """The current state (a fresh copy)."""
        return JointState(
            self._t, self._seq, self._q.tolist(), self._qd.tolist(), self._tau.tolist(), self._force.tolist()
        )

    def tip_position(self):
        """Tip position of the current state, base frame, m."""
        return self.tip.copy()

    def hold_anchor(self, index: int):
        """Anchor of scripted disturbance ``index`` if it is a hold that has started."""
        if 0 <= index < len(self.script) and self.script[index].anchor is not None:
            return self.script[index].anchor.copy()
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
        self.any_active = any(self.active)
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

    def _joint_stops(self, q, qd):
        hi = q > self.upper
        lo = q < self.lower
        if hi.any() | lo.any():
            q = np.where(hi, self.upper, np.where(lo, self.lower, q))
            qd = np.where(hi, np.minimum(qd, 0.0), np.where(lo, np.maximum(qd, 0.0), qd))
        return q, qd

    def _ext_terms(self, t, p):
        """(sum of hold stiffnesses, sum of dampings, force without the damper term) at ``t``, tip ``p``."""
        k = d = 0.0
        f = np.zeros(3)
        for s, active in zip(self.script, self.active):
            if not active:
                continue
            if s.d.kind == "hold":
                a = s.anchor if s.anchor is not None else p
                k += s.d.stiffness
                d += s.d.damping
                f += s.d.stiffness * (a - p)
            else:
                f += push_factor(t - s.d.t_start, s.d.ramp) * np.asarray(s.d.force)
        return k, d, f

    def _accel(self, t, q, qd):
        tau_eff = self._tau_sat - self.friction * qd
        if self.any_active:
            p, jac = self.model.tip_position_and_jacobian(q)
            _, dmp, f = self._ext_terms(t, p)
            f = f - dmp * (jac @ qd)
            tau_eff = tau_eff + jac.T @ f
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
            p, jac = self.model.tip_position_and_jacobian(q)
            k, dmp, f_explicit = self._ext_terms(t, p)
        a = self.model.mass_matrix(q)
        rhs = a @ qd + h * (self._tau_sat - self.model.nonlinear_effects(q, qd))
        a = a + np.diag(h * self.friction)
        if self.any_active:
            c = h * (dmp + h * k)
            rhs = rhs + h * (jac.T @ f_explicit)
            if c != 0.0:
                a = a + c * (jac.T @ jac)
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
        for i, s in enumerate(self.script):
            self.active[i] = is_active(s.d, t)
            if self.active[i] and s.d.kind == "hold" and s.anchor is None:
                s.anchor = self.tip.copy()
        self.any_active = any(self.active)
        f = np.zeros(3)
        if self.any_active:
            _, dmp, fe = self._ext_terms(t, self.tip)
            _, jac = self.model.tip_position_and_jacobian(self._q)
            f = fe - dmp * (jac @ self._qd)
        self._force = f
