"""dtp's recordings read by an independent reader (the `mcap` package), and
`dtp view` answered by a WebSocket client speaking the Foxglove protocol.

* `dtp up --record` (lockstep, deterministic): the channel list; messages
  per key equal to what the run publishes (one joint state, clock, EE state
  and torque per step: until/dt + 1; one reference and lock state per
  selector tick; one planner status per MPC instant; one scene per 20 ms);
  every message valid against its channel's JSON Schema (`jsonschema`);
  log and publish times monotone per channel; the run's metadata and
  attachments.
* A recording cut by SIGKILL reads with the streaming reader up to its
  last chunk, every message still valid.
* `dtp view`: the Foxglove WebSocket protocol, v1 format (subprotocol
  `foxglove.websocket.v1`, called `foxglove.sdk.v1` by the foxglove crate's
  server, which only accepts the new name), `serverInfo` and
  `advertise` (every dtp key and the scene), `subscribe`, then binary
  message frames (opcode 1, subscription id, time stamp, JSON payload)
  valid against the advertised schemas.

Every wait has a timeout; nothing asserts on speed.
"""

import asyncio
import json
import os
import signal
import socket
import struct
import subprocess
import time
from collections import defaultdict
from pathlib import Path

import jsonschema
import pytest
import websockets
from mcap.reader import NonSeekingReader, make_reader

ROOT = Path(__file__).resolve().parents[2]
DTP = ROOT / "target" / "release" / "dtp"
UNTIL = 4.0
DT = 0.001


def free_ports(n):
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def free_base_port(n=5):
    """A port p with p .. p+n-1 all free (`dtp up --base-port` takes n
    consecutive ones)."""
    for _ in range(50):
        p = free_ports(1)[0]
        if p + n > 65535:
            continue
        socks = []
        try:
            for i in range(n):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", p + i))
            return p
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise AssertionError("no run of free ports")


def connect_flags(ports):
    flags = ["--mode", "peer", "--no-multicast-scouting"]
    for p in ports:
        flags += ["--connect", f"tcp/127.0.0.1:{p}"]
    return flags


@pytest.fixture(scope="module", autouse=True)
def dtp_binary():
    assert DTP.is_file(), f"{DTP} missing: run `cargo build --release -p dtp` (tests/run_all.sh does)"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("up-record")
    r = subprocess.run(
        [str(DTP), "up", "--until", str(UNTIL), "--record", "--quiet", "--no-plots", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return out / "run.mcap"


def validators(summary):
    """One validator per channel with a JSON Schema."""
    out = {}
    for cid, ch in summary.channels.items():
        if ch.schema_id == 0:
            continue
        sc = summary.schemas[ch.schema_id]
        assert sc.encoding == "jsonschema", ch.topic
        schema = json.loads(sc.data)
        jsonschema.Draft202012Validator.check_schema(schema)
        out[cid] = jsonschema.Draft202012Validator(schema)
    return out


def check_messages(reader_iter, vals):
    """Validates every message and checks monotone times per channel;
    returns the messages per topic and the distinct ones (by `seq`, `t` or
    `id`: a lockstep sim re-publishes a step nobody answered within 500 ms,
    and the peers answer again)."""
    counts = defaultdict(int)
    distinct = defaultdict(set)
    last = {}
    for schema, ch, msg in reader_iter:
        assert ch.message_encoding == "json", ch.topic
        assert ch.id in vals, f"{ch.topic}: no schema"
        m = json.loads(msg.data)
        vals[ch.id].validate(m)
        distinct[ch.topic].add(m.get("seq", m.get("id", json.dumps(m.get("t", msg.publish_time)))))
        lt, pt = last.get(ch.id, (0, 0))
        assert msg.log_time >= lt, f"{ch.topic}: log time goes back"
        assert msg.publish_time >= pt, f"{ch.topic}: publish time goes back"
        last[ch.id] = (msg.log_time, msg.publish_time)
        counts[ch.topic] += 1
    return counts, {k: len(v) for k, v in distinct.items()}


def test_recording_channels_counts_schemas_and_times(recording):
    with open(recording, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        topics = {ch.topic for ch in summary.channels.values()}
        keys = ["joint_state", "clock", "ee_state", "torque", "reference", "lock",
                "horizon", "planner_status", "goal/active"]
        peers = ["planner", "selector", "controller", "sim"]
        keys += [f"health/{p}" for p in peers]
        assert topics == {f"dtp/arm6/{k}" for k in keys} | {"/dtp/arm6/tf", "/dtp/arm6/scene"}
        names = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        assert names["dtp/arm6/joint_state"] == "JointState"
        assert names["/dtp/arm6/tf"] == "foxglove.FrameTransforms"
        assert all(names[f"dtp/arm6/health/{p}"] == "Health" for p in peers)
        assert names["/dtp/arm6/scene"] == "foxglove.SceneUpdate"
        vals = validators(summary)
        counts, distinct = check_messages(r.iter_messages(log_time_order=False), vals)
        # The file's own statistics agree with what was read.
        stat = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        assert stat == dict(counts)

        # What the lockstep schedule publishes, once each.
        steps = round(UNTIL / DT) + 1
        for k in ["joint_state", "clock", "ee_state", "torque"]:
            assert distinct[f"dtp/arm6/{k}"] == steps, k
        ticks = int(UNTIL * 320) + 1
        assert distinct["dtp/arm6/reference"] == ticks
        assert distinct["dtp/arm6/lock"] == ticks
        assert distinct["dtp/arm6/planner_status"] == int(UNTIL * 5) + 1
        assert counts["dtp/arm6/goal/active"] == 1
        # Every peer's health: a heartbeat on the wall clock (every 0.5 s,
        # and at once on a change), in lockstep too, so its count follows
        # how long the run took on this host, not the simulated time.
        assert all(counts[f"dtp/arm6/health/{p}"] >= 1 for p in peers), dict(counts)
        assert 0 < distinct["dtp/arm6/horizon"] <= int(UNTIL * 5) + 1
        assert counts["/dtp/arm6/tf"] == counts["/dtp/arm6/scene"] == int(UNTIL * 50) + 1
        # Resends come in whole steps: a clock with every joint state, a
        # torque (answered again) with an EE state; while it waits for a
        # reference the controller repeats its last EE state alone (for a
        # restarted selector), so a slow host can add EE states.
        assert counts["dtp/arm6/clock"] == counts["dtp/arm6/joint_state"] >= steps
        assert counts["dtp/arm6/ee_state"] >= counts["dtp/arm6/torque"] >= steps

        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        assert meta["dtp"]["time"] == "sim"
        assert meta["dtp"]["prefix"] == "dtp" and meta["dtp"]["robot"] == "arm6"
        assert meta["dtp.recording"]["dropped"] == "0"
        assert int(meta["dtp.recording"]["written"]) == sum(v for k, v in counts.items() if not k.startswith("/"))
        att = {a.name: a for a in r.iter_attachments()}
        assert set(att) == {"params.json", "scenario.json", "robot.urdf"}
        assert json.loads(att["scenario.json"].data)["run_time"] == UNTIL
        assert json.loads(att["params.json"].data)["timing"]["dt"] == DT
        assert b"<robot" in att["robot.urdf"].data


def test_scene_draws_the_arm_and_turns_red_while_held(recording):
    with open(recording, "rb") as f:
        r = make_reader(f)
        held = free = 0
        frames = None
        for _, ch, msg in r.iter_messages(topics=["/dtp/arm6/tf", "/dtp/arm6/scene"]):
            m = json.loads(msg.data)
            if ch.topic.endswith("/tf"):
                frames = [(t["parent_frame_id"], t["child_frame_id"]) for t in m["transforms"]]
                continue
            ents = {e["id"]: e for e in m["entities"]}
            assert {"arm", "tip"} <= set(ents)
            assert ents["arm"]["cylinders"] and ents["arm"]["frame_id"] == "base_link"
            color = ents["tip"]["spheres"][0]["color"]
            if color["r"] > 0.5:
                held += 1
            else:
                free += 1
            if "horizon" in ents:
                assert ents["horizon"]["lines"][0]["type"] == 0 and len(ents["horizon"]["lines"][0]["points"]) > 2
        # The chain base_link -> ... -> tool0, each frame's parent the one before.
        assert frames[0][0] == "base_link" and frames[-1][1] == "tool0"
        assert all(a[1] == b[0] for a, b in zip(frames, frames[1:]))
        # interrupted: held from t = 2 s on, so about half of the 4 s.
        assert held > 50 and free > 50


def test_recording_cut_by_sigkill_reads_up_to_its_last_chunk(tmp_path):
    port = free_base_port()
    up = subprocess.Popen(
        [str(DTP), "up", "--realtime", "--until", "6", "--base-port", str(port),
         "--quiet", "--no-plots", "--out", str(tmp_path / "up")],
        stdout=subprocess.DEVNULL, stderr=open(tmp_path / "up.err", "w"),
    )
    base = [port + i for i in range(5)]
    rec = subprocess.Popen(
        [str(DTP), "record", *connect_flags(base), "--flush-ms", "200", "--out", str(tmp_path / "cut.mcap")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(4.0)
        rec.send_signal(signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        up.wait(timeout=120)
    with open(tmp_path / "cut.mcap", "rb") as f:
        r = NonSeekingReader(f, validate_crcs=True)
        counts = defaultdict(int)
        vals = {}
        last = {}
        try:
            for schema, ch, msg in r.iter_messages(log_time_order=False):
                if ch.id not in vals:
                    vals[ch.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
                vals[ch.id].validate(json.loads(msg.data))
                assert msg.log_time >= last.get(ch.id, 0)
                last[ch.id] = msg.log_time
                counts[ch.topic] += 1
            cut = False
        except Exception:  # the reader stops at the cut
            cut = True
    assert up.returncode == 0, (tmp_path / "up.err").read_text()
    assert cut, "a killed recorder leaves no footer"
    assert counts["dtp/arm6/joint_state"] > 500, dict(counts)


# The Foxglove WebSocket protocol, v1 message format (inline schemas in
# `advertise`). Its subprotocol was `foxglove.websocket.v1`; the foxglove
# crate's server (0.30) negotiates the same format as `foxglove.sdk.v1` and
# refuses the old name, so the client offers both, as the Foxglove app does.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


async def foxglove_client(url, want_topics, n_each, timeout):
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels = {}
        got = defaultdict(list)
        server_info = None
        subscribed = {}
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(frame, str):
                m = json.loads(frame)
                if m["op"] == "serverInfo":
                    server_info = m
                elif m["op"] == "advertise":
                    for c in m["channels"]:
                        channels[c["id"]] = c
                    subs = []
                    for cid, c in channels.items():
                        if c["topic"] in want_topics and cid not in subscribed.values():
                            sid = len(subscribed) + 1
                            subscribed[sid] = cid
                            subs.append({"id": sid, "channelId": cid})
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            op = frame[0]
            if op != 1:
                continue
            sid, ts = struct.unpack_from("<IQ", frame, 1)
            c = channels[subscribed[sid]]
            got[c["topic"]].append((ts, json.loads(frame[13:])))
            if all(len(got[t]) >= n_each for t in want_topics):
                break
        return server_info, channels, got


def test_dtp_view_serves_the_foxglove_websocket_protocol(tmp_path):
    port = free_base_port()
    base = [port + i for i in range(5)]
    view = subprocess.Popen(
        [str(DTP), "view", *connect_flags(base), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    up = None
    try:
        url = view.stdout.readline().strip()
        assert url.startswith("ws://127.0.0.1:"), url
        up = subprocess.Popen(
            [str(DTP), "up", "--realtime", "--until", "8", "--base-port", str(port),
             "--quiet", "--no-plots", "--out", str(tmp_path / "up")],
            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "up.err", "w"),
        )
        want = ["dtp/arm6/joint_state", "/dtp/arm6/tf", "/dtp/arm6/scene"]
        info, channels, got = asyncio.run(foxglove_client(url, want, 20, 60))
    finally:
        if up:
            up.wait(timeout=120)
        view.send_signal(signal.SIGINT)
        view.wait(timeout=30)
    assert up.returncode == 0, (tmp_path / "up.err").read_text()
    assert info is not None and info["op"] == "serverInfo"
    topics = {c["topic"]: c for c in channels.values()}
    for k in ["joint_state", "torque", "reference", "horizon", "ee_state", "lock", "clock", "planner_status"]:
        assert f"dtp/arm6/{k}" in topics, k
    for t in want:
        c = topics[t]
        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
        v = jsonschema.Draft202012Validator(json.loads(c["schema"]))
        assert len(got[t]) >= 20, (t, len(got[t]))
        stamps = [ts for ts, _ in got[t]]
        assert stamps == sorted(stamps)
        for _, m in got[t]:
            v.validate(m)
    assert topics["/dtp/arm6/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert topics["/dtp/arm6/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert view.returncode == 0
