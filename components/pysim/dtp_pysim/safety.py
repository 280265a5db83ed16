"""The simulator's watchdogs, protective stop and health, as the Rust sim peer
(``components/sim/src/peer.rs``, ``components/sim/src/stop.rs``,
``components/interfaces/src/health.rs``): same parameters (``safety.sim`` of
the parameter file), same defaults, same rules.

On the wall clock a torque command is used only if it answers a joint state
published at most ``command_deadline`` ago. When the arm ran
``torque_timeout`` (in steps) past the newest joint state answered on time,
or when ``max_late`` of the last ``deadline_window`` joint states are known
to have had no on-time answer (counted by joint state, so answers arriving
bunched are no miss), the arm brakes to rest with
a bounded deceleration (``a_i = min(max_deceleration, |q'_i| / brake_time)``)
and is held there by computed torque on the plant model; it resumes once the
stream is on time again (at most ``resume_max_late`` of the last
``resume_after`` steps without an on-time command), blending from the brake's
torque to the commands' over ``resume_ramp``. It starts in that stop, until
the controller's stream begins. ``latch_after`` joint-speed stops (an
unstable loop) within ``latch_window`` latch it (fault ``latched``): it stays
stopped until the commands pause for ``latch_silence`` and begin again on
time.

No clock reads and no I/O here: times come in as arguments.
"""

import bisect
import math
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np

from . import codec


def _default(*path):
    """A field whose default is ``safety.sim.<path>`` of the protocol file's
    parameters (the Rust sim's)."""
    return field(default_factory=lambda: codec.parameter_default("safety", "sim", *path))


RECENT = 256


class SafetyError(ValueError):
    """A bad ``safety.sim`` section; the message names the field."""


@dataclass
class StopConfig:
    brake_time: float = _default("stop", "brake_time")
    max_deceleration: float = _default("stop", "max_deceleration")
    hold_stiffness: float = _default("stop", "hold_stiffness")
    hold_damping: float = _default("stop", "hold_damping")


@dataclass
class SimSafety:
    torque_timeout: float = _default("torque_timeout")
    command_deadline: float = _default("command_deadline")
    deadline_window: int = _default("deadline_window")
    max_late: int = _default("max_late")
    resume_after: int = _default("resume_after")
    resume_max_late: int = _default("resume_max_late")
    resume_ramp: float = _default("resume_ramp")
    #: A joint faster than its URDF velocity limit times this: protective stop
    #: (fault ``joint_speed``, an unstable loop). As the Rust sim.
    speed_limit_scale: float = _default("speed_limit_scale")
    #: This many joint-speed stops within ``latch_window`` (s) latch the stop
    #: until the commands pause for ``latch_silence`` (s); 0: never. Stops for
    #: silence or late commands do not count. As the Rust sim.
    latch_after: int = _default("latch_after")
    latch_window: float = _default("latch_window")
    latch_silence: float = _default("latch_silence")
    stop: StopConfig = field(default_factory=StopConfig)
    health_period: float = _default("health_period")

    @classmethod
    def from_params(cls, d) -> "SimSafety":
        """From the parameter file's ``safety`` section (only ``sim`` is ours;
        the other peers check theirs)."""
        s = cls()
        if d is None:
            return s
        if not isinstance(d, dict):
            raise SafetyError("safety: must be a table/object")
        sim = d.get("sim", {})
        if not isinstance(sim, dict):
            raise SafetyError("safety.sim: must be a table/object")
        names = {f.name for f in fields(cls)}
        for k, v in sim.items():
            if k not in names:
                raise SafetyError(f"safety.sim.{k}: unknown field, expected one of {', '.join(sorted(names))}")
            if k == "stop":
                s.stop = _stop_config(v)
            elif k in ("deadline_window", "max_late", "resume_after", "resume_max_late", "latch_after"):
                if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                    raise SafetyError(f"safety.sim.{k}: must be an integer >= 0")
                setattr(s, k, v)
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise SafetyError(f"safety.sim.{k}: must be a number")
                setattr(s, k, float(v))
        s.validate()
        return s

    def validate(self) -> None:
        for f in (
            "torque_timeout",
            "command_deadline",
            "resume_ramp",
            "speed_limit_scale",
            "latch_window",
            "latch_silence",
            "health_period",
        ):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0.0):
                raise SafetyError(f"safety.sim.{f}: must be finite and > 0")
        if self.deadline_window == 0 or self.max_late == 0 or self.max_late > self.deadline_window:
            raise SafetyError("safety.sim.max_late: needs 0 < max_late <= deadline_window")
        if self.resume_after == 0 or self.resume_after > self.deadline_window:
            raise SafetyError("safety.sim.resume_after: needs 0 < resume_after <= deadline_window")
        if self.resume_max_late >= self.max_late:
            raise SafetyError("safety.sim.resume_max_late: must be < max_late")
        for f in fields(StopConfig):
            v = getattr(self.stop, f.name)
            if not (math.isfinite(v) and v > 0.0):
                raise SafetyError(f"safety.sim.stop.{f.name}: must be finite and > 0 (got {v})")


def _stop_config(d) -> StopConfig:
    if not isinstance(d, dict):
        raise SafetyError("safety.sim.stop: must be a table/object")
    c = StopConfig()
    names = {f.name for f in fields(StopConfig)}
    for k, v in d.items():
        if k not in names:
            raise SafetyError(f"safety.sim.stop.{k}: unknown field, expected one of {', '.join(sorted(names))}")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SafetyError(f"safety.sim.stop.{k}: must be a number")
        setattr(c, k, float(v))
    return c


class ProtectiveStop:
    """Brake every joint to rest along a constant-deceleration profile, then hold."""

    def __init__(self, cfg: StopConfig, dof: int):
        self.cfg = cfg
        self.engaged_at = None
        self.q0 = np.zeros(dof)
        self.v0 = np.zeros(dof)
        self.a = np.zeros(dof)

    @property
    def engaged(self) -> bool:
        return self.engaged_at is not None

    def engage(self, t, q, qd):
        self.engaged_at = float(t)
        self.q0 = np.array(q, float)
        self.v0 = np.array(qd, float)
        mag = np.minimum(np.abs(self.v0) / self.cfg.brake_time, self.cfg.max_deceleration)
        self.a = -np.sign(self.v0) * mag

    def release(self):
        self.engaged_at = None

    def profile(self, t):
        """Position, velocity and acceleration of every joint's braking profile at ``t``."""
        s = max(t - (self.engaged_at if self.engaged_at is not None else t), 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            stop = np.where(self.a == 0.0, 0.0, -self.v0 / self.a)
        moving = s < stop
        q = np.where(moving, self.q0 + self.v0 * s + 0.5 * self.a * s * s, self.q0 + 0.5 * self.v0 * stop)
        v = np.where(moving, self.v0 + self.a * s, 0.0)
        a = np.where(moving, self.a, 0.0)
        return q, v, a

    def torque(self, core) -> np.ndarray:
        """Computed torque tracking the profile on the simulator's (plant) model."""
        st = core.state
        qr, vr, ar = self.profile(st.t)
        q, qd = np.array(st.q), np.array(st.qd)
        qdd = ar + self.cfg.hold_damping * (vr - qd) + self.cfg.hold_stiffness * (qr - q)
        return core.inverse_dynamics(qdd)


class Health:
    """The health report of one peer: state, last fault, drops, deadlines missed."""

    def __init__(self, peer: str, period: float):
        self.peer = peer
        self.period = period
        self.state = "ok"
        self.active = None
        self.faults = 0
        self.last_fault = None
        self.dropped = {"malformed": 0, "out_of_step": 0, "out_of_order": 0, "refused": 0}
        self.deadlines_missed = 0
        self.changed = True
        self.last_sent = None
        self.log = []  # (level, text) for the shell to log

    def drop(self, why: str):
        self.dropped[why] += 1

    def begin(self, state, kind, t, detail):
        """A safe initial state (not counted as a fault)."""
        self.state, self.active = state, kind
        self.last_fault = {"kind": kind, "t": t, "detail": detail}
        self.changed = True

    def enter(self, state, kind, t, detail):
        if self.state == state and self.active == kind:
            return
        self.log.append(("warning", f"{state}: {kind} at t = {t:.3f}: {detail}"))
        self.state, self.active = state, kind
        self.faults += 1
        self.last_fault = {"kind": kind, "t": t, "detail": detail}
        self.changed = True

    def ok(self, t):
        if self.state != "ok" or self.active is not None:
            if self.state != "ok":
                self.log.append(("info", f"ok again at t = {t:.3f}"))
            self.state, self.active = "ok", None
            self.changed = True

    def report(self, t) -> dict:
        return {
            "t": t,
            "peer": self.peer,
            "state": self.state,
            "last_fault": dict(self.last_fault) if self.last_fault else None,
            "faults": self.faults,
            "dropped": dict(self.dropped),
            "deadlines_missed": self.deadlines_missed,
        }

    def due(self, now, t):
        """The report if one is due (``period`` after the last, or at once after a change)."""
        if self.changed or self.last_sent is None or now - self.last_sent >= self.period:
            self.last_sent = now
            self.changed = False
            return self.report(t)
        return None


def _insert(q, seq):
    """Adds ``seq`` to the sorted deque ``q`` (mostly at the end)."""
    if not q or seq >= q[-1]:
        q.append(seq)
    else:
        bisect.insort(q, seq)


def _drop_upto(q, cutoff):
    """Removes every ``seq <= cutoff`` from the sorted deque ``q``: the Rust
    sim's ``retain(|m| m + window > newest)`` (only counts are used, so the
    deques are kept sorted and trimmed from the front)."""
    while q and q[0] <= cutoff:
        q.popleft()


class Watchdog:
    """The wall-clock command checks, deadline monitor and protective stop of the sim."""

    def __init__(self, cfg: SimSafety, dof: int, dt: float, health: Health, velocity_limits=None):
        self.cfg = cfg
        # Joint speed limits (URDF velocity limit x speed_limit_scale; inf where none).
        lim = np.full(dof, math.inf) if velocity_limits is None else np.asarray(velocity_limits, float)
        self.speed_limits = np.where(np.isfinite(lim) & (lim > 0.0), lim * cfg.speed_limit_scale, math.inf)
        self.dt = dt
        self.health = health
        self.stop = ProtectiveStop(cfg.stop, dof)
        # (seq, when it left, answer: "pending" / "on_time" / "missed")
        self.published = [(-1, -math.inf, "pending")] * RECENT
        self.latest_tau = np.zeros(dof)
        self.last_on_time = None
        # By joint state, as the Rust sim: states within the window known to
        # have had no on-time answer; states answered on time.
        self.misses = deque()
        self.on_time = deque()
        self.ramp_from = None
        # Sim times of the joint-speed stops within latch_window; latched after too many.
        self.speed_stops = deque()
        self.latched = False

    def start(self, now, state):
        """Braked and holding until the controller's stream begins."""
        self.stop.engage(state.t, state.q, state.qd)
        self.health.begin("stopped", "torque_timeout", now, "holding until the first torque command")

    def published_state(self, seq, now):
        self.published[seq % RECENT] = (seq, now, "pending")

    def on_torque(self, now, cmd, offset):
        """Takes a command if it answers a recent joint state of ours, on time."""
        tau = cmd["tau"]
        if len(tau) != len(self.latest_tau) or not all(math.isfinite(v) for v in tau):
            self.health.drop("refused")
            self.health.log.append(
                ("warning", f"torque refused: {len(tau)} values (expected {len(self.latest_tau)}) or a non-finite one")
            )
            return
        seq = cmd["seq"]
        pseq, at, answer = self.published[seq % RECENT]
        if pseq != seq or abs(cmd["t"] - offset - seq * self.dt) > 1e-5:
            self.health.drop("refused")  # answers no joint state of ours
            return
        if answer != "pending":
            self.health.drop("out_of_order")  # a duplicate, or overtaken by a newer answer
            return
        if now - at > self.cfg.command_deadline:
            self._miss(seq)
            self.health.drop("out_of_order")
            return
        # The states between the previous on-time answer and this one got none.
        prev = self.last_on_time
        if prev is not None and prev < seq:
            for s in range(max(prev + 1, seq - self.cfg.deadline_window), seq):
                self._miss(s)
        self.published[seq % RECENT] = (seq, at, "on_time")
        newest = seq if prev is None else max(prev, seq)
        self.last_on_time = newest
        _drop_upto(self.on_time, newest - self.cfg.resume_after)
        _insert(self.on_time, seq)
        self.latest_tau = np.array(tau, float)

    def _miss(self, s):
        pseq, at, answer = self.published[s % RECENT]
        if pseq != s or answer != "pending":
            return
        self.published[s % RECENT] = (s, at, "missed")
        self.health.deadlines_missed += 1
        _drop_upto(self.misses, s - self.cfg.deadline_window)
        _insert(self.misses, s)

    def watch(self, t, core_state):
        """Once per wall-clock step: whether the arm must be (or stay) stopped."""
        s = self.cfg
        newest = core_state.seq
        _drop_upto(self.misses, newest - s.deadline_window)
        late = len(self.misses)
        stream_ok = len(self.on_time) + s.resume_max_late >= s.resume_after
        # Silence in steps the arm ran (a stall of the sim's own loop is not the controller's).
        silent = self.last_on_time is None or (newest - self.last_on_time) * self.dt > s.torque_timeout + 1e-9
        over = np.flatnonzero(np.abs(np.asarray(core_state.qd)) > self.speed_limits)
        if silent:
            fault = "torque_timeout"
        elif late >= s.max_late:
            fault = "deadline_missed"
        elif over.size:
            fault = "joint_speed"
        else:
            fault = None
        braking = self.stop.engaged and self.ramp_from is None
        if self.latched:
            # Released only by a pause in the commands, then as any stop.
            paused = self.last_on_time is None or (newest - self.last_on_time) * self.dt >= s.latch_silence - 1e-9
            if not paused:
                return
            self.latched = False
            self.speed_stops.clear()
            self.on_time.clear()
            self.health.log.append(
                ("info", f"latch cleared: no command for {s.latch_silence * 1e3:g} ms; resuming on an on-time stream")
            )
        if not braking and fault is not None:
            self.ramp_from = None
            if fault == "joint_speed":
                # The commands themselves drove the arm too fast: resume only
                # on a fresh stream begun after the stop.
                self.on_time.clear()
            self.stop.engage(core_state.t, core_state.q, core_state.qd)
            if s.latch_after > 0 and fault == "joint_speed":
                while self.speed_stops and self.speed_stops[0] <= core_state.t - s.latch_window:
                    self.speed_stops.popleft()
                self.speed_stops.append(core_state.t)
                if len(self.speed_stops) >= s.latch_after:
                    self.latched = True
                    self.health.enter(
                        "stopped",
                        "latched",
                        t,
                        f"{len(self.speed_stops)} joint-speed stops within {s.latch_window:g} s (joint {int(over[0])}; "
                        f"an unstable loop): latched; it resumes after the commands pause for "
                        f"{s.latch_silence * 1e3:g} ms (restart the controller)",
                    )
                    return
            if fault == "torque_timeout":
                detail = f"no valid torque command for {s.torque_timeout * 1e3:g} ms: protective stop"
            elif fault == "joint_speed":
                detail = f"joint {int(over[0])} faster than its limit: protective stop"
            else:
                detail = f"{late} of the last {s.deadline_window} steps without an on-time command: protective stop"
            self.health.enter("stopped", fault, t, detail)
        elif braking and fault is None and stream_ok:
            self.ramp_from = core_state.t
            self.misses.clear()
            self.health.ok(t)

    def torque(self, core) -> np.ndarray:
        """The torque to apply this step: the commands', or the stop's (blended while resuming)."""
        if not self.stop.engaged:
            return self.latest_tau
        tau = self.stop.torque(core)
        if self.ramp_from is not None:
            k = min((core.state.t - self.ramp_from) / self.cfg.resume_ramp, 1.0)
            tau = tau + k * (self.latest_tau - tau)
            if k >= 1.0:
                self.ramp_from = None
                self.stop.release()
        return tau
