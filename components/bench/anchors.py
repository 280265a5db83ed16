"""Python anchors of `dtp-bench`: the same work through the tools a user would
otherwise pick, timed in the same run as dtp's own figures.

Reads one JSON job (a file path as the only argument), prints one JSON object.
The job, written by `dtp-bench`:

- ``qp_sets``: ``[{"name", "horizons": [[axis QP × 3], …]}]``: every horizon
  as the three per-axis QPs dtp's planner builds (``HorizonSolver::export_qps``:
  P, q, A, b in CSC, a zero cone then a nonnegative cone), and ``settings``
  (dtp's Clarabel settings);
- ``qp_passes``, ``cvxpy_passes``, ``cold_passes``: how many times to solve every horizon;
- ``urdf``, ``states``: the arm and the states to time ``pin.aba`` / ``pin.crba`` at,
  ``dyn_calls``.

Only solves and dynamics calls are timed (``time.perf_counter_ns`` around
each), never building the matrices. A horizon's time is the sum over its three
axes, as dtp's. A missing module is reported as ``{"skipped": reason}``.
"""

import json
import sys
import time


def summary(us):
    us = sorted(us)
    if not us:
        return None
    at = lambda q: us[min(len(us) - 1, round((len(us) - 1) * q))]
    return {"n": len(us), "p50": at(0.5), "p99": at(0.99), "max": us[-1]}


def scipy_csc(sp, c):
    return sp.csc_matrix((c["nzval"], c["rowval"], c["colptr"]), shape=(c["m"], c["n"]))


def clarabel_rows(job):
    try:
        import clarabel
        import numpy as np
        import scipy.sparse as sp
    except ImportError as e:
        return {"skipped": f"python module missing: {e.name} (pip install clarabel)"}
    st = job["settings"]

    def settings():
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False
        s.input_sparse_dropzeros = False
        s.max_iter = st["max_iter"]
        s.iterative_refinement_enable = st["iterative_refinement_enable"]
        s.tol_gap_abs = st["tol"]
        s.tol_gap_rel = st["tol"]
        s.tol_feas = st["tol"]
        return s

    can_update = hasattr(clarabel.DefaultSolver, "update")
    out = {"version": getattr(clarabel, "__version__", "?"), "warm_is_update": can_update}
    for qs in job["qp_sets"]:
        # Matrices built once, before any timing.
        hs = [
            [
                (scipy_csc(sp, a["p"]), np.array(a["q"]), scipy_csc(sp, a["a"]), np.array(a["b"]),
                 [clarabel.ZeroConeT(a["n_zero"]), clarabel.NonnegativeConeT(a["n_nonneg"])],
                 np.array(a["p"]["nzval"]))
                for a in h
            ]
            for h in qs["horizons"]
        ]
        sset = settings()
        cold, warm, unsolved = [], [], 0
        for _ in range(job["cold_passes"]):
            for h in hs:
                t = 0
                for P, q, A, b, cones, _pv in h:
                    t0 = time.perf_counter_ns()
                    s = clarabel.DefaultSolver(P, q, A, b, cones, sset)
                    sol = s.solve()
                    t += time.perf_counter_ns() - t0
                    unsolved += str(sol.status) != "Solved"
                cold.append(t / 1e3)
        # Warm: one solver per axis built once per set; each horizon updates
        # P's values, q and b in place and solves (as dtp's Clarabel path).
        if can_update:
            solvers = [clarabel.DefaultSolver(*hs[0][ax][:5], sset) for ax in range(3)]
            for _ in range(job["qp_passes"]):
                for h in hs:
                    t = 0
                    for ax, (_P, q, _A, b, _c, pv) in enumerate(h):
                        s = solvers[ax]
                        t0 = time.perf_counter_ns()
                        s.update(P=pv, q=q, b=b)
                        sol = s.solve()
                        t += time.perf_counter_ns() - t0
                        unsolved += str(sol.status) != "Solved"
                    warm.append(t / 1e3)
        out[qs["name"]] = {
            "cold": summary(cold),
            "warm": summary(warm) if can_update else None,
            "unsolved": unsolved,
        }
    return out


def cvxpy_rows(job):
    try:
        import cvxpy as cp
        import numpy as np
        import scipy.sparse as sp
    except ImportError as e:
        return {"skipped": f"python module missing: {e.name} (pip install cvxpy)"}
    out = {"version": cp.__version__}
    for qs in job["qp_sets"]:
        a0 = qs["horizons"][0][0]
        nv, nz = a0["n_vars"], a0["n_zero"]
        A = scipy_csc(sp, a0["a"])
        # One parametrised problem per set (A is the same for every horizon of
        # a set; P's diagonal, q and b change), built and canonicalised once.
        x = cp.Variable(nv)
        pd = cp.Parameter(nv, nonneg=True)
        q = cp.Parameter(nv)
        b = cp.Parameter(A.shape[0])
        prob = cp.Problem(
            cp.Minimize(0.5 * cp.sum(cp.multiply(pd, cp.square(x))) + q @ x),
            [A[:nz] @ x == b[:nz], A[nz:] @ x <= b[nz:]],
        )
        times, unsolved = [], 0
        for _ in range(job["cvxpy_passes"]):
            for h in qs["horizons"]:
                t = 0
                for a in h:
                    pd.value = np.array(a["p"]["nzval"])
                    q.value = np.array(a["q"])
                    b.value = np.array(a["b"])
                    t0 = time.perf_counter_ns()
                    prob.solve(solver=cp.CLARABEL)
                    t += time.perf_counter_ns() - t0
                    unsolved += prob.status != "optimal"
                times.append(t / 1e3)
        out[qs["name"]] = {"warm": summary(times), "unsolved": unsolved}
    return out


def pinocchio_rows(job):
    try:
        import numpy as np
        import pinocchio as pin
    except ImportError as e:
        return {"skipped": f"python module missing: {e.name} (pip install pin)"}
    model = pin.buildModelFromUrdf(job["urdf"])
    data = model.createData()
    out = {"version": pin.__version__, "nq": model.nq}
    if model.nq != len(job["states"][0]["q"]):
        return {"skipped": f"Pinocchio's model has nq {model.nq}, dtp's {len(job['states'][0]['q'])}"}
    states = [(np.array(s["q"]), np.array(s["qd"]), np.array(s["tau"])) for s in job["states"]]
    for name, call in (
        ("aba", lambda q, v, tau: pin.aba(model, data, q, v, tau)),
        ("crba", lambda q, v, tau: pin.crba(model, data, q)),
    ):
        times = []
        for k in range(job["dyn_calls"]):
            q, v, tau = states[k % len(states)]
            t0 = time.perf_counter_ns()
            call(q, v, tau)
            times.append((time.perf_counter_ns() - t0) / 1e3)
        out[name] = summary(times)
    q, v, tau = states[0]
    out["aba_first"] = pin.aba(model, data, q, v, tau).tolist()
    return out


def main():
    with open(sys.argv[1]) as f:
        job = json.load(f)
    out = {"python": sys.version.split()[0]}
    if job.get("qp_sets"):
        out["clarabel"] = clarabel_rows(job)
        out["cvxpy"] = cvxpy_rows(job)
    if job.get("urdf"):
        out["pinocchio"] = pinocchio_rows(job)
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
