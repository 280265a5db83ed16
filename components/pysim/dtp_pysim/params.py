"""The peers' parameter file (``--params``), the sections the simulator uses.

Same file as the Rust peers read (``components/params/src/lib.rs``):
TOML when the name ends in ``.toml``, JSON5 otherwise; sections ``timing``,
``planner``, ``selector``, ``controller``, ``sim``, ``robot``, ``goals``,
``disturbances``, ``safety``, every field with a default. This simulator checks the
sections it uses (``timing``, ``sim``, ``robot``, ``disturbances``, and
``safety.sim``: its watchdogs, see :mod:`dtp_pysim.safety`) as the Rust code
does and refuses unknown top-level sections; ``planner``, ``selector``,
``controller``, ``goals`` and the other peers' ``safety`` belong to them.

The ``sim`` section carries the plant mismatch too (``payload``,
``link_mass_scale``, ``link_inertia_scale``, ``coulomb_friction``,
``coulomb_velocity``, ``plant_urdf``), read by :class:`SimConfig` with the
names and meaning of the Rust ``dtp_sim::SimConfig``.
"""

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from . import codec
from .safety import SafetyError, SimSafety
from .sim import ARM6_BASE, ARM6_TIP, ARM6_URDF, Disturbance, SimConfig, SimError

#: The timing fields the sim uses; their defaults are the protocol file's.
TIMING_FIELDS = ("dt", "selector_hz", "planner_hz", "planner_latency")
# Timing fields of the other peers (the planner's computation-time model, the
# controller's rate and which EE states it publishes): accepted with their Rust
# shape, not used by the sim.
OTHER_TIMING_FIELDS = {"computation_time": dict, "controller_hz": (int, float, type(None)), "ee_state": str}
ROBOT_FIELDS = ("urdf", "base", "tip")


class ParamsError(ValueError):
    """A bad parameter file; the message names the field."""


@dataclass
class Params:
    timing: dict = field(default_factory=lambda: {k: codec.parameter_default("timing", k) for k in TIMING_FIELDS})
    sim: SimConfig = field(default_factory=SimConfig)
    urdf: str = ARM6_URDF
    base: str = ARM6_BASE
    tip: str = ARM6_TIP
    disturbances: list = field(default_factory=list)
    safety: SimSafety = field(default_factory=SimSafety)

    @classmethod
    def from_dict(cls, d: dict) -> "Params":
        if not isinstance(d, dict):
            raise ParamsError("parameters: must be a table/object")
        p = cls()
        for k in d:
            sections = codec.parameter_default()
            if k not in sections:
                raise ParamsError(f"{k}: unknown section, expected one of {', '.join(sections)}")
        t = d.get("timing", {})
        if not isinstance(t, dict):
            raise ParamsError("timing: must be a table/object")
        for k, v in t.items():
            if k in OTHER_TIMING_FIELDS:
                if not isinstance(v, OTHER_TIMING_FIELDS[k]) or isinstance(v, bool):
                    raise ParamsError(f"timing.{k}: wrong type {type(v).__name__}")
                continue
            if k not in TIMING_FIELDS:
                raise ParamsError(f"timing.{k}: unknown field, expected one of {', '.join(TIMING_FIELDS)}")
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)):
                raise ParamsError(f"timing.{k}: must be a number")
            p.timing[k] = float(v)
        try:
            p.sim = SimConfig.from_dict(d.get("sim", {}))
        except SimError as e:
            raise ParamsError(f"sim: {e}") from None
        try:
            p.safety = SimSafety.from_params(d.get("safety"))
        except SafetyError as e:
            raise ParamsError(str(e)) from None
        r = d.get("robot", {})
        if not isinstance(r, dict):
            raise ParamsError("robot: must be a table/object")
        for k, v in r.items():
            if k not in ROBOT_FIELDS:
                raise ParamsError(f"robot.{k}: unknown field, expected one of {', '.join(ROBOT_FIELDS)}")
            if k == "urdf" and v is None:
                continue  # the shipped arm
            if not isinstance(v, str) or not v:
                raise ParamsError(f"robot.{k}: must be a non-empty string")
            setattr(p, k, v)
        dist = d.get("disturbances", [])
        if not isinstance(dist, list):
            raise ParamsError("disturbances: must be a list")
        for i, m in enumerate(dist):
            try:
                codec.check("Disturbance", m)
            except codec.CodecError as e:
                raise ParamsError(f"disturbances[{i}].{e}") from None
            p.disturbances.append(Disturbance.from_msg(m))
        p.validate()
        return p

    def validate(self) -> None:
        """The checks of the Rust ``Params::validate`` for these sections; the error names the field."""
        t = self.timing
        for name in ("dt", "selector_hz", "planner_hz"):
            v = t[name]
            if not (math.isfinite(v) and v > 0.0):
                raise ParamsError(f"timing.{name}: must be a finite number > 0 (got {v})")
        for name in ("selector_hz", "planner_hz"):
            if t[name] * t["dt"] > 1.0 + 1e-9:
                raise ParamsError(f"timing.{name}: {t[name]} Hz is faster than the simulator step 1/dt")
        if not (math.isfinite(t["planner_latency"]) and t["planner_latency"] >= 0.0):
            raise ParamsError(f"timing.planner_latency: must be a finite number >= 0 (got {t['planner_latency']})")
        if abs(self.sim.dt - t["dt"]) > 1e-12:
            raise ParamsError(f"timing.dt: {t['dt']} differs from sim.dt {self.sim.dt}")


def load(path) -> Params:
    """Reads a TOML (``.toml``) or JSON5 (anything else) parameter file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ParamsError(f"--params {path}: {e.strerror or e}") from None
    try:
        if path.suffix == ".toml":
            import tomllib

            d = tomllib.loads(text)
        else:
            d = _json5(text)
    except Exception as e:  # parse errors of either format
        raise ParamsError(f"--params {path}: {e}") from None
    try:
        return Params.from_dict(d)
    except ParamsError as e:
        raise ParamsError(f"--params {path}: {e}") from None


def _json5(text: str):
    try:
        return json.loads(text)
    except ValueError:
        pass
    try:
        import json5
    except ImportError:  # pragma: no cover - json5 is a dependency
        raise ValueError("not plain JSON and the json5 package is not installed") from None
    return json5.loads(text)


def load_or_default(path) -> Params:
    return load(path) if path is not None else Params()
