"""Shortest final time of `dtp plan` (`"tN": null`) against Ruckig 0.19.4.

Ruckig computes the time-optimal jerk-limited trajectory in continuous time,
synchronised so that every axis arrives together. Ours is the horizon QP of
the paper: 11 intervals, jerk linear on each, and (our extra requirement)
every limit held between the samples too. Any such trajectory is one Ruckig
could have chosen, so Ruckig's duration is a lower bound for ours; the gap is
the price of 11 knots.

* ~100 random point-to-point problems (fixed seeds), per-axis limits, half from
  rest and half from moving states that the limits can still brake
  (|v0 + a0|a0|/(2 j)| <= 0.95 v_max).
* Ours is never below Ruckig's by more than 0.5 %; the ratio ours/Ruckig is
  printed (min/median/max, from rest and moving) and bounded. From rest every
  case is feasible; from moving states a few long ones are not (counted).
* Every returned horizon is integrated densely (numpy, independent of the Rust
  check) and holds v, a, j and the terminal state.
* The closed-form lower bound the search starts from is a lower bound (below
  Ruckig), and exact from rest.
* Search cost (QP solves, solve time) is printed; nothing asserts on speed.

Run with `-s` to see the table.
"""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from ruckig import InputParameter, Result, Ruckig, Trajectory

ROOT = Path(__file__).resolve().parents[2]
DTP = ROOT / "target" / "release" / "dtp"

CASES_PER_KIND = 50
# Ours may undercut Ruckig only by round-off and the search tolerance (ours
# is rounded up, never down, so any undercut is a bug in one of the two).
UNDERCUT = 0.005
# Sane bounds on ours/Ruckig (measured: median 1.075 from rest and moving,
# max 1.145 from rest, 1.25 moving; see the printed table).
MAX_MEDIAN_RATIO = 1.10
MAX_RATIO_REST = 1.20
MAX_RATIO_MOVING = 1.35
# From moving states, some starts cannot be followed with 11 knots at all: on
# a long horizon the first interval is long, and the initial acceleration
# carries v past its limit inside it, where no sample bound reaches. Measured
# 7 of 50 (all needing >= 2.6 s), allowed up to 10.
MAX_INFEASIBLE_MOVING = 10
BOUND_TOL = 1e-6  # relative, as in the QP


def random_case(rng, moving):
    v = rng.uniform(0.1, 1.0, 3)
    a = rng.uniform(0.5, 10.0, 3)
    j = rng.uniform(5.0, 200.0, 3)
    p0 = rng.uniform(-0.5, 0.5, 3)
    target = rng.uniform(-0.5, 0.5, 3)
    v0 = np.zeros(3)
    a0 = np.zeros(3)
    if moving:
        for ax in range(3):
            while True:
                vv = rng.uniform(-0.9, 0.9) * v[ax]
                aa = rng.uniform(-0.9, 0.9) * a[ax]
                if abs(vv + aa * abs(aa) / (2 * j[ax])) <= 0.95 * v[ax]:
                    v0[ax], a0[ax] = vv, aa
                    break
    return dict(p0=p0, v0=v0, a0=a0, target=target, v=v, a=a, j=j)


def ruckig_duration(c):
    inp = InputParameter(3)
    inp.current_position = list(c["p0"])
    inp.current_velocity = list(c["v0"])
    inp.current_acceleration = list(c["a0"])
    inp.target_position = list(c["target"])
    inp.target_velocity = [0.0] * 3
    inp.target_acceleration = [0.0] * 3
    inp.max_velocity = list(c["v"])
    inp.max_acceleration = list(c["a"])
    inp.max_jerk = list(c["j"])
    traj = Trajectory(3)
    res = Ruckig(3).calculate(inp, traj)
    assert res == Result.Working, res
    return traj.duration


def problem(c, t0, k):
    x0 = []
    for ax in range(3):
        x0 += [c["p0"][ax], c["v0"][ax], c["a0"][ax]]
    return {
        "id": k,
        "x0": x0,
        "t0": t0,
        "tN": None,
        "target": list(c["target"]),
        "v_max": list(c["v"]),
        "a_max": list(c["a"]),
        "j_max": list(c["j"]),
    }


def dense_check(ans, c, per_interval=400):
    """Integrates the horizon exactly on a dense grid; returns the worst
    relative excess over v, a, j limits and the terminal error."""
    t = np.array(ans["t"])
    x = np.array(ans["x"])
    u = np.array(ans["u"])
    worst = 0.0
    for i in range(len(t) - 1):
        h = t[i + 1] - t[i]
        s = np.linspace(0.0, h, per_interval + 1)
        for ax in range(3):
            p, v, a = x[i, 3 * ax : 3 * ax + 3]
            j0 = u[i, ax]
            dj = (u[i + 1, ax] - j0) / h
            acc = a + j0 * s + dj * s**2 / 2
            vel = v + a * s + j0 * s**2 / 2 + dj * s**3 / 6
            jerk = j0 + dj * s
            for vals, lim in ((vel, c["v"][ax]), (acc, c["a"][ax]), (jerk, c["j"][ax])):
                worst = max(worst, (np.abs(vals).max() - lim - 1e-9) / lim)
    end = x[-1]
    terminal = max(
        max(abs(end[3 * ax] - c["target"][ax]), abs(end[3 * ax + 1]), abs(end[3 * ax + 2]))
        for ax in range(3)
    )
    return worst, terminal


def run_plan(problems):
    text = "".join(json.dumps(p) + "\n" for p in problems)
    r = subprocess.run([str(DTP), "plan"], input=text, capture_output=True, text=True, timeout=900)
    answers = [json.loads(line) for line in r.stdout.splitlines()]
    return r.returncode, answers, r.stderr


@pytest.fixture(scope="module")
def results():
    assert DTP.is_file(), f"{DTP} missing: run `cargo build --release -p dtp` (tests/run_all.sh does)"
    out = {}
    for kind, seed in (("rest", 20240601), ("moving", 20240602)):
        rng = np.random.default_rng(seed)
        cases = [random_case(rng, kind == "moving") for _ in range(CASES_PER_KIND)]
        t0 = 3.0
        code, answers, err = run_plan([problem(c, t0, k) for k, c in enumerate(cases)])
        assert code == 0, err
        assert [a["id"] for a in answers] == list(range(len(cases)))
        out[kind] = [(c, ruckig_duration(c), a, t0) for c, a in zip(cases, answers)]
    return out


def summary(kind, rows):
    ok = [(c, rk, a, t0) for c, rk, a, t0 in rows if a["feasible"]]
    ratios = np.array([(a["tN"] - t0) / rk for c, rk, a, t0 in ok])
    solves = np.array([a["solves"] for _, _, a, _ in ok])
    us = np.array([a["solve_us"] for _, _, a, _ in ok])
    print(
        f"\n{kind:>6}: {len(ok)}/{len(rows)} feasible; ours/Ruckig min {ratios.min():.4f} "
        f"median {np.median(ratios):.4f} max {ratios.max():.4f}; solves p50 {np.percentile(solves, 50):.0f} "
        f"p99 {np.percentile(solves, 99):.0f}; solve_us p50 {np.percentile(us, 50):.0f} "
        f"p99 {np.percentile(us, 99):.0f}"
    )
    return ok, ratios


@pytest.mark.parametrize("kind", ["rest", "moving"])
def test_never_faster_than_ruckig_and_not_far_above(results, kind):
    rows = results[kind]
    ok, ratios = summary(kind, rows)
    infeasible = [a for _, _, a, _ in rows if not a["feasible"]]
    for a in infeasible:
        assert a["status"] == "no_feasible_time", a
        print(f"        not feasible with 11 knots: id {a['id']}: {a['reason']}")
    if kind == "rest":
        assert not infeasible
    else:
        assert len(infeasible) <= MAX_INFEASIBLE_MOVING
    assert ratios.min() >= 1.0 - UNDERCUT
    assert np.median(ratios) <= MAX_MEDIAN_RATIO
    assert ratios.max() <= (MAX_RATIO_REST if kind == "rest" else MAX_RATIO_MOVING)


@pytest.mark.parametrize("kind", ["rest", "moving"])
def test_horizons_hold_every_limit_between_the_samples(results, kind):
    for c, _, a, t0 in results[kind]:
        if not a["feasible"]:
            continue
        assert len(a["t"]) == 12 and a["t"][0] == t0 and a["t"][-1] == a["tN"]
        worst, terminal = dense_check(a, c)
        assert worst <= BOUND_TOL, (a["id"], worst)
        assert terminal < 1e-5, (a["id"], terminal)
        assert a["method"] in ("clarabel", "equality_kkt", "active_set")


@pytest.mark.parametrize("kind", ["rest", "moving"])
def test_the_search_lower_bound_is_below_ruckig_and_exact_from_rest(results, kind):
    for c, rk, a, t0 in results[kind]:
        if not a["feasible"]:
            continue
        lb = a["lower_bound"]
        assert lb <= rk * (1 + 1e-9), (a["id"], lb, rk)
        if kind == "rest":
            # Rest to rest, each axis can be slowed at will: the synchronised
            # time is the slowest axis' S-curve, which the bound computes.
            assert abs(lb - rk) <= 1e-6 * rk, (a["id"], lb, rk)
