"""`python -m dtp_pysim`: the simulator as a zenoh peer, a drop-in for `dtp sim`.

Same flags as `dtp sim` (``components/peer/src/sim.rs``), same keys and
JSON codec (both from ``components/interfaces/protocol.json``), same clocks:

* Lockstep (``--time sim``): waits until the peers named by ``--wait-for``
  have declared their liveliness tokens, publishes joint state 0 and the
  clock, then steps each time the torque answering the current ``seq``
  arrives (in the torque callback); a torque for any other step is dropped
  and counted. Without an answer for ``--resend-ms`` the current joint
  state is published again.
* Real time (``--time wall``): steps every ``dt`` of wall clock, absolute
  deadlines; a tick more than one period late is skipped. Joint states are
  stamped with the active wall time ``unix_time - epoch`` (the disturbance
  times too). The watchdogs and the protective stop of the Rust sim
  (:mod:`dtp_pysim.safety`, parameters ``safety.sim``): only a command
  answering a joint state published at most ``command_deadline`` ago is
  used; no valid command for ``torque_timeout``, or too many late steps,
  brakes the arm to rest and holds it until an on-time stream is back. It
  starts in that stop.
* Health (``…/health/sim``, both clocks): ok / stopped, the last fault,
  drops by reason, late commands; every ``health_period`` and on a change.

A malformed torque or disturbance (bad JSON, wrong schema version, wrong
size, NaN, ...) is logged, dropped and counted; the simulator keeps running. Exit
code 2 on bad flags or parameters (one line naming the field), 1 on a
runtime failure, 0 when stopped (stdin closed with
``--exit-on-stdin-close``, or SIGINT/SIGTERM).
"""

import argparse
import json
import logging
import math
import os
import signal
import sys
import threading
import time

from . import codec, params as params_mod
from .keys import DEFAULT_PREFIX, DEFAULT_ROBOT, KeyError_, Keys
from .safety import Health, SimSafety, Watchdog
from .sim import ARM6_HOME_Q, Disturbance, RobotError, RobotModel, Sim, SimError, find_urdf

NAME = "sim"
# What this simulator publishes (its handlers are in `run`).
PUBLISHES = ("joint_state", "clock", "health")
log = logging.getLogger("dtp_pysim")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as clap
        sys.stderr.write(f"dtp pysim: {message}\n")
        sys.exit(2)


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m dtp_pysim", description="Zenoh peer: the URDF arm simulator (Python, Pinocchio)")
    z = p.add_argument_group("zenoh")
    z.add_argument("-c", "--config", metavar="FILE", help="zenoh configuration file (json5); default $ZENOH_CONFIG")
    z.add_argument("--mode", choices=["peer", "client", "router"])
    z.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT")
    z.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT")
    z.add_argument("--no-multicast-scouting", action="store_true")
    z.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE")
    p.add_argument("--prefix", default=DEFAULT_PREFIX)
    p.add_argument("--robot", default=DEFAULT_ROBOT)
    p.add_argument("--params", metavar="FILE")
    p.add_argument("--time", choices=["wall", "sim"], default="wall")
    p.add_argument("--epoch", type=float, default=0.0)
    p.add_argument("--exit-on-stdin-close", action="store_true")
    p.add_argument(
        "--wait-for",
        action="append",
        metavar="PEERS",
        help="peers to wait for (comma separated, repeatable; `none` to start at once)",
    )
    p.add_argument("--resend-ms", type=int, default=500)
    p.add_argument("--until", type=float)
    p.add_argument(
        "--exit-at-until",
        action="store_true",
        help="with --until: once there, print the final joint state (JSON, one line) on stdout and exit 0",
    )
    return p


def zenoh_config(a):
    """The zenoh configuration of the flags; raises ValueError naming the flag."""
    import zenoh

    path = a.config or os.environ.get("ZENOH_CONFIG")
    try:
        c = zenoh.Config.from_file(path) if path else zenoh.Config()
    except Exception as e:
        raise ValueError(f"--config {path}: {e}") from None

    def ins(flag, key, value):
        try:
            c.insert_json5(key, value)
        except Exception as e:
            raise ValueError(f"{flag}: {e}") from None

    if a.mode:
        ins("--mode", "mode", json.dumps(a.mode))
    if a.connect:
        ins("--connect", "connect/endpoints", json.dumps(a.connect))
    if a.listen:
        ins("--listen", "listen/endpoints", json.dumps(a.listen))
    if a.no_multicast_scouting:
        ins("--no-multicast-scouting", "scouting/multicast/enabled", "false")
    for kv in a.cfg:
        if ":" not in kv:
            raise ValueError(f"--cfg {kv!r}: expected KEY:VALUE")
        k, v = kv.split(":", 1)
        ins(f"--cfg {k}", k, v)
    return c


class Stop:
    def __init__(self, exit_on_stdin_close: bool):
        self._e = threading.Event()
        if exit_on_stdin_close:
            threading.Thread(target=self._watch_stdin, daemon=True).start()

    def _watch_stdin(self):
        try:
            while sys.stdin.buffer.read1(64):
                pass
        except (OSError, ValueError):
            pass
        self.set()

    def set(self):
        self._e.set()

    def is_set(self):
        return self._e.is_set()

    def wait(self, timeout):
        return self._e.wait(timeout)


def wall_now(epoch: float) -> float:
    return time.time() - epoch


class Out:
    """A publisher of one message type: JSON encoding, express; on congestion it
    blocks (lockstep must not lose a step) or, ``droppable`` (the wall clock, as
    the Rust peers), drops: a blocked sim would stop its own clock and watchdogs
    for as long as a cut link lasts."""

    def __init__(self, session, key, name, droppable=False):
        import zenoh

        self.name = name
        self.key = key
        cc = zenoh.CongestionControl.DROP if droppable else zenoh.CongestionControl.BLOCK
        self.pub = session.declare_publisher(
            key,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=cc,
            express=True,
        )

    def put(self, msg: dict):
        try:
            b = codec.encode(self.name, msg)
        except codec.CodecError as e:
            log.warning("not publishing an invalid %s on %s: %s", self.name, self.key, e)
            return
        try:
            self.pub.put(b)
        except Exception as e:
            log.warning("put on %s failed: %s", self.key, e)


def subscribe(session, key, name, f, on_malformed=None):
    """Subscriber calling ``f`` with every well-formed message; the rest is logged,
    dropped and counted (``on_malformed``)."""

    def cb(sample):
        try:
            m = codec.decode(name, sample.payload.to_bytes())
        except codec.CodecError as e:
            log.warning("dropped a malformed %s on %s: %s", name, sample.key_expr, e)
            if on_malformed is not None:
                on_malformed()
            return
        try:
            f(m)
        except Exception:  # never let one message kill the callback thread
            log.exception("handling a %s on %s failed", name, sample.key_expr)

    return session.declare_subscriber(key, cb)


def peers_alive(session, keys: Keys, timeout: float) -> set:
    names = set()
    try:
        replies = session.liveliness().get(keys.ready_all(), timeout=timeout)
        for r in replies:
            if r.ok is not None:
                names.add(str(r.ok.key_expr).rsplit("/", 1)[-1])
    except Exception as e:
        log.warning("liveliness query failed: %s", e)
    return names


class State:
    """The peer's state, shared by the callbacks and the main loop (under ``lock``)."""

    def __init__(
        self, core: Sim, until: float, lockstep: bool, js_out: Out, clock_out: Out, disturbances, safety=None,
        health_out=None, epoch=0.0,
    ):
        self.lock = threading.Lock()
        safety = safety or SimSafety()
        self.health = Health(NAME, safety.health_period)
        self.health_out = health_out
        self.epoch = epoch
        # Wall clock: the driver's watchdogs and protective stop.
        self.watchdog = None if lockstep else Watchdog(
            safety, core.model.dof, core.dt, self.health, [j.velocity_limit for j in core.model.joints]
        )
        self.core = core
        self.current = core.state
        self.last_progress = time.monotonic()
        # Lockstep: the command the last step was taken on.
        self.taken = None
        self.until = until
        self.latest_tau = [0.0] * core.model.dof
        self.disturbances = list(disturbances)
        self.offset = 0.0
        self.js_out, self.clock_out = js_out, clock_out
        self.lockstep = lockstep
        self.steps = 0
        self.refused = 0

    def publish(self):
        if self.lockstep:
            self.clock_out.put({"t": self.current.t})
        self.js_out.put(self.current.to_msg())
        if not self.lockstep:
            # When it left (encoding in Python is not the controller's delay).
            self.watchdog.published_state(self.current.seq, wall_now(self.epoch))

    def report_health(self, now):
        """Logs what the watchdogs said and publishes the health report when due."""
        for level, text in self.health.log:
            getattr(log, level)(text)
        self.health.log.clear()
        h = self.health.due(now, self.current.t)
        if h is not None and self.health_out is not None:
            self.health_out.put(h)

    def malformed(self):
        with self.lock:
            self.health.drop("malformed")

    def step(self, tau) -> bool:
        if self.current.t >= self.until - 1e-12:
            return False
        try:
            js = self.core.step(tau)
        except SimError as e:
            self.refused += 1
            log.warning("sim step refused the torque: %s", e)
            return False
        if not self.lockstep:
            js.t += self.offset
        self.current = js
        self.last_progress = time.monotonic()
        self.steps += 1
        return True

    def on_torque(self, cmd: dict):
        arrived = wall_now(self.epoch)  # before waiting for a step in progress
        with self.lock:
            if not self.lockstep:
                # Only a command answering a recent joint state of ours, on time.
                self.watchdog.on_torque(arrived, cmd, self.offset)
                return
            if cmd == self.taken:
                return  # a copy of the command already stepped on: nothing lost
            if cmd["seq"] != self.current.seq or abs(cmd["t"] - self.current.t) > 1e-9:
                # An answer to another step: an older one, or not for us.
                self.health.drop("out_of_order" if cmd["seq"] < self.current.seq else "out_of_step")
                return
            if self.step(cmd["tau"]):
                self.taken = cmd
                self.publish()

    def wall_tick(self):
        """One wall-clock step: the watchdogs, then the commands' torque or the stop's."""
        now = wall_now(self.epoch)
        at_until = self.current.t >= self.until - 1e-12
        if not at_until:
            self.watchdog.watch(self.current.t, self.core.state)
        try:
            tau = self.watchdog.torque(self.core)
        except Exception as e:  # the stop's computed torque failed
            log.warning("protective stop: %s", e)
            tau = None
        if tau is not None and self.step(list(tau)):
            self.publish()
        self.report_health(now)

    def on_disturbance(self, m: dict):
        with self.lock:
            # Times arrive on the active clock; the core counts from its start.
            d = Disturbance.from_msg(m).shifted(-self.offset)
            self.disturbances.append(d)
            try:
                self.core.set_disturbances(self.disturbances)
                log.info("disturbance added: %s", d)
            except SimError as e:
                self.disturbances.pop()
                self.health.drop("refused")
                log.warning("disturbance refused: %s", e)


def _bad(msg) -> int:
    sys.stderr.write(f"dtp pysim: {msg}\n")
    return 2


def _wait_for(a, lockstep):
    if a.wait_for is None:
        return ["controller", "selector", "planner"] if lockstep else ["controller"]
    names = [s for v in a.wait_for for s in v.split(",") if s]
    return [] if "none" in names else names


def pace(period: float, stop: Stop, f, stats=None):
    """Calls ``f`` every ``period`` s (absolute deadlines); a late tick runs at
    once, ticks more than one period late are skipped (as the Rust `pace`).
    ``stats`` (a dict) counts ``ticks``, ``late`` (ran after their deadline)
    and ``skipped`` (deadlines dropped)."""
    if stats is None:
        stats = {}
    stats.update(ticks=0, late=0, skipped=0)
    nxt = time.monotonic()
    while not stop.is_set():
        f()
        stats["ticks"] += 1
        nxt += period
        now = time.monotonic()
        if nxt > now:
            time.sleep(nxt - now)
        else:
            stats["late"] += 1
            if now - nxt > period:
                stats["skipped"] += int((now - nxt) / period)
                nxt = now


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # `dtp-pysim sim <flags>` reads like `dtp sim <flags>`: a launcher that
    # spawns `<exe> sim <flags>` only has to swap the executable.
    if argv[:1] == ["sim"]:
        argv = argv[1:]
    a = parser().parse_args(argv)
    level = os.environ.get("DTP_PYSIM_LOG", "WARNING").upper()
    logging.basicConfig(
        level=getattr(logging, level, logging.WARNING), format="dtp pysim: %(levelname)s %(message)s"
    )
    try:
        keys = Keys(a.prefix, a.robot)  # loads the protocol file (keys and schemas)
    except (KeyError_, codec.ProtocolError) as e:
        return _bad(e)
    try:
        prm = params_mod.load_or_default(a.params)
    except params_mod.ParamsError as e:
        return _bad(e)
    if a.until is not None and not math.isfinite(a.until):
        return _bad("--until: must be finite")
    if a.resend_ms < 0:
        return _bad("--resend-ms: must be >= 0")
    if not math.isfinite(a.epoch):
        return _bad("--epoch: must be finite")
    try:
        model = RobotModel(find_urdf(prm.urdf), prm.base, prm.tip)
    except RobotError as e:
        return _bad(f"robot.urdf {find_urdf(prm.urdf)}: {e}")
    cfg = prm.sim
    if not cfg.q0 and model.dof == len(ARM6_HOME_Q):
        cfg.q0 = list(ARM6_HOME_Q)
    try:
        core = Sim(cfg, model)
    except SimError as e:
        return _bad(f"sim: {e}")
    try:
        core.set_disturbances(prm.disturbances)
    except SimError as e:
        return _bad(f"disturbances: {e}")
    lockstep = a.time == "sim"
    wait_for = _wait_for(a, lockstep)
    try:
        conf = zenoh_config(a)
    except ValueError as e:
        return _bad(e)

    import zenoh

    zenoh.init_log_from_env_or("error")
    try:
        session = zenoh.open(conf)
    except Exception as e:
        return _bad(f"cannot open the zenoh session: {e}")
    stop = Stop(a.exit_on_stdin_close)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    try:
        run(session, keys, prm, core, lockstep, wait_for, a, stop)
    except Exception as e:
        sys.stderr.write(f"dtp pysim: {e}\n")
        return 1
    finally:
        try:
            session.close()
        except Exception:
            pass
    return 0


def run(session, keys, prm, core, lockstep, wait_for, a, stop):
    # The keys are the sim machine's manifest (the protocol file's topology).
    proto = codec.protocol()
    role = proto.role(NAME, lockstep)

    def key(name):
        return keys.health(NAME) if name == "health" else getattr(keys, name)()

    if sorted(role["publishes"]) != sorted(PUBLISHES) or role["serves"] or role["asks"]:
        raise codec.ProtocolError(
            f"the protocol's sim publishes {role['publishes']}, serves {role['serves']} and asks "
            f"{role['asks']}; this simulator publishes {list(PUBLISHES)} only"
        )
    outs = {n: Out(session, key(n), proto.payload(n), droppable=not lockstep) for n in role["publishes"]}
    state = State(
        core,
        a.until if a.until is not None else math.inf,
        lockstep,
        outs["joint_state"],
        outs["clock"],
        prm.disturbances,
        prm.safety,
        outs["health"],
        a.epoch,
    )
    handlers = {"torque": state.on_torque, "disturbance": state.on_disturbance}
    if sorted(role["subscribes"]) != sorted(handlers):
        raise codec.ProtocolError(
            f"the protocol's sim subscribes {role['subscribes']}; this simulator handles {sorted(handlers)}"
        )
    subs = [
        subscribe(session, key(n), proto.payload(n), handlers[n], state.malformed) for n in role["subscribes"]
    ]
    token = session.liveliness().declare_token(keys.ready(NAME))
    # Start order does not matter: wait for the peers we need.
    last_log = time.monotonic()
    while True:
        if stop.is_set():
            return
        alive = peers_alive(session, keys, 0.5)
        missing = [p for p in wait_for if p not in alive]
        # Direct links too, so the first joint state finds every subscriber
        # (a lost one is re-sent anyway).
        try:
            linked = len(session.info.peers_zid())
        except Exception:
            linked = len(wait_for)
        if not missing and linked >= len(wait_for):
            break
        if time.monotonic() - last_log > 2.0:
            log.warning("waiting for %s", missing)
            last_log = time.monotonic()
        stop.wait(0.05)
    t_start = time.monotonic()
    stats = {}
    if lockstep:
        with state.lock:
            state.last_progress = time.monotonic()
            state.publish()
        resend = max(a.resend_ms, 1) / 1000.0
        while not stop.wait(min(resend / 4, prm.safety.health_period)):
            with state.lock:
                state.report_health(wall_now(a.epoch))
                if a.exit_at_until and state.current.t >= state.until - 1e-12:
                    sys.stdout.write(json.dumps(state.current.to_msg(), separators=(",", ":")) + "\n")
                    sys.stdout.flush()
                    stop.set()
                    break
                if state.current.t < state.until - 1e-12 and time.monotonic() - state.last_progress >= resend:
                    log.info("no torque for seq %d: publishing it again", state.current.seq)
                    state.last_progress = time.monotonic()
                    state.publish()
    else:
        with state.lock:
            state.offset = wall_now(a.epoch) - state.current.t
            state.current.t += state.offset
            shifted = [d.shifted(-state.offset) for d in prm.disturbances]
            # Scripted disturbances are on the active clock too.
            try:
                state.core.set_disturbances(shifted)
            except SimError as e:
                log.warning("disturbances: %s", e)
            state.disturbances = shifted
            # Braked and holding until the controller's stream begins.
            state.watchdog.start(wall_now(a.epoch), state.core.state)

        def tick():
            with state.lock:
                state.wall_tick()

        pace(prm.timing["dt"], stop, tick, stats)
    wall = time.monotonic() - t_start
    log.info(
        "stopped after %d steps in %.3f s wall (%.0f steps/s), %d refused, pace %s",
        state.steps,
        wall,
        state.steps / wall if wall > 0 else 0.0,
        state.refused,
        json.dumps(stats),
    )
    del subs, token
