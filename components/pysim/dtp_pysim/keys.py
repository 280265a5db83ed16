"""Every key expression of dtp, built from the protocol file's ``keys`` list.

Each entry of ``protocol.json`` (see :mod:`dtp_pysim.codec`) names a key and
gives it under ``key_base``; the leaf after the base becomes a method of
:class:`Keys` with that name (``Keys().torque() == "dtp/arm6/torque"``), a
``<placeholder>`` in the leaf becomes an argument (``ready(peer)``). Name
validation follows ``components/interfaces/src/keys.rs``.

All keys live under ``<prefix>/<robot>/...`` (default ``dtp/arm6/...``).
"""

import json
import re

from . import codec

DEFAULT_PREFIX = "dtp"
DEFAULT_ROBOT = "arm6"
_PLACEHOLDER = re.compile(r"<([a-z_]+)>")


class KeyError_(ValueError):
    """A bad prefix or robot name; the message names the field."""


def validate_name(field: str, value: str) -> None:
    """`/`-separated chunks, none empty, each of ``[A-Za-z0-9_.-]`` (no wildcards)."""
    if not value:
        raise KeyError_(f"{field}: must not be empty")
    for index, chunk in enumerate(value.split("/")):
        if not chunk:
            raise KeyError_(
                f"{field}: chunk {index} of {json.dumps(value, ensure_ascii=False)} is empty "
                "(no leading, trailing or double '/')"
            )
        for ch in chunk:
            if not ((ch.isascii() and ch.isalnum()) or ch in "_-."):
                raise KeyError_(
                    f"{field}: {json.dumps(value, ensure_ascii=False)} contains {ch!r}; only letters, "
                    "digits, '_', '-' and '.' are allowed (no wildcards)"
                )


def _leaves(proto) -> dict:
    """Name -> (leaf, placeholders, entry) of every key in the protocol."""
    base = proto.key_base + "/"
    out = {}
    for i, e in enumerate(proto.keys):
        where = f"{proto.path}: keys[{i}]"
        name, key = (e.get("name"), e.get("key")) if isinstance(e, dict) else (None, None)
        if not (isinstance(name, str) and name.isidentifier() and isinstance(key, str)):
            raise codec.ProtocolError(f"{where}: needs a `name` (an identifier) and a `key`")
        if name in out or name == "base" or hasattr(Keys, name):
            raise codec.ProtocolError(f"{where}: key name {name!r} is taken")
        if not key.startswith(base):
            raise codec.ProtocolError(f"{where}: {key!r} is not under key_base {proto.key_base!r}")
        leaf = key[len(base) :]
        try:
            validate_name(f"keys[{i}]", _PLACEHOLDER.sub("x", leaf))
        except KeyError_ as err:
            raise codec.ProtocolError(f"{proto.path}: {err}") from None
        out[name] = (leaf, _PLACEHOLDER.findall(leaf), e)
    return out


class Keys:
    """The key expressions of one robot: one method per key of the protocol."""

    def __init__(self, prefix: str = DEFAULT_PREFIX, robot: str = DEFAULT_ROBOT, protocol=None):
        validate_name("prefix", prefix)
        validate_name("robot", robot)
        self.base = f"{prefix}/{robot}"
        self._leaves = _leaves(protocol or codec.protocol())

    def __str__(self) -> str:
        return self.base

    def __getattr__(self, name):
        # Only called for names that are not attributes: the protocol's keys.
        leaves = self.__dict__.get("_leaves", {})
        if name not in leaves:
            raise AttributeError(f"no key {name!r} in the protocol (keys: {', '.join(leaves)})")
        leaf, params, entry = leaves[name]

        def key(*args):
            if len(args) != len(params):
                raise TypeError(f"{name}() takes {len(params)} argument(s) {params}, got {len(args)}")
            it = iter(args)
            return f"{self.base}/{_PLACEHOLDER.sub(lambda _: str(next(it)), leaf)}"

        key.__name__ = name
        key.__doc__ = "{payload}; {publisher} -> {subscribers}, {rate}.".format_map(
            {k: entry.get(k, "?") for k in ("payload", "publisher", "subscribers", "rate")}
        )
        return key

    def ready_all(self) -> str:
        """Every peer's liveliness token (``ready/*``)."""
        return self.ready("*")

    def all(self) -> str:
        """Everything of this robot (``**``), for observers."""
        return f"{self.base}/**"

    def describe(self) -> list:
        """The protocol's key entries with the keys of this robot, as
        ``dtp interfaces --json --prefix P --robot R`` lists them."""
        return [dict(e, key=f"{self.base}/{leaf}") for leaf, _, e in self._leaves.values()]
