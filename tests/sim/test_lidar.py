"""Obstacles, line of sight and the lidar: exact distances to known obstacles."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from protocol.scenario import LidarSpec, ObstacleSpec, Scenario
from sim.lidar import ray_angles, scan
from sim.obstacles import Obstacles, expand
from sim.world import World

SQUARE = ObstacleSpec(kind="polygon", points=[(4.0, -1.0), (6.0, -1.0), (6.0, 1.0), (4.0, 1.0)])
POST = ObstacleSpec(kind="circle", center=(0.0, 3.0), radius=0.5)


def scenario(**kw: object) -> Scenario:
    return msgspec.convert({"name": "t", **kw}, Scenario)


def _ray(scan_row: np.ndarray, spec: LidarSpec, body_angle: float) -> float:
    amin, step = ray_angles(spec)
    k = round((body_angle - amin) / step) % spec.rays
    return float(scan_row[k])


def test_lidar_distance_to_known_obstacles() -> None:
    spec = LidarSpec(rays=360, max_range_m=8.0, sigma_m=0.0)
    obs = Obstacles([SQUARE, POST])
    p, heading = np.array([[0.0, 0.0]]), np.zeros(1)
    row = scan(p, heading, np.array([0]), obs, spec, np.random.default_rng(0))[0]
    assert _ray(row, spec, 0.0) == pytest.approx(4.0, abs=1e-9)  # the square's near face
    assert _ray(row, spec, math.pi / 2) == pytest.approx(2.5, abs=1e-9)  # the post
    assert _ray(row, spec, math.pi) == 8.0  # nothing behind: max range
    assert _ray(row, spec, -math.pi / 2) == 8.0
    # 10° off the axis, the face is at 4 / cos 10°.
    assert _ray(row, spec, math.radians(10)) == pytest.approx(
        4.0 / math.cos(math.radians(10)), abs=1e-9
    )


def test_lidar_is_in_the_body_frame() -> None:
    spec = LidarSpec(rays=360, max_range_m=8.0, sigma_m=0.0)
    obs = Obstacles([SQUARE])
    row = scan(
        np.zeros((1, 2)),
        np.array([math.pi / 2]),
        np.array([0]),
        obs,
        spec,
        np.random.default_rng(0),
    )[0]
    # Heading +y: the square (at +x) is on the robot's right, body angle -90°.
    assert _ray(row, spec, -math.pi / 2) == pytest.approx(4.0, abs=1e-9)
    assert _ray(row, spec, 0.0) == 8.0


def test_lidar_noise_and_dropout() -> None:
    spec = LidarSpec(rays=360, max_range_m=8.0, sigma_m=0.05, dropout_probability=0.1)
    obs = Obstacles(
        [
            ObstacleSpec(
                kind="polygon", points=[(3.0, -50.0), (3.5, -50.0), (3.5, 50.0), (3.0, 50.0)]
            )
        ]
    )
    rng = np.random.default_rng(1)
    amin, step = ray_angles(spec)
    k0 = round((0.0 - amin) / step)
    vals = np.array(
        [
            scan(np.zeros((1, 2)), np.zeros(1), np.array([0]), obs, spec, rng)[0, k0]
            for _ in range(4000)
        ]
    )
    dropped = vals == 8.0
    assert abs(dropped.mean() - 0.1) < 0.025
    hit = vals[~dropped]
    assert abs(hit.mean() - 3.0) < 0.005
    assert abs(hit.std() - 0.05) < 0.005


def test_windowed_raycast_matches_brute_force() -> None:
    """The broad phase (KD-tree + subtended angle) never drops a hit."""
    rng = np.random.default_rng(3)
    specs = []
    for _ in range(15):
        c = rng.uniform(-10, 10, 2)
        if rng.random() < 0.5:
            specs.append(
                ObstacleSpec(
                    kind="circle",
                    center=(float(c[0]), float(c[1])),
                    radius=float(rng.uniform(0.2, 1.5)),
                )
            )
        else:
            k = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = rng.uniform(0.3, 1.5, k)
            pts = [
                (float(c[0] + r * math.cos(a)), float(c[1] + r * math.sin(a)))
                for a, r in zip(ang, rad, strict=True)
            ]
            specs.append(ObstacleSpec(kind="polygon", points=pts))
    obs = Obstacles(specs)
    origin = rng.uniform(-10, 10, (12, 2))
    heading = rng.uniform(-np.pi, np.pi, 12)
    for spec in (
        LidarSpec(rays=180, max_range_m=8.0),
        LidarSpec(rays=50, max_range_m=6.0, fov_rad=2.0),
    ):
        amin, step = ray_angles(spec)
        got = obs.raycast(origin, heading, amin, step, spec.rays, spec.max_range_m)
        theta = heading[:, None] + amin + step * np.arange(spec.rays)[None, :]
        want = _brute(obs, specs, origin, theta, spec.max_range_m)
        np.testing.assert_allclose(got, want, atol=1e-9)


def _brute(
    obs: Obstacles,
    specs: list[ObstacleSpec],
    origin: np.ndarray,
    theta: np.ndarray,
    max_range: float,
) -> np.ndarray:
    out = np.full(theta.shape, max_range)
    for s in range(theta.shape[0]):
        for k in range(theta.shape[1]):
            d = np.array([math.cos(theta[s, k]), math.sin(theta[s, k])])
            o = origin[s]
            best = max_range
            for spec in specs:
                if spec.kind == "circle":
                    f = o - np.asarray(spec.center)
                    b = f @ d
                    c = f @ f - spec.radius**2
                    if c < 0:
                        best = 0.0
                        continue
                    disc = b * b - c
                    if disc >= 0 and -b - math.sqrt(disc) >= 0:
                        best = min(best, -b - math.sqrt(disc))
                else:
                    pts = np.asarray(spec.points)
                    for a, e in zip(pts, np.roll(pts, -1, axis=0), strict=True):
                        m = np.array([d, a - e]).T
                        if abs(np.linalg.det(m)) < 1e-15:
                            continue
                        t, u = np.linalg.solve(m, a - o)
                        if t >= 0 and 0 <= u <= 1:
                            best = min(best, t)
            out[s, k] = best
    return out


def test_segment_blocking() -> None:
    obs = Obstacles([SQUARE, POST])
    a = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [5.0, -3.0], [3.0, 3.0]])
    b = np.array([[8.0, 0.0], [0.0, 8.0], [3.9, 0.0], [-3.0, 3.0], [5.0, 3.0], [-3.0, 3.0]])
    s, o = expand(np.full(a.shape[0], len(obs), dtype=np.int64))  # every segment, every obstacle
    np.testing.assert_array_equal(obs.blocked(a, b, s, o), [True, True, False, False, True, True])


def test_world_scans_only_carriers_and_frames_carry_it() -> None:
    from sim.shell import sensor_frames

    sc = scenario(
        robots=3,
        formation={"offsets": [(0.0, 0.0), (-1.0, 0.0), (-2.0, 0.0)], "initial_error_m": 0.0},
        path={"kind": "line", "center": (0.0, 0.0)},
        obstacles=[{"kind": "circle", "center": (2.0, 0.0), "radius": 0.5}],
        lidar={"carriers": [0], "rays": 8, "sigma_m": 0.0},
    )
    w = World(sc, np.random.default_rng(0))
    b = w.sense(0.0)
    assert b.lidar_robots.tolist() == [0]
    with pytest.raises(msgspec.ValidationError, match="carriers"):
        scenario(robots=3, lidar={"carriers": [0, 7]})  # refused, not ignored
    frames = sensor_frames(b, 0, [0, 1, 2])
    assert frames[1].lidar is None and frames[2].lidar is None
    scan0 = frames[0].lidar
    assert scan0 is not None and len(scan0.ranges) == 8
    k = round((0.0 - scan0.angle_min) / scan0.angle_step)
    assert scan0.ranges[k] == pytest.approx(1.5, abs=1e-9)
    assert scan0.max_range == 8.0
