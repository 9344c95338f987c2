"""The world as a whole: determinism for a seed, and the sim shell's accounting."""

from __future__ import annotations

import asyncio

import msgspec
import numpy as np
import pytest

from protocol.codec import decoder, encode
from protocol.keys import Keys
from protocol.memory_bus import MemoryHub
from protocol.messages import Command, SensorFrame
from protocol.scenario import Scenario, load_scenario
from sim.shell import run_sim, sensor_frames
from sim.world import World


def scenario(**kw: object) -> Scenario:
    return msgspec.convert({"name": "t", **kw}, Scenario)


def _noisy() -> Scenario:
    return scenario(
        robots=12,
        formation={"offsets": [(float(i % 4), float(i // 4)) for i in range(12)]},
        uwb={
            "nlos_probability": 0.1,
            "outlier_probability": 0.05,
            "dropout_probability": 0.1,
            "max_range_m": 3.0,
        },
        odometry={"heading_sigma_rad": 0.01},
        dynamics={"model": "omni", "heading_mode": "travel"},
        arena={"anchors": [(-5.0, -5.0), (5.0, 5.0)]},
        obstacles=[
            {"kind": "circle", "center": (1.5, 0.5), "radius": 0.2},
            {"kind": "polygon", "points": [(0.4, 1.4), (0.6, 1.4), (0.6, 1.6)]},
        ],
        lidar={"carriers": [0, 5], "rays": 90, "dropout_probability": 0.05},
    )


def _run(sc: Scenario, seed: int, frames: int = 30) -> list[dict[int, SensorFrame]]:
    w = World(sc, np.random.default_rng(seed))
    out = []
    for k in range(frames):
        b = w.sense(k * 0.1)
        out.append(sensor_frames(b, k, list(range(w.n))))
        w.step(np.sin(np.arange(2 * w.n) + k).reshape(w.n, 2) * 0.5, 0.1)
    return out


def test_same_seed_same_world() -> None:
    sc = _noisy()
    a, b = _run(sc, 42), _run(sc, 42)
    assert [msgspec.msgpack.encode(f) for f in a] == [msgspec.msgpack.encode(f) for f in b]
    c = _run(sc, 43)
    assert [msgspec.msgpack.encode(f) for f in a] != [msgspec.msgpack.encode(f) for f in c]


def test_sensor_frames_are_valid_wire_messages() -> None:
    frames = _run(_noisy(), 1, frames=3)[-1]
    dec = decoder(SensorFrame)
    for i, f in frames.items():
        back = dec.decode(encode(f))
        assert back == f and back.robot == i
        assert all(r.peer != i for r in f.robot_ranges)
        assert (f.lidar is not None) == (i in (0, 5))


def test_lost_robot_is_not_ranged() -> None:
    sc = _noisy()
    w = World(sc, np.random.default_rng(0))
    w.deactivate(3)
    b = w.sense(0.0)
    assert 3 not in b.robot.i.tolist() + b.robot.j.tolist()
    assert 3 not in b.anchors.robot.tolist()
    w.deactivate(0)
    assert w.sense(0.1).lidar_robots.tolist() == [5]


def test_builtin_circle_runs_the_omni_model() -> None:
    sc = load_scenario("circle")
    assert sc.dynamics.model == "omni"
    w = World(sc, np.random.default_rng(sc.seed))
    b = w.sense(0.0)
    assert b.robot.i.size == 6 and b.anchors.robot.size == 16


class _Agents:
    """Fake agents on a memory bus: answer every frame, except robot ``slow`` sometimes."""

    def __init__(self, hub: MemoryHub, keys: Keys, n: int, slow: int, skip_every: int) -> None:
        self.bus = hub.bus()
        self.keys, self.n, self.slow, self.skip_every = keys, n, slow, skip_every
        self.tokens = [self.bus.declare_token(keys.alive(i)) for i in range(n)]
        self.sub = self.bus.subscribe(keys.sensors())
        self.dec = decoder(SensorFrame)

    async def serve(self) -> None:
        while True:
            for sample in await self.sub.batch():
                f = self.dec.decode(sample.payload)
                if f.robot == self.slow and f.frame % self.skip_every == 0:
                    continue  # this one never answers frame k: a missed deadline
                self.bus.publish(
                    self.keys.cmd(f.robot), encode(Command(f.robot, f.frame, (0.0, 0.0)))
                )


@pytest.mark.asyncio
async def test_lockstep_deadline_misses_are_counted() -> None:
    sc = scenario(
        robots=3,
        duration_s=2.0,
        warmup_s=0.5,
        formation={"offsets": [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]},
        clock={"deadline_s": 0.02},
    )
    hub = MemoryHub()
    keys = Keys("deadline-test")
    agents = _Agents(hub, keys, 3, slow=2, skip_every=4)
    task = asyncio.create_task(agents.serve())
    try:
        report = await run_sim(hub.bus(), sc, keys)
    finally:
        task.cancel()
    assert report.frames == 20
    assert report.deadline_misses == [0, 0, 5]  # frames 0, 4, 8, 12, 16
