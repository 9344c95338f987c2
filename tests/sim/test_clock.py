"""The sim's clocks on a memory bus and fake time: integration, late commands, liveliness."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable

import msgspec
import numpy as np
import pytest

from protocol.codec import decoder, encode
from protocol.keys import Keys
from protocol.memory_bus import MemoryHub
from protocol.messages import Command, SensorFrame, SimReport
from protocol.scenario import Scenario
from sim.clock import FakeTime, WallTime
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
    """A World that records, per frame, every integration piece (duration and input).

    ``sense_cost`` [s] is spent on the fake clock by every sensing: an overloaded sim.
    """

    def __init__(self, sc: Scenario, time: FakeTime | None = None, sense_cost: float = 0.0):
        super().__init__(sc, np.random.default_rng(sc.seed))
        self.frames: list[list[tuple[float, FloatArray]]] = []
        self.time, self.sense_cost = time, sense_cost

    def sense(self, t: float) -> SensorBatch:
        self.frames.append([])
        if self.time is not None and self.sense_cost:
            self.time.spend(self.sense_cost)
        return super().sense(t)

    def step(self, u: FloatArray, h: float) -> None:
        self.frames[-1].append((h, u.copy()))
        super().step(u, h)


class _Agents:
    """Fake agents: robot i answers frame k with u = (k, 0) after ``delay[i]`` seconds.

    A delay of None never answers. On a :class:`FakeTime` the delays are fake time.
    """

    def __init__(
        self, hub: MemoryHub, keys: Keys, delay: list[float | None], time: FakeTime | None
    ) -> None:
        self.bus = hub.bus()
        self.keys, self.delay, self.time = keys, delay, time
        self.tokens = [self.bus.declare_token(keys.alive(i)) for i in range(len(delay))]
        self.sub = self.bus.subscribe(keys.sensors())
        self.dec = decoder(SensorFrame)
        self.seen: list[SensorFrame] = []

    def _answer(self, f: SensorFrame) -> None:
        self.seen.append(f)
        cmd = Command(f.robot, f.frame, (float(f.frame), 0.0), state_seq=f.frame + 1)
        self.bus.publish(self.keys.cmd(f.robot), encode(cmd))

    def _later(self, delay: float, fn: Callable[[], None]) -> None:
        if self.time is not None:
            self.time.call_later(delay, fn)
        else:
            asyncio.get_running_loop().call_later(delay, fn)

    async def serve(self) -> None:
        while True:
            for sample in await self.sub.batch():
                f = self.dec.decode(sample.payload)
                d = self.delay[f.robot]
                if d is None:
                    continue
                if d <= 0:
                    self._answer(f)
                else:
                    self._later(d, functools.partial(self._answer, f))


async def _run(
    sc: Scenario,
    delay: list[float | None],
    *,
    sense_cost: float = 0.0,
    time: FakeTime | None = None,
    hub: MemoryHub | None = None,
    agents: _Agents | None = None,
) -> tuple[SimReport, _Recorder]:
    """Run the sim against fake agents on a memory bus, on fake time unless told."""
    time = time or FakeTime()
    hub = hub or MemoryHub()
    keys = Keys("clock-test")
    agents = agents or _Agents(hub, keys, delay, time)
    world = _Recorder(sc, time, sense_cost)
    task = asyncio.create_task(agents.serve())
    try:
        report = await run_sim(hub.bus(), sc, keys, time=time, world=world)
    finally:
        task.cancel()
    return report, world


@pytest.mark.asyncio
async def test_realtime_frames_integrate_exactly_h() -> None:
    sc = scenario()
    report, world = await _run(sc, [0.0, 0.01, 0.02])
    assert len(world.frames) == sc.frames == report.frames
    for pieces in world.frames:
        assert sum(dt for dt, _ in pieces) == pytest.approx(H, abs=1e-12)
        assert all(dt >= 0 for dt, _ in pieces)
    # Robot 2's command for frame k switches its input mid-frame: two pieces or more.
    assert all(len(p) >= 2 for p in world.frames[1:])
    assert report.deadline_misses == [0, 0, 0]
    assert report.delay_max_s == pytest.approx(0.02)
    assert report.behind_max_s == pytest.approx(0.0, abs=1e-9)
    assert report.wall_s == pytest.approx(sc.duration_s)


class _Timed(_Recorder):
    """A :class:`_Recorder` that also keeps when (fake time) each frame was stepped."""

    def __init__(self, sc: Scenario, time: FakeTime) -> None:
        super().__init__(sc, time)
        self.stepped: list[list[float]] = []

    def sense(self, t: float) -> SensorBatch:
        self.stepped.append([])
        return super().sense(t)

    def step(self, u: FloatArray, h: float) -> None:
        assert self.time is not None
        self.stepped[-1].append(self.time.now())
        super().step(u, h)


async def _timed(sc: Scenario, delay: list[float | None]) -> _Timed:
    time = FakeTime()
    world = _Timed(sc, time)
    hub, keys = MemoryHub(), Keys("clock-test")
    task = asyncio.create_task(_Agents(hub, keys, delay, time).serve())
    try:
        await run_sim(hub.bus(), sc, keys, time=time, world=world)
    finally:
        task.cancel()
    return world


@pytest.mark.asyncio
@pytest.mark.parametrize(
    ("delay", "first_step", "last_step"),
    [
        # every command in by 20 ms: the frame is stepped then, all at once
        ([0.0, 0.01, 0.02], 0.02, 0.02),
        # robot 2 straggles to 45 ms: at 30 ms, past half the 50 ms period
        # (sim.clock.DEFER_PERIODS), the backlog is stepped, then each arrival as it comes
        ([0.0, 0.03, 0.045], 0.03, 0.045),
    ],
)
async def test_realtime_steps_the_world_once_the_frames_commands_are_in(
    delay: list[float | None], first_step: float, last_step: float
) -> None:
    """The pieces between arrivals are integrated after the frame's last command (or half
    its period), not at each arrival, where they took a core from agents still computing;
    they are the same pieces, so the world ends where stepping at each arrival leaves it."""
    sc = scenario()
    _, stepwise = await _run(sc, delay)
    world = await _timed(sc, delay)
    for k, times in enumerate(world.stepped[1:], 1):
        arrivals = sorted(times)[:-1]  # the last step is the frame's end
        assert min(arrivals) == pytest.approx(k * H + first_step), (k, times)
        assert max(arrivals) == pytest.approx(k * H + last_step), (k, times)
    assert [[dt for dt, _ in f] for f in world.frames] == [
        [dt for dt, _ in f] for f in stepwise.frames
    ]
    assert np.array_equal(world.p, stepwise.p) and np.array_equal(world.v, stepwise.v)


@pytest.mark.asyncio
async def test_realtime_behind_the_wall_clock_still_integrates_h() -> None:
    sc = scenario(duration_s=0.5, warmup_s=0.1)
    report, world = await _run(sc, [0.0, 0.0, 0.0], sense_cost=1.5 * H)
    assert len(world.frames) == sc.frames
    for pieces in world.frames:
        assert sum(dt for dt, _ in pieces) == pytest.approx(H, abs=1e-12)
    # Each frame takes 1.5 h: the last one starts 0.5 h (frames - 1) + 1.5 h late.
    assert report.behind_max_s == pytest.approx(0.5 * H * (sc.frames - 1) + 1.5 * H)
    assert report.wall_s == pytest.approx(1.5 * H * sc.frames)


@pytest.mark.asyncio
async def test_realtime_late_commands_apply_when_they_arrive() -> None:
    # Robot 2 answers 1.5 h after each frame: always in a later frame.
    sc = scenario()
    report, world = await _run(sc, [0.0, 0.0, 1.5 * H])
    assert report.deadline_misses[:2] == [0, 0]
    assert report.deadline_misses[2] == sc.frames  # every frame missed, and counted
    assert report.delay_max_s == pytest.approx(1.5 * H)
    # Yet they applied when they came: robot 2's input is its command for an earlier
    # frame (u = (frame, 0)), newer ones replacing older ones.
    seen = [float(u[2, 0]) for pieces in world.frames for _, u in pieces]
    assert max(seen) == sc.frames - 2  # frame 18's command came 1.5 h later, in frame 19
    assert seen == sorted(seen)
    for k, pieces in enumerate(world.frames[1:], start=1):
        assert all(u[2, 0] < k for _, u in pieces)  # never frame k's own (it is late)


@pytest.mark.asyncio
async def test_lockstep_holds_the_last_command_after_the_deadline() -> None:
    sc = scenario(clock={"mode": "lockstep", "deadline_s": 0.2})
    report, world = await _run(sc, [0.0, 0.1, 0.3])
    assert report.deadline_misses == [0, 0, sc.frames]
    assert all(len(p) == 1 and p[0][0] == H for p in world.frames)
    # Robot 2's commands always come too late for their frame: its input stays zero.
    assert all(u[2, 0] == 0.0 for pieces in world.frames for _, u in pieces)
    assert [u[1, 0] for pieces in world.frames for _, u in pieces] == list(range(sc.frames))


@pytest.mark.asyncio
async def test_lockstep_frames_name_the_broadcasts_of_the_previous_commands() -> None:
    """Each frame lists the other robots' last state seqs from their frame k-1 commands
    (the agents step once they hold them); realtime frames name none."""
    time = FakeTime()
    hub = MemoryHub()
    sc = scenario(clock={"mode": "lockstep", "deadline_s": 0.2})
    agents = _Agents(hub, Keys("clock-test"), [0.0, 0.0, 0.0], time)
    await _run(sc, [], time=time, hub=hub, agents=agents)
    first = [f for f in agents.seen if f.frame == 0]
    assert all(f.state_seqs == [] for f in first)
    later = [f for f in agents.seen if f.frame == 5]
    assert {f.robot: f.state_seqs for f in later} == {
        0: [(1, 5), (2, 5)],
        1: [(0, 5), (2, 5)],
        2: [(0, 5), (1, 5)],
    }
    time, hub = FakeTime(), MemoryHub()
    realtime = _Agents(hub, Keys("clock-test"), [0.0, 0.0, 0.0], time)
    await _run(scenario(), [], time=time, hub=hub, agents=realtime)
    assert all(f.state_seqs == [] for f in realtime.seen)


@pytest.mark.asyncio
async def test_robot_lost_while_the_others_wait_is_not_waited_for() -> None:
    """One liveliness watch for the whole run: a robot dying in frame 0 is not waited for."""
    time = FakeTime()
    hub = MemoryHub()
    sc = scenario(clock={"mode": "lockstep", "deadline_s": 5.0})
    agents = _Agents(hub, Keys("clock-test"), [0.0, 0.0, None], time)
    time.call_later(0.01, agents.tokens[2].undeclare)  # robot 2 never answers, then dies
    report, _ = await _run(sc, [], time=time, hub=hub, agents=agents)
    assert report.lost_at == [None, None, 0.0]
    assert report.deadline_misses == [0, 0, 0]
    assert report.wall_s < 1.0  # it did not wait out the 5 s deadline


@pytest.mark.asyncio
async def test_agents_never_coming_up_release_everything() -> None:
    hub = MemoryHub()
    keys = Keys("timeout-test")
    sc = scenario(clock={"mode": "lockstep", "start_timeout_s": 0.05})
    with pytest.raises(SimError, match="only 0 of 3"):
        await run_sim(hub.bus(), sc, keys, time=FakeTime())
    assert hub.routes == [] and hub.watches == []
    assert keys.sim_alive not in hub.tokens


@pytest.mark.asyncio
async def test_realtime_on_the_wall_clock_integrates_h() -> None:
    """The one test on the real clock: it checks the integration, and timing only loosely."""
    sc = scenario(duration_s=0.3, warmup_s=0.1)
    hub = MemoryHub()
    delays = [0.0, 0.005, 0.01]
    agents = _Agents(hub, Keys("clock-test"), [*delays], None)
    report, world = await _run(sc, [], time=WallTime(), hub=hub, agents=agents)  # type: ignore[arg-type]
    for pieces in world.frames:
        assert sum(dt for dt, _ in pieces) == pytest.approx(H, abs=1e-12)
    # Lower bounds only, which load cannot break (it only lengthens delays and frames); the
    # 1 µs covers asyncio firing a timer up to its clock resolution early.
    # τ is measured from when a frame left: the slowest agent answers 10 ms after that.
    assert report.delay_max_s >= max(delays) - 1e-6
    # Realtime never runs ahead of the schedule: frame k ends no earlier than k h + h.
    assert report.wall_s >= report.frames * H - 1e-6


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


class _FallsSilent(_Agents):
    """Robot 2 answers until frame ``last``, then never again (a cut link)."""

    def __init__(self, hub: MemoryHub, keys: Keys, time: FakeTime, last: int) -> None:
        super().__init__(hub, keys, [0.0, 0.0, 0.0], time)
        self.last = last

    def _answer(self, f: SensorFrame) -> None:
        if f.robot != 2 or f.frame <= self.last:
            super()._answer(f)


@pytest.mark.asyncio
async def test_realtime_robot_without_commands_brakes_to_rest() -> None:
    """A silent robot coasts on its last command for clock.command_hold_s, then brakes."""
    sc = scenario(
        duration_s=2.0, clock={"mode": "realtime", "deadline_s": H, "command_hold_s": 0.3}
    )
    time, hub = FakeTime(), MemoryHub()
    last = 10
    agents = _FallsSilent(hub, Keys("clock-test"), time, last)
    report, world = await _run(sc, [], time=time, hub=hub, agents=agents)
    hold = round(0.3 / H)
    inputs = [pieces[0][1][2] for pieces in world.frames]  # robot 2's input at each frame start
    for k in range(last + 1, last + hold + 1):  # coasting on frame 10's command
        assert inputs[k][0] == float(last), k
    assert inputs[last + hold + 1][0] < 0.0  # braking against its motion
    assert float(np.hypot(*world.v[2])) < 1e-6  # at rest at the end
    assert float(np.hypot(*world.v[1])) > 1.0  # robot 1 kept its commands (u = (k, 0))
    frames_silent = sc.frames - (last + 1) - hold
    assert report.braked_frames == [0, 0, frames_silent]  # counted, not silent


def test_a_wall_clock_wait_never_swallows_a_cancel() -> None:
    # asyncio.wait_for (Python 3.11) returned the batch and dropped a cancel that came in
    # the loop turn the batch arrived: on the memory bus, Ctrl-C never ended a run.
    async def cancelled_as_it_arrives() -> bool:
        ready = asyncio.Event()

        class Source:
            async def batch(self) -> list[int]:
                await ready.wait()
                return [1]

        task = asyncio.create_task(WallTime().next_batch(Source(), 10.0))
        for _ in range(3):
            await asyncio.sleep(0)  # waiting for its batch
        ready.set()
        task.cancel()  # in the same turn
        try:
            await task
        except asyncio.CancelledError:
            return True
        return False

    assert asyncio.run(cancelled_as_it_arrives())
