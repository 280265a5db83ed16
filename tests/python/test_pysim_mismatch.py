"""The Python simulator's plant mismatch (payload, link scales, smooth Coulomb
friction, a plant URDF) against independent truth.

Truth: Pinocchio on models built here (the payload appended with
``appendBodyToJoint``, URDF text edited by hand), an RK4 step with the friction
law written out again, closed-form braking and creep of a single joint, and
the numbers the Rust simulator computes for the same configuration
(``components/sim/src/tests/plant.rs``: same fields, same equations).
"""

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from dtp_pysim import codec
from dtp_pysim import params as P
from dtp_pysim import sim as S

ROOT = Path(__file__).resolve().parents[2]
ARM6 = ROOT / "urdf" / "dtp_arm6.urdf"
HOME = np.array(S.ARM6_HOME_Q)
PAYLOAD = S.Inertial(0.8, (0.01, -0.02, 0.05), (0.002, 0.0001, 0.0, 0.003, -0.0002, 0.0015))
MASS_SCALE = [1.0, 1.1, 0.9, 1.2, 1.0, 0.8]
INERTIA_SCALE = [1.0, 1.2, 0.9, 1.0, 1.1, 1.0]
COULOMB = [1.0, 1.5, 0.8, 0.1, 0.1, 0.03]
TAU = np.array([2.0, -10.0, 5.0, 0.5, -0.3, 0.2])
# components/sim/src/tests/plant.rs: CROSS_CHECK_Q, CROSS_CHECK_QD (200 RK4 steps of TAU from home).
RUST_Q = [
    0.003239146908188241,
    -1.2933401269341462,
    2.4314475677335294,
    -2.5609814991683697,
    -1.6810699273968464,
    0.26446132789545523,
]
RUST_QD = [
    0.06670818257276073,
    1.6826111126710022,
    3.5208375413388833,
    -1.8051972305543678,
    -0.9772283194128615,
    0.7089508890005194,
]


@pytest.fixture(scope="module")
def model():
    return S.load_arm6()


def arm6_text():
    return ARM6.read_text()


def with_tool_inertial(xml, p):
    ixx, ixy, ixz, iyy, iyz, izz = p.inertia
    x, y, z = p.com
    tool = (
        f'<link name="tool0"><inertial><origin xyz="{x!r} {y!r} {z!r}" rpy="0 0 0"/><mass value="{p.mass!r}"/>'
        f'<inertia ixx="{ixx!r}" ixy="{ixy!r}" ixz="{ixz!r}" iyy="{iyy!r}" iyz="{iyz!r}" izz="{izz!r}"/>'
        "</inertial></link>"
    )
    out = xml.replace('<link name="tool0"/>', tool)
    assert out != xml
    return out


def run(cfg, model, steps, tau=TAU):
    s = S.Sim(cfg, model)
    for _ in range(steps):
        js = s.step(tau)
    return js


def free(**kw):
    return S.SimConfig(q0=list(HOME), qd0=[0.5, -0.4, 0.3, 0.8, -0.6, 1.0], enforce_joint_limits=False, **kw)


class Truth:
    """Pinocchio on the arm's URDF with the payload appended to the last joint
    by Pinocchio itself and the scales applied to a fresh model; RK4 with
    viscous and smooth Coulomb friction written out."""

    def __init__(self, payload=None, mass_scale=None, inertia_scale=None, coulomb=None, vs=0.05, b=0.05):
        self.m = pin.buildModelFromUrdf(str(ARM6))
        for j in range(1, 7):
            y = self.m.inertias[j]
            sm = mass_scale[j - 1] if mass_scale else 1.0
            si = inertia_scale[j - 1] if inertia_scale else 1.0
            self.m.inertias[j] = pin.Inertia(sm * y.mass, y.lever, si * y.inertia)
        if payload is not None:
            tip = self.m.frames[self.m.getFrameId("tool0")]
            y = pin.Inertia(payload.mass, np.array(payload.com), payload.inertia_matrix())
            self.m.appendBodyToJoint(tip.parentJoint, y, tip.placement)
        self.d = self.m.createData()
        self.coulomb = np.array(coulomb or [0.0] * 6)
        self.vs, self.b = vs, b

    def accel(self, q, v, tau):
        tau_eff = tau - self.b * v - self.coulomb * np.tanh(v / self.vs)
        return pin.aba(self.m, self.d, q, v, tau_eff)

    def rk4(self, q, v, tau, h=0.001):
        a1 = self.accel(q, v, tau)
        q2, v2 = q + h / 2 * v, v + h / 2 * a1
        a2 = self.accel(q2, v2, tau)
        q3, v3 = q + h / 2 * v2, v + h / 2 * a2
        a3 = self.accel(q3, v3, tau)
        q4, v4 = q + h * v3, v + h * a3
        a4 = self.accel(q4, v4, tau)
        return q + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def test_every_mismatch_matches_pinocchio_step_by_step(model):
    truth = Truth(PAYLOAD, MASS_SCALE, INERTIA_SCALE, COULOMB)
    cfg = free(payload=PAYLOAD, link_mass_scale=MASS_SCALE, link_inertia_scale=INERTIA_SCALE, coulomb_friction=COULOMB)
    s = S.Sim(cfg, model)
    q, v = HOME.copy(), np.array(cfg.qd0)
    for k in range(100):
        js = s.step(TAU)
        q, v = truth.rk4(q, v, TAU)
        np.testing.assert_allclose(js.q, q, rtol=0, atol=1e-12, err_msg=f"step {k}")
        np.testing.assert_allclose(js.qd, v, rtol=0, atol=1e-10, err_msg=f"step {k}")
    # The plant's mass matrix is Pinocchio's with the payload appended.
    mm = pin.crba(truth.m, truth.d, q)
    np.testing.assert_allclose(s.model.mass_matrix(q), np.triu(mm) + np.triu(mm, 1).T, rtol=0, atol=1e-13)
    # The model handed in is not changed.
    assert model.model.inertias[6].mass == pytest.approx(0.365, abs=1e-15)


def test_payload_equals_a_plant_urdf_with_the_payload_on_the_tip_link(model):
    text = with_tool_inertial(arm6_text(), PAYLOAD)
    a = run(free(payload=PAYLOAD), model, 300)
    b = run(free(plant_urdf=text), model, 300)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-11)
    np.testing.assert_allclose(a.qd, b.qd, rtol=0, atol=1e-9)
    assert np.abs(np.array(run(free(), model, 300).q) - b.q).max() > 1e-3


def test_scaled_links_equal_a_plant_urdf_with_scaled_inertials(model):
    sm, si = 1.2, 0.9
    forearm = (
        '<mass value="2.846"/>\n'
        '      <inertia ixx="0.0022768" ixy="0" ixz="0" iyy="0.0375823787" iyz="0" izz="0.0375823787"/>'
    )
    scaled = (
        f'<mass value="{2.846 * sm!r}"/>\n'
        f'      <inertia ixx="{0.0022768 * si!r}" ixy="0" ixz="0" '
        f'iyy="{0.0375823787 * si!r}" iyz="0" izz="{0.0375823787 * si!r}"/>'
    )
    xml = arm6_text()
    assert xml.count(forearm) == 1
    a = run(free(link_mass_scale=[1, 1, sm, 1, 1, 1], link_inertia_scale=[1, 1, si, 1, 1, 1]), model, 300)
    b = run(free(plant_urdf=xml.replace(forearm, scaled)), model, 300)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-11)
    np.testing.assert_allclose(a.qd, b.qd, rtol=0, atol=1e-9)


def test_plant_urdf_path_from_the_repository_root(model):
    a = run(free(plant_urdf="urdf/dtp_arm6.urdf"), model, 50)
    assert a == run(free(), model, 50)


def test_same_numbers_as_the_rust_simulator(model):
    cfg = S.SimConfig(
        q0=list(HOME),
        payload=PAYLOAD,
        link_mass_scale=MASS_SCALE,
        link_inertia_scale=INERTIA_SCALE,
        coulomb_friction=COULOMB,
        coulomb_velocity=0.05,
    )
    js = run(cfg, model, 200)
    np.testing.assert_allclose(js.q, RUST_Q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(js.qd, RUST_QD, rtol=0, atol=1e-11)


PENDULUM = """<?xml version="1.0"?>
<robot name="pendulum"><link name="base"/>
  <link name="bob"><inertial><origin xyz="0 0 -0.5"/><mass value="2.0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="tip"/>
  <joint name="hinge" type="revolute"><parent link="base"/><child link="bob"/><axis xyz="0 1 0"/>
    <limit lower="-1000" upper="1000" effort="100" velocity="10"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="bob"/><child link="tip"/><origin xyz="0 0 -0.5"/></joint>
</robot>"""
INERTIA = 0.01 + 2.0 * 0.5**2


def braked_joint():
    return S.RobotModel.from_xml(PENDULUM, "base", "tip", gravity=(0.0, 0.0, 0.0))


def test_coulomb_friction_brakes_a_joint_as_the_closed_form():
    tc, vs, w0 = 0.5, 0.05, 2.0
    s = S.Sim(S.SimConfig(viscous_friction=[0.0], coulomb_friction=[tc], coulomb_velocity=vs, qd0=[w0]), braked_joint())
    worst = 0.0
    for _ in range(3000):
        js = s.step([0.0])
        w = vs * math.asinh(math.sinh(w0 / vs) * math.exp(-tc * js.t / (INERTIA * vs)))
        worst = max(worst, abs(js.qd[0] - w))
    assert worst < 1e-9, worst
    assert abs(js.qd[0]) < 1e-9


@pytest.mark.parametrize("integrator,vs", [("rk4", 0.05), ("semi_implicit_euler", 0.05), ("semi_implicit_euler", 2e-4)])
def test_torque_below_coulomb_level_creeps_at_the_smooth_models_velocity(integrator, vs):
    tc, tau = 0.5, 0.3
    cfg = S.SimConfig(
        integrator=integrator, viscous_friction=[0.0], coulomb_friction=[tc], coulomb_velocity=vs
    )
    js = run(cfg, braked_joint(), 4000, tau=[tau])
    want = vs * math.atanh(tau / tc)
    assert js.qd[0] == pytest.approx(want, rel=1e-12, abs=0)


@pytest.mark.parametrize(
    "integrator,substeps,vs,ok",
    [
        ("rk4", 1, 2e-4, False),
        ("rk4", 4, 2e-4, True),
        ("semi_implicit_euler", 1, 2e-4, True),
        ("semi_implicit_euler", 1, 1e-4, False),
    ],
)
def test_friction_too_stiff_for_the_integrator_is_refused(integrator, substeps, vs, ok):
    cfg = S.SimConfig(
        integrator=integrator, substeps=substeps, viscous_friction=[0.0], coulomb_friction=[0.5], coulomb_velocity=vs
    )
    if ok:
        S.Sim(cfg, braked_joint())
    else:
        with pytest.raises(S.InvalidConfig) as e:
            S.Sim(cfg, braked_joint())
        assert e.value.field == "coulomb_velocity"
        assert "substeps to at least 2" in str(e.value)


def test_friction_only_dissipates(model):
    """tau = 0, gravity: E = T + U never rises and its loss is the friction work."""
    tc, vs, b = np.array([0.5, 0.5, 0.3, 0.05, 0.05, 0.02]), 0.05, 0.05
    cfg = S.SimConfig(q0=list(HOME), qd0=[1, -1, 1.5, 1, -1, 1], coulomb_friction=list(tc), enforce_joint_limits=False)
    s = S.Sim(cfg, model)
    pm = model.model
    pd = pm.createData()

    def energy(q, v):
        return pin.computeKineticEnergy(pm, pd, q, v) + pin.computePotentialEnergy(pm, pd, q)

    def power(v):
        return float(np.sum(b * v * v + tc * v * np.tanh(v / vs)))

    js = s.state
    e_prev = e0 = energy(np.array(js.q), np.array(js.qd))
    p_prev, work, rise = power(np.array(js.qd)), 0.0, 0.0
    for _ in range(2000):
        js = s.step([0.0] * 6)
        q, v = np.array(js.q), np.array(js.qd)
        e, p = energy(q, v), power(v)
        work += 0.5 * (p + p_prev) * 0.001
        rise = max(rise, e - e_prev)
        e_prev, p_prev = e, p
    assert e0 - e_prev > 1.0
    assert rise < 1e-9
    assert e0 - e_prev == pytest.approx(work, rel=1e-5)


def test_defaults_change_nothing(model):
    explicit = dict(
        coulomb_friction=[0.0] * 6, coulomb_velocity=0.02, link_mass_scale=[1.0] * 6, link_inertia_scale=[1.0] * 6
    )
    for integrator in ("rk4", "semi_implicit_euler"):
        a = S.Sim(S.SimConfig(q0=list(HOME), integrator=integrator), model)
        b = S.Sim(S.SimConfig(q0=list(HOME), integrator=integrator, **explicit), model)
        for _ in range(200):
            assert a.step(TAU) == b.step(TAU)


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(coulomb_friction=[0, 0, -0.1, 0, 0, 0]), "coulomb_friction[2]"),
        (dict(coulomb_friction=[0.1] * 5), "coulomb_friction"),
        (dict(coulomb_velocity=0.0), "coulomb_velocity"),
        (dict(link_mass_scale=[1, 0, 1, 1, 1, 1]), "link_mass_scale[1]"),
        (dict(link_inertia_scale=[1, 1, 1, 1, 1, math.nan]), "link_inertia_scale[5]"),
        (dict(payload=S.Inertial(-0.5)), "payload.mass"),
        (dict(payload=S.Inertial(0.5, (0, math.inf, 0))), "payload.com[1]"),
        (dict(payload=S.Inertial(0.5, inertia=(0.01, 0, 0, -0.01, 0, 0.01))), "payload.inertia"),
        (dict(payload=S.Inertial(0.5, inertia=(1, 0, 0, 1, 0, 3))), "payload.inertia"),
        (dict(plant_urdf="no/such/plant.urdf"), "plant_urdf"),
        (dict(plant_urdf="<robot name='broken'"), "plant_urdf"),
        (dict(plant_urdf=PENDULUM.replace('"base"', '"base_link"').replace('"tip"', '"tool0"')), "plant_urdf"),
        (dict(coulomb_friction=[0, 0, 0, 0, 0, 0.5], coulomb_velocity=0.001), "coulomb_velocity"),
    ],
)
def test_bad_mismatch_config_names_the_field(model, kw, field):
    with pytest.raises(S.InvalidConfig) as e:
        S.Sim(S.SimConfig(q0=list(HOME), **kw), model)
    assert e.value.field == field


def test_config_from_dict_and_params():
    c = S.SimConfig.from_dict(
        {
            "payload": {"mass": 0.5, "com": [0, 0, 0.05]},
            "coulomb_friction": [1, 1, 1, 0.1, 0.1, 0.1],
            "link_mass_scale": [1, 1.1, 1, 1, 1, 1],
            "plant_urdf": "",
        }
    )
    assert c.payload.mass == 0.5 and c.payload.inertia == (0.0,) * 6
    assert c.coulomb_velocity == codec.parameter_default("sim", "coulomb_velocity") == 0.05
    for bad, field in (
        ({"payload": {"mas": 1}}, "payload.mas"),
        ({"payload": {"com": [0, 0]}}, "payload.com"),
        ({"payload": 1.0}, "payload"),
        ({"coulomb_velocity": "fast"}, "coulomb_velocity"),
        ({"plant_urdf": 3}, "plant_urdf"),
    ):
        with pytest.raises(S.InvalidConfig) as e:
            S.SimConfig.from_dict(bad)
        assert e.value.field == field
    # The parameter file's sim section takes them, as the Rust peers' does.
    p = P.Params.from_dict({"sim": {"payload": {"mass": 0.3}, "coulomb_friction": [0.2] * 6}})
    assert p.sim.payload.mass == 0.3 and p.sim.coulomb_friction == [0.2] * 6
    with pytest.raises(P.ParamsError, match="payload.mass"):
        P.Params.from_dict({"sim": {"payload": {"mass": "heavy"}}})
