"""The agent shell on an in-memory bus: bad input dropped and counted (never a crash),
liveliness applied to the frame it arrived before, neighbours that come back, the status
period, and a clean shutdown. Fig. 2's loop with its I/O."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
import pytest
import pytest_asyncio

from agents.shell import run_agent
from agents.supervisor import FOLLOWING
from protocol.codec import decoder, encode
from protocol.keys import Keys
from protocol.memory_bus import MemoryBus, MemoryHub
from protocol.messages import AgentStatus, SensorFrame, SimEvent, StateBroadcast
from protocol.paths import formation_reference
from protocol.scenario import Scenario


@dataclass
class Rig:
    """One agent (robot 1) under test, and a fake sim/neighbours on the same hub."""

    sc: Scenario
    keys: Keys
    hub: MemoryHub
    other: MemoryBus
    task: asyncio.Task[AgentStatus]
    statuses: list[AgentStatus] = field(default_factory=list)
    commands: int = 0

    def publish(self, key: str, msg: Any) -> None:
        self.other.publish(key, encode(msg))

    def collect(self) -> None:
        dec = decoder(AgentStatus)
        for s in self._status.poll():
            self.statuses.append(dec.decode(s.payload))
        self.commands += len(self._cmd.poll())

    async def settle(self) -> None:
        for _ in range(20):
            await asyncio.sleep(0)
        self.collect()

    async def end(self, frame: int, t: float) -> AgentStatus:
        self.publish(self.keys.clock, SimEvent("end", frame, t))
        final = await asyncio.wait_for(self.task, 5.0)
        self.collect()
        return final


@pytest_asyncio.fixture
async def rig(scen: Callable[..., Scenario]) -> AsyncIterator[Rig]:
    sc = scen()
    keys = Keys("shelltest")
    hub = MemoryHub()
    agent_bus, other = hub.bus(), hub.bus()
    status_sub = other.subscribe(keys.status(1))
    cmd_sub = other.subscribe(keys.cmd(1))
    leader_token = other.declare_token(keys.alive(0))
    task = asyncio.create_task(run_agent(agent_bus, sc, keys, 1))
    for _ in range(100):
        await asyncio.sleep(0)
        if keys.alive(1) in hub.tokens:
            break
    r = Rig(sc, keys, hub, other, task)
    r._status, r._cmd, r.leader_token = status_sub, cmd_sub, leader_token  # type: ignore[attr-defined]
    yield r
    if not task.done():
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    await agent_bus.close()
    await other.close()


def _frames(loop: Any, sc: Scenario, start: int, n: int) -> list[SensorFrame]:
    """Robot 1's frames ``start .. start+n-1``, every robot exactly on its reference.

    The world moves double integrators, whose odometry reads the velocity set here (an
    omni robot's reads its wheels)."""
    lp = loop(sc.with_overrides(dynamics={"model": "double_integrator"}), seed=1, initial_error=0.0)
    out = []
    for k in range(start, start + n):
        lp.k = k
        refs = [formation_reference(sc, i, lp.t) for i in range(sc.robots)]
        lp.p = np.array([r.position for r in refs])
        lp.v = np.array([r.velocity for r in refs])
        out.append(lp.frame(1))
    return out


def _leader(k: int, sc: Scenario) -> StateBroadcast:
    return StateBroadcast(
        0, k + 1, k, k * sc.period_s, (0.0, 0.0), (0.0, 0.0), 0.02, "leader_follower", "x"
    )


@pytest.mark.asyncio
async def test_bad_state_and_stale_frames_are_dropped_and_counted(rig: Rig, loop: Any) -> None:
    """Fig. 2 inputs: a broadcast whose robot id is not its key's, another robot's frame,
    a repeated frame: dropped, counted in dropped_messages, never a crash."""
    frames = _frames(loop, rig.sc, 0, 5)
    for f in frames[:3]:
        rig.publish(rig.keys.sensors(1), f)
    st = _leader(0, rig.sc)
    rig.publish(rig.keys.state(3), msgspec.structs.replace(st, robot=2))  # key says 3
    rig.publish(rig.keys.state(0), st)  # fine
    rig.publish(rig.keys.sensors(1), msgspec.structs.replace(frames[3], robot=2))
    rig.publish(rig.keys.sensors(1), frames[1])  # stale
    rig.publish(rig.keys.sensors(1), frames[2])  # duplicate
    rig.publish(rig.keys.sensors(1), frames[4])
    await rig.settle()
    final = await rig.end(5, 0.5)
    assert final.dropped_messages == 4
    assert rig.commands == 4  # frames 0, 1, 2 and 4: one command each


@pytest.mark.asyncio
async def test_liveliness_is_applied_to_the_frame_it_arrived_before_section_3(
    rig: Rig, loop: Any
) -> None:
    """§3: the leader's token goes away, then a frame comes: that frame already sees the
    leader lost (liveliness is read after the wait, before the batch)."""
    n = 20
    frames = _frames(loop, rig.sc, 0, n + 1)
    for k in range(n):
        rig.publish(rig.keys.state(0), _leader(k, rig.sc))
        rig.publish(rig.keys.sensors(1), frames[k])
        await rig.settle()
    assert all(s.mode in FOLLOWING for s in rig.statuses)
    rig.leader_token.undeclare()  # type: ignore[attr-defined]
    rig.publish(rig.keys.sensors(1), frames[n])
    final = await rig.end(n + 1, frames[n].t)
    assert final.mode == "virtual_structure"
    assert "liveliness" in final.switch_log[-1]


@pytest.mark.asyncio
async def test_a_neighbour_whose_token_comes_back_is_used_again_section_3(
    rig: Rig, loop: Any
) -> None:
    """§3 / eq. (9): the leader lost, then back (its agent restarted, seq from 1): the
    followers return to the leader-follower mode."""
    sc = rig.sc
    frames = _frames(loop, sc, 0, 80)
    for k in range(80):
        if k == 10:
            rig.leader_token.undeclare()  # type: ignore[attr-defined]
        if k == 40:
            rig.leader_token = rig.other.declare_token(rig.keys.alive(0))  # type: ignore[attr-defined]
        if k < 10 or k >= 40:
            st = _leader(k, sc)
            restarted = msgspec.structs.replace(st, seq=k - 39)  # numbered from 1 again
            rig.publish(rig.keys.state(0), st if k < 10 else restarted)
        rig.publish(rig.keys.sensors(1), frames[k])
        await rig.settle()
    final = await rig.end(80, frames[-1].t)
    assert final.mode in FOLLOWING
    assert final.mode_switches == 2
    assert "leader back" in final.switch_log[-1]


@pytest.mark.asyncio
async def test_a_late_joiner_reports_status_once_a_period(rig: Rig, loop: Any) -> None:
    """Fig. 2 loop I/O: first frame at t = 30 s: one status per second, not per frame."""
    frames = _frames(loop, rig.sc, 300, 25)
    for f in frames:
        rig.publish(rig.keys.sensors(1), f)
        await rig.settle()
    await rig.end(325, 32.5)
    periodic = [s for s in rig.statuses if not s.final]
    assert [round(s.t, 1) for s in periodic] == [30.0, 31.0, 32.0]
    # What a frame cost is in the final status only (sorting the steps is not per period).
    assert all(s.step_p50_ms is None for s in periodic)
    final = [s for s in rig.statuses if s.final][-1]
    assert final.step_p50_ms is not None and final.step_p99_ms is not None
    assert 0.0 < final.step_p50_ms <= final.step_p99_ms <= final.step_max_ms
    # A frame's turnaround (arrival to command out) holds its step, frame by frame.
    assert all(s.turnaround_p50_ms is None for s in periodic)
    assert final.turnaround_p50_ms is not None and final.turnaround_p99_ms is not None
    assert final.step_p50_ms <= final.turnaround_p50_ms <= final.turnaround_p99_ms
    assert final.step_max_ms is not None and final.turnaround_max_ms is not None
    assert final.step_max_ms <= final.turnaround_max_ms
    assert final.step_cpu_ms is not None and final.step_cpu_ms > 0.0
    assert final.process_cpu_s is None  # run_agent was given no process CPU clock


@pytest.mark.asyncio
async def test_the_agent_leaves_no_task_behind(scen: Callable[..., Scenario]) -> None:
    """Shutdown: the sim watcher is cancelled *and awaited* before run_agent returns."""
    keys = Keys("shelltest")
    hub = MemoryHub()
    agent_bus, other = hub.bus(), hub.bus()

    test_task = asyncio.current_task()

    async def drive() -> list[asyncio.Task[Any]]:
        await run_agent(agent_bus, scen(), keys, 1)
        mine = (asyncio.current_task(), test_task)
        return [t for t in asyncio.all_tasks() if t not in mine and not t.done()]

    task = asyncio.create_task(drive())
    for _ in range(100):
        await asyncio.sleep(0)
        if keys.alive(1) in hub.tokens:
            break
    other.publish(keys.clock, encode(SimEvent("end", 0, 0.0)))
    left = await asyncio.wait_for(task, 5.0)
    assert not left, left
    await agent_bus.close()
    await other.close()


def test_agent_ids_parse_lists_and_ranges() -> None:
    import argparse

    import pytest

    from agents.__main__ import parse_ids

    assert parse_ids("3") == [3]
    assert parse_ids("1-4") == [1, 2, 3, 4]
    assert parse_ids("0,4-6,9,5") == [0, 4, 5, 6, 9]
    for bad in ("", "a", "5-2", "-1", "1-", "0-100000000"):  # the last: refused, not built
        with pytest.raises(argparse.ArgumentTypeError):
            parse_ids(bad)


@pytest.mark.asyncio
async def test_a_lockstep_frame_waits_for_the_broadcasts_it_names(rig: Rig, loop: Any) -> None:
    """Eq. (14)'s hold is the same on every transport: a frame naming the leader's
    broadcast seq 1 is stepped only once that broadcast has arrived, even if it arrives
    after the frame."""
    frames = _frames(loop, rig.sc, 0, 2)
    rig.publish(rig.keys.sensors(1), frames[0])
    await rig.settle()
    assert rig.commands == 1
    waiting = msgspec.structs.replace(frames[1], state_seqs=[(0, 1), (1, 99)])  # own: ignored
    rig.publish(rig.keys.sensors(1), waiting)
    await rig.settle()
    assert rig.commands == 1  # the leader's broadcast 1 has not come
    rig.publish(rig.keys.state(0), _leader(0, rig.sc))
    await rig.settle()
    assert rig.commands == 2
    final = await rig.end(2, frames[1].t)
    assert final.dropped_messages == 0


@pytest.mark.asyncio
async def test_a_newer_frame_steps_the_waiting_one_without_its_broadcast_and_says_so(
    rig: Rig, loop: Any, caplog: pytest.LogCaptureFixture
) -> None:
    """A frame cannot wait for ever: the robot's next frame steps it as it is, with a
    warning, and then is judged itself (agents.gate.FrameGate.offer)."""
    frames = _frames(loop, rig.sc, 0, 3)
    rig.publish(rig.keys.sensors(1), frames[0])
    await rig.settle()
    waiting = msgspec.structs.replace(frames[1], state_seqs=[(0, 1)])  # never comes
    rig.publish(rig.keys.sensors(1), waiting)
    await rig.settle()
    assert rig.commands == 1
    with caplog.at_level(logging.WARNING, logger="agents"):
        rig.publish(rig.keys.sensors(1), frames[2])  # names nothing: steps at once
        await rig.settle()
    assert rig.commands == 3
    assert "robot 1: frame 1 stepped without the broadcasts it names" in caplog.text
    final = await rig.end(3, frames[2].t)
    assert final.dropped_messages == 0
