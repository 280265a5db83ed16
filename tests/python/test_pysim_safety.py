"""The Python simulator's watchdogs and protective stop (dtp_pysim.safety),
driven without zenoh: the rules of the Rust sim peer (same defaults, same
faults), and the stop measured on the simulated arm against its analytic
braking profile."""

import math

import numpy as np
import pytest

from dtp_pysim import params as P
from dtp_pysim import sim as S
from dtp_pysim.safety import Health, ProtectiveStop, SafetyError, SimSafety, StopConfig, Watchdog

HOME = list(S.ARM6_HOME_Q)
DT = 0.001


@pytest.fixture(scope="module")
def model():
    return S.load_arm6()


def test_defaults_are_the_rust_sims_and_bad_values_name_the_field():
    s = SimSafety()
    assert (s.torque_timeout, s.command_deadline, s.deadline_window, s.max_late) == (0.02, 0.003, 100, 10)
    assert (s.resume_after, s.resume_max_late, s.resume_ramp, s.health_period) == (100, 2, 0.5, 0.5)
    assert s.speed_limit_scale == 1.0
    assert (s.latch_after, s.latch_window, s.latch_silence) == (3, 10.0, 0.25)
    assert (s.stop.brake_time, s.stop.max_deceleration) == (0.04, 50.0)
    assert (s.stop.hold_stiffness, s.stop.hold_damping) == (900.0, 60.0)
    p = P.Params.from_dict({"safety": {"sim": {"torque_timeout": 0.05, "stop": {"brake_time": 0.1}}}})
    assert p.safety.torque_timeout == 0.05 and p.safety.stop.brake_time == 0.1
    for bad, field in [
        ({"torque_timeout": -1}, "safety.sim.torque_timeout"),
        ({"max_late": 0}, "safety.sim.max_late"),
        ({"resume_max_late": 10}, "safety.sim.resume_max_late"),
        ({"latch_silence": 0}, "safety.sim.latch_silence"),
        ({"stop": {"hold_damping": math.nan}}, "safety.sim.stop.hold_damping"),
        ({"nope": 1}, "safety.sim.nope"),
    ]:
        with pytest.raises(P.ParamsError, match=field.replace(".", r"\.")):
            P.Params.from_dict({"safety": {"sim": bad}})
    # The other peers' sections are theirs.
    P.Params.from_dict({"safety": {"controller": {"reference_timeout": 0.1}}})
    with pytest.raises(SafetyError):
        SimSafety.from_params({"sim": {"deadline_window": 1.5}})


def test_braking_profile_is_the_analytic_constant_deceleration():
    stop = ProtectiveStop(StopConfig(), 3)
    v0 = np.array([1.0, -3.0, 0.0])  # 1 rad/s within 40 ms; 3 rad/s at the 50 rad/s² bound
    stop.engage(2.0, [0.1, 0.2, 0.3], v0)
    a = np.array([-25.0, 50.0, 0.0])
    for s in [0.0, 0.01, 0.039, 0.05, 0.059, 0.2]:
        q, v, acc = stop.profile(2.0 + s)
        t_stop = np.array([0.04, 0.06, 0.0])
        moving = s < t_stop
        ts = np.minimum(s, t_stop)
        q_exp = np.array([0.1, 0.2, 0.3]) + v0 * ts + 0.5 * a * ts**2
        assert np.allclose(q, q_exp, atol=1e-15)
        assert np.allclose(v, np.where(moving, v0 + a * s, 0.0), atol=1e-15)
        assert np.allclose(acc, np.where(moving, a, 0.0))


def test_the_stop_brings_the_moving_arm_to_rest_along_its_profile(model):
    v0 = [0.8, -0.6, 0.5, 0.0, 0.4, -1.0]
    core = S.Sim(S.SimConfig(q0=HOME, qd0=v0), model)
    stop = ProtectiveStop(StopConfig(), model.dof)
    st = core.state
    stop.engage(st.t, st.q, st.qd)
    worst = 0.0
    for _ in range(300):
        core.step(list(stop.torque(core)))
        st = core.state
        worst = max(worst, float(np.max(np.abs(np.array(st.q) - stop.profile(st.t)[0]))))
    st = core.state
    q_rest, _, _ = stop.profile(st.t)
    # Along the profile within 2 mrad (computed torque with the joints'
    # friction, a stiff PD for the rest), then at rest where it ends (0.04 s
    # for these speeds), held there.
    assert worst < 2e-3, worst
    assert max(abs(v) for v in st.qd) < 1e-3, st.qd
    assert np.max(np.abs(np.array(st.q) - q_rest)) < 1e-4
    q_exp = np.array(HOME) + 0.5 * np.array(v0) * 0.04
    assert np.allclose(q_rest, q_exp, atol=1e-12)


class Clock:
    """The watchdog driven step by step as the peer does: publish, command, tick."""

    def __init__(self, model, safety=None, velocity_limits=None):
        self.core = S.Sim(S.SimConfig(q0=HOME), model)
        self.health = Health("sim", 0.5)
        self.wd = Watchdog(safety or SimSafety(), model.dof, DT, self.health, velocity_limits)
        self.now = 100.0
        self.offset = self.now  # active time at the sim's t = 0
        self.wd.start(self.now, self.core.state)
        self.seq = 0
        self.wd.published_state(0, self.now)

    def command(self, delay=0.0, seq=None, tau=None):
        seq = self.seq if seq is None else seq
        cmd = {"seq": seq, "t": self.offset + seq * DT, "tau": tau or [0.0] * 6}
        self.wd.on_torque(self.now + delay, cmd, self.offset)

    def tick(self):
        self.now += DT
        self.wd.watch(self.now, self.core.state)
        self.core.step(list(self.wd.torque(self.core)))
        self.seq = self.core.state.seq
        self.wd.published_state(self.seq, self.now)

    def run(self, steps, **cmd):
        for _ in range(steps):
            if cmd.get("silent") is not True:
                self.command(delay=cmd.get("delay", 0.0))
            self.tick()


def test_starts_stopped_resumes_on_an_on_time_stream_and_stops_on_silence(model):
    c = Clock(model)
    assert c.health.state == "stopped" and c.health.faults == 0  # the start is not a fault
    # Resumes once at most 2 of the last 100 steps lacked an on-time command.
    c.run(97)
    assert c.health.state == "stopped"
    c.run(1)
    assert c.health.state == "ok" and c.wd.ramp_from is not None
    c.run(600)  # the 0.5 s soft start is over
    assert not c.wd.stop.engaged
    # Counted in steps the arm ran past the newest state answered on time.
    c.run(20, silent=True)  # 20 ms: not yet
    assert c.health.state == "ok"
    c.run(1, silent=True)  # 21 ms: a timeout
    assert c.health.state == "stopped"
    assert c.health.last_fault["kind"] == "torque_timeout" and c.health.faults == 1
    assert c.health.report(0.0)["last_fault"]["detail"] == "no valid torque command for 20 ms: protective stop"


def test_late_commands_stop_the_arm_and_foreign_ones_are_refused(model):
    c = Clock(model)
    c.run(700)
    assert c.health.state == "ok" and not c.wd.stop.engaged
    # 4 ms after the joint state they answer: late (deadline 3 ms).
    c.run(9, delay=0.004)
    assert c.health.state == "ok"
    c.run(1, delay=0.004)
    assert c.health.state == "stopped" and c.health.last_fault["kind"] == "deadline_missed"
    assert c.health.deadlines_missed == 10 and c.health.dropped["out_of_order"] == 10
    # A command for a joint state never published, or stamped off its step.
    c.command(seq=c.seq + 5)
    c.wd.on_torque(c.now, {"seq": c.seq, "t": 1e6, "tau": [0.0] * 6}, c.offset)
    c.command(tau=[0.0] * 5)
    c.command(tau=[math.inf] + [0.0] * 5)
    assert c.health.dropped["refused"] == 4


def test_health_reports_are_periodic_and_at_once_on_a_change(model):
    c = Clock(model)
    first = c.health.due(c.now, 0.0)
    assert first["state"] == "stopped" and first["peer"] == "sim"
    assert c.health.due(c.now + 0.1, 0.0) is None
    assert c.health.due(c.now + 0.6, 0.0) is not None
    c.run(101)  # resumes: a change
    assert c.health.due(c.now, 0.0)["state"] == "ok"


def test_on_time_commands_arriving_bunched_are_no_miss(model):
    c = Clock(model)
    c.run(700)
    c.command()  # the state the last step published
    before = c.health.deadlines_missed
    for _ in range(300):
        c.tick()
        first = c.seq
        c.tick()
        for seq in (first, c.seq):  # both now: the first 1 ms after it left
            c.command(seq=seq)
    assert c.health.state == "ok" and c.health.deadlines_missed == before
    # A state overtaken by the next one's answer is missed once; its own
    # late answer is dropped.
    c.tick()
    skipped = c.seq
    c.tick()
    c.command()
    c.command(seq=skipped)
    assert c.health.deadlines_missed == before + 1


def test_a_joint_past_its_velocity_limit_stops_the_arm(model):
    """An unstable loop (on-time commands that spin the wrist up): a protective
    stop as the wrist passes its URDF limit, then braked to rest."""
    limits = [j.velocity_limit for j in model.joints]
    assert limits == pytest.approx([math.pi] * 6, rel=1e-6)  # the URDF's 3.14159265
    c = Clock(model, velocity_limits=limits)
    hold = lambda: list(model.inverse_dynamics(np.asarray(c.core.state.q, float), np.zeros(6), np.zeros(6)))  # noqa: E731  gravity only
    for _ in range(700):  # started, soft start over, holding still
        c.command(tau=hold())
        c.tick()
    assert c.health.state == "ok" and not c.wd.stop.engaged
    fastest = 0.0
    for _ in range(500):
        tau = hold()
        tau[5] += 0.17  # against its viscous friction: 3.4 rad/s terminal, past the limit
        c.command(tau=tau)
        c.tick()
        fastest = max(fastest, abs(c.core.state.qd[5]))
        if c.health.state == "stopped":
            break
    assert c.health.state == "stopped" and c.health.last_fault["kind"] == "joint_speed"
    assert c.health.last_fault["detail"] == "joint 5 faster than its limit: protective stop"
    assert math.pi < fastest < 1.05 * math.pi, fastest  # caught on the step it passed
    # The brake holds regardless of the commands: from the limit at the
    # bounded deceleration (50 rad/s², 63 ms), at rest (< 0.05 rad/s) 20 ms
    # after that, and no resume on the stream from before the stop.
    for i in range(95):
        tau = hold()
        tau[5] += 0.17
        c.command(tau=tau)
        c.tick()
        assert c.health.state == "stopped"
        if i >= math.pi / 50.0 / DT + 20:
            assert max(abs(v) for v in c.core.state.qd) < 0.05, (i, c.core.state.qd)
    for _ in range(10):  # a stream begun after the stop resumes the arm
        tau = hold()
        tau[5] += 0.17
        c.command(tau=tau)
        c.tick()
    assert c.health.state == "ok"


def test_repeated_joint_speed_stops_latch_until_the_commands_pause(model):
    """As the Rust sim: on-time commands that keep spinning the wrist past its
    limit; the third joint-speed stop within latch_window latches; a steady
    stream does not resume the arm, only a pause of latch_silence and an
    on-time stream after it. Stops for silence never latch."""
    s = SimSafety()
    limits = [j.velocity_limit for j in model.joints]
    c = Clock(model, velocity_limits=limits)
    hold = lambda: list(model.inverse_dynamics(np.asarray(c.core.state.q, float), np.zeros(6), np.zeros(6)))  # noqa: E731  gravity only

    def spin():
        tau = hold()
        tau[5] += 0.17
        c.command(tau=tau)
        c.tick()

    def answered(n):
        for _ in range(n):
            c.command(tau=hold())
            c.tick()

    answered(700)
    t0 = c.core.state.t
    for stop in range(s.latch_after):
        for _ in range(3000):
            spin()
            if c.health.state == "stopped":
                break
        assert c.health.state == "stopped", stop
        for _ in range(120):
            spin()
        assert (c.health.state == "ok") == (stop + 1 < s.latch_after), stop
    assert c.core.state.t - t0 < s.latch_window
    assert c.health.last_fault["kind"] == "latched"
    assert c.health.last_fault["detail"].startswith(
        "3 joint-speed stops within 10 s (joint 5; an unstable loop): latched"
    )
    q_latched = np.array(c.core.state.q)
    answered(2000)
    assert c.health.state == "stopped"
    assert max(abs(v) for v in c.core.state.qd) < 5e-3
    assert np.max(np.abs(np.array(c.core.state.q) - q_latched)) < 0.05
    for _ in range(int(0.8 * s.latch_silence / DT)):  # a short pause: still latched
        c.tick()
    answered(200)
    assert c.health.state == "stopped"
    for _ in range(int(s.latch_silence / DT) + 1):  # a pause as long: cleared
        c.tick()
    assert c.health.state == "stopped" and not c.wd.latched
    answered(100)
    assert c.health.state == "ok"
    # Stops for silence: however many, each resumes on the next stream.
    for cycle in range(10):
        answered(100)
        assert c.health.state == "ok", cycle
        for _ in range(25):
            c.tick()
        assert c.health.state == "stopped", cycle


def test_the_sorted_windows_count_as_the_rust_sims_retain():
    """The watchdog keeps its windows of joint states (on time, missed)
    sorted and trims them from the front; the Rust sim keeps them in
    arrival order and `retain`s the recent ones. Only their lengths are
    used: both must count the same, also when answers come out of order."""
    import random
    from collections import deque

    from dtp_pysim.safety import _drop_upto, _insert

    rng = random.Random(7)
    window = 100
    q, reference = deque(), []
    newest = 0
    for _ in range(20000):
        newest += rng.choice([0, 1, 1, 1, 2])
        # Mostly the newest state; now and then an older one (reordered).
        s = newest - (rng.randrange(150) if rng.random() < 0.1 else 0)
        cutoff = s - window
        _drop_upto(q, cutoff)
        _insert(q, s)
        reference = [m for m in reference if m + window > s] + [s]
        assert len(q) == len(reference)
        assert list(q) == sorted(reference)
        if rng.random() < 0.3:  # the per-tick trim, at the newest state
            _drop_upto(q, newest - window)
            reference = [m for m in reference if m + window > newest]
            assert len(q) == len(reference)
