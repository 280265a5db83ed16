"""Run the whole system with either simulator through ``dtp up`` and read
what it writes; used by the swap-in tests::

    python -m dtp_pysim.harness --sim python [--realtime] [--until 10]

``dtp up`` launches the four peers (``--sim python`` runs this package with
``--python``, here the running interpreter), observes the traffic and writes
``summary.json``, ``trace.csv``, ``mpc_runs.csv``, ``params.json`` and a log
per peer to ``--out``. This module only starts it and parses those files.
The Python sim, run with ``DTP_PYSIM_LOG=INFO``, logs its own step count and
pacing when it stops: :func:`sim_loop_stats` reads them from ``sim.log``.
"""

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[3]
DTP = REPO_ROOT / "target" / "release" / "dtp"
# The built-in `interrupted` scenario's peer parameters, written out.
INTERRUPTED_PARAMS = REPO_ROOT / "deploy" / "params" / "interrupted.json"


class RunError(RuntimeError):
    pass


@dataclass
class UpRun:
    out: Path
    summary: dict
    rows: list  # trace.csv, see read_trace_csv
    wall_s: float  # of the whole `dtp up`, start-up included


def up(sim="python", out=None, realtime=False, until=None, params=None, timeout=300.0, python=None) -> UpRun:
    """Runs ``dtp up`` (scenario ``interrupted``) and reads its outputs.
    ``params``: a parameter file, or a dict written to ``<out>/given-params.json``.
    Raises :class:`RunError` with ``dtp up``'s message (which names a dead
    or stalled peer) when it fails or times out."""
    if not DTP.is_file():
        raise RunError(f"{DTP} missing: run `cargo build --release -p dtp`")
    out = Path(out or tempfile.mkdtemp(prefix=f"dtp-up-{sim}-"))
    out.mkdir(parents=True, exist_ok=True)
    if isinstance(params, dict):
        path = out / "given-params.json"
        path.write_text(json.dumps(params, indent=2))
        params = path
    cmd = [str(DTP), "up", "--sim", sim, "--out", str(out), "--quiet", "--no-plots"]
    if sim == "python":
        cmd += ["--python", str(python or sys.executable)]
    if realtime:
        cmd.append("--realtime")
    if until is not None:
        cmd += ["--until", repr(float(until))]
    if params is not None:
        cmd += ["--params", str(params)]
    env = dict(os.environ, DTP_PYSIM_LOG=os.environ.get("DTP_PYSIM_LOG", "INFO"))
    start = time.monotonic()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise RunError(f"`{' '.join(cmd)}` did not finish within {timeout} s (logs in {out})") from None
    wall = time.monotonic() - start
    if r.returncode != 0:
        raise RunError(f"`{' '.join(cmd)}` exited with {r.returncode}:\n{r.stderr.strip()}")
    summary = json.loads((out / "summary.json").read_text())
    return UpRun(out, summary, read_trace_csv(out / "trace.csv"), wall)


def interrupted_params() -> dict:
    """The parameters of the built-in ``interrupted`` scenario, to modify and
    pass as ``params`` (``dtp up --params`` takes a full file)."""
    return json.loads(INTERRUPTED_PARAMS.read_text())


def read_trace_csv(path):
    """Rows of a ``trace.csv`` (``dtp scenario`` or ``dtp up``): one per
    selector tick, vectors as lists."""
    out = []
    with open(path) as f:
        for r in csv.DictReader(f):
            g = lambda *ks: [float(r[k]) for k in ks]  # noqa: E731
            out.append(
                dict(
                    t=float(r["t"]),
                    horizon_id=int(r["horizon_id"]),
                    locked=r["locked"] == "1",
                    t_cum=float(r["t_cum"]),
                    ref_p=g("ref_x", "ref_y", "ref_z"),
                    ref_v=g("ref_vx", "ref_vy", "ref_vz"),
                    ref_a=g("ref_ax", "ref_ay", "ref_az"),
                    p=g("x", "y", "z"),
                    v=g("vx", "vy", "vz"),
                    force=g("fx", "fy", "fz"),
                )
            )
    return out


_STOPPED = re.compile(
    r"stopped after (?P<steps>\d+) steps in (?P<wall>[0-9.]+) s wall \((?P<rate>[0-9.]+) steps/s\), "
    r"(?P<refused>\d+) refused, pace (?P<pace>\{.*\})"
)


def sim_loop_stats(out) -> dict:
    """The Python sim's own account of its loop (its last log line at INFO):
    steps, wall time, steps/s, refused torques and, on the wall clock, the
    pacing (``ticks``, ``late``: ran after their deadline, ``skipped``:
    deadlines dropped). Empty if the log has no such line (the Rust sim,
    or a sim that did not stop cleanly)."""
    try:
        text = (Path(out) / "sim.log").read_text(errors="replace")
    except OSError:
        return {}
    found = list(_STOPPED.finditer(text))
    if not found:
        return {}
    m = found[-1]
    return dict(
        steps=int(m["steps"]),
        wall_s=float(m["wall"]),
        steps_per_s=float(m["rate"]),
        refused=int(m["refused"]),
        **json.loads(m["pace"]),
    )


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m dtp_pysim.harness", description=__doc__.splitlines()[0])
    p.add_argument("--sim", choices=["python", "rust"], default="python")
    p.add_argument("--realtime", action="store_true")
    p.add_argument("--until", type=float)
    p.add_argument("--out")
    a = p.parse_args(argv)
    run = up(a.sim, a.out, realtime=a.realtime, until=a.until)
    keep = ("reached", "completion_time_s", "final_position_error_m", "max_interaction_force_n", "mpc_runs")
    report = dict(
        sim=a.sim,
        realtime=a.realtime,
        out=str(run.out),
        wall_s=run.wall_s,
        summary={k: run.summary.get(k) for k in keep},
        sim_loop=sim_loop_stats(run.out),
    )
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
