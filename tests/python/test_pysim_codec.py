"""The Python codec and keys (dtp_pysim.codec, dtp_pysim.keys), driven by
``components/interfaces/protocol.json``.

* No drift: the protocol file the Python side loads equals what
  ``target/release/dtp interfaces --json`` prints (so a stale file fails here
  too), and the keys built from it equal the Rust keys for two prefixes.
* The file is what drives the codec: a changed size, version or key in a
  copy of it changes what the decoder accepts; a schema keyword the decoder
  does not understand, or a message whose cross-field rules would be lost,
  is refused when loading; a missing file is a one-line error.
* A second method: a small JSON-Schema checker run on the same schemas
  agrees with the decoder on many mutated payloads.
* Each rejection of the decoder, with the field it names (the texts of
  ``codec.rs``); round trips; encode refuses what decode refuses.
"""

import copy
import json
import math
import random
import subprocess
import sys
from pathlib import Path

import pytest

from dtp_pysim import codec, peer
from dtp_pysim.keys import KeyError_, Keys

V = codec.protocol().schema_version  # the version this build speaks

ROOT = Path(__file__).resolve().parents[2]
DTP = ROOT / "target" / "release" / "dtp"
PROTOCOL_FILE = ROOT / "components" / "interfaces" / "protocol.json"


def rust_describe(*args):
    assert DTP.is_file(), f"{DTP} missing: run `cargo build --release -p dtp`"
    r = subprocess.run([str(DTP), "interfaces", "--json", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def described():
    return rust_describe()


@pytest.fixture
def raw():
    """A copy of the checked-in protocol file, to modify."""
    return json.loads(PROTOCOL_FILE.read_text())


def load_modified(tmp_path, raw):
    p = tmp_path / "protocol.json"
    p.write_text(json.dumps(raw))
    return codec.load(p)


# ------------------------------------------------------ one protocol file


def test_the_protocol_file_is_what_dtp_interfaces_prints(described):
    proto = codec.protocol()
    assert proto.path == PROTOCOL_FILE.resolve(), "DTP_PROTOCOL is set: this test checks the checked-in file"
    assert proto.raw == described, (
        "components/interfaces/protocol.json is stale: regenerate it with "
        "`target/release/dtp interfaces --json > components/interfaces/protocol.json`"
    )
    assert proto.message_names == sorted(described["messages"])
    assert (proto.schema_version, proto.schema_field, proto.encoding) == (
        described["schema_version"], described["schema_field"], described["encoding"]
    )


@pytest.mark.parametrize("prefix,robot", [("dtp", "arm6"), ("lab/dtp", "left_arm")])
def test_keys_match_rust(prefix, robot):
    d = rust_describe("--prefix", prefix, "--robot", robot)
    keys = Keys(prefix, robot)
    assert d["key_base"] == str(keys)
    assert keys.describe() == d["keys"]
    by_name = {e["name"]: e["key"] for e in d["keys"]}
    per_peer = ("ready", "health")
    for name, key in by_name.items():
        if name not in per_peer:
            assert getattr(keys, name)() == key
    for name in per_peer:
        assert getattr(keys, name)("<peer>") == by_name[name]
    assert keys.ready("sim") == f"{prefix}/{robot}/ready/sim"
    assert keys.ready_all() == f"{prefix}/{robot}/ready/*" and keys.all() == f"{prefix}/{robot}/**"
    # What the simulator peer uses.
    for name in ("joint_state", "torque", "disturbance", "clock"):
        assert name in by_name


def test_keys_come_from_the_file(tmp_path, raw):
    raw["keys"].append(dict(raw["keys"][0], name="camera", key=raw["key_base"] + "/sensors/camera"))
    keys = Keys("lab", "left", protocol=load_modified(tmp_path, raw))
    assert keys.camera() == "lab/left/sensors/camera"
    with pytest.raises(AttributeError, match="no key 'lidar'"):
        keys.lidar()
    with pytest.raises(TypeError):
        keys.ready()
    raw["keys"].append(dict(raw["keys"][0], name="stray", key="elsewhere/stray"))
    with pytest.raises(codec.ProtocolError, match="not under key_base"):
        Keys(protocol=load_modified(tmp_path, raw))


@pytest.mark.parametrize(
    "prefix,robot,needle",
    [
        ("", "a", "prefix: must not be empty"),
        ("dtp", "a//b", "robot: chunk 1"),
        ("dtp/", "a", "prefix: chunk 1"),
        ("dtp", "a*", "robot: \"a*\" contains '*'"),
        ("dtp", "$*", "contains '$'"),
        ("dtp", "a?b", "contains '?'"),
        ("dtp", "a b", "contains ' '"),
        ("dtp", "é", "contains 'é'"),
    ],
)
def test_bad_key_names(prefix, robot, needle):
    with pytest.raises(KeyError_) as e:
        Keys(prefix, robot)
    assert needle in str(e.value)


def test_a_changed_schema_changes_the_decoder(tmp_path, raw):
    tau = raw["messages"]["TorqueCommand"]["properties"]["tau"]
    tau["minItems"] = tau["maxItems"] = 6
    for m in raw["messages"].values():
        m["properties"]["schema"]["const"] = V + 1
    raw["schema_version"] = V + 1
    proto = load_modified(tmp_path, raw)
    msg = {"t": 0.0, "seq": 1, "tau": [0.0] * 6}
    assert json.loads(proto.encode("TorqueCommand", msg))["schema"] == V + 1
    with pytest.raises(codec.CodecError, match=r"^tau: expected 6 elements, found 5$"):
        proto.encode("TorqueCommand", dict(msg, tau=[0.0] * 5))
    with pytest.raises(codec.CodecError, match=rf"schema: version {V} is not supported \(this build speaks {V + 1}\)"):
        proto.decode("TorqueCommand", codec.encode("TorqueCommand", msg))


@pytest.mark.parametrize(
    "edit,needle",
    [
        (lambda r: r["messages"]["Clock"]["properties"]["t"].update(pattern="x"),
         "messages.Clock.properties.t: unsupported JSON Schema keyword(s) ['pattern']"),
        (lambda r: r["messages"]["Clock"]["properties"]["t"].update(type="null"), "messages.Clock.properties.t"),
        (lambda r: r["messages"]["Goal"]["properties"]["target"].update(minItems=2), "fixed sizes"),
        (lambda r: r["messages"]["Horizon"]["properties"]["id"].pop("minimum"), "minimum 0"),
        (lambda r: r["messages"]["EeState"].pop("additionalProperties"), "additionalProperties: false"),
        (lambda r: r["messages"]["Clock"]["properties"]["schema"].update(const=V + 1), f"must be required with const {V}"),
        (lambda r: r["messages"].pop("Horizon"), "cross-field checks"),
        (lambda r: r.pop("schema_version"), "`schema_version` missing"),
    ],
)
def test_a_schema_the_decoder_does_not_understand_is_refused(tmp_path, raw, edit, needle):
    edit(raw)
    with pytest.raises(codec.ProtocolError) as e:
        load_modified(tmp_path, raw)
    assert needle in str(e.value)


def test_the_sims_keys_come_from_the_topology(tmp_path, raw):
    """The Python sim subscribes and publishes what the Rust sim machine's
    manifest says (the file's topology), on each clock."""
    proto = codec.protocol()
    for lockstep in (True, False):
        role = proto.role("sim", lockstep)
        assert sorted(role["publishes"]) == sorted(peer.PUBLISHES)
        assert sorted(role["subscribes"]) == ["disturbance", "torque"]
        assert role["serves"] == [] and role["asks"] == []
        assert [proto.payload(k) for k in role["subscribes"]] == ["TorqueCommand", "Disturbance"]
    del raw["topology"]["sim"]["wall"]["subscribes"]
    with pytest.raises(codec.ProtocolError, match="topology.sim.wall"):
        load_modified(tmp_path, raw).role("sim", False)
    del raw["topology"]
    with pytest.raises(codec.ProtocolError, match="`topology` missing"):
        load_modified(tmp_path, raw)


def test_a_missing_protocol_file_is_one_clear_line(tmp_path):
    missing = tmp_path / "nowhere" / "protocol.json"
    with pytest.raises(codec.ProtocolError, match="not found.*DTP_PROTOCOL"):
        codec.load(missing)
    r = subprocess.run(
        [sys.executable, "-m", "dtp_pysim", "--wait-for", "none"],
        capture_output=True, text=True, timeout=60, env={"DTP_PROTOCOL": str(missing), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(missing) in lines[0] and "DTP_PROTOCOL" in lines[0], r.stderr


def test_the_sims_defaults_come_from_the_protocol_file(tmp_path, raw, monkeypatch, described):
    """The simulator's defaults are the Rust parameters' (the file's
    ``parameters``, what `dtp interfaces --json` prints), not copies: a file
    with other defaults gives other defaults."""
    from dtp_pysim.params import Params
    from dtp_pysim.safety import SimSafety
    from dtp_pysim.sim import SimConfig

    want = described["parameters"]
    s = SimSafety()
    for k, v in want["safety"]["sim"].items():
        got = getattr(s, k)
        assert (vars(got) if k == "stop" else got) == v, k
    c = SimConfig()
    for k in ("dt", "integrator", "substeps", "enforce_joint_limits", "coulomb_velocity"):
        assert getattr(c, k) == want["sim"][k], k
    assert Params().timing == {k: want["timing"][k] for k in ("dt", "selector_hz", "planner_hz", "planner_latency")}
    raw["parameters"]["safety"]["sim"]["torque_timeout"] = 0.125
    raw["parameters"]["sim"]["substeps"] = 3
    p = tmp_path / "protocol.json"
    p.write_text(json.dumps(raw))
    monkeypatch.setenv("DTP_PROTOCOL", str(p))
    assert SimSafety().torque_timeout == 0.125 and SimConfig().substeps == 3


def test_the_env_override_is_used(tmp_path, raw, monkeypatch):
    raw["messages"]["Clock"]["properties"]["t"] = {"type": "integer", "minimum": 0}
    p = tmp_path / "protocol.json"
    p.write_text(json.dumps(raw))
    monkeypatch.setenv("DTP_PROTOCOL", str(p))
    assert codec.protocol().path == p.resolve()
    with pytest.raises(codec.CodecError, match="t: expected a non-negative integer"):
        codec.encode("Clock", {"t": 0.5})
    monkeypatch.delenv("DTP_PROTOCOL")
    assert codec.encode("Clock", {"t": 0.5})


# ------------------------------------- second method: a JSON-Schema checker


def schema_accepts(s, v):
    """A small JSON-Schema (draft 2020-12 subset) checker. Numbers as the
    Rust codec reads JSON: "integer" means an integer literal (2.0 is not)."""
    if "const" in s:
        return type(v) is type(s["const"]) and v == s["const"]
    if "oneOf" in s:
        return sum(schema_accepts(x, v) for x in s["oneOf"]) == 1
    if "anyOf" in s:
        return any(schema_accepts(x, v) for x in s["anyOf"])
    t = s["type"]
    if t == "number":
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if t == "integer":
        return isinstance(v, int) and not isinstance(v, bool) and v >= s.get("minimum", -math.inf) and v < 2**64
    if t == "boolean":
        return isinstance(v, bool)
    if t == "string":
        return isinstance(v, str) and ("enum" not in s or v in s["enum"])
    if t == "null":
        return v is None
    if t == "array":
        if not isinstance(v, list):
            return False
        if not s.get("minItems", 0) <= len(v) <= s.get("maxItems", math.inf):
            return False
        return all(schema_accepts(s["items"], x) for x in v)
    if t == "object":
        if not isinstance(v, dict):
            return False
        if s.get("additionalProperties") is False and any(k not in s["properties"] for k in v):
            return False
        if any(k not in v for k in s["required"]):
            return False
        return all(schema_accepts(s["properties"][k], x) for k, x in v.items())
    raise AssertionError(t)


VALID = {
    "Reference": dict(
        t=0.5,
        horizon_id=3,
        position=[0.1, 0.2, 0.3],
        velocity=[0, 0, 0],
        acceleration=[0, 0, 0.1],
        quaternion_xyzw=[0, 0, 0, 1],
        angular_velocity=[0, 0, 0.2],
        angular_acceleration=[0, 0, 0],
        locked=False,
        t_cum=0.0,
    ),
    "EeState": dict(
        t=1,
        position=[0.1, 0.2, 0.3],
        velocity=[0, 0, 0],
        acceleration=[0, 0, 0],
        quaternion_xyzw=[0, 0, 0, 1],
        angular_velocity=[0, 0, 0],
        angular_acceleration=[0, 0, 0],
    ),
    "Clock": dict(t=0.001),
    "PlannerStatus": dict(
        t=0.2, goal_id=1, horizon_id=2, status="solved", locked=True, estimated_ct=0.015, computation_time=0.015, t_cum_used=0.0
    ),
    "JointState": dict(
        t=0.001, seq=1, q=[0.0] * 6, qd=[0.0] * 6, tau=[], interaction_force=[0, 0, 0], interaction_torque=[0, 0, 0]
    ),
    "TorqueCommand": dict(t=0.001, seq=1, tau=[1.0] * 6),
    "Disturbance": dict(t_start=2.0, t_end=10.5, kind={"hold": {"stiffness": 2e4, "damping": 400.0}}),
    "Horizon": dict(id=1, goal_id=1, kind="plan", t=[0.0, 0.1], x=[[0.0] * 9, [1.0] * 9]),
    "Goal": dict(target=[0.1, 0.2, 0.3], duration=2.0),
    "GoalReply": dict(accepted=True, goal_id=1, reason="", goal=dict(target=[0.1, 0.2, 0.3], duration=2.0)),
    "LockState": dict(t=0.0, horizon_id=0, locked=False, t_cum=0.0),
}
# Messages without cross-field rules: the schema is their whole contract.
SHAPE_ONLY = ["Reference", "EeState", "Clock", "PlannerStatus"]
ODD_VALUES = [None, True, "x", 1.5, -1, 2**64, 0, [], [1.0], [1.0, 2.0, 3.0], {}, {"a": 1}, 3.0]


def mutations(msg, rng, n):
    paths = []

    def walk(v, path):
        paths.append(path)
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, path + [k])
        elif isinstance(v, list):
            for i, x in enumerate(v):
                walk(x, path + [i])

    walk(msg, [])
    for _ in range(n):
        m = copy.deepcopy(msg)
        path = rng.choice(paths[1:])
        parent = m
        for p in path[:-1]:
            parent = parent[p]
        op = rng.randrange(4)
        if op == 0 and isinstance(parent, dict):
            del parent[path[-1]]
        elif op == 1 and isinstance(parent, dict):
            parent["extra_" + str(rng.randrange(3))] = 1
        elif op == 2 and isinstance(parent, list):
            parent.append(0.0)
        else:
            parent[path[-1]] = rng.choice(ODD_VALUES)
        yield m


@pytest.mark.parametrize("name", SHAPE_ONLY)
def test_decoder_agrees_with_a_json_schema_checker(name):
    schema = codec.protocol().raw["messages"][name]
    rng = random.Random(20240613)
    base = dict(VALID[name], schema=V)
    assert schema_accepts(schema, base) and codec.decode(name, json.dumps(base)) is not None
    seen = {True: 0, False: 0}
    for m in mutations(base, rng, 400):
        want = schema_accepts(schema, m)
        try:
            codec.decode(name, json.dumps(m))
            got = True
        except codec.CodecError:
            got = False
        assert got == want, m
        seen[want] += 1
    assert seen[False] > 100 and seen[True] > 5, seen
    for bad_schema in [V + 1, float(V), str(V), True, None]:
        m = dict(base, schema=bad_schema)
        assert not schema_accepts(schema, m)
        with pytest.raises(codec.CodecError):
            codec.decode(name, json.dumps(m))


# ------------------------------------------------------------ rejections


def enc(msg, **over):
    m = dict(msg, schema=V)
    m.update(over)
    return json.dumps(m)


TC = VALID["TorqueCommand"]
JS = VALID["JointState"]
DI = VALID["Disturbance"]


@pytest.mark.parametrize(
    "name,payload,field,needle",
    [
        ("TorqueCommand", b"{", None, "payload is not valid JSON"),
        ("TorqueCommand", b"\xff\xfe", None, "payload is not valid JSON"),
        ("TorqueCommand", '{"schema":2,"t":0,"seq":0,"tau":[NaN,0,0,0,0,0]}', None, "NaN/Infinity token"),
        ("TorqueCommand", '{"schema":2,"t":Infinity,"seq":0,"tau":[0]}', None, "NaN/Infinity token"),
        ("TorqueCommand", "[1, 2]", None, "not a JSON object"),
        ("TorqueCommand", json.dumps(TC), "schema", "schema: missing"),
        ("TorqueCommand", enc(TC, schema=V + 1), "schema", f"version {V + 1} is not supported"),
        ("TorqueCommand", enc(TC, schema=str(V)), "schema", "is not supported"),
        ("TorqueCommand", enc(TC, schema=float(V)), "schema", "is not supported"),
        ("TorqueCommand", enc({"t": 0, "seq": 0}), "tau", "tau: missing"),
        ("TorqueCommand", enc(TC, force=1), "force", "force: unknown field"),
        ("TorqueCommand", enc(TC, tau=[0, None, 0, 0, 0, 0]), "tau[1]", "not a finite number"),
        ("TorqueCommand", enc(TC, tau=[0, "1", 0, 0, 0, 0]), "tau[1]", "expected a number"),
        ("TorqueCommand", enc(TC, tau=[0, True, 0, 0, 0, 0]), "tau[1]", "expected a number"),
        ("TorqueCommand", enc(TC, tau=0.0), "tau", "expected an array"),
        ("TorqueCommand", enc(TC, tau=[]), "tau", "must not be empty"),
        ("TorqueCommand", enc(TC, seq=-1), "seq", "a non-negative integer"),
        ("TorqueCommand", enc(TC, seq=1.0), "seq", "a non-negative integer"),
        ("TorqueCommand", enc(TC, seq=2**64), "seq", "a non-negative integer"),
        ("TorqueCommand", enc(TC, t="0"), "t", "expected a number"),
        ("TorqueCommand", '{"schema":2,"t":1e400,"seq":0,"tau":[0]}', None, "number out of range"),
        ("JointState", enc(JS, qd=[0.0] * 5), "qd", "expected 6 elements, found 5"),
        ("JointState", enc(JS, tau=[0.0] * 5), "tau", "expected 6 elements, found 5"),
        ("JointState", enc(JS, interaction_force=[0, 0]), "interaction_force", "expected 3 elements, found 2"),
        ("Disturbance", enc(DI, t_end=1.0), "t_end", "must be >= t_start"),
        ("Disturbance", enc(DI, kind={"hold": {"stiffness": -1.0, "damping": 0.0}}), "kind.hold.stiffness", "must be >= 0"),
        ("Disturbance", enc(DI, kind={"hold": {"stiffness": 1.0}}), "kind.hold.damping", "missing"),
        ("Disturbance", enc(DI, kind={"hold": 1}), "kind.hold", "kind.hold: expected an object"),
        ("Disturbance", enc(DI, kind={"hold": {"stiffness": 1.0, "damping": 1.0, "x": 0}}), "kind.hold.x", "unknown field"),
        ("Disturbance", enc(DI, kind={"push": {"force": [0, 0, 0], "ramp": -1}}), "kind.push.ramp", "must be >= 0"),
        ("Disturbance", enc(DI, kind={"push": {"force": [0, 0], "ramp": 0}}), "kind.push.force", "expected 3 elements"),
        ("Disturbance", enc(DI, kind={"spin": {}}), "kind", 'kind: "spin" is not one of ["hold", "push"]'),
        ("Disturbance", enc(DI, kind={"hold": {}, "push": {}}), "kind", "expected exactly one of"),
        ("Disturbance", enc(DI, kind="hold"), "kind", "an object with one variant key"),
        ("Horizon", enc(VALID["Horizon"], t=[0.0, 0.0]), "t[1]", "strictly increasing"),
        ("Horizon", enc(VALID["Horizon"], x=[[0.0] * 9]), "x", "expected 2 elements, found 1"),
        ("Horizon", enc(VALID["Horizon"], x=[[0.0] * 9, [0.0] * 8]), "x[1]", "expected 9 elements, found 8"),
        ("Horizon", enc(VALID["Horizon"], x=[[0.0] * 9, [0.0, 0.0, None] + [0.0] * 6]), "x[1][2]", "x[1][2]: not a finite number"),
        ("Horizon", enc(VALID["Horizon"], x=[[0.0] * 9, {}]), "x[1]", "x[1]: expected an array"),
        ("Horizon", enc(VALID["Horizon"], kind="maybe"), "kind", 'kind: "maybe" is not one of ["plan", "hold"]'),
        ("PlannerStatus", enc(VALID["PlannerStatus"], status="spin"), "status",
         'status: "spin" is not one of ["no_goal", "missed", "idle", "solved", "infeasible_kept", "infeasible_hold", "finishing", "skipped"]'),
        ("PlannerStatus", enc(VALID["PlannerStatus"], status=3), "status", "status: expected a string"),
        ("Clock", enc({"t": None}), "t", "t: not a finite number (NaN or infinity; serde writes those as null)"),
        ("Clock", enc({"t": 0}, schema=V + 1), "schema", f"schema: version {V + 1} is not supported (this build speaks {V})"),
        ("GoalReply", enc(VALID["GoalReply"], goal=[]), "goal", "goal: expected an object"),
        ("ActiveGoal", enc({"goal_id": 1, "goal": {"target": [0, 0, 0], "duration": 0}, "t_accepted": 0}), "goal",
         "goal: duration: must be > 0, got 0"),
        ("Goal", enc(VALID["Goal"], duration=0.0), "duration", "must be > 0"),
        ("GoalReply", enc(VALID["GoalReply"], goal={"target": [0, 0, 0], "duration": -1}), "goal", "duration: must be > 0"),
        ("LockState", enc(VALID["LockState"], t_cum=-0.5), "t_cum", "must be >= 0"),
        # What came with the orientation and time-optimal goals (Rust's texts).
        ("JointState", enc({k: v for k, v in JS.items() if k != "interaction_torque"}), "interaction_torque",
         "interaction_torque: missing"),
        ("Disturbance", enc(DI, kind={"hold": {"stiffness": 1.0, "damping": 1.0, "rot_stiffness": -2.0}}),
         "kind.hold.rot_stiffness", "kind.hold.rot_stiffness: must be >= 0, got -2"),
        ("Disturbance", enc(DI, kind={"hold": {"stiffness": 1.0, "damping": 1.0, "rot_damping": "x"}}),
         "kind.hold.rot_damping", "expected a number"),
        ("Goal", enc(VALID["Goal"], orientation=[0, 0, 0, 2]), "orientation",
         "orientation: must be a unit quaternion (norm 2)"),
        ("Goal", enc(VALID["Goal"], orientation=[0, 0, 1]), "orientation", "expected 4 elements, found 3"),
        ("ActiveGoal", enc({"goal_id": 1, "goal": {"target": [0, 0, 0]}, "t_accepted": 0}), "goal.duration",
         "goal.duration: an active goal has its chosen duration"),
        ("Horizon", enc(VALID["Horizon"], rotation={"origin_xyzw": [0, 0, 0, 1], "x": [[0.0] * 9]}), "rotation.x",
         "rotation.x: expected 2 elements, found 1"),
        ("Horizon", enc(VALID["Horizon"], rotation={"origin_xyzw": [0, 0, 0, 0.5], "x": [[0.0] * 9] * 2}),
         "rotation.origin_xyzw", "must be a unit quaternion"),
    ],
)
def test_each_rejection_names_the_field(name, payload, field, needle):
    with pytest.raises(codec.CodecError) as e:
        codec.decode(name, payload.encode() if isinstance(payload, str) else payload)
    assert e.value.field == field
    assert needle in str(e.value), str(e.value)


@pytest.mark.parametrize("name", sorted(VALID))
def test_round_trip(name):
    m = VALID[name]
    b = codec.encode(name, m)
    back = codec.decode(name, b)
    assert back == m
    assert json.loads(b)["schema"] == V


def test_time_optimal_goals_rotation_plans_and_orientation_holds_decode():
    for g in (dict(target=[0.1, 0.2, 0.3]), dict(target=[0.1, 0.2, 0.3], duration=None, orientation=[0, 0, 0.6, 0.8])):
        assert codec.decode("Goal", enc(g)) == g
    h = dict(VALID["Horizon"], rotation={"origin_xyzw": [0, 0, 0, 1], "x": [[0.0] * 9, [0.1] * 9]})
    assert codec.decode("Horizon", codec.encode("Horizon", h)) == h
    d = dict(DI, kind={"hold": {"stiffness": 1.0, "damping": 1.0, "rot_stiffness": 300.0, "rot_damping": None}})
    assert codec.decode("Disturbance", enc(d)) == d


def test_optional_goal_may_be_missing_or_null():
    m = dict(VALID["GoalReply"])
    del m["goal"]
    assert codec.decode("GoalReply", enc(m)) == m
    assert codec.decode("GoalReply", enc(m, goal=None))["goal"] is None


@pytest.mark.parametrize(
    "name,msg,field",
    [
        ("JointState", dict(JS, q=[0.0] * 5 + [math.nan]), "q[5]"),
        ("JointState", dict(JS, qd=[0.0]), "qd"),
        ("Clock", {"t": math.inf}, "t"),
        ("TorqueCommand", dict(TC, tau=[]), "tau"),
    ],
)
def test_encode_refuses_what_decode_refuses(name, msg, field):
    with pytest.raises(codec.CodecError) as e:
        codec.encode(name, msg)
    assert e.value.field == field
