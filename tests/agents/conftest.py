"""Brain-level tests on the real simulator: :class:`sim.world.World` senses and moves the
robots, :func:`sim.shell.sensor_frames` builds their wire frames, and N
:class:`agents.brain.Brain` instances close the loop in lockstep.

The runtime never imports agents and sim into one process (tests/test_layers.py); a test
may, and then it runs the robots on exactly the sensor and motion models ``swarm run``
uses (omni dynamics, heading, NLOS, dropouts: whatever the scenario says), with the sim's
contract that frame k's broadcasts are delivered before frame k+1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from agents.brain import Brain, Step
from protocol.messages import LidarScan, SensorFrame, StateBroadcast
from protocol.paths import formation_reference
from protocol.scenario import LidarSpec, ObstacleSpec, Scenario, load_scenario
from sim.kinematics import OmniState
from sim.lidar import ray_angles
from sim.obstacles import Obstacles
from sim.shell import sensor_frames
from sim.world import World

FloatArray = NDArray[np.float64]
Circle = tuple[tuple[float, float], float]

#: the sim's noise and imperfections, all off (``Loop(noise=False)``)
NOISE_FREE: dict[str, dict[str, float]] = {
    "uwb": {
        "sigma_m": 0.0,
        "nlos_probability": 0.0,
        "outlier_probability": 0.0,
        "dropout_probability": 0.0,
        "nlos_detection_probability": 0.0,
        "nlos_false_alarm_probability": 0.0,
    },
    "odometry": {"sigma_v": 0.0, "heading_sigma_rad": 0.0},
    "lidar": {"sigma_m": 0.0, "dropout_probability": 0.0},
}


def scenario_with(base: str | Scenario = "circle", **sections: Any) -> Scenario:
    """The built-in scenario with some fields changed, e.g. ``trigger={"rule": "paper"}``.

    Followers localise from the anchors unless ``localisation`` is given: the numbers
    pinned by these tests describe the anchor mode (tests/agents/test_relative.py runs
    the paper's relative mode).
    """
    sc = load_scenario(base) if isinstance(base, str) else base
    sections.setdefault("localisation", {"followers": "anchors"})
    return sc.with_overrides(**sections)


def lidar_scan(
    position: FloatArray,
    heading: float,
    circles: Sequence[Circle],
    rays: int = 180,
    max_range: float = 8.0,
) -> LidarScan:
    """The sim's noise-free scan from ``position`` of circular obstacles (centre, radius)."""
    obstacles = Obstacles([ObstacleSpec(center=c, radius=r) for c, r in circles])
    amin, step = ray_angles(LidarSpec(rays=rays, max_range_m=max_range))
    p = np.asarray(position, dtype=np.float64).reshape(1, 2)
    d = obstacles.raycast(p, np.array([heading]), amin, step, rays, max_range)
    return LidarScan(amin, step, max_range, d.reshape(-1).tolist())


class Loop:
    """N brains on the real simulated world, in lockstep.

    Parameters
    ----------
    scenario : Scenario
        What the brains are given; the world runs it too, with the changes below.
    seed : int
        The world's one random generator (initial scatter and every sensor's noise).
    obstacles : list of ((x, y), r)
        Circles added to the scenario's obstacles: the lidar carriers see them and UWB
        ranges through them are NLOS.
    noise : bool
        False: the world measures exactly (no range, odometry or lidar noise, no NLOS,
        outliers or dropouts); the brains still assume the scenario's σ.
    initial_error : float [m], optional
        The world's start scatter (``formation.initial_error_m``).
    headings : (N,) [rad, world], optional
        Start headings (each kept by omni robots in ``"hold"`` mode).
    """

    def __init__(
        self,
        scenario: Scenario,
        seed: int = 0,
        obstacles: Sequence[Circle] = (),
        noise: bool = True,
        initial_error: float | None = None,
        headings: Sequence[float] | None = None,
    ) -> None:
        self.sc = scenario
        self.n = scenario.robots
        changes: dict[str, Any] = dict(NOISE_FREE) if not noise else {}
        if obstacles:
            extra = [ObstacleSpec(center=c, radius=r) for c, r in obstacles]
            changes["obstacles"] = [*scenario.obstacles, *extra]
        if initial_error is not None:
            changes["formation"] = {"initial_error_m": initial_error}
        if headings is not None:
            changes["dynamics"] = {"heading_mode": "hold"}
        self.world_scenario = scenario.with_overrides(**changes)
        self.world = World(self.world_scenario, np.random.default_rng(seed))
        if headings is not None:
            self.world.heading[:] = np.asarray(headings, dtype=np.float64)
            self.world.omni = OmniState.zeros(self.n, self.world.heading)
        self.brains = [Brain(scenario, i) for i in range(self.n)]
        self.k = 0
        self.pending: list[StateBroadcast] = []
        self.steps: list[list[Step | None]] = []
        self.broadcasts = np.zeros(self.n, dtype=np.int64)

    @property
    def t(self) -> float:
        return self.k * self.sc.period_s

    @property
    def p(self) -> FloatArray:
        """(N, 2) [m, world]: the world's true positions (assignable)."""
        return self.world.p

    @p.setter
    def p(self, value: FloatArray) -> None:
        self.world.p[:] = value

    @property
    def v(self) -> FloatArray:
        """(N, 2) [m/s, world]: the world's true velocities (assignable; an omni robot's
        odometry reads its wheels, which this does not set)."""
        return self.world.v

    @v.setter
    def v(self, value: FloatArray) -> None:
        self.world.v[:] = value

    @property
    def heading(self) -> FloatArray:
        """(N,) [rad, world]: the world's true headings."""
        return self.world.heading

    @property
    def alive(self) -> NDArray[np.bool_]:
        return self.world.active

    def frames(self) -> dict[int, SensorFrame]:
        """This frame's sensing of every live robot, as the sim sends it."""
        live = np.flatnonzero(self.world.active).tolist()
        return sensor_frames(self.world.sense(self.t), self.k, live)

    def frame(self, i: int) -> SensorFrame:
        """Robot i's frame now (senses the whole world once more)."""
        return self.frames()[i]

    def lose(self, i: int) -> None:
        """Robot i disappears: it stops, stops ranging, and every brain is told."""
        self.world.deactivate(i)
        for j, b in enumerate(self.brains):
            if j != i:
                b.mark_lost(i)

    def step(self) -> list[Step | None]:
        for msg in self.pending:
            for j, b in enumerate(self.brains):
                if self.alive[j]:
                    b.receive(msg)
        self.pending = []
        frames = self.frames()
        out: list[Step | None] = []
        u = np.zeros((self.n, 2))
        for i, b in enumerate(self.brains):
            if i not in frames:
                out.append(None)
                continue
            st = b.step(frames[i])
            assert st is not None  # frames here always move on
            out.append(st)
            u[i] = st.command.u
            if st.broadcast is not None:
                self.pending.append(st.broadcast)
                self.broadcasts[i] += 1
        self.world.step(u, self.sc.period_s)
        self.steps.append(out)
        self.k += 1
        return out

    def run(self, seconds: float, each: Callable[[Loop], None] | None = None) -> None:
        for _ in range(round(seconds / self.sc.period_s)):
            self.step()
            if each is not None:
                each(self)

    def errors(self) -> FloatArray:
        """(N,) distance of every robot from its formation reference now [m]."""
        ref = np.array([formation_reference(self.sc, i, self.t).position for i in range(self.n)])
        return np.asarray(np.linalg.norm(self.p - ref, axis=1), dtype=np.float64)

    def shape_errors(self) -> FloatArray:
        """(N,) error of every robot relative to the leader's true position [m]."""
        off = np.array(self.sc.formation.offsets[: self.n], dtype=np.float64)
        return np.asarray(np.linalg.norm(self.p - self.p[0] - off, axis=1), dtype=np.float64)


@pytest.fixture
def loop() -> type[Loop]:
    """The closed-loop harness class."""
    return Loop


@pytest.fixture
def scen() -> Callable[..., Scenario]:
    """``scen(base="circle", section={field: value}, ...)``: a modified scenario."""
    return scenario_with


@pytest.fixture
def scan() -> Callable[..., LidarScan]:
    """``scan(position, heading, circles)``: the sim's noise-free lidar scan."""
    return lidar_scan
