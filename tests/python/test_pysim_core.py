"""The Python simulator core (dtp_pysim.sim) against independent truth.

Truth is computed here from Pinocchio directly on a model built afresh from
the URDF (not through dtp_pysim's wrapper): a fine RK4 integration with
``pin.aba`` (200 substeps per step) with the force laws written out again,
the closed form of one linearly-implicit Euler step from ``pin.crba`` and
``pin.rnea``, and the tip placement from ``pin.framesForwardKinematics``.
"""

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from dtp_pysim import sim as S

ROOT = Path(__file__).resolve().parents[2]
ARM6 = ROOT / "urdf" / "dtp_arm6.urdf"
HOME = np.array(S.ARM6_HOME_Q)
EFFORT = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
FRICTION = 0.05


class Truth:
    """Pinocchio on the arm's URDF; base_link is the root, gravity -9.81 z."""

    def __init__(self):
        self.m = pin.buildModelFromUrdf(str(ARM6))
        self.d = self.m.createData()
        self.tip = self.m.getFrameId("tool0", pin.BODY)

    def tip_p_j(self, q):
        pin.framesForwardKinematics(self.m, self.d, q)
        p = self.d.oMf[self.tip].translation.copy()
        j = pin.computeFrameJacobian(self.m, self.d, q, self.tip, pin.LOCAL_WORLD_ALIGNED)[:3]
        return p, j

    def accel(self, q, v, tau, f_ext_of=None, t=0.0):
        tau_eff = tau - FRICTION * v
        if f_ext_of is not None:
            p, j = self.tip_p_j(q)
            tau_eff = tau_eff + j.T @ f_ext_of(t, p, j @ v)
        return pin.aba(self.m, self.d, q, v, tau_eff)

    def integrate(self, q, v, tau, t0, duration, f_ext_of=None, n=200):
        """Fine RK4 over ``duration`` with ``n`` substeps (``f_ext_of(t, p, pdot)``)."""
        h = duration / n
        for i in range(n):
            t = t0 + i * h
            a1 = self.accel(q, v, tau, f_ext_of, t)
            q2, v2 = q + h / 2 * v, v + h / 2 * a1
            a2 = self.accel(q2, v2, tau, f_ext_of, t + h / 2)
            q3, v3 = q + h / 2 * v2, v + h / 2 * a2
            a3 = self.accel(q3, v3, tau, f_ext_of, t + h / 2)
            q4, v4 = q + h * v3, v + h * a3
            a4 = self.accel(q4, v4, tau, f_ext_of, t + h)
            q, v = q + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        return q, v


@pytest.fixture(scope="module")
def truth():
    return Truth()


@pytest.fixture(scope="module")
def model():
    return S.load_arm6()


def new_sim(model, **kw):
    cfg = S.SimConfig(q0=list(HOME), **kw)
    return S.Sim(cfg, model)


def test_model_matches_urdf(model, truth):
    assert model.dof == 6
    assert [j.name for j in model.joints] == [truth.m.names[i] for i in range(1, 7)]
    np.testing.assert_array_equal([j.effort_limit for j in model.joints], EFFORT)
    assert model.joints[2].lower == pytest.approx(-3.14159265) and model.joints[2].upper == pytest.approx(3.14159265)
    # Home tip position of the arm's README / dtp_robot::arm6 docs.
    np.testing.assert_allclose(model.tip_position(HOME), [-0.4956, -0.1333, 0.2603], atol=1e-4)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_free_steps_match_fine_integration(model, truth, seed):
    rng = np.random.default_rng(seed)
    v0 = rng.uniform(-1.0, 1.0, 6)
    tau = rng.uniform(-0.3, 0.3, 6) * EFFORT
    s = S.Sim(S.SimConfig(q0=list(HOME), qd0=list(v0)), model)
    q, v = HOME.copy(), v0.copy()
    for k in range(50):
        js = s.step(tau)
        q, v = truth.integrate(q, v, tau, k * 0.001, 0.001, n=20)
        assert js.seq == k + 1 and js.t == (k + 1) * 0.001
    # RK4 at 1 ms (global error ~h^4) vs the fine solution: ~5e-9 rad after
    # 50 steps with these torques; a first-order scheme is off by ~1e-4.
    np.testing.assert_allclose(js.q, q, rtol=0, atol=1e-7)
    np.testing.assert_allclose(js.qd, v, rtol=0, atol=1e-5)
    np.testing.assert_allclose(js.tau, tau, rtol=0, atol=0)
    assert js.interaction_force == [0.0, 0.0, 0.0]


def test_one_step_is_classical_rk4(model, truth):
    """A step equals one classical RK4 step written out independently (to
    round-off), and is far closer to the fine solution than explicit Euler."""
    v0 = np.array([0.5, -0.4, 0.3, 0.8, -0.6, 1.0])
    tau = np.array([3.0, -2.0, 1.0, 0.5, -0.2, 0.1])
    s = S.Sim(S.SimConfig(q0=list(HOME), qd0=list(v0)), model)
    js = s.step(tau)
    q1, v1 = truth.integrate(HOME, v0, tau, 0.0, 0.001, n=1)
    np.testing.assert_allclose(js.q, q1, rtol=0, atol=1e-14)
    np.testing.assert_allclose(js.qd, v1, rtol=0, atol=1e-11)
    q, v = truth.integrate(HOME, v0, tau, 0.0, 0.001, n=200)
    a0 = truth.accel(HOME, v0, tau)
    euler_err = np.abs(v0 + 0.001 * a0 - v).max()
    err = np.abs(np.array(js.qd) - v).max()
    # The wrist friction pole B/I ~ 200 /s dominates the local error (~(λh)^5/120).
    assert err < 1e-3 * euler_err, (err, euler_err)


def test_hold_force_law_anchor_release_and_dynamics(model, truth):
    k_h, d_h = 20000.0, 400.0
    t_start, t_end = 0.010, 0.040
    tau = np.array([5.0, -20.0, 10.0, 1.0, -1.0, 0.5])  # pushes the tip away from the anchor
    s = new_sim(model)
    s.set_disturbances([S.Disturbance.hold(t_start, t_end, k_h, d_h)])
    q, v = HOME.copy(), np.zeros(6)
    anchor = None
    for k in range(60):
        t = k * 0.001
        on = t_start - 1e-9 <= t < t_end - 1e-9
        law = (lambda t_, p, pd: k_h * (anchor - p) - d_h * pd) if on else None
        js = s.step(tau)
        # The same RK4 step written out here (the force law too).
        q, v = truth.integrate(q, v, tau, t, 0.001, law, n=1)
        np.testing.assert_allclose(js.q, q, rtol=0, atol=1e-12, err_msg=f"step {k}")
        np.testing.assert_allclose(js.qd, v, rtol=0, atol=1e-9, err_msg=f"step {k}")
        # Interaction force of the state: the law evaluated at the state's time.
        t1 = (k + 1) * 0.001
        p, j = truth.tip_p_j(q)
        if t_start - 1e-9 <= t1 < t_end - 1e-9:
            if anchor is None:
                anchor = p  # the tip at the first state with t >= t_start
            expect = k_h * (anchor - p) - d_h * (j @ v)
            np.testing.assert_allclose(js.interaction_force, expect, rtol=1e-6, atol=1e-6)
            if t1 > t_start + 0.002:
                assert np.linalg.norm(expect) > 0.5  # the holder does work here
        else:
            assert js.interaction_force == [0.0, 0.0, 0.0], f"t = {t1}"
    np.testing.assert_allclose(s.hold_anchor(0), anchor, rtol=0, atol=1e-15)


def test_hold_of_the_orientation_moment_law_anchor_release_and_dynamics(model, truth):
    """A hold with rot_stiffness/rot_damping: M = K_r log3(R_a R^T) - D_r w
    through the angular rows of the Jacobian, against one RK4 step written
    out here with Pinocchio's frame Jacobian (all six rows)."""
    k_h, d_h, k_r, d_r = 20000.0, 400.0, 300.0, 0.3
    t_start, t_end = 0.010, 0.040
    tau = np.array([5.0, -20.0, 10.0, 1.0, -1.0, 0.5])  # twists the wrist too
    s = new_sim(model)
    s.set_disturbances([S.Disturbance.hold(t_start, t_end, k_h, d_h, k_r, d_r)])
    anchor = [None, None]  # position, rotation

    def pose6(q):
        pin.framesForwardKinematics(truth.m, truth.d, q)
        o = truth.d.oMf[truth.tip]
        j = pin.computeFrameJacobian(truth.m, truth.d, q, truth.tip, pin.LOCAL_WORLD_ALIGNED)
        return o.translation.copy(), o.rotation.copy(), j

    def accel(q, v):
        tau_eff = tau - FRICTION * v
        p, r, j = pose6(q)
        f = k_h * (anchor[0] - p) - d_h * (j[:3] @ v)
        m = k_r * pin.log3(anchor[1] @ r.T) - d_r * (j[3:] @ v)
        tau_eff = tau_eff + j[:3].T @ f + j[3:].T @ m
        return pin.aba(truth.m, truth.d, q, v, tau_eff)

    q, v = HOME.copy(), np.zeros(6)
    held = 0
    for k in range(60):
        t = k * 0.001
        on = t_start - 1e-9 <= t < t_end - 1e-9
        js = s.step(tau)
        h = 0.001
        step = accel if on else (lambda q_, v_: truth.accel(q_, v_, tau))
        a1 = step(q, v)
        q2, v2 = q + h / 2 * v, v + h / 2 * a1
        a2 = step(q2, v2)
        q3, v3 = q + h / 2 * v2, v + h / 2 * a2
        a3 = step(q3, v3)
        q4, v4 = q + h * v3, v + h * a3
        a4 = step(q4, v4)
        q, v = q + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        np.testing.assert_allclose(js.q, q, rtol=0, atol=1e-12, err_msg=f"step {k}")
        np.testing.assert_allclose(js.qd, v, rtol=0, atol=1e-9, err_msg=f"step {k}")
        t1 = (k + 1) * 0.001
        p, r, j = pose6(q)
        if t_start - 1e-9 <= t1 < t_end - 1e-9:
            if anchor[0] is None:
                anchor = [p, r]  # the pose at the first state with t >= t_start
            m = k_r * pin.log3(anchor[1] @ r.T) - d_r * (j[3:] @ v)
            np.testing.assert_allclose(js.interaction_torque, m, rtol=1e-6, atol=1e-9)
            held += np.linalg.norm(m) > 0.01
        else:
            assert js.interaction_torque == [0.0, 0.0, 0.0], f"t = {t1}"
    assert held > 20, "the holder resists the twist"
    np.testing.assert_allclose(s.hold_anchor_rotation(0), anchor[1], rtol=0, atol=1e-15)


def test_a_hold_without_rotational_gains_is_the_position_hold(model):
    runs = []
    for d in (S.Disturbance.hold(0.0, 1.0, 1000.0, 10.0), S.Disturbance.hold(0.0, 1.0, 1000.0, 10.0, 0.0, 0.0)):
        s = new_sim(model)
        s.set_disturbances([d])
        runs.append([s.step([1.0, -1.0, 0.5, 0.2, 0.1, 0.3]).to_msg() for _ in range(20)])
    assert runs[0] == runs[1]
    assert all(m["interaction_torque"] == [0.0, 0.0, 0.0] for m in runs[0])
    # The message form: absent or null gains are 0, given ones round-trip.
    m = {"t_start": 0.0, "t_end": 1.0, "kind": {"hold": {"stiffness": 1.0, "damping": 2.0, "rot_stiffness": None}}}
    assert S.Disturbance.from_msg(m).rot_stiffness == 0.0
    d = S.Disturbance.hold(0, 1, 1, 2, 3, 4)
    assert S.Disturbance.from_msg(d.to_msg()) == d


def test_push_ramp_and_end(model, truth):
    force = np.array([10.0, -5.0, 20.0])
    t_start, ramp, t_end = 0.005, 0.010, 0.030
    s = new_sim(model)
    s.set_disturbances([S.Disturbance.push(t_start, t_end, force, ramp)])
    q, v = HOME.copy(), np.zeros(6)
    tau = np.zeros(6)
    for k in range(40):
        t = k * 0.001
        on = t_start - 1e-9 <= t < t_end - 1e-9
        law = (lambda t_, p, pd: force * min(1.0, max(0.0, (t_ - t_start) / ramp))) if on else None
        js = s.step(tau)
        # The same RK4 step written out here (the force law too).
        q, v = truth.integrate(q, v, tau, t, 0.001, law, n=1)
        np.testing.assert_allclose(js.q, q, rtol=0, atol=1e-12, err_msg=f"step {k}")
        np.testing.assert_allclose(js.qd, v, rtol=0, atol=1e-9, err_msg=f"step {k}")
        t1 = (k + 1) * 0.001
        if t_start - 1e-9 <= t1 < t_end - 1e-9:
            factor = min(1.0, (t1 - t_start) / ramp)
            np.testing.assert_allclose(js.interaction_force, factor * force, rtol=0, atol=1e-12)
        else:
            assert js.interaction_force == [0.0, 0.0, 0.0]
    assert S.push_factor(0.0, 0.0) == 1.0 and S.push_factor(-1.0, 0.5) == 0.0 and S.push_factor(0.25, 0.5) == 0.5


def test_simultaneous_disturbances_add_up(model):
    s = new_sim(model)
    s.set_disturbances([S.Disturbance.push(0, 1, [1, 2, 3]), S.Disturbance.push(0, 1, [10, 20, 30])])
    np.testing.assert_allclose(s.state.interaction_force, [11, 22, 33])


def test_hold_added_while_active_anchors_now(model):
    s = new_sim(model)
    for _ in range(5):
        s.step([0.0] * 6)
    s.set_disturbances([S.Disturbance.hold(0.0, 1.0, 1000.0, 0.0)])
    np.testing.assert_allclose(s.hold_anchor(0), s.tip_position(), rtol=0, atol=0)
    np.testing.assert_allclose(s.state.interaction_force, [0, 0, 0], atol=1e-12)


def test_semi_implicit_euler_step_closed_form(model, truth):
    """One linearly-implicit Euler step: (M + hB) q'+ = M q' + h (tau - h(q, q')), q+ = q + h q'+."""
    v0 = np.array([0.3, -0.2, 0.5, -0.4, 0.1, 0.7])
    tau = np.array([1.0, -2.0, 3.0, 0.5, -0.5, 0.2])
    s = S.Sim(S.SimConfig(q0=list(HOME), qd0=list(v0), integrator="semi_implicit_euler"), model)
    js = s.step(tau)
    h = 0.001
    m = pin.crba(truth.m, truth.d, HOME)
    m = np.triu(m) + np.triu(m, 1).T
    nle = pin.rnea(truth.m, truth.d, HOME, v0, np.zeros(6))
    v1 = np.linalg.solve(m + h * FRICTION * np.eye(6), m @ v0 + h * (tau - nle))
    np.testing.assert_allclose(js.qd, v1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(js.q, HOME + h * v1, rtol=0, atol=1e-14)


def test_semi_implicit_euler_with_hold_closed_form(model, truth):
    k_h, d_h, h = 1e5, 300.0, 0.001
    v0 = np.array([0.3, -0.2, 0.5, -0.4, 0.1, 0.7])
    s = S.Sim(S.SimConfig(q0=list(HOME), qd0=list(v0), integrator="semi_implicit_euler"), model)
    for _ in range(3):
        s.step([0.0] * 6)
    st = s.state
    s.set_disturbances([S.Disturbance.hold(0.0, 1.0, k_h, d_h)])  # anchored at the current tip
    q0, v = np.array(st.q), np.array(st.qd)
    anchor, j = truth.tip_p_j(q0)
    m = pin.crba(truth.m, truth.d, q0)
    m = np.triu(m) + np.triu(m, 1).T
    nle = pin.rnea(truth.m, truth.d, q0, v, np.zeros(6))
    a = m + h * FRICTION * np.eye(6) + h * (d_h + h * k_h) * (j.T @ j)
    v1 = np.linalg.solve(a, m @ v + h * (0 - nle))  # the spring term K (a - p) is zero at the anchor
    js = s.step([0.0] * 6)
    np.testing.assert_allclose(js.qd, v1, rtol=0, atol=1e-11)


def test_substeps_converge_to_the_fine_solution(model, truth):
    v0 = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    q, v = truth.integrate(HOME, v0, np.zeros(6), 0.0, 0.01, n=400)
    errs = []
    for sub in (1, 4):
        s = S.Sim(S.SimConfig(q0=list(HOME), qd0=list(v0), integrator="semi_implicit_euler", substeps=sub), model)
        for _ in range(10):
            js = s.step([0.0] * 6)
        errs.append(np.abs(np.array(js.q) - q).max())
    assert errs[1] < errs[0] / 2.5, errs  # first order: ~4x smaller


def test_torque_saturation(model):
    s = new_sim(model)
    js = s.step([1e6, -1e6, 200.0, 1e6, -29.0, 3.0])
    assert js.tau == [150.0, -150.0, 150.0, 28.0, -28.0, 3.0]


def test_joint_stop_is_inelastic(model):
    q0 = list(HOME)
    q0[2] = 3.14159265 - 1e-4
    s = S.Sim(S.SimConfig(q0=q0, qd0=[0, 0, 5.0, 0, 0, 0]), model)
    js = s.step([0.0] * 6)
    assert js.q[2] == 3.14159265 and js.qd[2] == 0.0
    # Without the stops the joint moves through.
    s = S.Sim(S.SimConfig(q0=q0, qd0=[0, 0, 5.0, 0, 0, 0], enforce_joint_limits=False), model)
    assert s.step([0.0] * 6).q[2] > 3.1416


@pytest.mark.parametrize(
    "tau,err",
    [([0.0] * 5, S.SizeMismatch), ([0, 0, float("nan"), 0, 0, 0], S.NonFinite), ([0, 0, 0, 0, 0, math.inf], S.NonFinite)],
)
def test_bad_command_leaves_state_unchanged(model, tau, err):
    s = new_sim(model)
    s.step([1.0] * 6)
    before = s.state
    with pytest.raises(err):
        s.step(tau)
    assert s.state == before


def test_divergence_is_an_error_and_state_is_kept(model):
    s = S.Sim(S.SimConfig(q0=list(HOME), enforce_joint_limits=False), model)
    s.step([1.0] * 6)
    s.set_disturbances([S.Disturbance.hold(0.0, 1.0, 1e300, 0.0)])
    before = s.state
    with pytest.raises(S.Diverged):
        s.step([1.0] * 6)  # the spring force overflows in the second RK4 stage
    assert s.state == before


@pytest.mark.parametrize(
    "d,field",
    [
        (S.Disturbance.hold(math.nan, 1, 1, 1), "t_start"),
        (S.Disturbance.hold(0, math.inf, 1, 1), "t_end"),
        (S.Disturbance.hold(1, 1, 1, 1), "t_end"),
        (S.Disturbance.hold(0, 1, -1, 1), "stiffness"),
        (S.Disturbance.hold(0, 1, 1, math.nan), "damping"),
        (S.Disturbance.hold(0, 1, 1, 1, -1.0, 0.0), "rot_stiffness"),
        (S.Disturbance.hold(0, 1, 1, 1, 1.0, math.inf), "rot_damping"),
        (S.Disturbance.push(0, 1, [0, math.nan, 0]), "force"),
        (S.Disturbance.push(0, 1, [0, 0, 0], -0.1), "ramp"),
    ],
)
def test_bad_disturbances_are_refused_naming_the_field(model, d, field):
    s = new_sim(model)
    s.set_disturbances([S.Disturbance.push(0, 1, [1, 0, 0])])
    with pytest.raises(S.InvalidDisturbance) as e:
        s.set_disturbances([S.Disturbance.push(0, 1, [0, 0, 0]), d])
    assert e.value.index == 1 and e.value.field == field
    # the previous script is kept
    assert s.state.interaction_force == [1.0, 0.0, 0.0]


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(dt=0.0), "dt"),
        (dict(dt=0.02), "dt"),
        (dict(substeps=0), "substeps"),
        (dict(viscous_friction=[0.1] * 5), "viscous_friction"),
        (dict(viscous_friction=[0.1] * 5 + [-1.0]), "viscous_friction[5]"),
        (dict(q0=[0.0] * 5 + [math.nan]), "q0[5]"),
        (dict(qd0=[1.0]), "qd0"),
        (dict(q0=[0, 0, 4.0, 0, 0, 0]), "q0[2]"),
        (dict(integrator="euler"), "integrator"),
    ],
)
def test_bad_config_names_the_field(model, kw, field):
    with pytest.raises(S.InvalidConfig) as e:
        S.Sim(S.SimConfig(**kw), model)
    assert e.value.field == field


def test_config_from_dict_refuses_unknown_fields():
    with pytest.raises(S.InvalidConfig) as e:
        S.SimConfig.from_dict({"dt": 0.001, "substep": 2})
    assert e.value.field == "substep"
    c = S.SimConfig.from_dict({"integrator": "semi_implicit_euler", "q0": [1, 2, 3, 4, 5, 6]})
    assert c.integrator == "semi_implicit_euler" and c.q0 == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
