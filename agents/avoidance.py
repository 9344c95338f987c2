"""Obstacle and collision avoidance: section 4 of the paper (Fig. 4).

"When an obstacle appears near the robot and its distance is less than the safety
distance, the given task does not change, but a control reverse to the obstacle is added
to it. The closer the distance to the obstacle, the reverse control the more intense."

The leader carries a planar lidar (an rplidar in the paper). :func:`lidar_obstacle`
reduces a scan to the nearest obstacle distance and the direction away from the returns
inside the safety distance; :func:`obstacle_control` turns that into the added control;
:func:`collision_control` is the same law between robots (the behaviour-based
algorithm's robot-robot collision avoidance), from UWB ranges and held states.

Pure numpy: scans, positions and parameters are arguments.
"""

from __future__ import annotations

import msgspec
import numpy as np
from numpy.typing import NDArray

from protocol.messages import LidarScan

__all__ = ["Obstacle", "collision_control", "lidar_obstacle", "obstacle_control", "repulsion"]

FloatArray = NDArray[np.float64]

#: distances below this are treated as this (the repulsion stays finite) [m]
_MIN_DISTANCE = 0.05


class Obstacle(msgspec.Struct, frozen=True):
    """What a lidar scan says about the obstacles near a robot.

    Attributes
    ----------
    distance : float [m]
        Nearest return; ``inf`` when no ray hit anything.
    away : (2,) [world]
        Unit vector pointing away from the returns inside the safety distance (each
        weighted by how far inside it is); zeros when none is inside.
    inside : int
        Number of rays inside the safety distance.
    """

    distance: float
    away: FloatArray
    inside: int


def lidar_obstacle(scan: LidarScan, heading: float, safety_distance: float) -> Obstacle:
    """Reduce a lidar scan to the nearest obstacle and the direction away from it.

    Parameters
    ----------
    scan : LidarScan
        Planar scan in the body frame; ray k at ``angle_min + k * angle_step`` [rad];
        a ray reading ``>= max_range`` (or non-finite) hit nothing.
    heading : float [rad, world]
        The robot's heading, to rotate the rays into the world frame.
    safety_distance : float [m]
        Rays shorter than this contribute to :attr:`Obstacle.away`.

    Returns
    -------
    Obstacle

    Notes
    -----
    Section 4 of the paper (Fig. 4): the obstacle sensing step of the leader's avoidance.
    Using every ray inside the safety distance, not only the nearest, keeps the direction
    smooth along an extended obstacle (a wall) as the nearest ray jumps.
    """
    r = np.asarray(scan.ranges, dtype=np.float64)
    if r.size == 0:
        return Obstacle(float("inf"), np.zeros(2), 0)
    hit = np.isfinite(r) & (r < scan.max_range) & (r >= 0.0)
    if not hit.any():
        return Obstacle(float("inf"), np.zeros(2), 0)
    ang = heading + scan.angle_min + scan.angle_step * np.arange(r.size)
    d = float(r[hit].min())
    inside = hit & (r < safety_distance)
    away = np.zeros(2)
    if inside.any():
        rr = np.maximum(r[inside], _MIN_DISTANCE)
        w = (safety_distance - rr) / rr
        vec = -np.stack([np.cos(ang[inside]), np.sin(ang[inside])], axis=1)
        s = (w[:, None] * vec).sum(axis=0)
        n = float(np.hypot(s[0], s[1]))
        if n > 1e-12:
            away = s / n
        else:  # returns all round, cancelling: push away from the nearest one
            k = int(np.flatnonzero(inside)[np.argmin(r[inside])])
            away = -np.array([np.cos(ang[k]), np.sin(ang[k])])
    return Obstacle(d, away, int(inside.sum()))


def repulsion(distance: float, safety_distance: float, gain: float) -> float:
    """Magnitude of the avoidance control at a distance from an obstacle.

    Parameters
    ----------
    distance : float [m]
    safety_distance : float [m]
        Zero at and beyond this.
    gain : float [m/s²]
        Magnitude at half the safety distance.

    Returns
    -------
    float [m/s²]
        ``gain * (d_s - d) / d`` inside the safety distance (d floored at 5 cm), else 0:
        continuous at ``d_s``, strictly increasing as the distance shrinks, unbounded
        towards contact (before the saturation of the input).

    Notes
    -----
    Section 4 of the paper: "the closer the distance to the obstacle, the reverse control
    the more intense".
    """
    if not distance < safety_distance:
        return 0.0
    d = max(distance, _MIN_DISTANCE)
    return gain * (safety_distance - d) / d


def obstacle_control(
    obstacle: Obstacle,
    safety_distance: float,
    gain: float,
    tangential_gain: float,
    travel: FloatArray,
) -> FloatArray:
    """The control added to the task when an obstacle is inside the safety distance.

    Parameters
    ----------
    obstacle : Obstacle
        From :func:`lidar_obstacle`.
    safety_distance : float [m]
    gain : float [m/s²]
        See :func:`repulsion`.
    tangential_gain : float
        Share of the push applied sideways (perpendicular to ``away``), on the side of
        the direction of travel: the robot slides round the obstacle instead of stopping
        in front of it where the task's pull and the push cancel.
    travel : (2,) [m/s, world]
        Direction of travel (the reference velocity); its side decides the sideways sign
        (ties: counter-clockwise).

    Returns
    -------
    (2,) [m/s², world]
        Zero outside the safety distance.

    Notes
    -----
    Section 4 of the paper, Fig. 4: the given task is unchanged; this is *added* to it.
    The sideways term is an addition of ours: with pure repulsion an obstacle straight on
    the path is a dead end (a local minimum of the attractive + repulsive field).
    """
    mag = repulsion(obstacle.distance, safety_distance, gain)
    if mag == 0.0 or not np.any(obstacle.away):
        return np.zeros(2)
    n = obstacle.away
    t = np.array([-n[1], n[0]])
    if float(t.dot(travel)) < 0.0:
        t = -t
    return np.asarray(mag * (n + tangential_gain * t), dtype=np.float64)


def collision_control(
    own: FloatArray,
    others: FloatArray,
    distances: FloatArray,
    safety_distance: float,
    gain: float,
) -> FloatArray:
    """Robot-robot collision avoidance: push away from neighbours that are too close.

    Parameters
    ----------
    own : (2,) [m, world]
        Own position estimate.
    others : (K, 2) [m, world]
        Neighbours' positions (held broadcasts + their references), for the direction.
    distances : (K,) [m]
        Measured UWB distances to them, for the magnitude.
    safety_distance : float [m]
    gain : float [m/s²]

    Returns
    -------
    (2,) [m/s², world]
        ``Σ_j repulsion(d_j) · (x_i - x_j)/|x_i - x_j|``.

    Notes
    -----
    The collision-avoidance behaviour of the behaviour-based algorithm (§1, §3 of the
    paper), with the magnitude law of §4.
    """
    u = np.zeros(2)
    for p, d in zip(
        np.asarray(others).reshape(-1, 2), np.asarray(distances).reshape(-1), strict=True
    ):
        mag = repulsion(float(d), safety_distance, gain)
        if mag == 0.0:
            continue
        diff = own - p
        n = float(np.hypot(diff[0], diff[1]))
        if n > 1e-9:
            u += mag * diff / n
    return u
