"""The Python simulator as a zenoh peer (`python -m dtp_pysim`).

* Swap-in: `dtp up --sim python` runs the paper's `interrupted` scenario with
  the Python simulator in place of `dtp sim`; its summary and trace are
  compared with the in-process runner `dtp scenario interrupted --plant arm`
  (the Rust simulator core): same reference and EE trace, completion time,
  final error, peak interaction force and MPC run counts, within the
  tolerances stated below. `dtp up --sim rust` reproduces the in-process run
  bit for bit, so the comparison measures the simulator and nothing else.
* Malformed torque commands (and disturbances) sent over zenoh are dropped
  while the simulator keeps publishing joint states, in both clock modes.
* A disturbance sent over zenoh acts with the push law; flags are those of
  `dtp sim`; bad flags exit 2 with one line.
* Real time: `dtp up --realtime --sim python` with a scripted hold.

Every wait has a timeout; nothing asserts on speed.
"""

import json
import os
import queue
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from dtp_pysim import codec, harness
from dtp_pysim.keys import Keys
from dtp_pysim.peer import parser

ROOT = Path(__file__).resolve().parents[2]
DTP = ROOT / "target" / "release" / "dtp"
KEYS = Keys()

# Tolerances of the swap-in (Python sim vs the Rust core). Pinocchio and
# dtp-robot agree to ~1e-12 relative, so the runs differ by round-off only
# (measured: reference trace 1e-14 m, EE position 5e-16 m over 4 s).
TOL_TRACE_M = 1e-9  # reference and EE positions, every selector tick
TOL_FINAL_ERR_M = 1e-9
TOL_FORCE_N = 1e-6  # peak interaction force (~48 N)
TOL_COMPLETION_S = 0.0032  # one selector tick (3.125 ms)


def free_ports(n):
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def wait_until(pred, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module", autouse=True)
def dtp_binary():
    assert DTP.is_file(), f"{DTP} missing: run `cargo build --release -p dtp` (tests/run_all.sh does)"


# ------------------------------------------------------------------ flags


def test_accepts_every_flag_of_dtp_sim():
    r = subprocess.run([str(DTP), "sim", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    flags = set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*|-[a-z])\b", r.stdout)) - {"--help", "-h"}
    assert {"--params", "--time", "--until", "--wait-for", "--connect", "-e"} <= flags
    ours = set(parser()._option_string_actions)
    assert flags <= ours, flags - ours


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--time", "bogus"], "--time"),
        (["--until", "nan"], "--until"),
        (["--until", "x"], "--until"),
        (["--prefix", "a*"], "prefix"),
        (["--robot", ""], "robot"),
        (["--params", "/nonexistent.json"], "/nonexistent.json"),
        (["--cfg", "novalue"], "--cfg"),
        (["--mode", "boss"], "--mode"),
        (["sim", "--time", "bogus"], "--time"),  # `<exe> sim <flags>` as `dtp sim <flags>`
    ],
)
def test_bad_flags_exit_2_with_one_line(args, needle):
    r = subprocess.run([sys.executable, "-m", "dtp_pysim", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "params,needle",
    [
        ({"timing": {"dt": 0.002}}, "timing.dt"),
        ({"sim": {"substep": 2}}, "substep"),
        ({"sim": {"q0": [0, 0, 9, 0, 0, 0]}}, "q0[2]"),
        ({"simulator": {}}, "simulator"),
        ({"disturbances": [{"t_start": 1, "t_end": 0, "kind": {"hold": {"stiffness": 1, "damping": 1}}}]}, "disturbances[0].t_end"),
        ({"robot": {"tip": "nope"}}, "nope"),
    ],
)
def test_bad_params_exit_2_naming_the_field(tmp_path, params, needle):
    p = tmp_path / "params.json"
    p.write_text(json.dumps(params))
    r = subprocess.run(
        [sys.executable, "-m", "dtp_pysim", "--params", str(p)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr


def test_console_script_and_exit_at_until(tmp_path):
    """`dtp-pysim sim ...` runs like `dtp sim ...`; `--exit-at-until` prints the
    final joint state and exits 0 (here at once: until = 0)."""
    exe = Path(sys.executable).parent / "dtp-pysim"
    assert exe.is_file(), exe
    port = free_ports(1)[0]
    r = subprocess.run(
        [str(exe), "sim", "--mode", "peer", "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting",
         "--time", "sim", "--wait-for", "none", "--until", "0", "--exit-at-until", "--resend-ms", "50"],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stderr
    js = json.loads(r.stdout.strip().splitlines()[-1])
    assert js["seq"] == 0 and js["t"] == 0.0
    assert js["q"] == pytest.approx([0.0, -1.4, 2.0, -2.1707963267948966, -1.5707963267948966, 0.0])


def test_toml_and_json5_params_are_read(tmp_path):
    from dtp_pysim import params

    t = tmp_path / "p.toml"
    t.write_text('[timing]\ndt = 0.002\n[sim]\ndt = 0.002\nintegrator = "semi_implicit_euler"\n')
    p = params.load(t)
    assert p.sim.dt == 0.002 and p.sim.integrator == "semi_implicit_euler"
    j = tmp_path / "p.json5"
    j.write_text("{ // comment\n disturbances: [{t_start: 1, t_end: 2, kind: {push: {force: [1, 0, 0], ramp: 0}}}],}\n")
    assert params.load(j).disturbances[0].force == (1.0, 0.0, 0.0)


def test_the_sections_are_the_rust_parameter_files():
    """The parameter file `dtp scenario --print-params` writes (every section
    of the Rust `Params`) loads, and the Python sim knows no section it lacks."""
    from dtp_pysim import codec, params

    out = subprocess.run([str(DTP), "scenario", "interrupted", "--print-params"], capture_output=True, text=True, check=True)
    rust = json.loads(out.stdout)
    assert set(rust) == set(codec.parameter_default())
    assert params.Params.from_dict(rust).sim.dt == rust["sim"]["dt"]
    assert params.load(ROOT / "deploy" / "params" / "interrupted.json").sim.dt == rust["sim"]["dt"]


# ------------------------------------------------------ one sim, test drives


class SimProc:
    """The Python sim alone (``--wait-for none``), listening on a loopback
    port; the test's session connects to it."""

    def __init__(self, tmp_path, time_mode, extra=(), program=None):
        self.port = free_ports(1)[0]
        self.log = tmp_path / "pysim.log"
        f = open(self.log, "wb")
        program = program or [sys.executable, "-m", "dtp_pysim"]
        cmd = [*program, "--mode", "peer", "--listen", f"tcp/127.0.0.1:{self.port}"]
        cmd += ["--no-multicast-scouting", "--time", time_mode, "--wait-for", "none", "--exit-on-stdin-close", *extra]
        env = dict(os.environ, DTP_PYSIM_LOG="INFO")  # so a test can wait for what the sim did
        self.p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=f, stderr=subprocess.STDOUT, env=env)
        f.close()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.states = queue.Queue()
        self.sub = self.session.declare_subscriber(KEYS.joint_state(), self._on_js)
        self.on_js = None

    def _on_js(self, sample):
        m = codec.decode("JointState", sample.payload.to_bytes())
        self.states.put(m)
        if self.on_js is not None:
            self.on_js(m)

    def put(self, key, payload):
        self.session.put(key, payload)

    def torque(self, seq, tau, t=0.0):
        self.put(KEYS.torque(), codec.encode("TorqueCommand", {"t": t, "seq": seq, "tau": tau}))

    def next_state(self, timeout=20.0, pred=lambda m: True):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            assert self.p.poll() is None, f"sim exited with {self.p.returncode}: {self.log.read_text()}"
            try:
                m = self.states.get(timeout=0.1)
            except queue.Empty:
                continue
            if pred(m):
                return m
        raise AssertionError(f"no matching joint state within {timeout} s; log:\n{self.log.read_text()}")

    def wait_log(self, needle, count=1, timeout=20.0):
        wait_until(
            lambda: self.log.read_text(errors="replace").count(needle) >= count,
            timeout,
            f"{count} x {needle!r} in the sim log",
        )

    def drain(self):
        while True:
            try:
                self.states.get_nowait()
            except queue.Empty:
                return

    def close(self):
        try:
            self.sub.undeclare()
            self.session.close()
        finally:
            self.p.stdin.close()
            try:
                rc = self.p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                rc = self.p.wait(timeout=10)
        return rc


MALFORMED = [
    b"{",
    b"\xff",
    b'{"schema":2,"t":0,"seq":0,"tau":[NaN,0,0,0,0,0]}',
    b'{"schema":2,"t":0,"seq":0,"tau":[null,0,0,0,0,0]}',
    b'{"schema":3,"t":0,"seq":0,"tau":[0,0,0,0,0,0]}',
    b'{"t":0,"seq":0,"tau":[0,0,0,0,0,0]}',
    b'{"schema":2,"t":0,"seq":-1,"tau":[0,0,0,0,0,0]}',
    b'{"schema":2,"t":0,"seq":0,"tau":[]}',
    b'{"schema":2,"t":0,"seq":0,"tau":"zero"}',
    b'{"schema":2,"t":0,"seq":0,"tau":[0,0,0,0,0,0],"extra":1}',
    b"[]",
    b"",
]


def test_malformed_torque_is_dropped_in_lockstep(tmp_path):
    s = SimProc(tmp_path, "sim", ["--resend-ms", "100"])
    try:
        js0 = s.next_state(pred=lambda m: m["seq"] == 0)
        for b in MALFORMED:
            s.put(KEYS.torque(), b)
        # Decodes, but the wrong length is refused by the core (6 joints).
        s.torque(0, [0.0] * 5)
        s.torque(0, [1e3] * 7)
        s.drain()
        # Still alive and still offering step 0 (re-published every 100 ms), not stepped.
        again = s.next_state(pred=lambda m: True)
        assert again["seq"] == 0 and again == js0
        # A good answer steps it.
        s.torque(0, [0.0] * 6)
        js1 = s.next_state(pred=lambda m: m["seq"] >= 1)
        assert js1["seq"] == 1 and js1["t"] == 0.001
        # An answer to an older step is ignored, so is one for this step
        # stamped with another time; the current one steps.
        s.torque(0, [0.0] * 6)
        s.torque(1, [0.0] * 6, t=0.5)
        s.torque(1, [0.0] * 6, t=0.001)
        assert s.next_state(pred=lambda m: m["seq"] >= 2)["seq"] == 2
    finally:
        assert s.close() == 0
    log = s.log.read_text()
    assert log.count("dropped a malformed TorqueCommand") == len(MALFORMED), log
    assert log.count("sim step refused the torque") == 2, log
    assert "Traceback" not in log


def test_malformed_torque_is_dropped_in_real_time(tmp_path):
    s = SimProc(tmp_path, "wall", ["--epoch", "0"])
    try:
        first = s.next_state()
        # Real time: stamped with the wall clock (unix time - epoch).
        assert abs(first["t"] - time.time()) < 30.0
        for b in MALFORMED:
            s.put(KEYS.torque(), b)
        s.torque(0, [0.0] * 5)
        mark = s.next_state()["seq"]
        later = s.next_state(pred=lambda m: m["seq"] >= mark + 50)
        assert later["t"] > first["t"]
    finally:
        assert s.close() == 0
    log = s.log.read_text()
    assert log.count("dropped a malformed TorqueCommand") == len(MALFORMED), log
    assert "Traceback" not in log


def test_the_rust_sim_also_survives_bad_torques_in_real_time(tmp_path):
    # The same abuse against `dtp sim`: a wrong-length torque used to stall its
    # wall-clock loop for good (the core refused every later step).
    s = SimProc(tmp_path, "wall", ["--epoch", "0"], program=[str(DTP), "sim"])
    try:
        s.next_state()
        for b in MALFORMED:
            s.put(KEYS.torque(), b)
        s.torque(0, [0.0] * 5)
        mark = s.next_state()["seq"]
        assert s.next_state(pred=lambda m: m["seq"] >= mark + 200)["seq"] >= mark + 200
    finally:
        assert s.close() == 0


def test_disturbance_over_zenoh_pushes_with_its_ramp(tmp_path):
    s = SimProc(tmp_path, "sim", ["--resend-ms", "200", "--until", "0.05"])
    force = [3.0, -2.0, 6.0]
    try:
        s.next_state(pred=lambda m: m["seq"] == 0)
        bad = [
            b'{"schema":2,"t_start":0,"t_end":1,"kind":{"push":{"force":[1,0,0],"ramp":-1}}}',
            b'{"schema":2,"t_start":0,"t_end":1,"kind":{"pull":{}}}',
        ]
        for b in bad:
            s.put(KEYS.disturbance(), b)
        # Decodes (t_end >= t_start) but the core wants t_end > t_start: refused.
        s.put(KEYS.disturbance(), codec.encode("Disturbance", {"t_start": 0.0, "t_end": 0.0, "kind": {"push": {"force": [9.0, 9.0, 9.0], "ramp": 0.0}}}))
        push = {"t_start": 0.010, "t_end": 0.030, "kind": {"push": {"force": force, "ramp": 0.010}}}
        s.put(KEYS.disturbance(), codec.encode("Disturbance", push))
        # No reply exists: wait until the sim has handled all four.
        s.wait_log("dropped a malformed Disturbance", 2)
        s.wait_log("disturbance refused")
        s.wait_log("disturbance added")
        s.on_js = lambda m: m["seq"] < 50 and s.torque(m["seq"], [0.0] * 6, m["t"])
        s.torque(0, [0.0] * 6)
        seen = {}
        while 50 not in seen:
            m = s.next_state()
            seen[m["seq"]] = m
    finally:
        s.on_js = None
        assert s.close() == 0
    for k in range(1, 51):
        t = k * 0.001
        f = seen[k]["interaction_force"]
        if 0.010 - 1e-9 <= t < 0.030 - 1e-9:
            factor = min(1.0, (t - 0.010) / 0.010)
            assert f == pytest.approx([factor * x for x in force], abs=1e-12), (k, f)
        else:
            assert f == [0.0, 0.0, 0.0], (k, f)
    log = s.log.read_text()
    assert log.count("dropped a malformed Disturbance") == 2, log
    assert log.count("disturbance refused") == 1, log


# ---------------------------------------------------------------- swap-in


@pytest.fixture(scope="module")
def in_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("inproc")
    r = subprocess.run(
        [str(DTP), "scenario", "interrupted", "--plant", "arm", "--out", str(out), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "summary.json").read_text()), harness.read_trace_csv(out / "trace.csv")


def max_diff(rows, ref_rows, field):
    return max(max(abs(x - y) for x, y in zip(a[field], b[field])) for a, b in zip(rows, ref_rows))


def test_swap_in_python_sim_matches_the_in_process_run(in_process, tmp_path):
    _, summary, ref_rows = in_process
    run = harness.up("python", tmp_path / "up", timeout=300.0)
    rows, ours = run.rows, run.summary
    # Lockstep: the trace is rebuilt on the same schedule, tick for tick.
    assert [r["t"] for r in rows] == [r["t"] for r in ref_rows]
    assert [r["locked"] for r in rows] == [r["locked"] for r in ref_rows]
    d_ref, d_p, d_f = (max_diff(rows, ref_rows, k) for k in ("ref_p", "p", "force"))
    print(f"\npython sim vs in-process: reference {d_ref:.2e} m, EE {d_p:.2e} m, force {d_f:.2e} N; "
          f"completion {ours['completion_time_s']} vs {summary['completion_time_s']} s; "
          f"dtp up {run.wall_s:.1f} s wall; sim loop {harness.sim_loop_stats(run.out)}")
    assert d_ref <= TOL_TRACE_M and d_p <= TOL_TRACE_M
    assert ours["reached"] and summary["reached"]
    assert abs(ours["completion_time_s"] - summary["completion_time_s"]) <= TOL_COMPLETION_S
    assert abs(ours["final_position_error_m"] - summary["final_position_error_m"]) <= TOL_FINAL_ERR_M
    assert abs(ours["max_interaction_force_n"] - summary["max_interaction_force_n"]) <= TOL_FORCE_N
    assert summary["max_interaction_force_n"] > 10.0  # the hold did push back
    # The MPC saw the same run: as many solved and locked runs.
    for k in ("mpc_runs", "locked_runs", "infeasible_runs", "selector_ticks"):
        assert ours[k] == summary[k], k
    assert summary["mpc_runs"] > 0 and summary["locked_runs"] > 0
    # It was the Python sim that ran (its own account of the lockstep loop).
    stats = harness.sim_loop_stats(run.out)
    assert stats and stats["steps"] == round(25.0 / 0.001) and stats["refused"] == 0, stats


def test_swap_in_rust_sim_is_bit_for_bit(in_process, tmp_path):
    ref_dir, summary, _ = in_process
    run = harness.up("rust", tmp_path / "up", timeout=300.0)
    assert run.summary == summary
    for f in ("trace.csv", "mpc_runs.csv", "horizons.json"):
        assert (run.out / f).read_bytes() == (ref_dir / f).read_bytes(), f
    # The real-time test starts from this file: it must still be the
    # built-in scenario's parameters (as `dtp up` wrote them for this run).
    used = json.loads((run.out / "params.json").read_text())
    written = harness.interrupted_params()
    for p in (used, written):
        p["robot"].pop("urdf")
    assert used == written, "deploy/params/interrupted.json differs from the built-in interrupted scenario"


def test_swap_in_runs_in_real_time(tmp_path):
    """`dtp up --realtime --sim python` with the hold moved to t = 3 s of the
    active clock (since the launch). Checks semantics only (no speed):
    selector ticks stamped on the active clock, the arm moving toward the
    goal until the hold, and the holder pushing back from its start."""
    hold_at = 3.5
    params = harness.interrupted_params()
    params["disturbances"][0]["t_start"] = hold_at
    # The Python runtime's own jitter (the GIL, 1 kHz paced by sleep) makes
    # late commands common on a loaded host, and the sim's deadline and
    # silence monitors would stop the arm, each stop holding the reference
    # for 0.5 s after it (tests/python/test_pysim_safety.py and
    # tests/safety_faults.rs test those): loosened here, this test is about
    # the clocks and the loop (on a loaded host a few 20 ms silences early
    # on would keep the arm from ever moving).
    params.setdefault("safety", {}).setdefault("sim", {}).update(
        command_deadline=0.01, max_late=30, torque_timeout=0.1
    )
    # Its loop holds each torque a few ms: a softer wrist than Table I's
    # 150 N·m/rad, or the tool axis goes unstable (components/pysim/README.md).
    params["controller"]["stiffness"][3:] = [25.0] * 3
    run = harness.up("python", tmp_path / "up", realtime=True, until=hold_at + 2.0, params=params, timeout=180.0)
    rows, summary = run.rows, run.summary
    stops = [line for line in (run.out / "sim.log").read_text(errors="replace").splitlines() if "stopped:" in line]
    assert len(rows) > 500, len(rows)  # 320 Hz for ~5 s
    ts = [r["t"] for r in rows]
    assert all(b > a for a, b in zip(ts, ts[1:]))  # strictly increasing active time
    assert 0.0 < ts[0] < hold_at - 0.5, f"first tick at {ts[0]} s after the launch: too late to see motion before the hold"
    assert ts[-1] > hold_at + 0.5, f"last tick at {ts[-1]} s"
    start = rows[0]["p"]
    toward = [t - s for t, s in zip(summary["target"], summary["start"])]
    p = [r for r in rows if r["t"] <= hold_at][-1]["p"]
    along = sum((a - b) * t for a, b, t in zip(p, start, toward)) / sum(t * t for t in toward) ** 0.5
    # ~1 cm per second of motion: the controller's torques arrive.
    assert along > 1e-3, f"{along} m toward the goal from {ts[0]:.3f} s to the hold; the sim's stops: {stops}"
    norm = lambda v: sum(x * x for x in v) ** 0.5  # noqa: E731
    assert all(r["force"] == [0.0, 0.0, 0.0] for r in rows if r["t"] < hold_at - 1e-9)
    assert max(norm(r["force"]) for r in rows if r["t"] >= hold_at + 0.01) > 1.0
    assert summary["mpc_runs"] > 0 and summary["horizons"] > 0
    stats = harness.sim_loop_stats(run.out)
    print(f"\nreal time: {len(rows)} ticks, {summary['mpc_runs']} MPC runs; sim loop {stats}")
    assert stats and stats["steps"] > 500 and stats["refused"] == 0, stats
