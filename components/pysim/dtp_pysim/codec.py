"""The one codec of dtp, in Python, driven by the protocol file.

``components/interfaces/protocol.json`` is the output of ``dtp interfaces
--json``: schema version, encoding, key base, every key, and a JSON Schema per
message. :func:`protocol` loads it (``$DTP_PROTOCOL`` overrides the path) and
compiles each schema into a checker, so the keys, fields, types and sizes
live in that one file. The checkers walk the subset of JSON Schema the Rust
side writes (``type``, ``properties``, ``required``, ``additionalProperties``,
``items``, ``minItems``/``maxItems``, ``enum``, ``oneOf`` for tagged enums,
``anyOf`` with ``null`` for optionals, ``minimum: 0`` integers) and refuse a
file that uses anything else, rather than checking less than Rust does.

Errors read as those of ``components/interfaces/src/codec.rs`` and name the
field (``x[3][2]: expected 9 elements, found 8``). What a schema cannot say
is written here: the cross-field rules of Rust's ``Message::check``.
:func:`encode` refuses what :func:`decode` refuses. Decoded messages are plain
dicts, without ``schema``.
"""

import copy
import json
import math
import os
from pathlib import Path

PROTOCOL_ENV = "DTP_PROTOCOL"
# components/pysim/dtp_pysim/../../interfaces/protocol.json
DEFAULT_PROTOCOL = Path(__file__).resolve().parents[2] / "interfaces" / "protocol.json"


class ProtocolError(RuntimeError):
    """The protocol file is missing, unreadable, or not what this codec understands."""


class CodecError(ValueError):
    """Why a payload was refused; ``field`` is a path such as ``x[3][2]`` (or None)."""

    def __init__(self, message: str, field=None):
        super().__init__(message)
        self.field = field


def _wrong_size(p, expected, found):
    return CodecError(f"{p}: expected {expected} elements, found {found}", p)


def _wrong_type(p, expected):
    return CodecError(f"{p}: expected {expected}", p)


def _invalid(p, reason):
    return CodecError(f"{p}: {reason}", p)


def _join(path, name):
    return name if not path else f"{path}.{name}"


def _debug(s):
    # Rust's `{:?}` of a &str (close enough for messages).
    return json.dumps(s, ensure_ascii=False)


def _names(names):
    # Rust's `{:?}` of a slice of &str.
    return "[" + ", ".join(_debug(n) for n in names) + "]"


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# ------------------------------------------------ schema -> checker

# Keywords that only document.
_DOC = ("description", "title")


def _compile(s, where):
    """A checker ``f(path, value)`` for the JSON Schema ``s``, which sits at
    ``where`` in the protocol file (named in a :class:`ProtocolError`)."""
    if not isinstance(s, dict):
        raise ProtocolError(f"{where}: a schema must be an object")
    s = {k: v for k, v in s.items() if k not in _DOC}

    def only(*allowed):
        extra = sorted(set(s) - set(allowed))
        if extra:
            raise ProtocolError(f"{where}: unsupported JSON Schema keyword(s) {extra} here")

    if "anyOf" in s:
        only("anyOf")
        return _compile_optional(s["anyOf"], where)
    if "oneOf" in s:
        only("oneOf")
        return _compile_tagged(s["oneOf"], where)
    t = s.get("type")
    if t == "number":
        only("type")
        return _check_number
    if t == "integer":
        only("type", "minimum")
        if s.get("minimum") != 0:
            raise ProtocolError(f"{where}: only integers with minimum 0 are supported")
        return _check_u64
    if t == "boolean":
        only("type")
        return _check_bool
    if t == "string":
        only("type", "enum")
        if "enum" in s:
            return _enum_checker(s["enum"], where)
        return _check_str
    if t == "array":
        only("type", "items", "minItems", "maxItems")
        return _compile_array(s, where)
    if t == "object":
        return _compile_object(s, where)[0]
    raise ProtocolError(f"{where}: unsupported schema {json.dumps(s)}")


def _check_number(p, v):
    if v is None:
        raise CodecError(f"{p}: not a finite number (NaN or infinity; serde writes those as null)", p)
    if not _is_number(v):
        raise _wrong_type(p, "a number")
    if isinstance(v, float) and not math.isfinite(v):
        raise CodecError(f"{p}: not a finite number (NaN or infinity; serde writes those as null)", p)


def _check_u64(p, v):
    if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**64):
        raise _wrong_type(p, "a non-negative integer")


def _check_bool(p, v):
    if not isinstance(v, bool):
        raise _wrong_type(p, "true or false")


def _check_str(p, v):
    if not isinstance(v, str):
        raise _wrong_type(p, "a string")


def _enum_checker(names, where):
    if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
        raise ProtocolError(f"{where}.enum: expected a non-empty list of strings")

    def check(p, v):
        _check_str(p, v)
        if v not in names:
            raise _invalid(p, f"{_debug(v)} is not one of {_names(names)}")

    return check


def _compile_array(s, where):
    if "items" not in s:
        raise ProtocolError(f"{where}: an array needs `items`")
    item = _compile(s["items"], f"{where}.items")
    lo, hi = s.get("minItems"), s.get("maxItems")
    if lo != hi:
        raise ProtocolError(f"{where}: only fixed sizes (minItems == maxItems) or none are supported")

    def check(p, v):
        if not isinstance(v, (list, tuple)):
            raise _wrong_type(p, "an array")
        if lo is not None and len(v) != lo:
            raise _wrong_size(p, lo, len(v))
        if item is _check_number and _all_finite_numbers(v):
            return  # the common case, without a call and a path per element
        for i, x in enumerate(v):
            item(f"{p}[{i}]", x)

    return check


def _all_finite_numbers(v):
    """Whether every element passes :func:`_check_number` (a fast test; the
    caller walks the elements for the error otherwise)."""
    try:
        return all(type(x) is not bool and math.isfinite(x) for x in v)
    except TypeError:  # None, a string, a list, ...
        return False


def _compile_object(s, where, skip=()):
    """The checker of an object schema (fields in ``skip`` left out) and its
    field names in declaration order."""
    extra = sorted(set(s) - {"type", "properties", "required", "additionalProperties", *_DOC})
    if extra:
        raise ProtocolError(f"{where}: unsupported JSON Schema keyword(s) {extra} here")
    props = s.get("properties")
    required = s.get("required", [])
    if not isinstance(props, dict) or not isinstance(required, list):
        raise ProtocolError(f"{where}: an object needs `properties` (object) and `required` (list)")
    if s.get("additionalProperties") is not False:
        raise ProtocolError(f"{where}: objects must have additionalProperties: false")
    unknown = [r for r in required if r not in props]
    if unknown:
        raise ProtocolError(f"{where}.required: {unknown} not in properties")
    # `required` keeps the Rust declaration order, which decides which error
    # comes first; the optional fields follow.
    order = [n for n in required if n not in skip] + [n for n in props if n not in required and n not in skip]
    fields = [(n, _compile(props[n], f"{where}.properties.{n}"), n in required) for n in order]
    names = set(order)

    def check(p, v):
        if not isinstance(v, dict):
            raise _wrong_type(p, "an object")
        # serde_json's map is ordered by key: the first unknown in key order.
        for k in sorted(v):
            if k not in names:
                raise CodecError(f"{_join(p, k)}: unknown field", _join(p, k))
        for name, f, req in fields:
            q = _join(p, name)
            if name in v:
                f(q, v[name])
            elif req:
                raise CodecError(f"{q}: missing", q)

    return check, order


def _compile_optional(branches, where):
    null = {"type": "null"}
    if not (isinstance(branches, list) and len(branches) == 2 and null in branches):
        raise ProtocolError(f"{where}.anyOf: only [<schema>, {{\"type\": \"null\"}}] is supported")
    inner = _compile(next(b for b in branches if b != null), f"{where}.anyOf")

    def check(p, v):
        if v is not None:
            inner(p, v)

    return check


def _compile_tagged(branches, where):
    """An externally tagged enum: each branch an object with exactly one
    required property, the variant's name."""
    variants = {}
    if not isinstance(branches, list) or not branches:
        raise ProtocolError(f"{where}.oneOf: expected a non-empty list")
    for i, b in enumerate(branches):
        w = f"{where}.oneOf[{i}]"
        ok = (
            isinstance(b, dict)
            and b.get("type") == "object"
            and b.get("additionalProperties") is False
            and isinstance(b.get("properties"), dict)
            and len(b["properties"]) == 1
            and b.get("required") == list(b["properties"])
            and not set(b) - {"type", "properties", "required", "additionalProperties", *_DOC}
        )
        if not ok:
            raise ProtocolError(f"{w}: only tagged variants {{\"<name>\": {{...}}}} are supported in oneOf")
        ((name, inner),) = b["properties"].items()
        variants[name] = _compile(inner, f"{w}.properties.{name}")
    names = list(variants)

    def check(p, v):
        if not isinstance(v, dict):
            raise _wrong_type(p, "an object with one variant key")
        if len(v) != 1:
            raise _invalid(p, f"expected exactly one of {_names(names)}")
        ((k, inner),) = v.items()
        if k not in variants:
            raise _invalid(p, f"{_debug(k)} is not one of {_names(names)}")
        variants[k](_join(p, k), inner)

    return check


# ----------------------------------------------------- cross-field checks
# Mirror of `Message::check` in codec.rs: what a JSON Schema cannot express.


def _fmt(v):
    # Rust's Display of an f64: integers without a fraction.
    v = float(v)
    return str(int(v)) if v.is_integer() and abs(v) < 1e16 else repr(v)


def _non_negative(field, v):
    if not v >= 0.0:
        raise _invalid(field, f"must be >= 0, got {_fmt(v)}")


def _positive(field, v):
    if not v > 0.0:
        raise _invalid(field, f"must be > 0, got {_fmt(v)}")


def _check_horizon(m):
    t, x = m["t"], m["x"]
    if not t:
        raise _invalid("t", "must hold at least one time")
    if len(x) != len(t):
        raise _wrong_size("x", len(t), len(x))
    rot = m.get("rotation")
    if rot is not None:
        if len(rot["x"]) != len(t):
            raise _wrong_size("rotation.x", len(t), len(rot["x"]))
        _unit_quaternion("rotation.origin_xyzw", rot["origin_xyzw"])
    for i in range(1, len(t)):
        if t[i] <= t[i - 1]:
            raise _invalid(f"t[{i}]", "times must be strictly increasing")


#: A quaternion must be a unit one within this (Rust's QUATERNION_NORM_TOL).
QUATERNION_NORM_TOL = 1e-3


def _unit_quaternion(field, q):
    n = math.sqrt(sum(v * v for v in q))
    if not abs(n - 1.0) <= QUATERNION_NORM_TOL:
        raise _invalid(field, f"must be a unit quaternion (norm {_fmt(n)})")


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
    kind = m["kind"]
    if "hold" in kind:
        h = kind["hold"]
        _non_negative("kind.hold.stiffness", h["stiffness"])
        _non_negative("kind.hold.damping", h["damping"])
        for name in ("rot_stiffness", "rot_damping"):
            if h.get(name) is not None:
                _non_negative(f"kind.hold.{name}", h[name])
    else:
        _non_negative("kind.push.ramp", kind["push"]["ramp"])


def _check_goal(g):
    if g.get("duration") is not None:
        _positive("duration", g["duration"])
    if g.get("orientation") is not None:
        _unit_quaternion("orientation", g["orientation"])


def _check_active_goal(m):
    _nested_goal(m["goal"])
    if m["goal"].get("duration") is None:
        raise _invalid("goal.duration", "an active goal has its chosen duration")


def _nested_goal(g):
    # Rust wraps the goal's own error: `goal: duration: must be > 0, got -1`.
    if g is None:
        return
    try:
        _check_goal(g)
    except CodecError as e:
        raise _invalid("goal", str(e)) from None


CHECKS = {
    "Horizon": _check_horizon,
    "LockState": lambda m: _non_negative("t_cum", m["t_cum"]),
    "Goal": _check_goal,
    "GoalReply": lambda m: _nested_goal(m.get("goal")),
    "ActiveGoal": _check_active_goal,
    "JointState": _check_joint_state,
    "TorqueCommand": _check_torque,
    "Disturbance": _check_disturbance,
}


# ------------------------------------------------------------- protocol


class _NanToken(Exception):
    pass


def _reject_constant(token):
    raise _NanToken(token)


def _parse_float(text):
    v = float(text)
    if not math.isfinite(v):  # 1e400: serde_json refuses it as out of range
        raise ValueError(f"number out of range: {text}")
    return v


class Protocol:
    """One loaded protocol file: its raw content (``.raw``, as ``dtp interfaces
    --json`` prints it), the version, encoding, keys, and a compiled checker
    per message."""

    def __init__(self, raw: dict, path):
        self.path = Path(path)
        self.raw = raw
        where = str(self.path)

        def get(name, ty):
            if name not in raw:
                raise ProtocolError(f"{where}: `{name}` missing")
            v = raw[name]
            if not isinstance(v, ty) or isinstance(v, bool):
                raise ProtocolError(f"{where}: `{name}` has the wrong type")
            return v

        self.schema_version = get("schema_version", int)
        self.schema_field = get("schema_field", str)
        self.encoding = get("encoding", str)
        self.key_base = get("key_base", str)
        self.keys = get("keys", list)
        self.topology = get("topology", dict)
        self.parameters = get("parameters", dict)
        messages = get("messages", dict)
        self._checkers = {}
        for name, s in messages.items():
            w = f"{where}: messages.{name}"
            if not isinstance(s, dict) or s.get("type") != "object":
                raise ProtocolError(f"{w}: expected an object schema")
            version = s.get("properties", {}).get(self.schema_field)
            if version != {"const": self.schema_version} or self.schema_field not in s.get("required", []):
                raise ProtocolError(f"{w}: `{self.schema_field}` must be required with const {self.schema_version}")
            if s.get("title", name) != name:
                raise ProtocolError(f"{w}: title {s['title']!r} differs from the name")
            self._checkers[name] = _compile_object(s, w, skip=(self.schema_field,))[0]
        # A renamed message must not silently lose its cross-field rules.
        lost = sorted(set(CHECKS) - set(self._checkers))
        if lost:
            raise ProtocolError(f"{where}: messages {lost} have cross-field checks here but are not in the file")

    def role(self, peer: str, lockstep: bool) -> dict:
        """What ``peer`` subscribes, publishes, serves and asks on its clock
        (the machines' manifests, ``topology`` of the file): key names."""
        clock = "lockstep" if lockstep else "wall"
        try:
            r = self.topology[peer][clock]
            for k in ("subscribes", "publishes", "serves", "asks"):
                if not (isinstance(r[k], list) and all(isinstance(x, str) for x in r[k])):
                    raise TypeError(k)
        except (KeyError, TypeError) as e:
            raise ProtocolError(f"{self.path}: topology.{peer}.{clock}: {e} missing or not a list of key names") from None
        return r

    def payload(self, name: str) -> str:
        """The message type on key ``name``."""
        for e in self.keys:
            if isinstance(e, dict) and e.get("name") == name:
                return e.get("payload")
        raise ProtocolError(f"{self.path}: no key {name!r}")

    @property
    def message_names(self):
        return sorted(self._checkers)

    def check(self, name: str, msg: dict) -> None:
        """Checks a message (without ``schema``) against its schema and cross-field rules."""
        f = self._checkers.get(name)
        if f is None:
            raise ProtocolError(f"message {name} is not in the protocol file {self.path}")
        if not isinstance(msg, dict):
            raise CodecError("payload is not a JSON object")
        f("", msg)
        extra = CHECKS.get(name)
        if extra is not None:
            extra(msg)

    def encode(self, name: str, msg: dict) -> bytes:
        """JSON bytes of ``msg`` with the schema version; refuses what :meth:`decode` refuses."""
        self.check(name, msg)
        out = dict(msg)
        out[self.schema_field] = self.schema_version
        return json.dumps(out, allow_nan=False, sort_keys=True, separators=(",", ":")).encode()

    def decode(self, name: str, payload) -> dict:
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
        sf, version = self.schema_field, self.schema_version
        if sf not in v:
            raise CodecError(f'{sf}: missing (every message carries "{sf}": {version})', sf)
        s = v.pop(sf)
        if not (isinstance(s, int) and not isinstance(s, bool) and s == version):
            raise CodecError(f"{sf}: version {json.dumps(s)} is not supported (this build speaks {version})", sf)
        self.check(name, v)
        return v


_loaded = {}
# $DTP_PROTOCOL's value (None: unset) -> the protocol it names.
_in_use = {}


def protocol_path() -> Path:
    """``$DTP_PROTOCOL`` if set, else the file checked in beside the Rust interfaces."""
    return Path(os.environ.get(PROTOCOL_ENV) or DEFAULT_PROTOCOL)


def load(path) -> Protocol:
    """Reads and compiles a protocol file (no caching); raises :class:`ProtocolError`."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ProtocolError(
            f"protocol file {path} not found (set {PROTOCOL_ENV}=<path>, or write it with "
            "`dtp interfaces --json > components/interfaces/protocol.json`)"
        ) from None
    except OSError as e:
        raise ProtocolError(f"protocol file {path}: {e}") from None
    try:
        raw = json.loads(text)
    except ValueError as e:
        raise ProtocolError(f"protocol file {path}: not JSON: {e}") from None
    if not isinstance(raw, dict):
        raise ProtocolError(f"protocol file {path}: expected a JSON object")
    return Protocol(raw, path)


def parameter_default(*path):
    """The default of one parameter (or section) of the parameter file: the
    protocol file's ``parameters``, the Rust peers' ``Params::default()``."""
    v = protocol().parameters
    for i, k in enumerate(path):
        if not isinstance(v, dict) or k not in v:
            raise ProtocolError(f"{protocol().path}: parameters.{'.'.join(path[: i + 1])} missing")
        v = v[k]
    return copy.deepcopy(v)


def protocol() -> Protocol:
    """The protocol in use (:func:`protocol_path`), loaded once per path.

    Called for every message (1 kHz each way in the simulator): keyed by the
    environment's value as it is, so the path is resolved (``realpath``, a
    few system calls) only the first time a value is seen."""
    env = os.environ.get(PROTOCOL_ENV)
    p = _in_use.get(env)
    if p is None:
        path = protocol_path().resolve()
        p = _loaded.get(path)
        if p is None:
            p = _loaded[path] = load(path)
        _in_use[env] = p
    return p


def check(name: str, msg: dict) -> None:
    protocol().check(name, msg)


def encode(name: str, msg: dict) -> bytes:
    return protocol().encode(name, msg)


def decode(name: str, payload) -> dict:
    return protocol().decode(name, payload)
