import asyncio

import pytest

from protocol.codec import TypedSubscription, encode
from protocol.memory_bus import MemoryHub
from protocol.messages import AgentMessage, SimEvent, StateBroadcast


@pytest.mark.asyncio
async def test_bad_payloads_are_dropped_counted_and_never_raised() -> None:
    hub = MemoryHub()
    rx, tx = hub.bus(), hub.bus()
    sub: TypedSubscription[AgentMessage] = TypedSubscription(rx.subscribe("k/**"), AgentMessage)
    good = StateBroadcast(1, 1, 0, 0.0, (0.0, 0.0), (0.0, 0.0), 0.1, "m", "first")
    tx.publish("k/a", b"\xff\x00garbage")
    tx.publish("k/a", encode(good).replace(b"first", b"fir\xffx"))  # invalid UTF-8
    bad_nan = StateBroadcast(1, 2, 0, 0.0, (float("nan"), 0.0), (0.0, 0.0), 0.1, "m", "first")
    tx.publish("k/a", encode(bad_nan))
    tx.publish("k/a", encode(SimEvent("end", 1, 0.1)).replace(b"end", b"xyz"))
    tx.publish("k/b", encode(good))
    items = await asyncio.wait_for(sub.batch(), 1.0)
    assert [(key, msg) for key, msg, _ in items] == [("k/b", good)]
    assert items[0][2] > 0.0  # stamped on arrival
    assert sub.dropped == 4
    assert sub.drops["invalid"] >= 2 and sum(sub.drops.values()) == 4
    await rx.close()
    await tx.close()
