"""Cross-checks `dtp robot` against Pinocchio on the same URDFs.

For each chain (base -> tip) Pinocchio builds the full model from the URDF
and a reduced model that locks every joint not on the base -> tip path at its
neutral (zero) position, which is exactly the model dtp-robot extracts: frozen
branches and fixed children are lumped into the body they hang from. At random
states we compare M (CRBA), g, nle, the observer's p = M v and Cᵀ v, qdd (ABA), the tip pose and the tip
Jacobian (LOCAL_WORLD_ALIGNED at the tip frame) rotated into the base frame;
gravity is given to dtp in the base frame.
"""

import json
import math
import site
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

ROOT = Path(__file__).resolve().parents[2]
DTP = ROOT / "target" / "release" / "dtp"
ARM6 = ROOT / "urdf" / "dtp_arm6.urdf"
RTOL = 1e-9
N_STATES = 8


def erd_robots() -> Path:
    """example-robot-data's robots directory (installed by pip, not committed)."""
    roots = list(sys.path) + site.getsitepackages()
    for r in roots:
        p = Path(r) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if p.is_dir():
            return p
    raise FileNotFoundError("example-robot-data robots directory not found (pip install example-robot-data)")


def dtp_robot(urdf, base, tip, state=None, gravity=None, info=False):
    cmd = [str(DTP), "robot", "--urdf", str(urdf), "--base", base, "--tip", tip]
    if gravity is not None:
        cmd.append("--gravity=" + ",".join(repr(float(g)) for g in gravity))
    if info:
        cmd.append("--info")
    r = subprocess.run(cmd, input="" if state is None else json.dumps(state), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"dtp robot failed ({r.returncode}): {r.stderr}"
    return json.loads(r.stdout)


class PinChain:
    """Pinocchio reduced model of the chain base -> tip."""

    def __init__(self, urdf, base, tip):
        full = pin.buildModelFromUrdf(str(urdf))
        self.base_f_full = full.getFrameId(base, pin.BODY)
        self.tip_f_full = full.getFrameId(tip, pin.BODY)
        assert self.base_f_full < len(full.frames) and self.tip_f_full < len(full.frames)
        jb = full.frames[self.base_f_full].parentJoint
        j = full.frames[self.tip_f_full].parentJoint
        path = []
        while j != jb:
            assert j != 0, f"{tip} is not below {base}"
            path.append(j)
            j = full.parents[j]
        keep = set(path)
        lock = [i for i in range(1, full.njoints) if i not in keep]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        self.base_f = self.model.getFrameId(base, pin.BODY)
        self.tip_f = self.model.getFrameId(tip, pin.BODY)
        self.names = [self.model.names[i] for i in range(1, self.model.njoints)]

    def q_pin(self, q):
        """dtp joint angles -> Pinocchio configuration (continuous joints are (cos, sin))."""
        out = []
        for i, qi in enumerate(q):
            nq = self.model.joints[i + 1].nq
            if nq == 1:
                out.append(qi)
            elif nq == 2:
                out += [math.cos(qi), math.sin(qi)]
            else:
                raise ValueError(f"joint {self.names[i]}: nq {nq}")
        return np.array(out)

    def base_placement(self):
        q0 = pin.neutral(self.model)
        pin.framesForwardKinematics(self.model, self.data, q0)
        return self.data.oMf[self.base_f].copy()

    def reference(self, q, v, tau):
        m, d = self.model, self.data
        qp = self.q_pin(q)
        v, tau = np.asarray(v, float), np.asarray(tau, float)
        M = pin.crba(m, d, qp).copy()
        M = np.triu(M) + np.triu(M, 1).T
        g = pin.computeGeneralizedGravity(m, d, qp).copy()
        nle = pin.nonLinearEffects(m, d, qp, v).copy()
        # Pinocchio's C is the Christoffel one (Ṁ = C + Cᵀ), as the observer's.
        C = pin.computeCoriolisMatrix(m, d, qp, v).copy()
        qdd = pin.aba(m, d, qp, v, tau).copy()
        pin.framesForwardKinematics(m, d, qp)
        oMb, oMt = d.oMf[self.base_f], d.oMf[self.tip_f]
        bMt = oMb.actInv(oMt)
        J = pin.computeFrameJacobian(m, d, qp, self.tip_f, pin.LOCAL_WORLD_ALIGNED)
        R = oMb.rotation
        J = np.vstack([R.T @ J[:3], R.T @ J[3:]])
        return dict(M=M, g=g, nle=nle, p=M @ v, Ct_v=C.T @ v, qdd=qdd, pos=bMt.translation.copy(), R=bMt.rotation.copy(), J=J)


def quat_xyzw_to_R(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def assert_close(ours, ref, what):
    ours, ref = np.asarray(ours, float), np.asarray(ref, float)
    assert ours.shape == ref.shape, f"{what}: shape {ours.shape} vs {ref.shape}"
    atol = RTOL * (1.0 + np.abs(ref).max())
    np.testing.assert_allclose(ours, ref, rtol=RTOL, atol=atol, err_msg=what)


def random_state(rng, joints):
    q, v, tau = [], [], []
    for j in joints:
        lo = j["lower"] if j["lower"] is not None else -math.pi
        hi = j["upper"] if j["upper"] is not None else math.pi
        lo, hi = max(lo, -math.pi), min(hi, math.pi)
        q.append(rng.uniform(lo, hi))
        v.append(rng.uniform(-2.0, 2.0))
        tau.append(rng.uniform(-0.2, 0.2) * max(j["effort_limit"], 1.0))
    return q, v, tau


def cases():
    robots = erd_robots()
    return [
        ("dtp_arm6", ARM6, "base_link", "tool0", 6),
        ("ur5", robots / "ur_description" / "urdf" / "ur5_robot.urdf", "base_link", "tool0", 6),
        # CENTAURO's left arm (j_arm1_1..6) from the torso to the end-effector
        # tip; the tip hangs off arm1_6 through fixed joints, arm1_8 is a fixed
        # side branch that is lumped into arm1_6.
        ("centauro_left_arm", robots / "centauro_description" / "urdf" / "centauro.urdf", "torso_2", "ball1_tip", 6),
        # From the pelvis (URDF root): torso_yaw + left arm; the right arm and
        # the head sensors are revolute branches frozen at zero and lumped
        # into the torso.
        # A base inside the arm, rotated w.r.t. the URDF root: everything
        # above it is frozen; gravity, pose and Jacobian go into its frame.
        ("centauro_arm1_1_to_tip", robots / "centauro_description" / "urdf" / "centauro.urdf", "arm1_1", "ball1_tip", 5),
        ("ur5_upper_arm_to_tool0", robots / "ur_description" / "urdf" / "ur5_robot.urdf", "upper_arm_link", "tool0", 4),
        ("centauro_pelvis_left_arm", robots / "centauro_description" / "urdf" / "centauro.urdf", "pelvis", "arm1_6", 7),
    ]


@pytest.fixture(scope="module", autouse=True)
def dtp_binary():
    assert DTP.is_file(), f"{DTP} missing: run `cargo build --release -p dtp` (tests/run_all.sh does)"


@pytest.mark.parametrize("name,urdf,base,tip,dof", cases(), ids=[c[0] for c in cases()])
def test_against_pinocchio(name, urdf, base, tip, dof):
    assert Path(urdf).is_file(), urdf
    ref = PinChain(urdf, base, tip)
    g_world = ref.model.gravity.linear.copy()
    g_base = ref.base_placement().rotation.T @ g_world
    info = dtp_robot(urdf, base, tip, gravity=g_base, info=True)
    assert info["dof"] == dof
    assert [j["name"] for j in info["joints"]] == ref.names
    # joint limits read from the URDF, as Pinocchio reads them
    for i, j in enumerate(info["joints"]):
        if j["kind"] != "continuous":
            assert j["lower"] == pytest.approx(ref.model.lowerPositionLimit[ref.model.idx_qs[i + 1]], abs=1e-12)
            assert j["upper"] == pytest.approx(ref.model.upperPositionLimit[ref.model.idx_qs[i + 1]], abs=1e-12)
        assert j["velocity_limit"] == pytest.approx(ref.model.velocityLimit[i], abs=1e-12)
        assert j["effort_limit"] == pytest.approx(ref.model.effortLimit[i], abs=1e-12)
    # total moving mass equals Pinocchio's (lumping of fixed/frozen links)
    pin_mass = sum(ref.model.inertias[i].mass for i in range(1, ref.model.njoints))
    assert sum(link["mass"] for link in info["links"]) == pytest.approx(pin_mass, rel=1e-12)

    rng = np.random.default_rng(20240613)
    for k in range(N_STATES):
        q, v, tau = random_state(rng, info["joints"])
        if k == 0:
            v, tau = [0.0] * dof, [0.0] * dof
        ours = dtp_robot(urdf, base, tip, {"q": q, "v": v, "tau": tau}, gravity=g_base)
        r = ref.reference(q, v, tau)
        tag = f"{name} state {k}"
        assert_close(ours["M"], r["M"], f"{tag}: M")
        assert_close(ours["g"], r["g"], f"{tag}: g")
        assert_close(ours["nle"], r["nle"], f"{tag}: nle")
        assert_close(ours["qdd"], r["qdd"], f"{tag}: qdd")
        assert_close(ours["p"], r["p"], f"{tag}: p = M v")
        assert_close(ours["Ct_v"], r["Ct_v"], f"{tag}: Cᵀ v")
        assert_close(ours["ee_pose"]["translation"], r["pos"], f"{tag}: tip position")
        quat = np.array(ours["ee_pose"]["quaternion_xyzw"])
        assert abs(np.linalg.norm(quat) - 1.0) < 1e-12
        assert_close(quat_xyzw_to_R(quat), r["R"], f"{tag}: tip rotation")
        assert_close(ours["J"], r["J"], f"{tag}: J")


def test_defaults_are_the_shipped_arm():
    r = subprocess.run([str(DTP), "robot"], input='{"q": [0, -1.4, 2.0, -2.17, -1.57, 0]}', capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    ref = PinChain(ARM6, "base_link", "tool0").reference([0, -1.4, 2.0, -2.17, -1.57, 0], [0.0] * 6, [0.0] * 6)
    assert_close(out["g"], ref["g"], "default g")


@pytest.mark.parametrize(
    "args,stdin,needle",
    [
        ([], "{", "invalid JSON"),
        ([], '{"q": [0, 0]}', "q: got 2"),
        ([], '{"q": [0,0,0,0,0,0], "v": [0]}', "v: got 1"),
        ([], '{"q": [0,0,0,0,0,NaN]}', "invalid JSON"),
        (["--tip", "nope"], "", "unknown tip link 'nope'"),
        (["--base", "nope"], "", "unknown base link 'nope'"),
        (["--urdf", "/nonexistent.urdf"], "", "/nonexistent.urdf"),
        (["--gravity", "1,2"], "", "--gravity"),
    ],
)
def test_bad_input_exits_2_with_one_line(args, stdin, needle):
    r = subprocess.run([str(DTP), "robot", *args], input=stdin, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert needle in lines[0], lines[0]
    assert "panicked" not in r.stderr
