"""Agents never read ground truth: nothing an agent subscribes to matches the truth key."""

import asyncio

import pytest

from agents.shell import run_agent
from protocol.keys import Keys, intersects
from protocol.memory_bus import MemoryHub
from protocol.scenario import load_scenario


@pytest.mark.asyncio
async def test_agent_subscriptions_exclude_ground_truth() -> None:
    sc = load_scenario("circle")
    keys = Keys("iso")
    hub = MemoryHub()
    bus = hub.bus()
    task = asyncio.create_task(run_agent(bus, sc, keys, 1))
    for _ in range(100):
        await asyncio.sleep(0.01)
        if keys.alive(1) in hub.tokens:
            break
    exprs = [e for r in hub.routes for e in r.exprs]
    assert exprs, "the agent subscribed to nothing"
    assert not any(intersects(e, keys.truth) for e in exprs)
    assert any(intersects(e, keys.sensors(1)) for e in exprs)
    assert not any(intersects(e, keys.sensors(2)) for e in exprs)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    await bus.close()
