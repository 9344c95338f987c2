import asyncio

import pytest

from protocol.bus import BusError, LivelinessEvent
from protocol.memory_bus import MemoryHub


@pytest.mark.asyncio
async def test_one_ordered_stream_over_several_expressions() -> None:
    hub = MemoryHub()
    a, b = hub.bus(), hub.bus()
    sub = a.subscribe("x/*/s", "x/clock")
    for i in range(5):
        b.publish(f"x/{i}/s", bytes([i]))
        b.publish("x/clock", b"c")
    b.publish("y/0/s", b"not for us")
    got = await asyncio.wait_for(sub.batch(), 1.0)
    assert [s.key for s in got] == [k for i in range(5) for k in (f"x/{i}/s", "x/clock")]
    assert (got[0].key, got[0].payload) == ("x/0/s", b"\x00") and got[0].received > 0
    sub.close()
    b.publish("x/1/s", b"after close")
    assert await sub.batch() == []
    await a.close()
    await b.close()
    with pytest.raises(BusError):
        a.publish("x", b"")


@pytest.mark.asyncio
async def test_async_iteration_ends_when_closed() -> None:
    hub = MemoryHub()
    bus = hub.bus()
    sub = bus.subscribe("k")
    bus.publish("k", b"1")
    bus.publish("k", b"2")

    async def consume() -> list[bytes]:
        return [s.payload async for s in sub]

    task = asyncio.create_task(consume())
    await asyncio.sleep(0)
    sub.close()
    assert await asyncio.wait_for(task, 1.0) == [b"1", b"2"]
    await bus.close()


@pytest.mark.asyncio
async def test_overflow_drops_oldest_and_counts() -> None:
    hub = MemoryHub()
    bus = hub.bus()
    sub = bus.subscribe("k", capacity=3)
    for i in range(10):
        bus.publish("k", bytes([i]))
    got = await sub.batch()
    assert [s.payload[0] for s in got] == [7, 8, 9]
    assert sub.overflowed == 7
    await bus.close()


@pytest.mark.asyncio
async def test_liveliness_history_then_changes() -> None:
    hub = MemoryHub()
    owner, watcher = hub.bus(), hub.bus()
    t1 = owner.declare_token("r/1/alive")
    watch = watcher.watch_liveliness("r/*/alive")
    assert watch.poll() == [LivelinessEvent("r/1/alive", True)]
    owner.declare_token("r/2/alive")
    t1.undeclare()
    await owner.close()  # closing undeclares the remaining token
    events = watch.poll()
    assert events == [
        LivelinessEvent("r/2/alive", True),
        LivelinessEvent("r/1/alive", False),
        LivelinessEvent("r/2/alive", False),
    ]
    await watcher.close()
