"""Communication topology of one robot: its row of eq. (9) of the paper.

The followers 1..N form a time-varying weighted graph ``G(t)`` with adjacency matrix
``A(t) = [a_ij(t)]`` (``a_ij > 0`` when robot i receives robot j's state) and the leader
(robot 0, or the reference path ``x_0(t)`` that every robot knows from the scenario) is
attached to follower i with the pinning gain ``c_i0(t) >= 0``. No robot builds ``A(t)``:
each computes its own row from the ranges it measured (:func:`edge_weights`), caps its
total weight (:func:`cap_total_weight`) and may keep only its nearest neighbours
(:func:`nearest_neighbours`). The matrix form (the Laplacian ``L``, the paper's
``L̂ = L + C`` of eq. (9), the convex mix of eq. (10)) is the tests' reference model
(``tests/agents/graphs.py``).

Pure numpy: ranges and weights are arguments.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Weight", "cap_total_weight", "edge_weights", "nearest_neighbours"]

Weight = Literal["binary", "distance"]
"""Edge weighting of :func:`edge_weights`: constant, or tapered by range."""


# --------------------------------------------------------------------------- validation


def _comm_range(comm_range: float) -> float:
    r = float(comm_range)
    if not np.isfinite(r) or r <= 0.0:
        raise ValueError(f"comm_range must be finite and > 0 [m], got {comm_range!r}")
    return r


def _weights(d: NDArray[np.float64], r: float, weight: str, inner: float) -> NDArray[np.float64]:
    if weight == "binary":
        return np.ones_like(d)
    # "distance": 1 up to inner*r, then a raised-cosine taper to 0 at r (C¹ at both ends).
    r0 = inner * r
    s = np.clip((d - r0) / (r - r0), 0.0, 1.0)
    w: NDArray[np.float64] = 0.5 * (1.0 + np.cos(np.pi * s))
    return w


# --------------------------------------------------------------------------- public API


def edge_weights(
    distances: ArrayLike,
    comm_range: float,
    weight: Weight,
    *,
    inner_fraction: float = 0.5,
) -> NDArray[np.float64]:
    """Weights ``a_ij(t)`` of one robot's links from the ranges it measured.

    Parameters
    ----------
    distances : (K,) [m]
        Distance to each candidate neighbour (e.g. the mean of the four module ranges).
    comm_range : float [m]
        Links beyond this get weight 0.
    weight : {"binary", "distance"}
        ``control.weighting``. ``"binary"``: ``a_ij = 1`` within range. ``"distance"``:
        ``a_ij = 1`` for ``d_ij <= inner_fraction * comm_range``, then the raised cosine
        ``a_ij = (1 + cos(π s)) / 2`` with ``s = (d_ij - r0) / (comm_range - r0)``,
        ``r0 = inner_fraction * comm_range``, which falls smoothly (C¹) to 0 at
        ``comm_range``; links that are about to break then fade out instead of switching
        the closed loop abruptly.
    inner_fraction : float
        Full-weight fraction of the range for ``"distance"``, in ``[0, 1)``.

    Returns
    -------
    (K,) float64
        ``a_ij`` in ``[0, 1]``; one row of ``A(t)``, computed locally by robot i
        from its own ranging (no positions needed).

    Notes
    -----
    The time-varying weights ``a_ij(t)`` of eq. (9) of the paper, as the brain of one
    robot computes them for eq. (11).
    """
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    r = _comm_range(comm_range)
    if weight not in ("binary", "distance"):
        raise ValueError(f"unknown weight {weight!r}; expected 'binary' or 'distance'")
    inner = float(inner_fraction)
    if not 0.0 <= inner < 1.0:
        raise ValueError(f"inner_fraction must be in [0, 1), got {inner_fraction!r}")
    out = np.zeros_like(d)
    inside = np.isfinite(d) & (d <= r)
    out[inside] = _weights(d[inside], r, weight, inner)
    return out


def cap_total_weight(weights: ArrayLike, total: float) -> NDArray[np.float64]:
    """Scale one robot's link weights down so that they sum to at most ``total``.

    Parameters
    ----------
    weights : (K,)
        a_ij(t) of robot i's neighbours.
    total : float
        Cap on Σ_j a_ij(t).

    Returns
    -------
    (K,) float64
        ``weights`` unchanged if their sum is within the cap, else scaled by a common factor.

    Notes
    -----
    With a constant a_ij, the neighbour term of δ_ix in eq. (11) grows with the degree:
    in a swarm of 20, nineteen zero-order-held states outweigh the pinning term c_i0
    twentyfold, and the hold errors that event triggering allows (eq. (14)) feed back
    through that gain (measured: follower RMSE 0.12 m event-triggered against 0.012 m
    periodic, 20 robots, circle). Capping Σ_j a_ij keeps the loop of eq. (16) as damped
    for 20 robots as for 4.
    """
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if total < 0 or not math.isfinite(total):
        raise ValueError(f"total must be finite and >= 0, got {total!r}")
    s = float(w.sum())
    return w * (total / s) if s > total else w.copy()


def nearest_neighbours(distances: ArrayLike, k: int) -> NDArray[np.int64]:
    """Indices of the ``k`` nearest candidates, in their original order (0: no limit).

    Parameters
    ----------
    distances : (K,) [m]
        Measured distance to each candidate neighbour of robot i.
    k : int
        How many to keep; ``0`` keeps them all. Ties go to the lower index.

    Returns
    -------
    (min(k, K),) int64
        Ascending indices into ``distances``.

    Notes
    -----
    A neighbour-limited N_i(t) of eqs. (9) and (11): the paper lets N_i(t) be any
    time-varying set of robots i receives, so robot i may listen to its k nearest only.
    Every term of the consensus sum then carries a larger share of Σ_j a_ij, and the
    sum of k held errors, not N - 1, feeds back through it (see docs/performance in the
    README). Pure: the distances are the robot's own ranging.
    """
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    if k == 0 or d.size <= k:
        return np.arange(d.size, dtype=np.int64)
    order = np.argsort(d, kind="stable")[:k]
    return np.sort(order).astype(np.int64)
