"""The formation law, eq. (11), in the error coordinates of eq. (15).

Pure numpy; no clock, no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["consensus_errors", "formation_input"]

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
        Robot i's own state in error coordinates, eq. (15): x̄_i = x_i - x_0 - x_di,
        v̄_i = v_i - v_0.
    x_bar_nb, v_bar_nb : (K, 2)
        Its neighbours' last broadcast states (zero-order hold), same coordinates.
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
    eq. (11), written with eq. (15) as Σ_j a_ij (x̄_i - x̄_j) + c_i0 x̄_i. Two typos of the
    paper are fixed: the neighbour's offset is x_dj (printed x_di), and the last term of
    δ_iv is v_i - v_0 (printed v_i - x_0).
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
    max_accel: float,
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
        Saturation of |u|.

    Returns
    -------
    (2,) [m/s², world]

    Notes
    -----
    Eq. (11) is u_i = -k1 δ_ix - k2 δ_iv; eq. (16), the error dynamics, is written for
    the derivative of v̄_i = v_i - v_0, which needs v̇_i = v̇_0 + u_i: the feed-forward
    term a_ref makes the implemented closed loop exactly eq. (16).
    """
    u = a_ref - k1 * delta_x - k2 * delta_v
    norm = float(np.hypot(u[0], u[1]))
    if norm > max_accel:
        u = u * (max_accel / norm)
    return np.asarray(u, dtype=np.float64)
