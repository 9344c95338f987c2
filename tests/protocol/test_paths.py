"""Reference paths x_0(t): shapes, speeds, and derivatives checked by finite differences."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from protocol.paths import (
    formation_reference,
    formation_references,
    path_reference,
    sample_path,
)
from protocol.scenario import PathSpec, Scenario

PATHS = {
    "circle": PathSpec(kind="circle", center=(1.0, -2.0), radius=3.0, speed=0.4, phase=0.3),
    "circle_cw": PathSpec(kind="circle", radius=2.0, speed=0.5, ccw=False),
    "sine": PathSpec(
        kind="sine", center=(-6.0, 0.5), amplitude=1.0, wavelength=2 * math.pi, speed=0.3, phase=0.2
    ),
    "line": PathSpec(kind="line", center=(1.0, 1.0), speed=0.7, phase=2.0),
    "figure8": PathSpec(kind="figure8", center=(0.5, 0.5), radius=3.0, speed=0.3, phase=0.1),
    "figure8_cw": PathSpec(kind="figure8", radius=2.0, speed=0.3, ccw=False),
}
T = np.linspace(0.0, 60.0, 601)
EPS = 1e-4


@pytest.mark.parametrize("name", sorted(PATHS))
def test_derivatives_match_finite_differences(name: str) -> None:
    path = PATHS[name]
    ref = path_reference(path, T)
    plus, minus = path_reference(path, T + EPS), path_reference(path, T - EPS)
    np.testing.assert_allclose(
        ref.velocity, (plus.position - minus.position) / (2 * EPS), atol=1e-6
    )
    np.testing.assert_allclose(
        ref.acceleration, (plus.velocity - minus.velocity) / (2 * EPS), atol=1e-6
    )
    np.testing.assert_allclose(ref.heading, np.arctan2(ref.velocity[:, 1], ref.velocity[:, 0]))
    # Scalar time gives the same as one entry of the vector.
    one = path_reference(path, float(T[37]))
    np.testing.assert_allclose(one.position, ref.position[37])
    assert one.position.shape == (2,)


def test_circle_shape_speed_and_direction() -> None:
    p = PATHS["circle"]
    ref = path_reference(p, T)
    np.testing.assert_allclose(np.linalg.norm(ref.position - p.center, axis=1), p.radius)
    np.testing.assert_allclose(np.linalg.norm(ref.velocity, axis=1), p.speed)
    np.testing.assert_allclose(
        ref.position[0], [1.0 + 3.0 * math.cos(0.3), -2.0 + 3.0 * math.sin(0.3)]
    )
    for name, sign in (("circle", 1.0), ("circle_cw", -1.0)):
        r = path_reference(PATHS[name], T)
        rel = r.position - PATHS[name].center
        cross = rel[:, 0] * r.velocity[:, 1] - rel[:, 1] * r.velocity[:, 0]
        assert np.all(np.sign(cross) == sign)


def test_sine_is_the_papers_sin_x() -> None:
    p = PathSpec(kind="sine", center=(-6.0, 0.0), amplitude=1.0, wavelength=2 * math.pi, speed=0.2)
    ref = path_reference(p, T)
    x = ref.position[:, 0] + 6.0
    np.testing.assert_allclose(x, 0.2 * T)
    np.testing.assert_allclose(ref.position[:, 1], np.sin(x), atol=1e-12)
    np.testing.assert_allclose(ref.velocity[:, 0], 0.2)
    # With a phase it still starts at the centre.
    np.testing.assert_allclose(path_reference(PATHS["sine"], 0.0).position, PATHS["sine"].center)


def test_line() -> None:
    p = PATHS["line"]
    ref = path_reference(p, T)
    np.testing.assert_allclose(
        ref.position, np.asarray(p.center) + np.outer(0.7 * T, [math.cos(2.0), math.sin(2.0)])
    )
    np.testing.assert_allclose(ref.acceleration, 0.0)


def test_figure8_mean_speed_and_shape() -> None:
    p = PathSpec(kind="figure8", radius=3.0, speed=0.3)
    w = 0.3 / (0.9704032544 * 3.0)
    period = 2 * math.pi / w
    t = np.linspace(0.0, period, 200_001)
    ref = path_reference(p, t)
    length = np.sum(np.linalg.norm(np.diff(ref.position, axis=0), axis=1))
    assert length / period == pytest.approx(0.3, rel=1e-4)  # speed is the mean over a loop
    np.testing.assert_allclose(ref.position[-1], ref.position[0], atol=1e-9)  # closes
    assert np.abs(ref.position[:, 0]).max() == pytest.approx(3.0, rel=1e-6)  # half-width a
    assert np.abs(ref.position[:, 1]).max() == pytest.approx(1.5, rel=1e-6)


def test_waypoints_without_loop_stop_at_the_end() -> None:
    p = PathSpec(kind="waypoints", points=[(0.0, 0.0), (3.0, 0.0), (3.0, 4.0)], speed=0.5)
    ref = path_reference(p, np.array([0.0, 2.0, 6.0, 10.0, 14.0, 100.0]))
    np.testing.assert_allclose(
        ref.position, [[0, 0], [1, 0], [3, 0], [3, 2], [3, 4], [3, 4]], atol=1e-12
    )
    np.testing.assert_allclose(ref.velocity[:2], [[0.5, 0], [0.5, 0]])
    np.testing.assert_allclose(ref.velocity[3], [0, 0.5])
    np.testing.assert_allclose(ref.velocity[-1], [0, 0])
    # Stopped, it keeps the last segment's heading (not arctan2(0, 0) = 0).
    assert ref.heading[-1] == pytest.approx(math.pi / 2)
    # Between corners, velocity is the derivative of position.
    t = np.array([1.0, 7.0, 12.0])
    d = (path_reference(p, t + EPS).position - path_reference(p, t - EPS).position) / (2 * EPS)
    np.testing.assert_allclose(path_reference(p, t).velocity, d, atol=1e-8)


def test_waypoints_loop_repeats() -> None:
    p = PathSpec(
        kind="waypoints", points=[(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)], speed=1.0, loop=True
    )
    perimeter = 4.0 + math.sqrt(8.0)
    a = path_reference(p, np.array([0.5, 3.0, 5.0]))
    b = path_reference(p, np.array([0.5, 3.0, 5.0]) + perimeter)
    np.testing.assert_allclose(a.position, b.position, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(a.velocity, axis=1), 1.0)
    # On the closing segment it heads back to the first point.
    back = path_reference(p, 4.0 + 1.0)
    assert back.heading == pytest.approx(-3 * math.pi / 4)


@pytest.mark.parametrize("kind", ["circle", "figure8", "sine"])
def test_rotating_formation_reference_derivatives(kind: str) -> None:
    path = {"circle": PATHS["circle"], "figure8": PATHS["figure8"], "sine": PATHS["sine"]}[kind]
    sc = msgspec.convert(
        {
            "name": "t",
            "path": msgspec.to_builtins(path),
            "formation": {"offsets": [(0.0, 0.0), (1.0, 0.5)], "rotate_with_path": True},
            "robots": 2,
        },
        Scenario,
    )
    t = np.linspace(1.0, 50.0, 97)
    ref = formation_reference(sc, 1, t)
    plus, minus = formation_reference(sc, 1, t + EPS), formation_reference(sc, 1, t - EPS)
    np.testing.assert_allclose(
        ref.velocity, (plus.position - minus.position) / (2 * EPS), atol=1e-5
    )
    np.testing.assert_allclose(
        ref.acceleration, (plus.velocity - minus.velocity) / (2 * EPS), atol=1e-4
    )
    # The offset keeps its length and turns with the heading.
    lead = path_reference(sc.path, t)
    np.testing.assert_allclose(
        np.linalg.norm(ref.position - lead.position, axis=1), math.hypot(1.0, 0.5)
    )


def test_fixed_formation_reference_is_a_translation() -> None:
    sc = msgspec.convert(
        {"name": "t", "robots": 2, "formation": {"offsets": [(0.0, 0.0), (1.0, -2.0)]}}, Scenario
    )
    lead, f = path_reference(sc.path, T), formation_reference(sc, 1, T)
    np.testing.assert_allclose(
        f.position - lead.position, np.broadcast_to([1.0, -2.0], (T.size, 2))
    )
    np.testing.assert_allclose(f.velocity, lead.velocity)


@pytest.mark.parametrize("rotate", [False, True])
def test_one_path_sample_gives_every_robots_reference_exactly(rotate: bool) -> None:
    """sample_path once per time, then each robot's offset: bit for bit the same reference."""
    sc = msgspec.convert(
        {
            "name": "t",
            "robots": 3,
            "path": msgspec.to_builtins(PATHS["figure8"]),
            "formation": {
                "offsets": [(0.0, 0.0), (1.0, -2.0), (-0.5, 0.7)],
                "rotate_with_path": rotate,
            },
        },
        Scenario,
    )
    for t in (0.0, 3.7, 41.25):
        sample = sample_path(sc, t)
        for robot in range(3):
            alone, shared = (
                formation_reference(sc, robot, t),
                formation_reference(sc, robot, t, sample),
            )
            for a, b in zip(alone, shared, strict=True):
                assert np.array_equal(a, b)
        # Every robot's in one pass (what an agent takes each frame): row i, to the bit.
        every = formation_references(sc, t, sample)
        assert every.position.shape == every.velocity.shape == (3, 2)
        for robot in range(3):
            alone = formation_reference(sc, robot, t)
            for k in range(3):
                assert np.array_equal(alone[k], every[k][robot])
            assert np.array_equal(alone.heading, every.heading)
