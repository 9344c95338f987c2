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

import functools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.uwb import LazyPrior, PendingFix, RelativeFix
from protocol.messages import RobotRange

__all__ = [
    "RelativeTrack",
    "held_velocity_sigma",
    "range_matrices",
    "range_row",
    "ranges_by_peer",
    "rotate",
]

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
    Between trigger instants (eq. (14)) v̄_j is held as ``trigger.hold`` holds it
    (zero-order in the paper; a follower's decaying by default); its error is taken to
    grow with the robot's unannounced acceleration, ``σ + HELD_ACCEL_SIGMA · age``. The brain
    passes the leader's broadcast as one frame old (``Brain._age``): its track predicts it
    with the reference's velocity.
    """
    return sigma + HELD_ACCEL_SIGMA * max(age, 0.0)


def ranges_by_peer(ranges: list[RobotRange], own: int) -> dict[int, list[RobotRange]]:
    """This frame's robot ranges grouped by the ranged robot, in order of appearance.

    An echo of the own modules (``peer == own``) is left out; nothing else is filtered.
    """
    out: dict[int, list[RobotRange]] = {}
    for r in ranges:
        peer = r.peer  # each field read once: a message's attribute is a generic lookup
        if peer != own:
            group = out.get(peer)
            if group is None:
                out[peer] = [r]
            else:
                group.append(r)
    return out


def range_row(group: list[RobotRange]) -> list[float] | None:
    """One robot's usable module ranges ``[A→A', A→B', B→A', B→B']`` [m], NaN where missing.

    ``group`` holds that robot's ranges (:func:`ranges_by_peer`); a range that is not
    finite, flagged NLOS or from a module >= 2 is not usable; None if none is.
    """
    row: list[float] | None = None
    for r in group:
        m, n, d = r.module, r.peer_module, r.range_m  # read once: generic lookups
        if m < 2 and n < 2 and math.isfinite(d) and not r.nlos:
            if row is None:
                row = [math.nan, math.nan, math.nan, math.nan]
            row[2 * m + n] = d
    return row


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
    out: dict[int, FloatArray] = {}
    for j, group in ranges_by_peer(ranges, own).items():
        row = range_row(group) if j < robots else None
        if row is not None:
            out[j] = np.array(row, dtype=np.float64).reshape(2, 2)
    return out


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

    Notes
    -----
    The state is held as floats and the 2 x 2 algebra written out: one predict and one
    update per neighbour per frame, where numpy's call overhead would cost more than the
    arithmetic. ``r`` and ``P`` are arrays built on access.
    """

    def __init__(
        self, position: ArrayLike, sigma: float, velocity_sigma: float, gate_sigmas: float
    ) -> None:
        self.velocity_sigma = velocity_sigma
        self.gate_sigmas = gate_sigmas
        self.rejected = 0
        self.updates = 0
        self.since_update = 0.0
        self._refused_in_row = 0
        rx, ry = np.asarray(position, dtype=np.float64).tolist()
        self._r = (float(rx), float(ry))
        var = sigma**2
        self._p = (var, 0.0, var)  # P's (xx, xy, yy): P is symmetric

    @property
    def r(self) -> FloatArray:
        """The relative position ``x_j - x_i`` [m, world axes], (2,)."""
        return np.array(self._r)

    @property
    def xy(self) -> tuple[float, float]:
        """:attr:`r` as floats."""
        return self._r

    @property
    def P(self) -> FloatArray:
        """Its covariance [m²], (2, 2)."""
        pxx, pxy, pyy = self._p
        return np.array([[pxx, pxy], [pxy, pyy]])

    def in_body(self, heading: float) -> tuple[float, float]:
        """``R(-heading) r``: the relative position in the own body frame [m]."""
        return _in_body(self._r, heading)

    @property
    def sigma_position(self) -> float:
        """1-σ of the relative position [m]: the root of P's largest eigenvalue."""
        return _sigma(self._p)

    def prior(self, heading: float) -> LazyPrior:
        """The track as it is now as a fix's mirror prior (:func:`agents.uwb.measure_fix`):
        ``(in_body(heading), sigma_position)``, computed when called.

        Notes
        -----
        A follower fixes every ranged neighbour each frame, but only the fixes read (the
        leader's, the l-l reference's, §3) resolve their mirror (section 2); the track's
        state is immutable tuples, so the prior keeps them, not a copy.
        """
        return functools.partial(_prior, self._r, self._p, heading)

    def predict(
        self, v_rel: FloatArray | tuple[float, float], h: float, velocity_sigma: float | None = None
    ) -> None:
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
        vx, vy = float(v_rel[0]), float(v_rel[1])
        rx, ry = self._r
        self._r = (rx + h * vx, ry + h * vy)
        q = (s * h) ** 2
        pxx, pxy, pyy = self._p
        self._p = (pxx + q, pxy, pyy + q)
        self.since_update += h

    def update(self, fix: RelativeFix | PendingFix, heading: float) -> bool:
        """Fuse one frame's fix: the distance and baseline coordinate it measured.

        Parameters
        ----------
        fix : RelativeFix or PendingFix
            From :func:`agents.uwb.relative_fix` or :func:`agents.uwb.measure_fix` (its
            mirror is resolved only if the track restarts from it).
        heading : float [rad, world]
            The own heading this frame (rotates the body frame into world axes).

        Returns
        -------
        bool
            True if fused; False if refused by the innovation gate. Twenty refusals in
            a row mean the track is lost, not the fixes: it restarts from the fix.

        Notes
        -----
        Section 2 of the paper: the distance (from D, not the l of eq. (4)) and the foot
        l2 of eq. (3), both in the form from D, as an EKF update: ``z = (|p|, p_y)`` with
        ``p = r_b + offset`` the measured point in the body frame, R = ``fix.measured_cov``.
        Unlike the bearing of eq. (5), both are unbiased functions of the ranges, so
        averaging many fixes converges on the truth; the mirror never enters.
        """
        c, s = math.cos(heading), math.sin(heading)
        rx, ry = self._r
        ox, oy = fix.offset_xy
        bx, by = c * rx + s * ry, -s * rx + c * ry  # in_body(heading), its cos and sin once
        px, py = bx + ox, by + oy  # the measured point in the body frame
        d = max(math.hypot(px, py), 1.0e-6)
        zd, zy = fix.rho_y
        i0, i1 = zd - d, zy - py
        # H: d|p|/dr and dp_y/dr in body axes, rotated to world axes.
        ux, uy = px / d, py / d
        h00, h01 = c * ux - s * uy, s * ux + c * uy
        h10, h11 = -s, c
        m00, m01, m11 = fix.rho_y_cov
        r00, r01, r11 = m00 + 1.0e-8, m01, m11 + 1.0e-8
        pxx, pxy, pyy = self._p
        # HP = H P, S = H P Hᵀ + R (symmetric).
        a00, a01 = h00 * pxx + h01 * pxy, h00 * pxy + h01 * pyy
        a10, a11 = h10 * pxx + h11 * pxy, h10 * pxy + h11 * pyy
        s00 = a00 * h00 + a01 * h01 + r00
        s01 = a00 * h10 + a01 * h11 + r01
        s11 = a10 * h10 + a11 * h11 + r11
        det = s00 * s11 - s01 * s01
        # S⁻¹ innov
        w0, w1 = (s11 * i0 - s01 * i1) / det, (s00 * i1 - s01 * i0) / det
        if i0 * w0 + i1 * w1 > self.gate_sigmas**2:
            self.rejected += 1
            self._refused_in_row += 1
            if self._refused_in_row < 20:
                return False
            fx, fy = fix.xy
            self._r = (c * fx - s * fy, s * fx + c * fy)
            cov = rotate_cov(fix.cov, heading)
            self._p = (float(cov[0, 0]), 0.5 * float(cov[0, 1] + cov[1, 0]), float(cov[1, 1]))
        else:
            # K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ
            k00, k10 = (s11 * a00 - s01 * a10) / det, (s11 * a01 - s01 * a11) / det
            k01, k11 = (s00 * a10 - s01 * a00) / det, (s00 * a11 - s01 * a01) / det
            self._r = (rx + k00 * i0 + k01 * i1, ry + k10 * i0 + k11 * i1)
            # Joseph form P = (I - K H) P (I - K H)ᵀ + K R Kᵀ: symmetric, positive.
            b00, b01 = 1.0 - (k00 * h00 + k01 * h10), -(k00 * h01 + k01 * h11)
            b10, b11 = -(k10 * h00 + k11 * h10), 1.0 - (k10 * h01 + k11 * h11)
            e00, e01 = b00 * pxx + b01 * pxy, b00 * pxy + b01 * pyy
            e10, e11 = b10 * pxx + b11 * pxy, b10 * pxy + b11 * pyy
            g00, g01 = k00 * r00 + k01 * r01, k00 * r01 + k01 * r11
            g10, g11 = k10 * r00 + k11 * r01, k10 * r01 + k11 * r11
            self._p = (
                e00 * b00 + e01 * b01 + g00 * k00 + g01 * k01,
                e00 * b10 + e01 * b11 + g00 * k10 + g01 * k11,
                e10 * b10 + e11 * b11 + g10 * k10 + g11 * k11,
            )
        self._refused_in_row = 0
        self.updates += 1
        self.since_update = 0.0
        return True


def _in_body(r: tuple[float, float], heading: float) -> tuple[float, float]:
    """``R(-heading) r`` for a relative position ``r`` [m, world axes]."""
    c, s = math.cos(heading), math.sin(heading)
    rx, ry = r
    return c * rx + s * ry, -s * rx + c * ry


def _sigma(p: tuple[float, float, float]) -> float:
    """The root of the largest eigenvalue of the covariance ``(xx, xy, yy)`` [m]."""
    pxx, pxy, pyy = p
    half = 0.5 * (pxx - pyy)
    return math.sqrt(max(0.5 * (pxx + pyy) + math.hypot(half, pxy), 0.0))


def _prior(
    r: tuple[float, float], p: tuple[float, float, float], heading: float
) -> tuple[tuple[float, float], float]:
    """:meth:`RelativeTrack.prior`'s value: the relative position in the body frame, its σ."""
    return _in_body(r, heading), _sigma(p)


def rotate_cov(cov: FloatArray, angle: float) -> FloatArray:
    """``R(angle) C R(angle)ᵀ`` for a (2, 2) covariance [m²]."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(rot.dot(cov).dot(rot.T), dtype=np.float64)  # = rot @ cov @ rot.T


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
