"""Relative localisation: where each neighbour is, from the robot's own two modules.

The paper's Fig. 1-2 loop for a follower without any positioning system: every frame,
each neighbour ranged by both own modules is fixed in the own body frame from the
module-to-module ranges (eqs. (1)-(7), :func:`agents.uwb.relative_fix`), and a tracking
filter per neighbour (:class:`RelativeTrack`) fuses those fixes over time with the
relative motion: the own velocity (odometry, in the robot's EKF) and the neighbour's
velocity from its broadcast (eq. (15): v̄_j + v_0(t)), which a robot cannot measure.
One fix has a good distance (σ/2 from four ranges) and a poor bearing (~0.35-0.45 rad
at σ = 0.1 m, l0 = 0.3 m, 1.2 m away); near the own baseline's axis it no longer tells
how far off that axis the neighbour is. The filter keeps the distance and averages the
rest over many frames.

The filter's state is the neighbour's centre relative to the own centre in world axes
(the own heading is measured, so body-frame fixes rotate into it). Its measurement is
what the ranges determine without the mirror: the distance and the coordinate along the
own baseline (eq. (3)'s l2), both unbiased in the ranges, linearised at the prediction,
not at the noisy fix; a bearing (eq. (5)) is biased towards the baseline's axis by the
noise, and averaging it would keep the bias.

Pure numpy; no clock, no I/O.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from agents.uwb import RelativeFix
from protocol.messages import RobotRange

__all__ = ["RelativeTrack", "held_velocity_sigma", "range_matrices", "rotate"]

#: 1-σ of a robot's unannounced acceleration [m/s²]: how fast a held velocity goes stale
HELD_ACCEL_SIGMA = 0.01

FloatArray = NDArray[np.float64]


def rotate(v: FloatArray, angle: float) -> FloatArray:
    """``R(angle) v`` for a (2,) vector: body → world with the heading, world → body with -ψ."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def held_velocity_sigma(sigma: float, age: float) -> float:
    """1-σ [m/s] of a neighbour's velocity taken from a broadcast ``age`` seconds old.

    Notes
    -----
    Between trigger instants (eq. (14)) the held v̄_j is a zero-order hold; its error grows
    with the robot's unannounced acceleration, ``σ + HELD_ACCEL_SIGMA · age``.
    """
    return sigma + HELD_ACCEL_SIGMA * max(age, 0.0)


def range_matrices(ranges: list[RobotRange], robots: int, own: int) -> dict[int, FloatArray]:
    """This frame's module-to-module ranges per ranged robot.

    Parameters
    ----------
    ranges : list of RobotRange
    robots : int
        Robots in the scenario; ranges to others are ignored.
    own : int
        This robot's id (an echo of its own modules is ignored).

    Returns
    -------
    dict[int, ndarray (2, 2) [m]]
        ``[m, n]``: own module m to the robot's module n; NaN where not measured or
        flagged NLOS by the chip (``RobotRange.nlos``: its bias would pass as bearing).

    Notes
    -----
    Section 2 of the paper: the four ranges between two robots' modules A, B.
    """
    out: dict[int, FloatArray] = defaultdict(lambda: np.full((2, 2), np.nan))
    for r in ranges:
        usable = r.peer != own and r.peer < robots and r.module < 2 and r.peer_module < 2
        if usable and math.isfinite(r.range_m) and not r.nlos:
            out[r.peer][r.module, r.peer_module] = r.range_m
    return dict(out)


@dataclass
class RelativeTrack:
    """A tracking filter of one neighbour's centre relative to the own centre.

    Parameters
    ----------
    position : (2,) [m, world axes]
        Initial relative position ``x_j - x_i`` (e.g. the formation slots' difference).
    sigma : float [m]
        Its initial 1-σ per axis.
    velocity_sigma : float [m/s]
        1-σ per axis of the relative velocity used in :meth:`predict` (the neighbour's
        broadcast velocity is held between its triggers, the own one is filtered
        odometry): the filter's process noise.
    gate_sigmas : float
        A fix whose normalised innovation exceeds this is rejected (and counted).

    Attributes
    ----------
    r : (2,) [m, world axes]
    P : (2, 2) [m²]
    rejected : int
        Fixes refused by the gate.
    updates : int
        Fixes fused.
    since_update : float [s]
        Time since the last fused fix.
    """

    position: FloatArray
    sigma: float
    velocity_sigma: float
    gate_sigmas: float
    r: FloatArray = field(init=False)
    P: FloatArray = field(init=False)
    rejected: int = field(default=0, init=False)
    updates: int = field(default=0, init=False)
    since_update: float = field(default=0.0, init=False)
    _refused_in_row: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        self.r = np.asarray(self.position, dtype=np.float64).copy()
        self.P = np.eye(2) * self.sigma**2

    @property
    def sigma_position(self) -> float:
        """1-σ of the relative position [m]: the root of P's largest eigenvalue."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.P).max(), 0.0)))

    def predict(self, v_rel: FloatArray, h: float, velocity_sigma: float | None = None) -> None:
        """Move the estimate with the relative velocity over ``h`` seconds.

        Parameters
        ----------
        v_rel : (2,) [m/s, world]
            ``v_j - v_i``: the neighbour's broadcast velocity minus the own estimate.
        h : float [s]
        velocity_sigma : float [m/s], optional
            Overrides the track's σ of v_rel (e.g. larger when the neighbour's velocity
            is unknown).

        Notes
        -----
        The double integrators of eq. (8), differenced: ``r ← r + h v_rel``, with the
        relative velocity's uncertainty integrated into P.
        """
        s = self.velocity_sigma if velocity_sigma is None else velocity_sigma
        self.r = self.r + h * np.asarray(v_rel, dtype=np.float64)
        self.P = self.P + np.eye(2) * (s * h) ** 2
        self.since_update += h

    def update(self, fix: RelativeFix, heading: float) -> bool:
        """Fuse one frame's fix: the distance and baseline coordinate it measured.

        Parameters
        ----------
        fix : RelativeFix
            From :func:`agents.uwb.relative_fix`.
        heading : float [rad, world]
            The own heading this frame (rotates the body frame into world axes).

        Returns
        -------
        bool
            True if fused; False if refused by the innovation gate. Twenty refusals in
            a row mean the track is lost, not the fixes: it restarts from the fix.

        Notes
        -----
        Section 2 of the paper: the distance of eq. (4)'s triangle and the foot l2 of
        eq. (3), both from D, as an EKF update: ``z = (|p|, p_y)`` with ``p = r_b +
        offset`` the measured point in the body frame, R = ``fix.measured_cov``. Unlike
        the bearing of eq. (5), both are unbiased functions of the ranges, so averaging
        many fixes converges on the truth; the mirror never enters.
        """
        p = rotate(self.r, -heading) + fix.offset
        d = max(float(math.hypot(p[0], p[1])), 1.0e-6)
        innov = np.asarray(fix.measured, dtype=np.float64) - np.array([d, p[1]])
        # d|p|/dr and dp_y/dr in body axes, then rotated to world axes.
        H = np.stack(
            [rotate(np.array([p[0] / d, p[1] / d]), heading), rotate(np.array([0.0, 1.0]), heading)]
        )
        R = np.asarray(fix.measured_cov, dtype=np.float64) + np.eye(2) * 1.0e-8
        S = H @ self.P @ H.T + R
        if float(innov @ np.linalg.solve(S, innov)) > self.gate_sigmas**2:
            self.rejected += 1
            self._refused_in_row += 1
            if self._refused_in_row < 20:
                return False
            self.r = rotate(fix.position, heading)
            self.P = rotate_cov(fix.cov, heading)
        else:
            K = np.linalg.solve(S, H @ self.P).T
            self.r = self.r + K @ innov
            ikh = np.eye(2) - K @ H
            self.P = ikh @ self.P @ ikh.T + K @ R @ K.T
        self._refused_in_row = 0
        self.updates += 1
        self.since_update = 0.0
        return True


def rotate_cov(cov: FloatArray, angle: float) -> FloatArray:
    """``R(angle) C R(angle)ᵀ`` for a (2, 2) covariance [m²]."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(rot @ cov @ rot.T, dtype=np.float64)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
