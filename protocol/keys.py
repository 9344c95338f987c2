"""The versioned key layout, in one place.

``swarm/v1/<swarm-id>/robot/<i>/{state,cmd,sensors,alive,status}`` and
``swarm/v1/<swarm-id>/sim/{truth,clock,alive}``. The version chunk plays the role of
rmw_zenoh's type hash: a v2 swarm never decodes v1 payloads.

Also a small key-expression matcher (``*`` one chunk, ``**`` any number of chunks) so the
in-memory bus routes exactly as zenoh does for the expressions used here.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

__all__ = ["Keys", "intersects", "robot_of", "validate_swarm_id"]

VERSION = "v1"
_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def validate_swarm_id(swarm_id: str) -> str:
    """Return ``swarm_id`` if it is one safe key chunk, else raise ``ValueError``."""
    if not _ID_RE.match(swarm_id):
        raise ValueError(
            f"swarm id {swarm_id!r} must be 1-64 characters of letters, digits, '_' or '-'"
        )
    return swarm_id


@dataclass(frozen=True)
class Keys:
    """Key expressions of one swarm."""

    swarm_id: str

    def __post_init__(self) -> None:
        validate_swarm_id(self.swarm_id)

    @property
    def root(self) -> str:
        return f"swarm/{VERSION}/{self.swarm_id}"

    def robot(self, i: int | str, leaf: str) -> str:
        return f"{self.root}/robot/{i}/{leaf}"

    def state(self, i: int | str = "*") -> str:
        return self.robot(i, "state")

    def cmd(self, i: int | str = "*") -> str:
        return self.robot(i, "cmd")

    def sensors(self, i: int | str = "*") -> str:
        return self.robot(i, "sensors")

    def alive(self, i: int | str = "*") -> str:
        return self.robot(i, "alive")

    def status(self, i: int | str = "*") -> str:
        return self.robot(i, "status")

    @property
    def truth(self) -> str:
        return f"{self.root}/sim/truth"

    @property
    def clock(self) -> str:
        return f"{self.root}/sim/clock"

    @property
    def sim_alive(self) -> str:
        return f"{self.root}/sim/alive"

    @property
    def everything(self) -> str:
        return f"{self.root}/**"


def robot_of(key: str) -> int | None:
    """Robot id in a ``swarm/v1/<id>/robot/<i>/...`` key, or None.

    Read at its fixed position, so a swarm id that happens to be "robot" cannot confuse it.
    """
    parts = key.split("/", 5)
    if len(parts) < 5 or parts[3] != "robot" or not parts[4].isdigit():
        return None
    return int(parts[4])


@lru_cache(maxsize=4096)
def intersects(expr: str, key: str) -> bool:
    """Whether key expression ``expr`` matches concrete key ``key``.

    ``*`` matches one chunk, ``**`` zero or more chunks; chunks starting with ``@`` are not
    matched by wildcards (as in zenoh).
    """
    return _match(tuple(expr.split("/")), tuple(key.split("/")))


def _match(e: tuple[str, ...], k: tuple[str, ...]) -> bool:
    if not e:
        return not k
    head, rest = e[0], e[1:]
    if head == "**":
        return any(
            _match(rest, k[n:])
            for n in range(len(k) + 1)
            if not any(c.startswith("@") for c in k[:n])
        )
    if not k:
        return False
    if head == "*":
        return not k[0].startswith("@") and _match(rest, k[1:])
    return head == k[0] and _match(rest, k[1:])
