"""Every key expression of dtp, one function each (mirror of
``components/interfaces/src/keys.rs``; a test checks it against
``dtp interfaces --json``).

All keys live under ``<prefix>/<robot>/...`` (default ``dtp/arm6/...``).
"""

import json

DEFAULT_PREFIX = "dtp"
DEFAULT_ROBOT = "arm6"


class KeyError_(ValueError):
    """A bad prefix or robot name; the message names the field."""


def _debug_str(s: str) -> str:
    # Rust's `{:?}` of a &str: double-quoted with escapes (close enough for messages).
    return json.dumps(s, ensure_ascii=False)


def validate_name(field: str, value: str) -> None:
    """`/`-separated chunks, none empty, each of ``[A-Za-z0-9_.-]`` (no wildcards)."""
    if not value:
        raise KeyError_(f"{field}: must not be empty")
    for index, chunk in enumerate(value.split("/")):
        if not chunk:
            raise KeyError_(
                f"{field}: chunk {index} of {_debug_str(value)} is empty "
                "(no leading, trailing or double '/')"
            )
        for ch in chunk:
            if not ((ch.isascii() and ch.isalnum()) or ch in "_-."):
                raise KeyError_(
                    f"{field}: {_debug_str(value)} contains {ch!r}; only letters, digits, "
                    "'_', '-' and '.' are allowed (no wildcards)"
                )


class Keys:
    """The key expressions of one robot."""

    def __init__(self, prefix: str = DEFAULT_PREFIX, robot: str = DEFAULT_ROBOT):
        validate_name("prefix", prefix)
        validate_name("robot", robot)
        self.base = f"{prefix}/{robot}"

    def __str__(self) -> str:
        return self.base

    def _k(self, leaf: str) -> str:
        return f"{self.base}/{leaf}"

    def horizon(self) -> str:
        """Horizon; planner -> selector, <= 5 Hz (also a queryable)."""
        return self._k("horizon")

    def reference(self) -> str:
        """Reference; selector -> controller, 320 Hz."""
        return self._k("reference")

    def lock(self) -> str:
        """LockState; selector -> planner, 320 Hz."""
        return self._k("lock")

    def ee_state(self) -> str:
        """EeState; controller -> selector, planner, 1 kHz."""
        return self._k("ee_state")

    def joint_state(self) -> str:
        """JointState; **this simulator** -> controller, 1 kHz."""
        return self._k("joint_state")

    def torque(self) -> str:
        """TorqueCommand answering one joint-state seq; controller -> **this simulator**, 1 kHz."""
        return self._k("torque")

    def goal(self) -> str:
        """Queryable of the planner: Goal -> GoalReply."""
        return self._k("goal")

    def goal_active(self) -> str:
        """ActiveGoal: planner (on acceptance) -> selector, which answers queries with the newest."""
        return self._k("goal/active")

    def disturbance(self) -> str:
        """Disturbance to add; anyone -> **this simulator**, on demand."""
        return self._k("disturbance")

    def clock(self) -> str:
        """Clock; **this simulator** (lockstep only) -> everyone, once per step."""
        return self._k("clock")

    def planner_status(self) -> str:
        """PlannerStatus; planner -> dtp up, 5 Hz."""
        return self._k("planner_status")

    def ready(self, peer: str) -> str:
        """Liveliness token of a peer (`planner`, `selector`, `controller`, `sim`)."""
        return self._k(f"ready/{peer}")

    def ready_all(self) -> str:
        return self._k("ready/*")

    def all(self) -> str:
        return self._k("**")

    def describe(self) -> list:
        """Name, key, kind, payload (and reply) of every key, as `dtp interfaces --json`."""
        put = lambda name, key, payload: dict(name=name, key=key, kind="put", payload=payload)  # noqa: E731
        return [
            put("horizon", self.horizon(), "Horizon"),
            put("reference", self.reference(), "Reference"),
            put("lock", self.lock(), "LockState"),
            put("ee_state", self.ee_state(), "EeState"),
            put("joint_state", self.joint_state(), "JointState"),
            put("torque", self.torque(), "TorqueCommand"),
            dict(name="goal", key=self.goal(), kind="query", payload="Goal", reply="GoalReply"),
            put("goal_active", self.goal_active(), "ActiveGoal"),
            put("disturbance", self.disturbance(), "Disturbance"),
            put("clock", self.clock(), "Clock"),
            put("planner_status", self.planner_status(), "PlannerStatus"),
            dict(name="ready", key=self.ready("<peer>"), kind="liveliness", payload="none"),
        ]
