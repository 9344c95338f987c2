"""Tests of agents.avoidance: the leader's obstacle avoidance of §4 (Fig. 4) and the
robot-robot collision avoidance of the behaviour-based algorithm (§3)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.avoidance import (
    Obstacle,
    collision_control,
    lidar_obstacle,
    obstacle_control,
    repulsion,
)
from protocol.messages import LidarScan


def test_lidar_obstacle_distance_and_direction_section_4(scan: Callable[..., Any]) -> None:
    """§4: a circle 1.5 m ahead (edge) seen by the lidar; the push points back."""
    s = scan(np.zeros(2), 0.0, [((2.0, 0.0), 0.5)], rays=360)
    ob = lidar_obstacle(s, 0.0, 1.8)
    assert abs(ob.distance - 1.5) < 0.01
    np.testing.assert_allclose(ob.away, [-1.0, 0.0], atol=1e-6)
    assert ob.inside > 0


def test_lidar_rays_are_rotated_by_the_heading_section_4(scan: Callable[..., Any]) -> None:
    """§4: the scan is in the body frame; the world direction uses the heading."""
    s = scan(np.zeros(2), np.pi / 2, [((0.0, 1.0), 0.3)], rays=360)
    ob = lidar_obstacle(s, np.pi / 2, 1.5)
    np.testing.assert_allclose(ob.away, [0.0, -1.0], atol=1e-6)


def test_lidar_without_returns_section_4() -> None:
    """§4: nothing in sight, nothing added."""
    s = LidarScan(-np.pi, 0.1, 8.0, [8.0] * 10)
    ob = lidar_obstacle(s, 0.0, 1.5)
    assert ob.distance == float("inf") and ob.inside == 0
    assert not np.any(obstacle_control(ob, 1.5, 1.0, 0.5, np.array([1.0, 0.0])))
    assert lidar_obstacle(LidarScan(0.0, 0.1, 8.0, []), 0.0, 1.5).distance == float("inf")


@settings(max_examples=100, deadline=None)
@given(d1=st.floats(0.0, 1.49), d2=st.floats(0.0, 1.49), ds=st.just(1.5), gain=st.floats(0.1, 5))
def test_repulsion_grows_as_the_distance_shrinks_section_4(
    d1: float, d2: float, ds: float, gain: float
) -> None:
    """§4: "the closer the distance to the obstacle, the reverse control the more intense"."""
    lo, hi = sorted((max(d1, 0.05), max(d2, 0.05)))
    assert repulsion(lo, ds, gain) >= repulsion(hi, ds, gain) > 0.0
    if hi - lo > 1e-6:
        assert repulsion(lo, ds, gain) > repulsion(hi, ds, gain)
    assert repulsion(ds, ds, gain) == 0.0 and repulsion(ds + 1.0, ds, gain) == 0.0
    assert repulsion(ds - 1e-9, ds, gain) < 1e-6  # continuous at the safety distance


def test_obstacle_control_pushes_away_and_slides_along_travel_section_4() -> None:
    """§4: away from the obstacle plus a sideways share on the side of travel."""
    ob = Obstacle(0.75, np.array([-1.0, 0.0]), 5)
    u = obstacle_control(ob, 1.5, 1.0, 0.5, np.array([1.0, 0.2]))
    assert u[0] < 0.0 and u[1] > 0.0
    np.testing.assert_allclose(u, [-1.0, 0.5])
    u2 = obstacle_control(ob, 1.5, 1.0, 0.5, np.array([1.0, -0.2]))
    assert u2[1] < 0.0


def test_collision_control_pushes_robots_apart_section_3() -> None:
    """§3 behaviour-based: robot-robot collision avoidance."""
    u = collision_control(
        np.zeros(2), np.array([[0.3, 0.0], [5.0, 5.0]]), np.array([0.3, 7.0]), 0.6, 1.0
    )
    assert u[0] < 0.0 and abs(u[1]) < 1e-12
