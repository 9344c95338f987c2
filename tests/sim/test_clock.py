"""The sim shell's clocks on a memory bus: realtime integration, late commands, liveliness."""

from __future__ import annotations

import asyncio
import time

import msgspec
import numpy as np
import pytest

import sim.shell
from protocol.bus import LivelinessEvent, Subscription
from protocol.codec import decoder, encode
from protocol.keys import Keys
from protocol.memory_bus import MemoryHub
from protocol.messages import Command, SensorFrame, SimReport
from protocol.scenario import Scenario
from sim.shell import SimError, run_sim
from sim.world import FloatArray, SensorBatch, World

H = 0.05


def scenario(**kw: object) -> Scenario:
    base: dict[str, object] = {
        "name": "t",
        "robots": 3,
        "period_s": H,
        "duration_s": 1.0,
        "warmup_s": 0.5,
        "formation": {"offsets": [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]},
        "clock": {"mode": "realtime", "deadline_s": H},
    }
    return msgspec.convert({**base, **kw}, Scenario)


class _Recorder(World):
    """A World that records, per frame, every integration piece (duration and input)."""

    sense_sleep = 0.0
    frames: list[list[tuple[float, FloatArray]]]

    def __init__(self, *a: object, **kw: object) -> None:
        super().__init__(*a, **kw)  # type: ignore[arg-type]
        self.frames = []
        _Recorder.last = self

    def sense(self, t: float) -> SensorBatch:
        self.frames.append([])
        if self.sense_sleep:
            time.sleep(self.sense_sleep)  # an overloaded sim
        return super().sense(t)

    def step(self, u: FloatArray, h: float) -> None:
        self.frames[-1].append((h, u.copy()))
        super().step(u, h)

    last: _Recorder


class _Agents:
    """Fake agents: robot i answers frame k with u = (k, 0) after ``delay[i]`` seconds."""

    def __init__(self, hub: MemoryHub, keys: Keys, delay: list[float]) -> None:
        self.bus = hub.bus()
        self.keys, self.delay = keys, delay
        self.tokens = [self.bus.declare_token(keys.alive(i)) for i in range(len(delay))]
        self.sub = self.bus.subscribe(keys.sensors())
        self.dec = decoder(SensorFrame)

    def _answer(self, f: SensorFrame) -> None:
        cmd = Command(f.robot, f.frame, (float(f.frame), 0.0))
        self.bus.publish(self.keys.cmd(f.robot), encode(cmd))

    async def serve(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            for sample in await self.sub.batch():
                f = self.dec.decode(sample.payload)
                if self.delay[f.robot] <= 0:
                    self._answer(f)
                else:
                    loop.call_later(self.delay[f.robot], self._answer, f)


async def _run(
    monkeypatch: pytest.MonkeyPatch, sc: Scenario, delay: list[float], sleep: float = 0.0
) -> tuple[SimReport, _Recorder]:
    monkeypatch.setattr(_Recorder, "sense_sleep", sleep)
    monkeypatch.setattr(sim.shell, "World", _Recorder)
    hub = MemoryHub()
    keys = Keys("clock-test")
    agents = _Agents(hub, keys, delay)
    task = asyncio.create_task(agents.serve())
    try:
        report = await run_sim(hub.bus(), sc, keys)
    finally:
        task.cancel()
    return report, _Recorder.last


@pytest.mark.asyncio
async def test_realtime_frames_integrate_exactly_h(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = scenario()
    report, world = await _run(monkeypatch, sc, [0.0, 0.01, 0.02])
    assert len(world.frames) == sc.frames == report.frames
    for pieces in world.frames:
        assert sum(dt for dt, _ in pieces) == pytest.approx(H, abs=1e-12)
        assert all(dt >= 0 for dt, _ in pieces)
    # Robot 2's command for frame k switches its input mid-frame: two pieces or more.
    assert all(len(p) >= 2 for p in world.frames[1:])
    assert report.deadline_misses == [0, 0, 0]
    assert 0.02 <= report.delay_max_s < H
    assert report.behind_max_s < H


@pytest.mark.asyncio
async def test_realtime_behind_the_wall_clock_still_integrates_h(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sc = scenario(duration_s=0.5, warmup_s=0.1)
    report, world = await _run(monkeypatch, sc, [0.0, 0.0, 0.0], sleep=1.5 * H)
    assert len(world.frames) == sc.frames
    for pieces in world.frames:
        assert sum(dt for dt, _ in pieces) == pytest.approx(H, abs=1e-12)
    # Each frame takes 1.5 h of wall time: the last one starts ~0.5 h (frames - 1) late.
    assert report.behind_max_s >= 0.4 * H * (sc.frames - 1)
    assert report.wall_s >= 1.5 * H * sc.frames


@pytest.mark.asyncio
async def test_realtime_late_commands_apply_when_they_arrive(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Robot 2 answers 1.5 h after each frame: always in a later frame.
    sc = scenario()
    report, world = await _run(monkeypatch, sc, [0.0, 0.0, 1.5 * H])
    assert report.deadline_misses[:2] == [0, 0]
    assert report.deadline_misses[2] == sc.frames  # every frame missed, and counted
    assert report.delay_max_s >= 1.5 * H
    # Yet they applied when they came: robot 2's input is its command for an earlier
    # frame (u = (frame, 0)), newer ones replacing older ones.
    seen = [float(u[2, 0]) for pieces in world.frames for _, u in pieces]
    assert max(seen) >= sc.frames - 4
    assert seen == sorted(seen)
    for k, pieces in enumerate(world.frames[1:], start=1):
        assert all(u[2, 0] < k for _, u in pieces)  # never frame k's own (it is late)


@pytest.mark.asyncio
async def test_robot_lost_while_the_others_come_up_is_noticed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """One liveliness watch for the whole run: a loss right after the wait is seen."""
    hub = MemoryHub()
    keys = Keys("lost-test")
    sc = scenario(clock={"mode": "lockstep", "deadline_s": 0.05})
    agents = _Agents(hub, keys, [0.0, 0.0, 0.0])
    wait = sim.shell._wait_for_agents

    async def wait_then_die(
        watch: Subscription[LivelinessEvent], n: int, timeout: float
    ) -> set[int]:
        alive = await wait(watch, n, timeout)
        agents.tokens[2].undeclare()  # robot 2 dies before frame 0
        return alive

    monkeypatch.setattr(sim.shell, "_wait_for_agents", wait_then_die)
    task = asyncio.create_task(agents.serve())
    try:
        report = await run_sim(hub.bus(), sc, keys)
    finally:
        task.cancel()
    assert report.lost_at == [None, None, 0.0]
    assert report.deadline_misses == [0, 0, 0]


@pytest.mark.asyncio
async def test_agents_never_coming_up_release_everything() -> None:
    hub = MemoryHub()
    keys = Keys("timeout-test")
    sc = scenario(clock={"mode": "lockstep", "start_timeout_s": 0.05})
    with pytest.raises(SimError, match="only 0 of 3"):
        await run_sim(hub.bus(), sc, keys)
    assert hub.routes == [] and hub.watches == []
    assert keys.sim_alive not in hub.tokens


def test_odometry_is_rotated_by_the_measured_heading() -> None:
    """Body-frame odometry rotated by the noisy heading: heading noise adds error ∝ |v| σψ."""

    def odom_error(model: str, heading_sigma: float) -> float:
        sc = scenario(
            odometry={"sigma_v": 0.01, "heading_sigma_rad": heading_sigma},
            dynamics={"model": model, "initial_heading_rad": 0.7},
        )
        w = World(sc, np.random.default_rng(3))
        for _ in range(40):  # get the robots moving at ~1 m/s
            w.step(np.tile([2.0, 1.0], (w.n, 1)), 0.05)
        errs = [w.sense(0.0).odom_v - w.v for _ in range(2000)]
        return float(np.sqrt(np.mean(np.square(errs))))

    for model in ("double_integrator", "omni"):
        quiet, noisy = odom_error(model, 0.0), odom_error(model, 0.1)
        assert quiet == pytest.approx(0.01, rel=0.1)
        speed = 1.5  # max_speed: the robots are at it by now
        assert noisy == pytest.approx(np.hypot(0.01, speed * 0.1 / np.sqrt(2)), rel=0.15)


def test_omni_body_velocity_comes_from_the_wheels() -> None:
    sc = scenario(dynamics={"model": "omni", "heading_mode": "travel"})
    w = World(sc, np.random.default_rng(0))
    for _ in range(20):
        w.step(np.tile([1.0, 0.5], (w.n, 1)), 0.05)
    c, s = np.cos(w.heading), np.sin(w.heading)
    body = np.stack([c * w.v[:, 0] + s * w.v[:, 1], c * w.v[:, 1] - s * w.v[:, 0]], axis=1)
    np.testing.assert_allclose(w.body_velocity(), body, atol=1e-12)
    assert np.all(np.linalg.norm(body, axis=1) > 0.3)
