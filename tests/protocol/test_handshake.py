"""The run's handshake: one scenario digest, one live process per robot id; and the bus
calls it rests on (liveliness query, request/serve) on the in-memory bus."""

from __future__ import annotations

import asyncio

import pytest

from protocol.handshake import digest_mismatch, scenario_digest
from protocol.memory_bus import MemoryHub
from protocol.scenario import load_scenario


def test_the_digest_ignores_what_only_the_sim_reads_and_sees_the_rest() -> None:
    circle = load_scenario("circle")
    same = circle.with_overrides(seed=9, name="copy", clock={"mode": "realtime"})
    assert scenario_digest(same) == scenario_digest(circle)
    assert scenario_digest(load_scenario("sine")) != scenario_digest(circle)
    assert scenario_digest(circle.with_overrides(duration_s=50.0)) != scenario_digest(circle)


def test_a_mismatch_is_one_line_naming_both_scenarios() -> None:
    circle, sine = load_scenario("circle"), load_scenario("sine")
    assert digest_mismatch(circle, "circle", scenario_digest(circle)) is None
    assert digest_mismatch(circle, "old sim", "") is None  # a sim that sends no digest
    why = digest_mismatch(circle, "sine", scenario_digest(sine))
    assert why is not None and "\n" not in why
    assert "'circle'" in why and "'sine'" in why


def test_memory_bus_answers_liveliness_queries_and_requests() -> None:
    async def main() -> None:
        hub = MemoryHub()
        a, b = hub.bus(), hub.bus()
        a.declare_token("s/robot/1/alive")
        assert await b.alive_tokens("s/robot/*/alive") == ["s/robot/1/alive"]
        assert await b.request("s/final", b"x", 0.1) == []  # nobody serves it
        served = b.serve("s/*")

        async def answer() -> None:
            async for req in served:
                req.reply(req.payload.upper())

        task = asyncio.create_task(answer())
        assert await a.request("s/final", b"ok", 1.0) == [b"OK"]
        task.cancel()
        await a.close()
        await b.close()
        assert await hub.bus().alive_tokens("**") == []

    asyncio.run(main())


@pytest.mark.parametrize("robots", [[2], [1, 2, 3]])
def test_an_agent_with_a_live_id_is_refused(robots: list[int]) -> None:
    from agents.shell import run_agents
    from protocol.handshake import Refused
    from protocol.keys import Keys

    async def main() -> None:
        hub = MemoryHub()
        keys = Keys("dup")
        first = hub.bus()
        first.declare_token(keys.alive(2))
        with pytest.raises(Refused, match="robot 2 is already running"):
            await run_agents(hub.bus(), load_scenario("circle"), keys, robots)

    asyncio.run(main())
