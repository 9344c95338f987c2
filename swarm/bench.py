"""``swarm bench sim``: how long one world step takes, from 10 to 10,000 robots.

One step is what the simulator does every frame h: :meth:`sim.world.World.sense` (UWB
ranges between the modules of every robot pair within range and to every anchor within
range, with the NLOS line-of-sight test against the obstacles; odometry; a lidar scan on
every carrier) plus :meth:`sim.world.World.step` (the omni robots' wheel dynamics).
Building the per-robot wire messages and publishing them is not part of it.

The workload (:func:`bench_scenario`) is a realistic dense swarm: robots on a square grid
1.5 m apart, UWB max range 6 m (about 48 neighbours each: with 2 modules per robot, ~96
two-way module ranges per robot per frame, each serving both robots), noise with NLOS,
outliers and dropouts, anchors on a 9 m grid, one obstacle (alternately a circle of radius
0.4 m and a 0.8 m square) per 15 m x 15 m of the swarm's extent, every 10th robot
carrying a 180-ray lidar with 8 m range, and the omni model. Times are the
median of repeated steps after a warm-up, all measured in one run, so the ratios between
sizes compare like with like.

Writes ``DIR/sim.json`` (:class:`SimBenchReport`, schema ``swarm.sim/1``): one row
per size, the workload's parameters and the numpy and msgspec versions.
"""

from __future__ import annotations

import itertools
import math
import statistics
import time
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
from msgspec import Meta

from protocol.scenario import (
    ArenaSpec,
    DynamicsSpec,
    FormationSpec,
    LidarSpec,
    ObstacleSpec,
    PathSpec,
    Scenario,
    UwbSpec,
)
from sim.world import World
from swarm.schemas import write_report
from swarm.table import Column, format_rows

__all__ = [
    "DEFAULT_SIZES",
    "SimBenchReport",
    "SimBenchRow",
    "SimBenchWorkload",
    "bench_scenario",
    "check_targets",
    "format_table",
    "run_bench",
    "time_world",
]

DEFAULT_SIZES = (10, 100, 1_000, 10_000)
SPACING_M = 1.5  #: grid spacing of the robots [m]
UWB_RANGE_M = 6.0  #: UWB max range of the benchmark [m]
ANCHOR_SPACING_M = 9.0  #: anchor grid [m]
OBSTACLE_CELL_M = 15.0  #: one obstacle per cell of this side [m]
LIDAR_EVERY = 10  #: every k-th robot carries a lidar


class SimBenchRow(msgspec.Struct, frozen=True):
    """One size's timing (:func:`time_world`)."""

    robots: Annotated[int, Meta(ge=1, description="robots of the benchmark world")]
    step_ms: Annotated[float, Meta(ge=0, description="[ms] median wall time of sense() + step()")]
    sense_ms: Annotated[float, Meta(ge=0, description="[ms] median wall time of sense()")]
    physics_ms: Annotated[
        float, Meta(ge=0, description="[ms] median wall time of step() (wheel dynamics)")
    ]
    reps: Annotated[int, Meta(ge=1, description="timed steps, after the warm-up")]
    module_ranges: Annotated[
        int,
        Meta(
            ge=0,
            description="module-to-module UWB range slots between robot pairs in the last "
            "frame, each pair once, missing (NaN) ones included",
        ),
    ]
    anchor_ranges: Annotated[
        int,
        Meta(
            ge=0,
            description="module-to-anchor UWB range slots in the last frame, missing ones included",
        ),
    ]
    lidar_rays: Annotated[
        int, Meta(ge=0, description="lidar rays cast in the last frame (carriers x rays)")
    ]


class SimBenchWorkload(msgspec.Struct, frozen=True):
    """The benchmark world's parameters (:func:`bench_scenario`), the same at every size."""

    spacing_m: Annotated[float, Meta(gt=0, description="[m] grid spacing of the robots")]
    uwb_max_range_m: Annotated[float, Meta(gt=0, description="[m] UWB max range")]
    anchor_spacing_m: Annotated[float, Meta(gt=0, description="[m] anchor grid spacing")]
    obstacle_cell_m: Annotated[
        float, Meta(gt=0, description="[m] side of the square cell holding one obstacle")
    ]
    lidar_every: Annotated[int, Meta(ge=1, description="every k-th robot carries a lidar")]
    dynamics: Annotated[
        Literal["double_integrator", "omni"], Meta(description="the robots' motion model")
    ]
    timing: Annotated[str, Meta(description="what step_ms and the other times are")]


class SimBenchReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.sim/1"):
    """sim.json: the world step time per size, all measured in one run."""

    rows: Annotated[list[SimBenchRow], Meta(description="one per size, in the order asked")]
    workload: Annotated[SimBenchWorkload, Meta(description="the benchmark world")]
    numpy: Annotated[str, Meta(description="numpy version the bench ran with")]
    msgspec: Annotated[str, Meta(description="msgspec version the bench ran with")]


def bench_scenario(robots: int) -> Scenario:
    """The benchmark's world of ``robots`` robots (see the module docstring)."""
    side = math.ceil(math.sqrt(robots))
    k = np.arange(robots)
    grid = np.stack([k % side, k // side], axis=1) * SPACING_M
    offsets = [(float(x), float(y)) for x, y in grid - grid[0]]
    extent = (side - 1) * SPACING_M
    na = max(1, math.ceil(extent / ANCHOR_SPACING_M) + 1)
    anchors = [
        (ax * ANCHOR_SPACING_M - 0.5, ay * ANCHOR_SPACING_M - 0.5)
        for ax in range(na)
        for ay in range(na)
    ]
    obstacles: list[ObstacleSpec] = []
    # Obstacle centres on a 15 m grid inside the swarm's extent (so the density is the
    # same at every size), offset half a spacing so that no robot starts inside one.
    ticks = np.arange(
        0.5 * OBSTACLE_CELL_M, max(extent, 0.5 * OBSTACLE_CELL_M + 1e-9), OBSTACLE_CELL_M
    )
    for cx, x0 in enumerate(ticks):
        for cy, y0 in enumerate(ticks):
            x, y = float(x0) + 0.5 * SPACING_M, float(y0) + 0.5 * SPACING_M
            if (cx + cy) % 2 == 0:
                obstacles.append(ObstacleSpec(kind="circle", center=(x, y), radius=0.4))
            else:
                s = 0.4
                obstacles.append(
                    ObstacleSpec(
                        kind="polygon",
                        points=[(x - s, y - s), (x + s, y - s), (x + s, y + s), (x - s, y + s)],
                    )
                )
    return Scenario(
        name=f"bench-{robots}",
        robots=robots,
        duration_s=10.0,
        warmup_s=1.0,
        period_s=0.1,
        arena=ArenaSpec(
            bounds=(-1.0, -1.0, extent + 1.0, extent + 1.0),
            anchors=anchors,
        ),
        path=PathSpec(kind="line", center=(0.0, 0.0), speed=0.2),
        formation=FormationSpec(offsets=offsets, initial_error_m=0.05),
        uwb=UwbSpec(
            sigma_m=0.1,
            max_range_m=UWB_RANGE_M,
            nlos_probability=0.05,
            outlier_probability=0.01,
            dropout_probability=0.02,
        ),
        dynamics=DynamicsSpec(model="omni"),
        obstacles=obstacles,
        lidar=LidarSpec(carriers=list(range(0, robots, LIDAR_EVERY)), rays=180),
    )


def time_world(robots: int, *, min_reps: int = 10, min_time_s: float = 1.0) -> dict[str, Any]:
    """Median step time of the benchmark world with ``robots`` robots.

    Returns
    -------
    dict
        ``robots``, ``step_ms`` (sense + step), ``sense_ms``, ``physics_ms``, ``reps``,
        ``module_ranges`` (robot-robot module pairs ranged per frame), ``anchor_ranges``,
        ``lidar_rays``.
    """
    sc = bench_scenario(robots)
    world = World(sc, np.random.default_rng(7))
    urng = np.random.default_rng(8)
    h = sc.period_s
    steps, senses, physics = [], [], []
    batch = None
    k = 0
    started = time.perf_counter()
    while True:
        # Jitter around the start, damped so that the density stays what it was.
        u = urng.normal(0.0, 0.3, size=(robots, 2)) - 2.0 * world.v
        t0 = time.perf_counter()
        batch = world.sense(k * h)
        t1 = time.perf_counter()
        world.step(u, h)
        t2 = time.perf_counter()
        if k >= 3:  # warm-up
            steps.append(t2 - t0)
            senses.append(t1 - t0)
            physics.append(t2 - t1)
        k += 1
        if len(steps) >= min_reps and time.perf_counter() - started >= min_time_s:
            break
    assert batch is not None
    return {
        "robots": robots,
        "step_ms": 1e3 * statistics.median(steps),
        "sense_ms": 1e3 * statistics.median(senses),
        "physics_ms": 1e3 * statistics.median(physics),
        "reps": len(steps),
        "module_ranges": int(batch.robot.ranges.size),
        "anchor_ranges": int(batch.anchors.ranges.size),
        "lidar_rays": int(batch.lidar.size),
    }


COLUMNS = (
    Column("robots", width=7),
    Column("step_ms", ".3f", 9),
    Column("ratio", ".2f", 6),
    Column("sense_ms", ".3f", 9),
    Column("physics_ms", ".3f", 10),
    Column("module_ranges", width=13),
    Column("anchor_rngs", width=11),
    Column("lidar_rays", width=10),
    Column("reps", width=5),
)


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a text table with the ratio to the previous size."""
    prev = [None, *(r["step_ms"] for r in rows)]
    return format_rows(
        COLUMNS,
        [
            (
                r["robots"],
                r["step_ms"],
                r["step_ms"] / p if p else None,
                r["sense_ms"],
                r["physics_ms"],
                r["module_ranges"],
                r["anchor_ranges"],
                r["lidar_rays"],
                r["reps"],
            )
            for r, p in zip(rows, prev, strict=False)
        ],
        rule=True,
    )


#: issue 4's targets: step time per size [ms], and the most a 10x in robots may cost
TARGET_MS = {1_000: 5.0, 10_000: 60.0}
TARGET_RATIO_PER_10X = 12.0


def check_targets(rows: list[dict[str, Any]]) -> list[str]:
    """One line per target that the measured rows allow to check: met or not."""
    out = []
    by_n = {r["robots"]: r["step_ms"] for r in rows}
    for n, limit in TARGET_MS.items():
        if n in by_n:
            ok = "met" if by_n[n] < limit else "MISSED"
            out.append(f"target {n:>6} robots < {limit:g} ms: {by_n[n]:.2f} ms, {ok}")
    for a, b in itertools.pairwise(rows):
        if b["robots"] == 10 * a["robots"]:
            ratio = b["step_ms"] / a["step_ms"]
            ok = "met" if ratio <= TARGET_RATIO_PER_10X else "MISSED"
            out.append(
                f"target {a['robots']}->{b['robots']} costs <= {TARGET_RATIO_PER_10X:g}x: "
                f"{ratio:.2f}x, {ok}"
            )
    return out


def run_bench(sizes: list[int], out_dir: Path | None, *, min_time_s: float = 1.0) -> Path | None:
    """Time every size, print the table, write ``out_dir/sim.json``
    (:class:`SimBenchReport`); returns its path."""
    rows = []
    for n in sizes:
        rows.append(time_world(n, min_time_s=min_time_s))
    path = None if out_dir is None else _write(rows, out_dir)  # first: a closed stdout
    print(format_table(rows))  # (`| head`) must not lose the file
    for line in check_targets(rows):
        print(line)
    return path


def _write(rows: list[dict[str, Any]], out_dir: Path) -> Path:
    """``out_dir/sim.json``, checked against :class:`SimBenchReport`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "sim.json"
    doc = {
        "rows": rows,
        "workload": {
            "spacing_m": SPACING_M,
            "uwb_max_range_m": UWB_RANGE_M,
            "anchor_spacing_m": ANCHOR_SPACING_M,
            "obstacle_cell_m": OBSTACLE_CELL_M,
            "lidar_every": LIDAR_EVERY,
            "dynamics": "omni",
            "timing": "median of repeated sense()+step() after 3 warm-up steps",
        },
        "numpy": np.__version__,
        "msgspec": msgspec.__version__,
    }
    write_report(path, doc, SimBenchReport)
    return path
