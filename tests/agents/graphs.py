"""The matrix form of the paper's graph and error dynamics: eqs. (9), (10) and (16).

The runtime never builds these matrices: each robot computes its own row of ``A(t)``
(:func:`agents.topology.edge_weights`) and its own control. The tests use them as the
reference model of the whole closed loop, to check what the robots do one by one against
the paper's matrix statements (e.g. eq. (16) stable iff ``H = L̂ = L + C`` is positive
definite).

Indices are 0-based follower indices: row ``i`` of an ``(N, N)`` matrix is the paper's
robot ``i + 1``; the leader enters only through the pinning vector ``c``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.topology import Weight, edge_weights

FloatArray = NDArray[np.float64]


def _positions(positions: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 1:
        raise ValueError(f"positions must have shape (N, 2) (or (N, d)), got {p.shape}")
    return p


def _alive(alive: ArrayLike | None, n: int) -> NDArray[np.bool_]:
    if alive is None:
        return np.ones(n, dtype=np.bool_)
    a = np.asarray(alive)
    if a.shape != (n,):
        raise ValueError(f"alive must have shape ({n},), got {a.shape}")
    if a.dtype != np.bool_:
        raise ValueError(f"alive must be a boolean mask, got dtype {a.dtype}")
    return a


def _check_alive_finite(p: NDArray[np.float64], alive: NDArray[np.bool_]) -> None:
    bad = alive & ~np.all(np.isfinite(p), axis=1)
    if np.any(bad):
        raise ValueError(
            f"positions of alive robots must be finite; not finite: {np.flatnonzero(bad).tolist()}"
        )


def _square(a: ArrayLike, name: str) -> NDArray[np.float64]:
    m = np.asarray(a, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"{name} must be a square (N, N) matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be finite")
    return m


def _adjacency_matrix(a: ArrayLike) -> NDArray[np.float64]:
    m = _square(a, "A")
    if np.any(m < 0.0):
        raise ValueError("adjacency weights a_ij must be >= 0")
    if np.any(np.diag(m) != 0.0):
        raise ValueError("adjacency matrix must have a zero diagonal (no self-loops)")
    return m


def _pinning(c: ArrayLike, n: int | None = None) -> NDArray[np.float64]:
    v = np.asarray(c, dtype=np.float64)
    if v.ndim != 1:
        raise ValueError(f"pinning gains c must have shape (N,), got {v.shape}")
    if n is not None and v.shape[0] != n:
        raise ValueError(f"pinning gains c must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)) or np.any(v < 0.0):
        raise ValueError("pinning gains c_i0 must be finite and >= 0")
    return v


def adjacency(
    positions: ArrayLike,
    comm_range: float,
    alive: ArrayLike | None = None,
    weight: Weight = "binary",
    *,
    inner_fraction: float = 0.5,
) -> NDArray[np.float64]:
    """Adjacency matrix ``A(t)`` of the followers from their positions.

    Parameters
    ----------
    positions : (N, 2) [m, world]
        Positions of the followers (any ``(N, d)`` works). Rows of robots that are not
        alive are ignored and may be NaN.
    comm_range : float [m]
        Communication (UWB) range; robots ``i != j`` with ``‖x_i - x_j‖ <= comm_range``
        are neighbours.
    alive : (N,) bool, optional
        Mask of robots still in the swarm; a lost robot's row and column are zero.
        Default: all alive.
    weight : {"binary", "distance"}
        ``"binary"``: ``a_ij = 1`` within range. ``"distance"``: ``a_ij = 1`` for
        ``d_ij <= inner_fraction * comm_range``, then the raised cosine
        ``a_ij = (1 + cos(π s)) / 2`` with ``s = (d_ij - r0) / (comm_range - r0)``,
        ``r0 = inner_fraction * comm_range``, which falls smoothly (C¹) to 0 at
        ``comm_range``; links that are about to break then fade out instead of switching
        the closed loop abruptly.
    inner_fraction : float
        Fraction of the range with full weight for ``weight="distance"``, in ``[0, 1)``.

    Returns
    -------
    A : (N, N) float64
        Symmetric, non-negative, zero diagonal; row i is what robot i computes for itself
        with :func:`agents.topology.edge_weights` from its distances to the others.

    Raises
    ------
    ValueError
        Bad shapes, non-finite positions of alive robots, ``comm_range <= 0`` or an
        unknown ``weight``.

    Notes
    -----
    Implements the weighted adjacency matrix ``A(t) = [a_ij(t)] ∈ R^{N×N}`` of eq. (9) of
    the paper, with the weights taken from the robots' distances at time ``t`` (the paper
    leaves the weighting open: "the weight a_ij ... changes with time").
    """
    p = _positions(positions)
    n = p.shape[0]
    mask = _alive(alive, n)
    _check_alive_finite(p, mask)
    q = np.where(mask[:, None], p, 0.0)
    d = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=-1)
    d[~(mask[:, None] & mask[None, :])] = np.inf
    np.fill_diagonal(d, np.inf)
    rows = [edge_weights(row, comm_range, weight, inner_fraction=inner_fraction) for row in d]
    return np.array(rows, dtype=np.float64).reshape(n, n)


def laplacian(A: ArrayLike) -> NDArray[np.float64]:
    """Graph Laplacian ``L = D - A`` of a weighted adjacency matrix.

    Parameters
    ----------
    A : (N, N)
        Weighted adjacency matrix, ``a_ij >= 0``, zero diagonal (need not be symmetric:
        row i holds the weights robot i gives to the states it receives).

    Returns
    -------
    L : (N, N) float64
        ``l_ij = -a_ij`` for ``i != j`` and ``l_ii = Σ_j a_ij`` (row sums are zero).
        Symmetric positive semi-definite when ``A`` is symmetric.

    Raises
    ------
    ValueError
        Non-square, non-finite, negative weights or a non-zero diagonal.

    Notes
    -----
    Implements the Laplacian ``L(t) = [l_ij(t)]`` defined below eq. (8) of the paper, the
    ``L`` of eq. (9), before the pinning term is added (:func:`pinned_laplacian` returns
    the paper's ``L̂(t) = L(t) + C(t)``).
    """
    a = _adjacency_matrix(A)
    lap: NDArray[np.float64] = np.diag(a.sum(axis=1)) - a
    return lap


def pinning_matrix(c: ArrayLike) -> NDArray[np.float64]:
    """Pinning matrix ``C = diag(c_10, ..., c_N0)``.

    Parameters
    ----------
    c : (N,)
        Pinning gains ``c_i0 >= 0``: how strongly follower i is tied to the leader /
        reference (``c_i0 > 0`` when i receives the leader's state, or tracks the known
        reference path directly). Dimensionless, like ``a_ij``.

    Returns
    -------
    C : (N, N) float64
        Diagonal matrix of the gains.

    Raises
    ------
    ValueError
        ``c`` not 1-D, not finite, or negative.

    Notes
    -----
    Implements ``C(t) = diag[c_10(t), c_20(t), ..., c_N0(t)]`` of eq. (11) of the paper.
    """
    return np.diag(_pinning(c))


def pinned_laplacian(A: ArrayLike, c: ArrayLike) -> NDArray[np.float64]:
    """Closed-loop coupling matrix ``H = L̂ = L + C`` of eq. (9) and the error dynamics (16).

    Parameters
    ----------
    A : (N, N)
        Weighted adjacency matrix of the followers (see :func:`laplacian`).
    c : (N,)
        Pinning gains ``c_i0 >= 0`` (see :func:`pinning_matrix`).

    Returns
    -------
    H : (N, N) float64
        ``H = L + C`` with ``L = laplacian(A)``. With ``x̄``, ``v̄`` the stacked error
        coordinates of eq. (15), eq. (16) without delay and trigger error reads
        ``dv̄/dt = -k1 H x̄ - k2 H v̄`` (per spatial axis). For symmetric ``A``, ``H`` is
        positive definite iff every follower is connected to a pinned node
        (:func:`is_connected_to_leader`).

    Raises
    ------
    ValueError
        Invalid ``A`` or ``c``, or mismatched sizes.

    Notes
    -----
    Implements the paper's ``L̂(t)`` of eq. (9): with ``L(t) = [l_ij(t)]`` the graph
    Laplacian, ``L(t) = L̂(t) - C(t)`` gives ``L̂ = L + C``, the matrix of the closed loop
    (16): ``-k1 Σ_j a_ij (x̄_i - x̄_j) - k1 c_i0 x̄_i = -k1 [(L + C) x̄]_i``. The pinning
    enters with a plus sign, as in the standard pinning-consensus literature.
    """
    lap = laplacian(A)
    v = _pinning(c, lap.shape[0])
    return lap + np.diag(v)


def convex_laplacian(
    etas: ArrayLike, laplacians: Sequence[ArrayLike] | NDArray[np.float64]
) -> NDArray[np.float64]:
    """Convex combination ``L̂(t) = Σ_p η_p(t) L̂_p`` of known constant matrices.

    Parameters
    ----------
    etas : (m,)
        Weights ``η_p(t) > 0`` with ``Σ_p η_p = 1`` (to within 1e-9), ``m >= 1``.
    laplacians : (m, N, N) or sequence of m (N, N) arrays
        The known constant matrices ``L̂_p``: by eq. (9) each is ``L_p + C_p``, the
        Laplacian and pinning matrix of a graph the swarm switches between (``C_p = 0``: a
        plain Laplacian); their structure is not checked.

    Returns
    -------
    L_hat : (N, N) float64
        ``Σ_p η_p L̂_p``. A convex combination of matrices ``L_p + C_p`` is again a
        Laplacian plus a non-negative diagonal; one of Laplacians is a Laplacian (zero row
        sums; symmetric PSD if all ``L̂_p`` are).

    Raises
    ------
    ValueError
        Empty or non-finite weights, a weight ``<= 0``, weights not summing to 1, a
        number of matrices different from the number of weights, or matrices that are
        not all square of the same size.

    Notes
    -----
    Implements eq. (10) of the paper: ``L̂(t) = Σ_{p=1}^{m} η_p(t) L̂_p`` with
    ``m > 0``, ``η_p(t) > 0`` and ``Σ_p η_p(t) = 1``.
    """
    eta = np.asarray(etas, dtype=np.float64)
    if eta.ndim != 1 or eta.size == 0:
        raise ValueError(f"etas must be a non-empty 1-D array (m > 0), got shape {eta.shape}")
    if not np.all(np.isfinite(eta)):
        raise ValueError("etas must be finite")
    if np.any(eta <= 0.0):
        raise ValueError(f"every η_p must be > 0 (eq. (10)), got {eta.tolist()}")
    total = float(eta.sum())
    if abs(total - 1.0) > 1e-9:
        raise ValueError(f"the η_p must sum to 1 (eq. (10)), they sum to {total!r}")
    parts = [np.asarray(m, dtype=np.float64) for m in laplacians]
    shapes = {m.shape for m in parts}
    if len(shapes) > 1 or any(len(sh) != 2 or sh[0] != sh[1] for sh in shapes):
        raise ValueError(
            "laplacians must be m square (N, N) matrices of one size, got shapes "
            f"{[m.shape for m in parts]}"
        )
    mats = np.stack(parts) if parts else np.empty((0, 0, 0), dtype=np.float64)
    if mats.shape[0] != eta.size:
        raise ValueError(f"{eta.size} weights η_p but {mats.shape[0]} matrices L̂_p")
    if not np.all(np.isfinite(mats)):
        raise ValueError("laplacians must be finite")
    out: NDArray[np.float64] = np.tensordot(eta, mats, axes=1)
    return out


def neighbours(A: ArrayLike, i: int) -> NDArray[np.int64]:
    """Indices of robot i's neighbours in an adjacency matrix.

    Parameters
    ----------
    A : (N, N)
        Adjacency matrix (row i: the weights robot i gives to the others).
    i : int
        Row index, ``0 <= i < N``.

    Returns
    -------
    (deg_i,) int64
        The ``j`` with ``a_ij > 0``, ascending.

    Raises
    ------
    ValueError
        ``A`` not square or ``i`` out of range.

    Notes
    -----
    Implements the neighbour set ``N_i(t)`` over which eq. (11) of the paper sums.
    """
    a = _square(A, "A")
    n = a.shape[0]
    if not 0 <= i < n:
        raise ValueError(f"robot index {i} out of range for {n} robots")
    return np.flatnonzero(a[i] > 0.0).astype(np.int64)


def reachable_from_leader(
    A: ArrayLike, c: ArrayLike, alive: ArrayLike | None = None
) -> NDArray[np.bool_]:
    """Which followers receive the leader's information, directly or through others.

    Parameters
    ----------
    A : (N, N)
        Adjacency matrix; ``a_ij > 0`` means i receives j's state (information flows
        ``j → i``). Need not be symmetric.
    c : (N,)
        Pinning gains; ``c_i0 > 0`` means i receives the leader's state directly.
    alive : (N,) bool, optional
        Lost robots relay nothing and are reported ``False``. Default: all alive.

    Returns
    -------
    (N,) bool
        ``True`` for followers with a directed path ``leader → ... → i``.

    Notes
    -----
    Graph reachability from the leader (node 0 of the paper) in the graph of eq. (9)
    augmented with the pinning edges ``C(t)``; a breadth-first search, ``O(N + edges)``.
    """
    a = _adjacency_matrix(A)
    n = a.shape[0]
    v = _pinning(c, n)
    mask = _alive(alive, n)
    # Node n is the leader. Edge j -> i when a_ij > 0, leader -> i when c_i0 > 0.
    link = (a > 0.0) & mask[:, None] & mask[None, :]
    rows_i, cols_j = np.nonzero(link)
    pinned = np.flatnonzero((v > 0.0) & mask)
    src = np.concatenate([cols_j, np.full(pinned.size, n)])
    dst = np.concatenate([rows_i, pinned])
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import breadth_first_order

    g = csr_matrix((np.ones(src.size), (src, dst)), shape=(n + 1, n + 1))
    order = np.asarray(breadth_first_order(g, n, directed=True, return_predecessors=False))
    reached = np.zeros(n + 1, dtype=np.bool_)
    reached[order] = True
    out: NDArray[np.bool_] = reached[:n] & mask
    return out


def is_connected_to_leader(A: ArrayLike, c: ArrayLike, alive: ArrayLike | None = None) -> bool:
    """Whether every (alive) follower has a path from the leader.

    Parameters
    ----------
    A : (N, N)
        Adjacency matrix; ``a_ij > 0``: i receives j's state.
    c : (N,)
        Pinning gains ``c_i0``.
    alive : (N,) bool, optional
        Only alive followers must be reached. Default: all alive.

    Returns
    -------
    bool
        ``True`` iff every alive follower is reached by :func:`reachable_from_leader`
        (vacuously ``True`` for an empty swarm).

    Notes
    -----
    The connectivity condition the closed loop (16) of the paper needs: for symmetric
    ``A`` it holds iff ``H = L̂ = L + C`` (:func:`pinned_laplacian`, eq. (9)) is positive
    definite, so every follower's error converges for suitable ``k1, k2 > 0``.
    """
    a = _adjacency_matrix(A)
    mask = _alive(alive, a.shape[0])
    reached = reachable_from_leader(a, c, mask)
    return bool(np.all(reached[mask]))


def error_dynamics_matrix(H: FloatArray, k1: float, k2: float) -> FloatArray:
    """The closed-loop error dynamics of eq. (16) with τ = 0 and no trigger error.

    Parameters
    ----------
    H : (N, N)
        ``L + C``, the pinned Laplacian of the followers, the paper's ``L̂`` of eq. (9)
        (:func:`pinned_laplacian`).
    k1, k2 : float
        Gains of eq. (11).

    Returns
    -------
    (2N, 2N)
        ``M`` with ``d/dt [x̄; v̄] = M [x̄; v̄]``, ``M = [[0, I], [-k1 H, -k2 H]]`` (per
        axis: the two axes decouple).

    Notes
    -----
    Eqs. (15)-(16) of the paper. For each eigenvalue μ of H the characteristic
    polynomial is ``λ² + k2 μ λ + k1 μ``: the loop is stable iff every μ has a positive
    real part (for symmetric A: the followers are connected to the leader) and
    k1, k2 > 0; every real μ > 0 gives roots with real part ``<= -min(k2 μ, k1/k2) / 2``.
    """
    h = np.asarray(H, dtype=np.float64)
    n = h.shape[0]
    top = np.hstack([np.zeros((n, n)), np.eye(n)])
    bot = np.hstack([-k1 * h, -k2 * h])
    return np.vstack([top, bot])
