"""The one codec of dtp, in Python: JSON objects carrying ``"schema": 1``.

Mirror of ``components/interfaces/src/codec.rs``: :func:`decode` checks a
payload's shape against the message's field table before using it, so every
error names the offending field (unknown schema version, missing or unknown
field, wrong array size, wrong type, non-finite number, NaN tokens);
:func:`encode` refuses what :func:`decode` would refuse. Error messages read
as the Rust ones. A test checks the tables against ``dtp interfaces --json``.

Decoded messages are plain dicts (without ``schema``).
"""

import json
import math

SCHEMA_VERSION = 1
SCHEMA_FIELD = "schema"
ENCODING = "application/json"
STATE_DIM = 9


class CodecError(ValueError):
    """Why a payload was refused; ``field`` is a path such as ``x[3][2]`` (or None)."""

    def __init__(self, message: str, field=None):
        super().__init__(message)
        self.field = field


def _missing(p):
    return CodecError(f"{p}: missing", p)


def _unknown(p):
    return CodecError(f"{p}: unknown field", p)


def _non_finite(p):
    return CodecError(f"{p}: not a finite number (NaN or infinity; serde writes those as null)", p)


def _wrong_size(p, expected, found):
    return CodecError(f"{p}: expected {expected} elements, found {found}", p)


def _wrong_type(p, expected):
    return CodecError(f"{p}: expected {expected}", p)


def _invalid(p, reason):
    return CodecError(f"{p}: {reason}", p)


# --------------------------------------------------------------- field types
# ("f64",) ("u64",) ("bool",) ("str",) ("f64array", n) ("f64vec",)
# ("f64arrayvec", n) ("enum", names) ("struct", fields) ("tagged", variants)
# ("optional", ty); fields are tuples (name, ty).
F64 = ("f64",)
U64 = ("u64",)
BOOL = ("bool",)
STR = ("str",)
F64VEC = ("f64vec",)
V3 = ("f64array", 3)
QUAT = ("f64array", 4)

GOAL_FIELDS = (("target", V3), ("duration", F64))
HOLD_FIELDS = (("stiffness", F64), ("damping", F64))
PUSH_FIELDS = (("force", V3), ("ramp", F64))

MESSAGES = {
    "Horizon": (
        ("id", U64),
        ("goal_id", U64),
        ("kind", ("enum", ("plan", "hold"))),
        ("t", F64VEC),
        ("x", ("f64arrayvec", STATE_DIM)),
    ),
    "Reference": (
        ("t", F64),
        ("horizon_id", U64),
        ("position", V3),
        ("velocity", V3),
        ("acceleration", V3),
        ("quaternion_xyzw", QUAT),
        ("locked", BOOL),
        ("t_cum", F64),
    ),
    "LockState": (("t", F64), ("horizon_id", U64), ("locked", BOOL), ("t_cum", F64)),
    "EeState": (
        ("t", F64),
        ("position", V3),
        ("velocity", V3),
        ("acceleration", V3),
        ("quaternion_xyzw", QUAT),
    ),
    "JointState": (
        ("t", F64),
        ("seq", U64),
        ("q", F64VEC),
        ("qd", F64VEC),
        ("tau", F64VEC),
        ("interaction_force", V3),
    ),
    "TorqueCommand": (("t", F64), ("seq", U64), ("tau", F64VEC)),
    "Goal": GOAL_FIELDS,
    "GoalReply": (
        ("accepted", BOOL),
        ("goal_id", U64),
        ("reason", STR),
        ("goal", ("optional", ("struct", GOAL_FIELDS))),
    ),
    "ActiveGoal": (("goal_id", U64), ("goal", ("struct", GOAL_FIELDS)), ("t_accepted", F64)),
    "Disturbance": (
        ("t_start", F64),
        ("t_end", F64),
        ("kind", ("tagged", (("hold", HOLD_FIELDS), ("push", PUSH_FIELDS)))),
    ),
    "Clock": (("t", F64),),
    "PlannerStatus": (
        ("t", F64),
        ("goal_id", U64),
        ("horizon_id", U64),
        ("status", STR),
        ("locked", BOOL),
        ("estimated_ct", F64),
        ("computation_time", F64),
        ("t_cum_used", F64),
    ),
}


def _join(path, name):
    return name if not path else f"{path}.{name}"


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(p, v):
    if v is None:
        raise _non_finite(p)
    if not _is_number(v):
        raise _wrong_type(p, "a number")
    if isinstance(v, float) and not math.isfinite(v):
        raise _non_finite(p)


def _array(p, v, size):
    if not isinstance(v, (list, tuple)):
        raise _wrong_type(p, "an array")
    if size is not None and len(v) != size:
        raise _wrong_size(p, size, len(v))
    return v


def _numbers(p, v, size):
    for i, x in enumerate(_array(p, v, size)):
        _number(f"{p}[{i}]", x)


def _check_value(p, v, ty):
    kind = ty[0]
    if kind == "f64":
        _number(p, v)
    elif kind == "u64":
        if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**64):
            raise _wrong_type(p, "a non-negative integer")
    elif kind == "bool":
        if not isinstance(v, bool):
            raise _wrong_type(p, "true or false")
    elif kind == "str":
        if not isinstance(v, str):
            raise _wrong_type(p, "a string")
    elif kind == "f64array":
        _numbers(p, v, ty[1])
    elif kind == "f64vec":
        _numbers(p, v, None)
    elif kind == "f64arrayvec":
        for i, x in enumerate(_array(p, v, None)):
            _numbers(f"{p}[{i}]", x, ty[1])
    elif kind == "enum":
        if not isinstance(v, str):
            raise _wrong_type(p, "a string")
        if v not in ty[1]:
            raise _invalid(p, f"{json.dumps(v)} is not one of {_names(ty[1])}")
    elif kind == "struct":
        if not isinstance(v, dict):
            raise _wrong_type(p, "an object")
        _check_fields(p, v, ty[1])
    elif kind == "tagged":
        names = [n for n, _ in ty[1]]
        if not isinstance(v, dict):
            raise _wrong_type(p, "an object with one variant key")
        if len(v) != 1:
            raise _invalid(p, f"expected exactly one of {_names(names)}")
        ((k, inner),) = v.items()
        fields = dict(ty[1]).get(k)
        if fields is None:
            raise _invalid(p, f"{json.dumps(k)} is not one of {_names(names)}")
        if not isinstance(inner, dict):
            raise _wrong_type(_join(p, k), "an object")
        _check_fields(_join(p, k), inner, fields)
    elif kind == "optional":
        if v is not None:
            _check_value(p, v, ty[1])
    else:  # pragma: no cover - tables are static
        raise AssertionError(kind)


def _names(names):
    # Rust's `{:?}` of a slice of &str.
    return "[" + ", ".join(json.dumps(n) for n in names) + "]"


def _check_fields(path, obj, fields):
    names = {n for n, _ in fields}
    # serde_json's Map is ordered by key: the first unknown in key order.
    for k in sorted(obj):
        if k not in names:
            raise _unknown(_join(path, k))
    for name, ty in fields:
        p = _join(path, name)
        if name not in obj:
            if ty[0] == "optional":
                continue
            raise _missing(p)
        _check_value(p, obj[name], ty)


# ----------------------------------------------------- cross-field checks


def _non_negative(field, v):
    if not v >= 0.0:
        raise _invalid(field, f"must be >= 0, got {_fmt(v)}")


def _positive(field, v):
    if not v > 0.0:
        raise _invalid(field, f"must be > 0, got {_fmt(v)}")


def _fmt(v):
    # Rust's Display of an f64: integers without a fraction.
    v = float(v)
    return str(int(v)) if v.is_integer() and abs(v) < 1e16 else repr(v)


def _check_horizon(m):
    if not m["t"]:
        raise _invalid("t", "must hold at least one time")
    if len(m["x"]) != len(m["t"]):
        raise _wrong_size("x", len(m["t"]), len(m["x"]))
    for i in range(1, len(m["t"])):
        if m["t"][i] <= m["t"][i - 1]:
            raise _invalid(f"t[{i}]", "times must be strictly increasing")


def _check_joint_state(m):
    n = len(m["q"])
    if len(m["qd"]) != n:
        raise _wrong_size("qd", n, len(m["qd"]))
    if m["tau"] and len(m["tau"]) != n:
        raise _wrong_size("tau", n, len(m["tau"]))


def _check_torque(m):
    if not m["tau"]:
        raise _invalid("tau", "must not be empty")


def _check_disturbance(m):
    if m["t_end"] < m["t_start"]:
        raise _invalid("t_end", "must be >= t_start")
    if "hold" in m["kind"]:
        h = m["kind"]["hold"]
        _non_negative("kind.hold.stiffness", h["stiffness"])
        _non_negative("kind.hold.damping", h["damping"])
    else:
        _non_negative("kind.push.ramp", m["kind"]["push"]["ramp"])


def _check_goal_reply(m):
    g = m.get("goal")
    if g is not None:
        try:
            _positive("duration", g["duration"])
        except CodecError as e:
            raise _invalid("goal", str(e)) from None


def _check_active_goal(m):
    try:
        _positive("duration", m["goal"]["duration"])
    except CodecError as e:
        raise _invalid("goal", str(e)) from None


CHECKS = {
    "Horizon": _check_horizon,
    "LockState": lambda m: _non_negative("t_cum", m["t_cum"]),
    "Goal": lambda m: _positive("duration", m["duration"]),
    "GoalReply": _check_goal_reply,
    "ActiveGoal": _check_active_goal,
    "JointState": _check_joint_state,
    "TorqueCommand": _check_torque,
    "Disturbance": _check_disturbance,
}


def check(name: str, msg: dict) -> None:
    """Checks a message (without ``schema``) against its table and cross-field rules."""
    if not isinstance(msg, dict):
        raise CodecError("payload is not a JSON object")
    _check_fields("", msg, MESSAGES[name])
    c = CHECKS.get(name)
    if c is not None:
        c(msg)


def encode(name: str, msg: dict) -> bytes:
    """JSON bytes of ``msg`` with ``"schema"``; refuses what :func:`decode` refuses."""
    check(name, msg)
    out = dict(msg)
    out[SCHEMA_FIELD] = SCHEMA_VERSION
    return json.dumps(out, allow_nan=False, sort_keys=True, separators=(",", ":")).encode()


def _reject_constant(token):
    raise _NanToken(token)


def _parse_float(text):
    v = float(text)
    if not math.isfinite(v):  # 1e400: serde_json refuses it as out of range
        raise ValueError(f"number out of range: {text}")
    return v


class _NanToken(Exception):
    pass


def decode(name: str, payload) -> dict:
    """Decodes a payload of message ``name``; raises :class:`CodecError` naming the field."""
    if isinstance(payload, (bytes, bytearray, memoryview)):
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as e:
            raise CodecError(f"payload is not valid JSON: {e}") from None
    else:
        text = payload
    try:
        v = json.loads(text, parse_constant=_reject_constant, parse_float=_parse_float)
    except _NanToken as e:
        raise CodecError(
            f"payload contains a NaN/Infinity token, which JSON does not allow ({e}); send finite numbers"
        ) from None
    except (ValueError, RecursionError) as e:
        raise CodecError(f"payload is not valid JSON: {e}") from None
    if not isinstance(v, dict):
        raise CodecError("payload is not a JSON object")
    if SCHEMA_FIELD not in v:
        raise CodecError(f'schema: missing (every message carries "schema": {SCHEMA_VERSION})', "schema")
    s = v.pop(SCHEMA_FIELD)
    if not (isinstance(s, int) and not isinstance(s, bool) and s == SCHEMA_VERSION):
        raise CodecError(
            f"schema: version {json.dumps(s)} is not supported (this build speaks {SCHEMA_VERSION})", "schema"
        )
    check(name, v)
    return v
