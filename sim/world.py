"""The world: robot motion and what every robot senses, as numpy arrays over all robots.

Pure: time, parameters and a ``np.random.Generator`` come in as arguments; no clocks, no
sockets, no global random state. The shell (:mod:`sim.shell`) owns those.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from protocol.paths import formation_reference
from protocol.scenario import Scenario

__all__ = ["SensorBatch", "World", "module_positions"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def module_positions(p: FloatArray, heading: FloatArray, l0: float) -> FloatArray:
    """World positions of every robot's two UWB modules.

    Parameters
    ----------
    p : (N, 2) [m, world]
        Robot centres (the point D between the modules).
    heading : (N,) [rad]
    l0 : float [m]
        Baseline between module A and module B.

    Returns
    -------
    (N, 2, 2) [m, world]
        ``[:, 0]`` is module A at body (0, +l0/2), ``[:, 1]`` module B at (0, -l0/2).

    Notes
    -----
    The module layout of Fig. 1 of the paper: A and B on the robot, baseline l0, centre D.
    """
    left = np.stack([-np.sin(heading), np.cos(heading)], axis=-1) * (l0 / 2.0)
    return np.stack([p + left, p - left], axis=1)


@dataclass(frozen=True)
class SensorBatch:
    """Everything sensed in one frame, for all robots.

    Robot-robot ranges are listed once per direction: entry ``k`` is what robot
    ``src[k]``'s module ``src_module[k]`` measured to robot ``dst[k]``'s module
    ``dst_module[k]``, sorted by ``src``; ``offsets[i]:offsets[i+1]`` are robot i's.
    """

    t: float  #: [s]
    src: IntArray  #: (R,)
    src_module: IntArray  #: (R,)
    dst: IntArray  #: (R,)
    dst_module: IntArray  #: (R,)
    ranges: FloatArray  #: (R,) [m]
    offsets: IntArray  #: (N + 1,)
    anchor_ranges: FloatArray  #: (N, 2, M) [m]; NaN = no measurement
    odom_v: FloatArray  #: (N, 2) [m/s, world]
    heading: FloatArray  #: (N,) [rad]


class World:
    """Robots as double integrators (eq. (8)) with UWB ranging and odometry.

    Parameters
    ----------
    scenario : Scenario
    rng : np.random.Generator
        The only source of randomness (initial scatter and sensor noise).
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        self.scenario = scenario
        self.rng = rng
        n = scenario.robots
        ref = [formation_reference(scenario, i, 0.0) for i in range(n)]
        self.p: FloatArray = np.array([r.position for r in ref], dtype=np.float64)
        self.p += rng.normal(0.0, scenario.formation.initial_error_m, size=(n, 2))
        self.v: FloatArray = np.zeros((n, 2))
        self.heading: FloatArray = np.zeros(n)
        self.anchors: FloatArray = np.asarray(scenario.arena.anchors, dtype=np.float64).reshape(
            -1, 2
        )
        #: robots removed from the world (lost): they stop and are not ranged
        self.active = np.ones(n, dtype=bool)

    @property
    def n(self) -> int:
        return int(self.p.shape[0])

    def step(self, u: FloatArray, h: float) -> None:
        """Integrate eq. (8) over one period with a zero-order-held input.

        Parameters
        ----------
        u : (N, 2) [m/s², world]
            Commanded accelerations; clipped to ``dynamics.max_accel``.
        h : float [s]

        Notes
        -----
        Exact ZOH discretisation of ẋ = v, v̇ = u; speed is then limited to
        ``dynamics.max_speed``. Inactive robots hold still.
        """
        dyn = self.scenario.dynamics
        u = _clip_norm(np.where(np.isfinite(u), u, 0.0), dyn.max_accel)
        u[~self.active] = 0.0
        self.p += self.v * h + 0.5 * u * h * h
        self.v = _clip_norm(self.v + u * h, dyn.max_speed)
        self.v[~self.active] = 0.0

    def deactivate(self, i: int) -> None:
        """Robot i was lost: it stops where it is and stops ranging."""
        self.active[i] = False
        self.v[i] = 0.0

    def sense(self, t: float) -> SensorBatch:
        """All robots' UWB ranges (to robots and anchors) and odometry at time ``t``.

        Notes
        -----
        Two-way ranging between every pair of modules of robots within
        ``uwb.max_range_m`` (pairs from a KD-tree, so cost grows ~linearly in N), and from
        every module to every anchor in range; Gaussian noise ``uwb.sigma_m``, an
        exponential NLOS bias with probability ``nlos_probability``, uniform outliers and
        dropouts. These are the ranges a, b of eqs. (1)-(7).
        """
        sc = self.scenario
        uw = sc.uwb
        rng = self.rng
        mods = module_positions(self.p, self.heading, uw.baseline_m)
        idx = np.flatnonzero(self.active)
        pairs = cKDTree(self.p[idx]).query_pairs(uw.max_range_m, output_type="ndarray")
        pi, pj = idx[pairs[:, 0]], idx[pairs[:, 1]]
        # All four module combinations of each pair.
        mi = np.tile(np.repeat([0, 1], 2), len(pi))
        mj = np.tile([0, 1, 0, 1], len(pi))
        ri, rj = np.repeat(pi, 4), np.repeat(pj, 4)
        true_r = np.linalg.norm(mods[ri, mi] - mods[rj, mj], axis=-1)
        meas = self._corrupt(true_r)
        keep = np.isfinite(meas)
        src = np.concatenate([ri[keep], rj[keep]])
        dst = np.concatenate([rj[keep], ri[keep]])
        srcm = np.concatenate([mi[keep], mj[keep]])
        dstm = np.concatenate([mj[keep], mi[keep]])
        rr = np.concatenate([meas[keep], meas[keep]])
        order = np.argsort(src, kind="stable")
        src, dst, srcm, dstm, rr = src[order], dst[order], srcm[order], dstm[order], rr[order]
        offsets = np.searchsorted(src, np.arange(self.n + 1)).astype(np.int64)

        if len(self.anchors):
            d = np.linalg.norm(mods[:, :, None, :] - self.anchors[None, None], axis=-1)
            ar = self._corrupt(d.reshape(-1)).reshape(d.shape)
            ar[~self.active] = np.nan
        else:
            ar = np.zeros((self.n, 2, 0))

        od = sc.odometry
        odom = self.v + rng.normal(0.0, od.sigma_v, size=self.v.shape)
        heading = self.heading + rng.normal(0.0, od.heading_sigma_rad, size=self.n)
        return SensorBatch(t, src, srcm, dst, dstm, rr, offsets, ar, odom, heading)

    def _corrupt(self, true_r: FloatArray) -> FloatArray:
        """Noise, NLOS bias, outliers, dropouts (NaN) and the maximum range (NaN)."""
        uw = self.scenario.uwb
        rng = self.rng
        n = true_r.shape[0]
        r = true_r + rng.normal(0.0, uw.sigma_m, size=n)
        if uw.nlos_probability > 0:
            nlos = rng.random(n) < uw.nlos_probability
            r = r + nlos * rng.exponential(uw.nlos_bias_m, size=n)
        if uw.outlier_probability > 0:
            out = rng.random(n) < uw.outlier_probability
            r = np.where(out, rng.uniform(0.0, uw.max_range_m, size=n), r)
        r = np.abs(r)  # a two-way range is never negative
        lost = true_r > uw.max_range_m
        if uw.dropout_probability > 0:
            lost |= rng.random(n) < uw.dropout_probability
        return np.where(lost, np.nan, r)


def _clip_norm(x: FloatArray, limit: float) -> FloatArray:
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    scale = np.minimum(1.0, limit / np.maximum(norm, 1e-12))
    return np.asarray(x * scale, dtype=np.float64)
