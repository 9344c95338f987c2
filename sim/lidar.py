"""Planar lidar on the robots that carry one (the leader's rplidar of §4).

Ray k of a scan points at ``angle_min + k * angle_step`` in the body frame
(:func:`ray_angles`). A ray reads the exact distance to the first obstacle it meets plus
Gaussian noise ``lidar.sigma_m`` (clipped to [0, max_range_m]), or ``max_range_m`` when it
meets nothing or drops out. Rays see the scenario's obstacles, not other robots.

Pure: arrays, parameters and an ``np.random.Generator`` in, arrays out.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from protocol.scenario import LidarSpec
from sim.obstacles import Obstacles
from sim.uwb import bernoulli, gaussian

__all__ = ["ray_angles", "scan"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def ray_angles(spec: LidarSpec) -> tuple[float, float]:
    """``(angle_min, angle_step)`` [rad, body] of a scan.

    A full turn (``fov_rad`` = 2π) starts at -π with ``rays`` rays 2π/rays apart; a
    narrower field of view is centred on the body x axis with rays on both edges.
    """
    if spec.fov_rad >= 2.0 * math.pi - 1e-12:
        return -math.pi, 2.0 * math.pi / spec.rays
    if spec.rays == 1:
        return 0.0, 0.0
    return -0.5 * spec.fov_rad, spec.fov_rad / (spec.rays - 1)


def scan(
    p: FloatArray,
    heading: FloatArray,
    carriers: IntArray,
    obstacles: Obstacles,
    spec: LidarSpec,
    rng: np.random.Generator,
) -> FloatArray:
    """One scan of every carrier.

    Parameters
    ----------
    p : (N, 2) [m, world]
    heading : (N,) [rad, world]
    carriers : (C,) int
        Robots that scan.
    obstacles : Obstacles
    spec : LidarSpec
    rng : np.random.Generator

    Returns
    -------
    (C, rays) [m]
        Measured distance along each ray (body-frame angles from :func:`ray_angles`).
    """
    amin, step = ray_angles(spec)
    c = carriers.shape[0]
    if c == 0:
        return np.zeros((0, spec.rays))
    d = obstacles.raycast(p[carriers], heading[carriers], amin, step, spec.rays, spec.max_range_m)
    flat = d.reshape(-1)
    hits = np.flatnonzero(flat < spec.max_range_m)
    if hits.shape[0] and spec.sigma_m > 0.0:
        noisy = flat[hits] + spec.sigma_m * gaussian(rng, hits.shape[0])
        flat[hits] = np.clip(noisy, 0.0, spec.max_range_m)
    flat[bernoulli(rng, flat.shape[0], spec.dropout_probability)] = spec.max_range_m
    return flat.reshape(c, spec.rays)
