"""What every process of a run must agree on before it takes part, and how it checks.

- **One scenario.** The sim's start event carries the digest of its resolved scenario
  (:func:`scenario_digest`); an agent or a tap whose own digest differs refuses, with one
  line naming both scenarios, instead of running a different experiment in silence.
- **The end of the run is acknowledged.** The final statuses and the sim's report are
  requests the tap answers once it has counted them (:func:`deliver`), not puts followed
  by a close and a hope: a process closes its session only after the tap said so.
- **One process per robot id.** An agent asks for the liveliness tokens of its ids
  before it declares its own (:meth:`protocol.bus.Bus.alive_tokens`) and refuses if one is
  alive. Two agents started within the same few milliseconds can still both pass: the
  check is for the human mistake (a second terminal, a second compose file), not a lock.
"""

from __future__ import annotations

import asyncio
import hashlib

import msgspec

from protocol.bus import Bus
from protocol.scenario import Scenario

__all__ = [
    "ACK_ATTEMPTS",
    "ACK_TIMEOUT_S",
    "SIM_ONLY_FIELDS",
    "Refused",
    "deliver",
    "digest_mismatch",
    "scenario_digest",
]

#: [s] how long one delivery attempt waits for the tap's acknowledgement ...
ACK_TIMEOUT_S = 3.0
#: ... and how many attempts before falling back to a plain put
ACK_ATTEMPTS = 3

#: fields of a scenario that only the sim reads (`python -m sim --clock/--seed` override
#: them) or that do not change the experiment: left out of the digest
SIM_ONLY_FIELDS = ("name", "description", "seed", "clock")


class Refused(RuntimeError):
    """This process must not take part in the run (one line, for the user)."""


def scenario_digest(scenario: Scenario) -> str:
    """A 16-hex-digit digest of everything in ``scenario`` that the agents and the tap
    rely on (all but :data:`SIM_ONLY_FIELDS`)."""
    fields = msgspec.to_builtins(scenario)
    for name in SIM_ONLY_FIELDS:
        fields.pop(name, None)
    return hashlib.sha256(msgspec.json.encode(fields, order="sorted")).hexdigest()[:16]


def digest_mismatch(mine: Scenario, sim_name: str, sim_digest: str) -> str | None:
    """None if the sim's scenario (as its start event names it) is ``mine``, else the
    one-line reason to refuse. A sim that sends no digest (older) is not refused."""
    own = scenario_digest(mine)
    if not sim_digest or sim_digest == own:
        return None
    return (
        f"this process's scenario {mine.name!r} (digest {own}) is not the sim's "
        f"{sim_name!r} (digest {sim_digest}): give every process of the run the same "
        "scenario (swarm run writes it to DIR/scenario.json)"
    )


async def deliver(bus: Bus, key: str, payload: bytes) -> bool:
    """Send ``payload`` on ``key`` as a request the tap acknowledges; True once it did.

    Retried :data:`ACK_ATTEMPTS` times. With nobody serving ``key`` (no tap in this run,
    or a router whose access control does not allow queries) a request comes back empty at
    once: then the payload is published instead, as before acknowledgements, and False is
    returned.
    """
    for attempt in range(ACK_ATTEMPTS):
        if await bus.request(key, payload, ACK_TIMEOUT_S):
            return True
        if attempt + 1 < ACK_ATTEMPTS:
            await asyncio.sleep(0.1 * (attempt + 1))
    bus.publish(key, payload)
    return False
