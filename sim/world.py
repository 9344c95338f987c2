"""The world: robot motion and what every robot senses, as numpy arrays over all robots.

Pure: time, parameters and a ``np.random.Generator`` come in as arguments; no clocks, no
sockets, no global random state. The shell (:mod:`sim.shell`) owns those.

* motion: :mod:`sim.kinematics` (eq. (8) double integrator, or the 3-wheel omni robot);
* UWB: :mod:`sim.uwb` (two modules per robot, robot-robot and anchor ranges, NLOS);
* lidar: :mod:`sim.lidar` on the carriers, against :mod:`sim.obstacles`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from protocol.paths import formation_reference
from protocol.scenario import Scenario
from sim.kinematics import (
    OmniState,
    clip_norm,
    double_integrator_step,
    omni_step,
    wheel_matrix,
    wheels_to_body,
)
from sim.lidar import ray_angles, scan
from sim.obstacles import Obstacles
from sim.uwb import (
    AnchorRanges,
    LinkBlockage,
    RobotRanges,
    near_obstacles,
    range_anchors,
    range_robots,
)

__all__ = ["AnchorViews", "RangeViews", "SensorBatch", "World"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def _csr_by(keys: IntArray, n: int) -> tuple[IntArray, IntArray]:
    """Stable order of ``keys`` and the offsets of each key's block (a counting sort)."""
    # numpy's stable argsort is a linear-time radix sort on 16-bit keys.
    small = keys.astype(np.uint16) if n <= np.iinfo(np.uint16).max else keys
    order = np.argsort(small, kind="stable").astype(np.int64)
    off = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(keys, minlength=n), out=off[1:])
    return order, off


@dataclass(frozen=True)
class SensorBatch:
    """Everything sensed in one frame, for all robots.

    Robot-robot ranges are stored once per pair (one two-way exchange, shared by both
    robots) in ``robot``; ``order[offsets[i]:offsets[i+1]]`` lists robot i's entries:
    ``q < P`` is pair q with robot i as ``robot.i``, ``q >= P`` is pair ``q - P`` with robot
    i as ``robot.j``. Use :meth:`robot_ranges_of` for one robot's view.
    """

    t: float  #: [s]
    robot: RobotRanges
    order: IntArray  #: (2P,)
    offsets: IntArray  #: (N + 1,)
    anchors: AnchorRanges
    anchor_offsets: IntArray  #: (N + 1,): robot i's anchor rows
    odom_v: FloatArray  #: (N, 2) [m/s, world]: body-frame odometry rotated by ``heading``
    heading: FloatArray  #: (N,) [rad, world], measured
    lidar_robots: IntArray  #: (C,) carriers that scanned
    lidar: FloatArray  #: (C, rays) [m]
    lidar_angle_min: float  #: [rad, body]
    lidar_angle_step: float  #: [rad]
    lidar_max_range: float  #: [m]

    @property
    def n(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def robot_ranges_of(self, i: int) -> tuple[IntArray, IntArray, IntArray, FloatArray]:
        """Robot i's measured ranges to other robots' modules.

        Returns
        -------
        module, peer, peer_module : (K,) int
            Own module (0 = A, 1 = B), the other robot, its module.
        range_m : (K,) [m]
            Only delivered ranges (no NaN).
        """
        return self.robot_view_of(i)[:4]

    def robot_view_of(self, i: int) -> tuple[IntArray, IntArray, IntArray, FloatArray, BoolArray]:
        """:meth:`robot_ranges_of` of robot i and the chip's NLOS flags of each range, in
        one pass: ``(module, peer, peer_module, range_m, nlos)``, each (K,)."""
        view = self.robot_views
        lo, hi = view.bounds[i], view.bounds[i + 1]
        return (
            view.module[lo:hi],
            view.peer[lo:hi],
            view.peer_module[lo:hi],
            view.range_m[lo:hi],
            view.nlos[lo:hi],
        )

    @cached_property
    def robot_views(self) -> RangeViews:
        """Every robot's :meth:`robot_view_of` in one pass over all pairs (built once).

        Notes
        -----
        ``order`` lists the robots' entries robot after robot, so the same elementwise
        steps as for one robot, taken over all of it at once, give every robot's view
        concatenated; the NaN filter keeps the order. A frame's work is then bounded by
        the number of ranges, not by numpy calls per robot.
        """
        q = self.order
        npair = self.robot.i.shape[0]
        fwd = q < npair
        pair = np.where(fwd, q, q - npair)
        peer = np.where(fwd, self.robot.j[pair], self.robot.i[pair])
        # Own module first: the reversed pairs' (2, 2) entries transposed.
        flat = self._own_first(self.robot.ranges, pair, fwd)
        ok = np.isfinite(flat)
        own = np.tile(np.repeat([0, 1], 2), q.shape[0])
        other = np.tile([0, 1], 2 * q.shape[0])
        flagged = self.robot.flagged
        nlos = (
            np.zeros(int(ok.sum()), dtype=bool)
            if flagged is None
            else self._own_first(flagged, pair, fwd)[ok]
        )
        return RangeViews(
            own[ok],
            np.repeat(peer, 4)[ok],
            other[ok],
            flat[ok],
            nlos,
            _kept_bounds(ok, 4 * self.offsets),
        )

    @staticmethod
    def _own_first(per_pair: NDArray[Any], pair: IntArray, fwd: BoolArray) -> NDArray[Any]:
        """``per_pair[:, :, pair]`` as (K, 2, 2) [mod of i, mod of j], flattened (4K,)."""
        r = np.moveaxis(per_pair[:, :, pair], 2, 0)
        return np.where(fwd[:, None, None], r, np.swapaxes(r, 1, 2)).reshape(-1)

    def anchor_ranges_of(self, i: int) -> tuple[IntArray, IntArray, FloatArray]:
        """Robot i's measured anchor ranges: ``(module, anchor, range_m)``, no NaN."""
        view = self.anchor_views
        lo, hi = view.bounds[i], view.bounds[i + 1]
        return view.module[lo:hi], view.anchor[lo:hi], view.range_m[lo:hi]

    @cached_property
    def anchor_views(self) -> AnchorViews:
        """Every robot's :meth:`anchor_ranges_of` in one pass (built once; rows are by
        robot, module-major within a row)."""
        flat = self.anchors.ranges.reshape(-1)
        ok = np.isfinite(flat)
        module = np.tile([0, 1], self.anchors.anchor.shape[0])
        anchor = np.repeat(self.anchors.anchor, 2)
        return AnchorViews(
            module[ok], anchor[ok], flat[ok], _kept_bounds(ok, 2 * self.anchor_offsets)
        )


class RangeViews(NamedTuple):
    """Every robot's delivered robot ranges, own module first, robot after robot: robot
    i's are entries ``bounds[i]:bounds[i + 1]`` of each (K,) array."""

    module: IntArray
    peer: IntArray
    peer_module: IntArray
    range_m: FloatArray
    nlos: BoolArray
    bounds: list[int]  #: (N + 1,)


class AnchorViews(NamedTuple):
    """Every robot's delivered anchor ranges; robot i's are ``bounds[i]:bounds[i + 1]``."""

    module: IntArray
    anchor: IntArray
    range_m: FloatArray
    bounds: list[int]  #: (N + 1,)


def _kept_bounds(ok: BoolArray, starts: IntArray) -> list[int]:
    """Where each block of a filtered array starts: ``starts`` (N + 1,) indexes the array
    before the filter ``ok``, the result the array after it."""
    kept = np.zeros(ok.shape[0] + 1, dtype=np.int64)
    np.cumsum(ok, out=kept[1:])
    bounds: list[int] = kept[starts].tolist()
    return bounds


class World:
    """Robots (double integrators of eq. (8) or omni robots) with UWB, lidar and odometry.

    Parameters
    ----------
    scenario : Scenario
    rng : np.random.Generator
        The only source of randomness (initial scatter and sensor noise).

    Attributes
    ----------
    p : (N, 2) [m, world]
    v : (N, 2) [m/s, world]
    heading : (N,) [rad, world]
    active : (N,) bool
        Robots still in the world (lost ones stop and are not ranged).
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        self.scenario = scenario
        self.rng = rng
        n = scenario.robots
        ref = [formation_reference(scenario, i, 0.0) for i in range(n)]
        self.p: FloatArray = np.array([r.position for r in ref], dtype=np.float64).reshape(n, 2)
        self.p += rng.normal(0.0, scenario.formation.initial_error_m, size=(n, 2))
        self.v: FloatArray = np.zeros((n, 2))
        dyn = scenario.dynamics
        self.heading: FloatArray = np.full(n, dyn.initial_heading_rad, dtype=np.float64)
        if dyn.heading_mode == "face_leader" and n > 1:
            # Each follower faces the leader's slot: the leader sits broadside to its
            # module baseline, where a two-module fix is best (docs/paper.md).
            gap = np.array([ref[0].position - r.position for r in ref[1:]], dtype=np.float64)
            self.heading[1:] = np.arctan2(gap[:, 1], gap[:, 0])
        self.anchors: FloatArray = np.asarray(scenario.arena.anchors, dtype=np.float64).reshape(
            -1, 2
        )
        self._anchor_tree = cKDTree(self.anchors) if len(self.anchors) else None
        self.obstacles = Obstacles(scenario.obstacles)
        self.blockage = LinkBlockage(scenario.uwb, scenario.period_s)
        self.active = np.ones(n, dtype=bool)
        self.omni = OmniState.zeros(n, self.heading)
        self._jac = wheel_matrix(dyn.wheel_radius_m, dyn.wheel_base_m, dyn.wheel_angle_rad)
        self._jac_inv: FloatArray = np.asarray(np.linalg.inv(self._jac), dtype=np.float64)
        self._carriers = np.asarray(sorted(scenario.lidar.carriers), dtype=np.int64)

    @property
    def n(self) -> int:
        return int(self.p.shape[0])

    def step(self, u: FloatArray, h: float) -> None:
        """Advance every robot over one period with a zero-order-held input.

        Parameters
        ----------
        u : (N, 2) [m/s², world]
            Commanded accelerations (eq. (8)); non-finite entries count as 0, and the
            norm is clipped to ``dynamics.max_accel``.
        h : float [s]

        Notes
        -----
        ``double_integrator``: exact ZOH discretisation of ẋ = v, v̇ = u, then |v| is
        limited to ``dynamics.max_speed``. ``omni``: :func:`sim.kinematics.omni_step`.
        Inactive robots hold still.
        """
        dyn = self.scenario.dynamics
        u = clip_norm(np.where(np.isfinite(u), u, 0.0), dyn.max_accel)
        lost = not bool(self.active.all())
        if lost:
            u[~self.active] = 0.0
            hold_p, hold_psi = self.p[~self.active].copy(), self.heading[~self.active].copy()
        if dyn.model == "omni":
            omni_step(self.p, self.v, self.heading, self.omni, u, h, dyn, self._jac, self._jac_inv)
        else:
            double_integrator_step(self.p, self.v, u, h, dyn)
        if lost:
            self.p[~self.active], self.heading[~self.active] = hold_p, hold_psi
            self.v[~self.active] = 0.0
            self.omni.wheels[~self.active] = 0.0
            self.omni.setpoint[~self.active] = 0.0

    def deactivate(self, i: int) -> None:
        """Robot i was lost: it stops where it is and stops ranging and scanning."""
        self.active[i] = False
        self.v[i] = 0.0
        self.omni.wheels[i] = 0.0
        self.omni.setpoint[i] = 0.0

    def body_velocity(self) -> FloatArray:
        """Every robot's true velocity in its body frame, (N, 2) [m/s, body].

        What its wheels measure: ``omni`` robots from their wheel speeds (forward
        kinematics), the double integrator's world velocity rotated by -ψ.
        """
        if self.scenario.dynamics.model == "omni":
            return wheels_to_body(self.omni.wheels, self._jac_inv)[:, :2]
        c, s = np.cos(self.heading), np.sin(self.heading)
        vx, vy = self.v[:, 0], self.v[:, 1]
        return np.stack([c * vx + s * vy, c * vy - s * vx], axis=1)

    def _odometry(self) -> tuple[FloatArray, FloatArray]:
        """Measured heading (N,) and odometry (N, 2) [m/s, world]: see :meth:`sense`."""
        od = self.scenario.odometry
        heading = self.heading.copy()
        if od.heading_sigma_rad > 0:
            heading += self.rng.normal(0.0, od.heading_sigma_rad, size=self.n)
        body = self.body_velocity() + self.rng.normal(0.0, od.sigma_v, size=(self.n, 2))
        c, s = np.cos(heading), np.sin(heading)
        bx, by = body[:, 0], body[:, 1]
        return heading, np.stack([c * bx - s * by, s * bx + c * by], axis=1)

    def sense(self, t: float) -> SensorBatch:
        """All robots' UWB ranges (to robots and anchors), odometry and lidar at time ``t``.

        Notes
        -----
        Two-way ranging between every pair of modules of active robots within
        ``uwb.max_range_m`` and from every module to every anchor in range
        (:mod:`sim.uwb`: noise, NLOS bias, outliers, dropouts; a line of sight through an
        obstacle is NLOS). These are the ranges a, b of eqs. (1)-(7). The measured heading
        is the true one plus N(0, ``odometry.heading_sigma_rad``²); odometry is wheel
        odometry, the body-frame velocity (:meth:`body_velocity`) plus
        N(0, ``odometry.sigma_v``²) per axis, rotated into the world by that measured
        heading (so heading noise makes it worse). Lidar carriers scan the obstacles (§4).
        """
        sc = self.scenario
        uw = sc.uwb
        rng = self.rng
        n = self.n
        idx = np.flatnonzero(self.active).astype(np.int64)
        tree = cKDTree(self.p[idx]) if idx.shape[0] else None
        obst = self.obstacles if len(self.obstacles) and uw.obstacle_nlos else None
        near = None
        if obst is not None:
            # The robots' tree indexes p itself when nobody is lost: reuse it.
            whole = tree if idx.shape[0] == n else None
            near = near_obstacles(self.p, self.obstacles, uw, whole)
        if tree is not None:
            rr = range_robots(self.p, self.heading, idx, uw, rng, obst, near, tree, self.blockage)
        else:
            e = np.zeros(0, dtype=np.int64)
            rr = RobotRanges(e, e, np.zeros((2, 2, 0)), np.zeros((2, 2, 0), dtype=bool))
        order, offsets = _csr_by(np.concatenate([rr.i, rr.j]), n)
        ar = range_anchors(
            self.p, self.heading, idx, self.anchors, self._anchor_tree, uw, rng, obst, near, tree
        )
        anchor_off = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(ar.robot, minlength=n), out=anchor_off[1:])

        heading, odom = self._odometry()

        li = sc.lidar
        carriers = self._carriers[self.active[self._carriers]]
        scans = scan(self.p, self.heading, carriers, self.obstacles, li, rng)
        amin, astep = ray_angles(li)
        return SensorBatch(
            t=t,
            robot=rr,
            order=order,
            offsets=offsets,
            anchors=ar,
            anchor_offsets=anchor_off,
            odom_v=odom,
            heading=heading,
            lidar_robots=carriers,
            lidar=scans,
            lidar_angle_min=amin,
            lidar_angle_step=astep,
            lidar_max_range=li.max_range_m,
        )
