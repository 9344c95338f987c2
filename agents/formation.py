"""The formation law, eq. (11), in the error coordinates of eq. (15).

Pure numpy; no clock, no I/O. The sampled loop's stability (eq. (16)),
``sampled_spectral_radius``, lives in :mod:`protocol.stability` because every loaded
scenario is checked with it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "consensus_errors",
    "delayed_feedback",
    "formation_input",
    "saturate",
]

FloatArray = NDArray[np.float64]


def consensus_errors(
    x_bar: FloatArray,
    v_bar: FloatArray,
    x_bar_nb: FloatArray,
    v_bar_nb: FloatArray,
    weights: FloatArray,
    pinning: float,
) -> tuple[FloatArray, FloatArray]:
    """δ_ix and δ_iv of eq. (11).

    Parameters
    ----------
    x_bar, v_bar : (2,) [m], [m/s], world
        Robot i's own state in error coordinates, eq. (15), taken against the reference
        path x_0(t): x̄_i = x_i - x_0 - x_di, v̄_i = v_i - v_0 - ẋ_di (ẋ_di = 0 unless
        ``formation.rotate_with_path``).
    x_bar_nb, v_bar_nb : (K, 2)
        Its neighbours' last broadcast states as ``trigger.hold`` holds them (zero-order
        in the paper; a follower's decaying by default), same coordinates.
    weights : (K,)
        a_ij(t) of the neighbours, eq. (9).
    pinning : float
        c_i0(t), the weight of the reference (the leader's path).

    Returns
    -------
    delta_x : (2,) [m]
    delta_v : (2,) [m/s]

    Notes
    -----
    Implements δ_ix = Σ_j a_ij ((x_i - x_di) - (x_j - x_dj)) + c_i0 (x_i - x_0 - x_di) of
    eq. (11), written with eq. (15) as Σ_j a_ij (x̄_i - x̄_j) + c_i0 x̄_i. Three typos of
    the paper are fixed: the neighbour's offset is x_dj (printed x_di); the last term of
    δ_iv is v_i - v_0 (printed v_i - x_0); and the pinning term stands outside the sum
    over N_i(t), once, as in eq. (16) (the printed bracket opened after Σ_j closes after
    it, in δ_ix and δ_iv).
    """
    w = np.asarray(weights, dtype=np.float64).reshape(-1, 1)
    dx = np.sum(w * (x_bar[None, :] - x_bar_nb), axis=0) + pinning * x_bar
    dv = np.sum(w * (v_bar[None, :] - v_bar_nb), axis=0) + pinning * v_bar
    return dx, dv


def formation_input(
    delta_x: FloatArray,
    delta_v: FloatArray,
    k1: float,
    k2: float,
    a_ref: FloatArray,
    max_accel: float = math.inf,
) -> FloatArray:
    """Control input u_i of eq. (11) with the reference acceleration fed forward.

    Parameters
    ----------
    delta_x, delta_v : (2,)
        From :func:`consensus_errors`, evaluated at the last sample t_k - τ.
    k1, k2 : float
        Gains of eq. (11).
    a_ref : (2,) [m/s², world]
        Acceleration of robot i's reference x_0(t) + x_di(t).
    max_accel : float [m/s²]
        Saturation of |u| (:func:`saturate`); ``math.inf`` (default): none.

    Returns
    -------
    (2,) [m/s², world]

    Notes
    -----
    Eq. (11) is u_i = -k1 δ_ix - k2 δ_iv; eq. (16), the error dynamics, is written for
    the derivative of v̄_i = v_i - v_0, which needs v̇_i = v̇_0 + u_i: the feed-forward
    term a_ref makes the implemented closed loop exactly eq. (16).
    """
    return saturate(a_ref - k1 * delta_x - k2 * delta_v, max_accel)


def saturate(u: FloatArray, max_accel: float) -> FloatArray:
    """``u`` scaled down to ``|u| <= max_accel``, direction kept.

    Parameters
    ----------
    u : (2,) [m/s², world]
    max_accel : float [m/s²]

    Returns
    -------
    (2,) [m/s², world]

    Notes
    -----
    The actuator limit on the input u_i of eqs. (8) and (11).
    """
    norm = float(np.hypot(u[0], u[1]))
    if norm > max_accel:
        u = u * (max_accel / norm)
    return np.asarray(u, dtype=np.float64)


def delayed_feedback(current: FloatArray, previous: FloatArray, tau: float, h: float) -> FloatArray:
    """The feedback of eq. (11) evaluated τ seconds in the past, 0 <= τ <= h.

    Parameters
    ----------
    current, previous : (2,)
        Feedback (``-k1 δ_ix - k2 δ_iv``) at this frame t_k and at the previous one t_k - h.
    tau : float [s]
        Delay, ``0 <= tau <= h``.
    h : float [s]
        Frame period (UWB refresh).

    Returns
    -------
    (2,)
        Linear interpolation ``(1 - τ/h) current + (τ/h) previous``: the sample at
        t_k - τ of the piecewise-linear signal through the frames.

    Notes
    -----
    The delay τ (0 <= τ <= h) of eq. (11) of the paper. Since the feedback of eq. (11)
    is linear in δ, delaying it is the same as evaluating δ_ix, δ_iv at t_k - τ.
    """
    if not 0.0 <= tau <= h + 1e-12:
        raise ValueError(f"delay τ must satisfy 0 <= τ <= h = {h}, got {tau}")
    r = tau / h if h > 0 else 0.0
    return np.asarray((1.0 - r) * current + r * previous, dtype=np.float64)
