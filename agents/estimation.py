"""Estimation: fuse UWB ranges and odometry over time (an extended Kalman filter).

A single two-module fix has a good distance and a poor bearing (docs/paper.md, "Eqs.
(1)-(7) at run time"), so formation error must not be driven by raw range noise. The filter
state is ``[x, y, vx, vy]`` in the world frame; it predicts with the commanded
acceleration (eq. (8)), corrects with the odometry velocity, and with every range from
each of the robot's own modules to a fixed anchor, and with the ranges between its
modules and its neighbours' modules, the neighbour placed at the position its last
broadcast implies (:meth:`RangeEkf.update_peers`). Ranges whose innovation is implausible
(NLOS bias, outliers) are gated out and counted. Its covariance feeds the trigger's
dead-band.

Pure: no clock, no I/O; time steps and measurements are arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.linalg import eigvalsh, solve
from agents.uwb import multilaterate

__all__ = ["RangeEkf"]

FloatArray = NDArray[np.float64]


def _constant(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


# Products are ``a.dot(b)``, not ``a @ b``: the same BLAS call (dgemm, dgemv, ddot) on these
# float64 arrays, so the same bits (tests/agents/test_estimation.py compares them), at half
# the cost of matmul's generalised-ufunc machinery on a 4 x 4 (0.44 against 1.02 µs).

# The filter's constant matrices, built once (numpy's constructors cost more than the
# 4 x 4 arithmetic of a frame).
_EYE4 = _constant(np.eye(4))
#: the state's position and velocity entries: what H of a direct measurement selects
_POSITION, _VELOCITY = slice(0, 2), slice(2, 4)
#: distinct frame steps h whose transition matrices a filter keeps
_TRANSITIONS_KEPT = 8


@dataclass
class RangeEkf:
    """Constant-acceleration-input EKF on anchor ranges and odometry.

    Parameters
    ----------
    range_sigma : float [m]
        1-σ of a UWB range.
    odom_sigma : float [m/s]
        1-σ of the odometry velocity per axis.
    accel_sigma : float [m/s²]
        1-σ of the unmodelled acceleration (process noise).
    gate_sigmas : float
        Ranges whose normalised innovation exceeds this are rejected (and counted).
    """

    range_sigma: float
    odom_sigma: float
    accel_sigma: float
    gate_sigmas: float

    def __post_init__(self) -> None:
        self.x: FloatArray = np.zeros(4)
        self.P: FloatArray = np.eye(4) * 1e6
        self.initialised = False
        #: ranges rejected by the innovation gate
        self.rejected = 0
        #: F, G and the process noise Q of eq. (8) by step h: the frame times' differences
        #: take a few float values (0.1 s, 0.1 s plus or minus an ulp), so keep several
        self._fgq: dict[float, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._r_odom = _constant(np.eye(2) * self.odom_sigma**2)

    @property
    def position(self) -> FloatArray:
        """(2,) [m, world]: the estimate of x_i of eq. (8)."""
        return self.x[:2]

    @property
    def velocity(self) -> FloatArray:
        """(2,) [m/s, world]: the estimate of v_i of eq. (8)."""
        return self.x[2:]

    @property
    def sigma_position(self) -> float:
        """1-σ of the position estimate [m]: the root of the largest eigenvalue.

        Notes
        -----
        Feeds the guarded trigger's dead-band (eqs. (12)-(14)).
        """
        return math.sqrt(max(float(np.maximum.reduce(eigvalsh(self.P[:2, :2]))), 0.0))

    @property
    def sigma_velocity(self) -> float:
        """1-σ of the velocity estimate [m/s]; the dead-band of eq. (13)'s guarded form."""
        return math.sqrt(max(float(np.maximum.reduce(eigvalsh(self.P[2:, 2:]))), 0.0))

    def predict(self, u: FloatArray, h: float) -> None:
        """Propagate over ``h`` seconds with the commanded acceleration ``u`` (2,) [m/s²].

        Notes
        -----
        Exact discretisation of the double integrator of eq. (8).
        """
        if not self.initialised:
            return
        F, G, Q = self._transition(h)
        self.x = F.dot(self.x) + G.dot(u)
        self.P = F.dot(self.P).dot(F.T) + Q

    def _transition(self, h: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """F, G and Q = σ_a² G Gᵀ of eq. (8)'s double integrator over ``h`` (built once
        per distinct h, of which a run has a handful)."""
        fgq = self._fgq.get(h)
        if fgq is None:
            F = np.eye(4)
            F[0, 2] = F[1, 3] = h
            G = np.array([[0.5 * h * h, 0.0], [0.0, 0.5 * h * h], [h, 0.0], [0.0, h]])
            Q = self.accel_sigma**2 * (G @ G.T)
            if len(self._fgq) >= _TRANSITIONS_KEPT:
                self._fgq.clear()
            fgq = self._fgq[h] = (_constant(F), _constant(G), _constant(Q))
        return fgq

    def update(
        self,
        anchors: FloatArray,
        ranges: FloatArray,
        offsets: FloatArray,
        odom_v: FloatArray | None,
    ) -> None:
        """Correct with anchor ranges and the odometry velocity.

        Parameters
        ----------
        anchors : (M, 2) [m, world]
            The anchor each range was measured to.
        ranges : (M,) [m]
        offsets : (M, 2) [m, world]
            Offset from the robot centre of the own module that measured each range.
        odom_v : (2,) [m/s, world] or None

        Notes
        -----
        Section 2 of the paper (cooperative positioning with >= 3 anchors/modules) as
        filter updates, each range gated on its innovation (rejections counted).
        """
        if len(ranges):
            ok = np.isfinite(ranges)
            anchors, ranges, offsets = anchors[ok], ranges[ok], offsets[ok]
        if not self.initialised and not self._start(anchors, ranges, offsets):
            return
        if len(ranges):
            self._update_ranges(anchors, ranges, offsets)
        if odom_v is not None:
            self.update_odometry(odom_v)

    def update_odometry(self, odom_v: FloatArray | tuple[float, float]) -> None:
        """Correct with the odometry velocity (2,) [m/s, world]; ignored if not finite or
        before the filter has started.

        Notes
        -----
        Fig. 2 of the paper: odometry beside the UWB ranges, a direct measurement of the
        velocity in eq. (8)'s state.
        """
        if self.initialised and all(map(math.isfinite, np.asarray(odom_v).tolist())):
            innov = np.asarray(odom_v, dtype=np.float64) - self.x[2:]
            self._correct_part(innov, _VELOCITY, self._r_odom, self.P[2:, 2:] + self._r_odom)

    def start_at(self, position: FloatArray, sigma: float) -> None:
        """Initialise from a prior instead of an anchor fix (a scenario without anchors).

        Parameters
        ----------
        position : (2,) [m, world]
            Prior mean of the robot centre D (the robot's deployment slot).
        sigma : float [m]
            Prior 1-σ per axis.

        Notes
        -----
        Section 2 / Fig. 2 of the paper without a positioning system: without anchors
        the absolute position is not observable; ranges to neighbours
        (:meth:`update_peers`) and odometry then keep the formation's shape, and the
        whole formation drifts with the odometry.
        """
        self.x = np.concatenate([np.asarray(position, dtype=np.float64), np.zeros(2)])
        self.P = np.diag([sigma**2, sigma**2, 1.0, 1.0])
        self.initialised = True

    def update_position(self, position: FloatArray, cov: FloatArray) -> bool:
        """Correct with a direct measurement of the own centre (gated, rejections counted).

        Parameters
        ----------
        position : (2,) [m, world]
            E.g. a neighbour's implied position minus the relative position measured to
            it (:mod:`agents.relative`).
        cov : (2, 2) [m²]
            Its covariance.

        Returns
        -------
        bool
            True if fused.

        Notes
        -----
        Relative localisation (section 2 of the paper, Fig. 1-2): a follower without
        anchors is placed through the leader, ``x_i = x_0 - (x_0 - x_i)``, the leader's
        broadcast (eq. (15)) and the follower's own two-module fix of it.
        """
        if not self.initialised:
            return False
        innov = np.asarray(position, dtype=np.float64) - self.x[:2]
        R = np.asarray(cov, dtype=np.float64)
        S = self.P[:2, :2] + R
        if float(innov.dot(solve(S, innov))) > self.gate_sigmas**2:
            self.rejected += 1
            return False
        self._correct_part(innov, _POSITION, R, S)
        return True

    def update_peers(
        self,
        peers: FloatArray,
        ranges: FloatArray,
        offsets: FloatArray,
        peer_offsets: FloatArray,
        peer_var: FloatArray,
    ) -> int:
        """Correct with inter-robot ranges, the other end at a neighbour's implied position.

        Parameters
        ----------
        peers : (M, 2) [m, world]
            Centre of the robot at the other end of each range: its held broadcast in
            error coordinates plus its scenario reference, ``x̄_j(t_k) + x_0(t) + x_dj``
            (eq. (15) inverted).
        ranges : (M,) [m]
            Module-to-module ranges (four per robot pair: A/B to A/B).
        offsets : (M, 2) [m, world]
            Offset of the own module that measured each range from the own centre.
        peer_offsets : (M, 2) [m, world]
            Offset of the other robot's module from its centre.
        peer_var : (M,) [m²]
            Variance of the other end's position along the line of sight (its held
            estimate's σ² plus the hold error the trigger allows), added to the range
            variance.

        Returns
        -------
        int
            Ranges used (after the innovation gate).

        Notes
        -----
        Section 2 of the paper, cooperative positioning with >= 3 modules, as filter
        updates: the range from own module m to peer module n predicts
        ``|x_i + o_m - (x_j + q_n)|``. Gated like anchor ranges; rejections are counted in
        :attr:`rejected`. The peer's estimate is taken as known (a Schmidt-style
        consider update would be exact; inflating the variance by ``peer_var`` keeps the
        filter from becoming over-confident through shared information).
        """
        if not self.initialised or len(ranges) == 0:
            return 0
        ok = np.isfinite(ranges) & np.all(np.isfinite(peers), axis=1)
        if not ok.any():
            return 0
        targets = peers[ok] + peer_offsets[ok]
        diff = self.x[:2] + offsets[ok] - targets
        pred = np.maximum(np.linalg.norm(diff, axis=1), 1e-6)
        H = np.zeros((int(ok.sum()), 4))
        H[:, :2] = diff / pred[:, None]
        innov = ranges[ok] - pred
        var = self.range_sigma**2 + np.asarray(peer_var, dtype=np.float64)[ok]
        s = np.einsum("ij,jk,ik->i", H[:, :2], self.P[:2, :2], H[:, :2]) + var
        good = np.abs(innov) <= self.gate_sigmas * np.sqrt(s)
        self.rejected += int((~good).sum())
        if not good.any():
            return 0
        self._correct(innov[good], H[good], np.diag(var[good]))
        return int(good.sum())

    def _start(self, anchors: FloatArray, ranges: FloatArray, offsets: FloatArray) -> bool:
        """Initialise from a least-squares fix of the robot centre.

        A range from the own module at offset ``o`` to anchor ``a`` is a range from the
        centre to ``a - o``: one multilateration of the centre uses every range.
        """
        if len(ranges) < 3:
            return False
        fix = multilaterate(anchors - offsets, ranges, self.range_sigma)
        if not fix.ok:
            return False
        self.x = np.concatenate([fix.position, np.zeros(2)])
        self.P = np.diag([*np.diag(fix.covariance), 1.0, 1.0])
        self.initialised = True
        return True

    def _update_ranges(self, anchors: FloatArray, ranges: FloatArray, offsets: FloatArray) -> None:
        mod = self.x[:2] + offsets
        diff = mod - anchors
        pred = np.linalg.norm(diff, axis=1)
        pred = np.maximum(pred, 1e-6)
        H = np.zeros((len(ranges), 4))
        H[:, :2] = diff / pred[:, None]
        innov = ranges - pred
        # Gate each range on its own innovation variance (NLOS, outliers).
        s = np.einsum("ij,jk,ik->i", H[:, :2], self.P[:2, :2], H[:, :2]) + self.range_sigma**2
        good = np.abs(innov) <= self.gate_sigmas * np.sqrt(s)
        self.rejected += int((~good).sum())
        if good.sum() == 0:
            return
        if good.sum() < max(3, len(ranges) // 2) and self.sigma_position > 1.0:
            # Lost: most ranges disagree with a vague estimate; start again.
            self.initialised = False
            self._start(anchors, ranges, offsets)
            return
        R = np.eye(int(good.sum())) * self.range_sigma**2
        self._correct(innov[good], H[good], R)

    def _correct_part(self, innov: FloatArray, part: slice, R: FloatArray, S: FloatArray) -> None:
        """:meth:`_correct` for H = the rows of the identity in ``part`` (a direct
        measurement of the position or the velocity), with ``S = P[part, part] + R``.

        Notes
        -----
        The same values as ``_correct(innov, H, R)``: with H a 0/1 selection, H P, H P Hᵀ
        and K H are exact copies of P's and K's entries (products with 0 and 1 and sums
        with 0 round to nothing), so slicing gives them bit for bit, without three
        matrix products.
        """
        P = self.P
        K = solve(S, P[part, :]).T
        self.x = self.x + K.dot(innov)
        IKH = _EYE4.copy()
        IKH[:, part] -= K
        # Joseph form: keeps P symmetric positive definite.
        self.P = IKH.dot(P).dot(IKH.T) + K.dot(R).dot(K.T)

    def _correct(self, innov: FloatArray, H: FloatArray, R: FloatArray) -> None:
        HP = H.dot(self.P)
        S = HP.dot(H.T) + R
        K = solve(S, HP).T
        self.x = self.x + K.dot(innov)
        IKH = _EYE4 - K.dot(H)
        # Joseph form: keeps P symmetric positive definite.
        self.P = IKH.dot(self.P).dot(IKH.T) + K.dot(R).dot(K.T)
