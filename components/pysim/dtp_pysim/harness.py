"""Run the four peers on loopback with either simulator, record the traffic,
summarise the outcome (as ``dtp up`` does), and measure the loop.

Used by the swap-in tests and to measure the loop figures::

    python -m dtp_pysim.harness --sim python --time sim --until 25
    python -m dtp_pysim.harness --sim rust --time wall --until 10

The planner, selector and controller are ``dtp`` processes started with the
flags ``components/cli/src/up.rs`` gives them (peer mode, explicit
``tcp/127.0.0.1`` endpoints, multicast scouting off, a full mesh); the
simulator is ``dtp sim`` or ``python -m dtp_pysim`` with the same flags.
This process is the observer ``up`` (listens on the fourth port, connects to
the first three; the simulator connects to all four).
"""

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import codec
from .keys import Keys
from .sim import REPO_ROOT

DTP = REPO_ROOT / "target" / "release" / "dtp"
PEERS = ("planner", "selector", "controller", "sim")
REACHED_TOL_M = 1e-3


def interrupted_params() -> dict:
    """Peer parameters of the built-in ``interrupted`` scenario (paper Sec. V):
    +0.2, -0.2, +0.05 m from the start in 10 s, held from 2 s to 10.5 s,
    MPC 5 Hz with a modelled 15 ms computation time, selector 320 Hz, 1 kHz."""
    return {
        "timing": {"dt": 0.001, "selector_hz": 320.0, "planner_hz": 5.0, "planner_latency": 0.015},
        "goals": [{"t": 0.0, "target": [0.2, -0.2, 0.05], "duration": 10.0, "relative": True}],
        "disturbances": [
            {"t_start": 2.0, "t_end": 10.5, "kind": {"hold": {"stiffness": 20000.0, "damping": 400.0}}}
        ],
    }


def free_ports(n):
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def sim_command(which: str):
    """The executable (and leading arguments) of a simulator: ``rust`` or ``python``."""
    if which == "rust":
        return [str(DTP), "sim"]
    return [sys.executable, "-m", "dtp_pysim"]


def port_of(name, ports):
    """``ports[0..3]`` planner, selector, controller; ``ports[3]`` the observer; ``ports[4]`` the sim."""
    return ports[4] if name == "sim" else ports[PEERS.index(name)]


def peer_args(name, ports, params_path, lockstep, epoch, until, prefix="dtp", robot="arm6"):
    """Flags of one peer, exactly as ``up.rs``'s ``Launch::args``: listen on
    its own port, connect to every other participant's (a full mesh)."""
    own = port_of(name, ports)
    v = ["--mode", "peer"]
    for p in ports:
        if p != own:
            v += ["--connect", f"tcp/127.0.0.1:{p}"]
    v += ["--listen", f"tcp/127.0.0.1:{own}"]
    v += ["--no-multicast-scouting"]
    v += ["--params", str(params_path), "--time", "sim" if lockstep else "wall"]
    v += ["--epoch", repr(epoch), "--prefix", prefix, "--robot", robot]
    if name == "sim":
        v += ["--wait-for", "controller,selector,planner,up", "--until", repr(until)]
    return v + ["--exit-on-stdin-close"]


@dataclass
class Recording:
    joints: dict = field(default_factory=dict)  # seq -> JointState dict
    joint_arrival: dict = field(default_factory=dict)  # seq -> monotonic time (first arrival)
    torque_arrival: dict = field(default_factory=dict)  # seq -> monotonic time (first arrival)
    ee: dict = field(default_factory=dict)  # step k -> EeState dict
    references: list = field(default_factory=list)
    statuses: list = field(default_factory=list)
    horizons: list = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def last_t(self):
        with self.lock:
            if not self.joints:
                return -1.0
            return self.joints[max(self.joints)]["t"]


def _observe(session, keys: Keys, rec: Recording, dt: float):
    subs = []

    def on(key, name, f):
        def cb(sample):
            now = time.monotonic()
            try:
                m = codec.decode(name, sample.payload.to_bytes())
            except codec.CodecError:
                return
            with rec.lock:
                f(m, now)

        subs.append(session.declare_subscriber(key, cb))

    def joint(m, now):
        rec.joints.setdefault(m["seq"], m)
        rec.joint_arrival.setdefault(m["seq"], now)

    def torque(m, now):
        rec.torque_arrival.setdefault(m["seq"], now)

    def ee(m, now):
        rec.ee[int(round(m["t"] / dt))] = m

    on(keys.joint_state(), "JointState", joint)
    on(keys.torque(), "TorqueCommand", torque)
    on(keys.ee_state(), "EeState", ee)
    on(keys.reference(), "Reference", lambda m, now: rec.references.append(m))
    on(keys.planner_status(), "PlannerStatus", lambda m, now: rec.statuses.append(m))
    on(keys.horizon(), "Horizon", lambda m, now: rec.horizons.append(m))
    return subs


class RunError(RuntimeError):
    pass


@dataclass
class RunResult:
    recording: Recording
    wall_s: float
    t_first: float  # monotonic time of the first joint state
    t_last: float  # monotonic time of the last recorded joint state
    logs: dict


def run_peers(
    sim="python",
    params=None,
    until=25.0,
    lockstep=True,
    out=None,
    stall_timeout=30.0,
    total_timeout=300.0,
    on_running=None,
):
    """Runs the four peers until simulated time ``until`` (lockstep) or for
    ``until`` s of wall clock. ``on_running(session, keys, procs)`` is called
    once the first joint state has arrived (to inject traffic). Raises
    :class:`RunError` naming a dead or stalled peer."""
    import tempfile

    import zenoh

    out = Path(out or tempfile.mkdtemp(prefix=f"dtp-pysim-{sim}-"))
    out.mkdir(parents=True, exist_ok=True)
    params = params or interrupted_params()
    params_path = out / "params.json"
    params_path.write_text(json.dumps(params, indent=2))
    dt = params.get("timing", {}).get("dt", 0.001)
    keys = Keys()
    ports = free_ports(5)
    epoch = time.time()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{ports[3]}"]))
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{p}" for p in ports if p != ports[3]]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    rec = Recording()
    subs = _observe(session, keys, rec, dt)
    token = None
    procs = {}
    logs = {}
    env = dict(os.environ)
    env.setdefault("RUST_LOG", "error,dtp=warn")
    try:
        for name in PEERS:
            cmd = (sim_command(sim) if name == "sim" else [str(DTP), name]) + peer_args(
                name, ports, params_path, lockstep, epoch, until
            )
            logs[name] = out / f"{name}.log"
            f = open(logs[name], "wb")
            procs[name] = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=f, stderr=subprocess.STDOUT, env=env)
            f.close()
        # The sim starts once our token is up: declare it when every peer is
        # alive and linked to us, so the observation starts at step 0 (as up.rs).
        ready_by = time.monotonic() + 60.0
        while True:
            for name, p in procs.items():
                if p.poll() is not None:
                    raise RunError(f"peer {name} exited early with {p.returncode}: {_tail(logs[name])}")
            alive = set()
            for r in session.liveliness().get(keys.ready_all(), timeout=0.3):
                if r.ok is not None:
                    alive.add(str(r.ok.key_expr).rsplit("/", 1)[-1])
            if set(PEERS) <= alive and len(session.info.peers_zid()) >= len(PEERS):
                break
            if time.monotonic() > ready_by:
                raise RunError(f"peers not ready after 60 s (alive: {sorted(alive)})")
            time.sleep(0.05)
        token = session.liveliness().declare_token(keys.ready("up"))
        start = time.monotonic()
        last_t, last_progress = -1.0, time.monotonic()
        called = False
        while True:
            time.sleep(0.05)
            for name, p in procs.items():
                if p.poll() is not None:
                    raise RunError(f"peer {name} exited early with {p.returncode}: {_tail(logs[name])}")
            t = rec.last_t()
            now = time.monotonic()
            if t > last_t:
                last_t, last_progress = t, now
            elif now - last_progress > stall_timeout:
                raise RunError(f"simulated time stalled at {t:.3f} s for {stall_timeout} s (logs in {out})")
            if now - start > total_timeout:
                raise RunError(f"run not finished after {total_timeout} s (t = {t:.3f} s, logs in {out})")
            if t >= 0.0 and not called and on_running is not None:
                called = True
                on_running(session, keys, procs)
            if lockstep and t >= until - 1e-9:
                break
            if not lockstep and t >= 0.0 and now - rec.joint_arrival[min(rec.joint_arrival)] >= until:
                break
        wall = time.monotonic() - start
    finally:
        for name in reversed(PEERS):
            p = procs.get(name)
            if p is None:
                continue
            try:
                p.stdin.close()
            except OSError:
                pass
        for name in reversed(PEERS):
            p = procs.get(name)
            if p is None:
                continue
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        del subs
        if token is not None:
            token.undeclare()
        session.close()
    with rec.lock:
        t_first = min(rec.joint_arrival.values())
        t_last = max(rec.joint_arrival.values())
    return RunResult(rec, wall, t_first, t_last, logs)


def _tail(path, n=10):
    try:
        return "\n".join(Path(path).read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


# ------------------------------------------------------------------ summary


def _norm(v):
    return math.sqrt(sum(x * x for x in v))


def rows(rec: Recording, dt=0.001):
    """One row per selector tick, as the in-process runner's trace: the
    reference, the EE state the tick saw (state ``k`` for a tick in
    ``(k dt, (k+1) dt]``, state 0 at t = 0: the controller measured it before
    the step at ``k dt``) and the interaction force of the simulator's state
    then, joint state ``k + 1`` (0 at t = 0)."""
    out = []
    sim_us = round(dt * 1e6)
    for r in sorted(rec.references, key=lambda r: r["t"]):
        t_us = round(r["t"] * 1e6)
        k = 0 if t_us == 0 else -(-t_us // sim_us) - 1
        ee = rec.ee.get(k)
        js = rec.joints.get(k + 1 if t_us > 0 else 0)
        if ee is None or js is None:
            continue
        out.append(
            dict(
                t=r["t"],
                ref_p=r["position"],
                ref_v=r["velocity"],
                locked=r["locked"],
                p=ee["position"],
                v=ee["velocity"],
                force=js["interaction_force"],
            )
        )
    return out


def summarize(rws, target):
    """The fields of ``summary.json`` the swap-in compares (see ``scenario/report.rs``)."""
    err = [_norm([a - b for a, b in zip(r["p"], target)]) for r in rws]
    final = err[-1] if err else math.nan
    reached = final <= REACHED_TOL_M
    completion = None
    if reached:
        last_bad = max((i for i, e in enumerate(err) if e > REACHED_TOL_M), default=None)
        completion = rws[0]["t"] if last_bad is None else (rws[last_bad + 1]["t"] if last_bad + 1 < len(rws) else None)
    return dict(
        reached=reached,
        final_position_error_m=final,
        completion_time_s=completion,
        max_interaction_force_n=max((_norm(r["force"]) for r in rws), default=0.0),
        max_tracking_error_m=max((_norm([a - b for a, b in zip(r["ref_p"], r["p"])]) for r in rws), default=0.0),
        selector_ticks=len(rws),
    )


def read_trace_csv(path):
    """Rows of the in-process runner's ``trace.csv`` in the form of :func:`rows`."""
    import csv

    out = []
    with open(path) as f:
        for r in csv.DictReader(f):
            g = lambda *ks: [float(r[k]) for k in ks]  # noqa: E731
            out.append(
                dict(
                    t=float(r["t"]),
                    ref_p=g("ref_x", "ref_y", "ref_z"),
                    ref_v=g("ref_vx", "ref_vy", "ref_vz"),
                    locked=r["locked"] == "1",
                    p=g("x", "y", "z"),
                    v=g("vx", "vy", "vz"),
                    force=g("fx", "fy", "fz"),
                )
            )
    return out


# ---------------------------------------------------------------- loop stats


def loop_stats(res: RunResult, dt=0.001, skip_s=0.5):
    """Achieved step rate, and (real time) the steps missed against the wall
    clock and the joint state -> torque round trip seen by the observer."""
    rec = res.recording
    with rec.lock:
        arr = dict(rec.joint_arrival)
        tq = dict(rec.torque_arrival)
    seqs = sorted(arr)
    t0 = arr[seqs[0]] + skip_s
    window = [s for s in seqs if arr[s] >= t0]
    if len(window) < 2:
        return {}
    span = arr[window[-1]] - arr[window[0]]
    steps = window[-1] - window[0]
    rtts = sorted((tq[s] - arr[s]) * 1e6 for s in window if s in tq)
    pct = lambda q: rtts[min(len(rtts) - 1, round((len(rtts) - 1) * q))] if rtts else math.nan  # noqa: E731
    return dict(
        steps=steps,
        wall_s=span,
        steps_per_s=steps / span if span > 0 else math.nan,
        # Real time: a step that should have happened (span / dt) but did not.
        missed_steps=max(0, round(span / dt) - steps),
        rtt_p50_us=pct(0.5),
        rtt_p99_us=pct(0.99),
        rtt_max_us=rtts[-1] if rtts else math.nan,
        late_answers=sum(1 for r in rtts if r > dt * 1e6),
    )


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m dtp_pysim.harness", description=__doc__.splitlines()[0])
    p.add_argument("--sim", choices=["python", "rust"], default="python")
    p.add_argument("--time", choices=["sim", "wall"], default="sim")
    p.add_argument("--until", type=float, default=25.0)
    p.add_argument("--out")
    a = p.parse_args(argv)
    res = run_peers(a.sim, until=a.until, lockstep=a.time == "sim", out=a.out)
    report = dict(sim=a.sim, time=a.time, wall_s=res.wall_s, loop=loop_stats(res))
    if a.time == "sim" and 0 in res.recording.ee:
        start = res.recording.ee[0]["position"]
        target = [s + o for s, o in zip(start, (0.2, -0.2, 0.05))]
        report["summary"] = summarize(rows(res.recording), target)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
