"""UWB ranging geometry for one robot: what the run time needs of the paper's section 2.

Implements section 2 of the paper at run time: a neighbour's centre from the four
module-to-module ranges by eqs. (1)-(7) in their exact form from the centre D
(:func:`relative_fix`), and the cooperative positioning with three or more ranges to
known points by weighted least squares (:func:`multilaterate`). The pieces the paper
leaves implicit are handled here: the exact body-frame position of another robot's module,
noisy ranges that violate the triangle inequality, and the front/back (mirror) ambiguity
of a two-module fix.

The paper's equations as printed (α, β, l, l2, θ of eqs. (1)-(7)), the vectorised exact
fix with its report of clamped ranges, the bearing from D, the mirror resolvers and the
multilateration over several own modules live in the tests, ``tests/agents/
paper_equations.py``: the literal reference the functions here are tested against.

Everything here is a pure function of its arguments (no clock, no random state, no I/O).

Frames and conventions
----------------------
Body frame of the robot that carries modules A and B (baseline ``l0 = |AB|``):

* origin D, the midpoint of AB (the paper's centre of mass D is assumed to lie there);
* x forward, perpendicular to the baseline;
* y along the baseline towards A, so ``A = (0, +l0/2)``, ``B = (0, -l0/2)``; with z up
  the frame is right-handed and angles are positive counterclockwise (towards A).

With the robot at world position D and heading ψ, a body point ``q`` is at world
``D + R(ψ) q``; in particular A and B sit at ``D ± (l0/2)(-sin ψ, cos ψ)``.
C is a module on another robot, ``a = |AC|`` and ``b = |BC|``.

The paper's quantities in this frame (C at body ``(x, y)``)
-----------------------------------------------------------
Counterclockwise case, eqs. (1)-(5): α = ∠ABC (angle at B), β = ∠BAC (angle at A),

* ``l2 = b cos α = y + l0/2``: foot of the perpendicular from C, measured from **B**
  towards A (``l1 = l0/2 - l2 = -y`` is its offset from D);
* ``l = b sin α = |x|``: perpendicular distance of C from the baseline's line;
* ``θ = π/2 - arctan(l / l2) = atan2(y + l0/2, |x|)``: the bearing of C seen from **B**,
  from the forward axis, positive towards A.

Clockwise case, eqs. (6)-(7): the same with A and B exchanged, ``l2 = a cos β = l0/2 - y``
(measured from **A** towards B), ``l = a sin β = |x|`` and ``θ = atan2(l0/2 - y, |x|)``,
the bearing seen from A, positive towards B.

θ versus the bearing from the centre D
--------------------------------------
Eq. (5) as written gives the bearing seen from the end B of the baseline (l2 is measured
from B), not from D. For a front point C at distance ρ = |DC| and bearing
φ = atan2(y, x) from D (the bearing :func:`relative_fix` reports)::

    θ_ccw - φ = atan2((l0/2) cos φ, ρ + (l0/2) sin φ)
    θ_cw  + φ = atan2((l0/2) cos φ, ρ - (l0/2) sin φ)

so ``|θ_ccw - φ| <= arcsin(l0 / (2ρ))`` for ρ > l0/2, ≈ (l0 / 2ρ) cos φ for ρ ≫ l0: the
difference vanishes as ρ/l0 grows (≤ 5.7° at ρ = 5 l0, ≤ 2.9° at 10 l0) but matters at
distances of a few l0 (8.6° at 1 m with l0 = 0.3 m). It is a bias, not noise, so
averaging many fixes does not remove it; the run time uses the body-frame fix from D.

Accuracy of one two-module fix
------------------------------
Distance is well determined, bearing is not: the lateral component depends on the
difference of two ranges divided by l0 (about 0.34 rad from four ranges at σ = 0.1 m,
l0 = 0.3 m, broadside). Fuse several module pairs and odometry over time
(:func:`relative_fix` and :mod:`agents.relative`, docs/paper.md "Eqs. (1)-(7) at run
time"), or anchors (:func:`multilaterate`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BAD_FIX_VARIANCE",
    "LazyPrior",
    "PendingFix",
    "PositionFix",
    "RelativeFix",
    "measure_fix",
    "multilaterate",
    "relative_fix",
]

FloatArray = NDArray[np.float64]

#: Variance [m^2] put on each axis of a :class:`PositionFix` that is not ``ok`` (1 km 1-σ):
#: large enough that any filter fusing it effectively ignores it, still finite.
BAD_FIX_VARIANCE = 1.0e6

# Anchor spread whose smaller/larger principal variance ratio is below this counts as
# collinear: the two mirror solutions across the line cannot be told apart.
_COLLINEAR_RATIO = 1.0e-9
# Relative size of a triangle-inequality violation that is only float rounding.
_ROUNDING = 1.0e-12


# --------------------------------------------------------------------------------------
# Cooperative positioning: >= 3 modules or anchors
# --------------------------------------------------------------------------------------


class PositionFix(msgspec.Struct, frozen=True):
    """A position estimated from ranges to known points.

    Attributes
    ----------
    position : ndarray (2,) [m, world]
        Estimate; always finite. When not ``ok``: the best finite guess available (the
        lowest-cost Gauss-Newton iterate, else ``initial``, else the centroid of the
        finite points, else the origin).
    covariance : ndarray (2, 2) [m^2]
        ``(Jᵀ W J)⁻¹`` at the solution, W = diag(1/σ²); ``BAD_FIX_VARIANCE · I`` when
        not ``ok``.
    residual_rms : float [m]
        RMS of measured minus predicted ranges at ``position`` (unweighted); inf when it
        cannot be computed. A value much larger than σ suggests an outlier range.
    ok : bool
        False if fewer than 3 ranges, degenerate (collinear) geometry, non-finite input
        or no convergence.

    Notes
    -----
    Section 2 of the paper: cooperative positioning with >= 3 UWB modules.
    """

    position: FloatArray
    covariance: FloatArray
    residual_rms: float
    ok: bool


def _bad_fix(position: FloatArray, residual_rms: float) -> PositionFix:
    return PositionFix(
        position=position,
        covariance=np.eye(2) * BAD_FIX_VARIANCE,
        residual_rms=residual_rms,
        ok=False,
    )


def _rms(points: FloatArray, ranges: FloatArray, x: FloatArray) -> float:
    if ranges.size == 0:
        return math.inf
    d = np.hypot(points[:, 0] - x[0], points[:, 1] - x[1])
    return float(np.sqrt(np.mean((ranges - d) ** 2)))


def _cost(points: FloatArray, ranges: FloatArray, sigma: FloatArray, x: FloatArray) -> float:
    """The least-squares cost at ``x``: ``Σ (r_i - |x - p_i|)² / σ_i²``."""
    e = (ranges - np.hypot(points[:, 0] - x[0], points[:, 1] - x[1])) / sigma
    return float(e @ e)


def _fallback(points: FloatArray, initial: FloatArray | None) -> FloatArray:
    if initial is not None and np.all(np.isfinite(initial)):
        return initial.copy()
    good = points[np.all(np.isfinite(points), axis=1)] if points.size else points
    if len(good):
        return np.asarray(good.mean(axis=0), dtype=np.float64)
    return np.zeros(2)


def _solve(
    points: FloatArray,
    ranges: FloatArray,
    sigma: FloatArray,
    initial: FloatArray | None,
    iterations: int,
) -> PositionFix:
    # Inputs here are finite, sigma > 0, shapes (M, 2), (M,), (M,).
    m = ranges.shape[0]
    if m < 3:
        start = _fallback(points, initial)
        return _bad_fix(start, _rms(points, ranges, start))

    # Work in coordinates centred on the points: better conditioned for large world
    # coordinates, and it makes the linearised initial guess one 2x2 solve.
    centre = points.mean(axis=0)
    qx = points[:, 0] - centre[0]
    qy = points[:, 1] - centre[1]
    sxx = float(qx @ qx)
    sxy = float(qx @ qy)
    syy = float(qy @ qy)
    det_s = sxx * syy - sxy * sxy
    if not det_s > _COLLINEAR_RATIO * (sxx + syy) ** 2:
        # Collinear points: mirror solutions across the line are indistinguishable.
        start = _fallback(points, initial)
        return _bad_fix(start, _rms(points, ranges, start))

    if initial is not None and np.all(np.isfinite(initial)):
        ux = float(initial[0] - centre[0])
        uy = float(initial[1] - centre[1])
    else:
        # Linearised closed form: subtracting the mean of |u - q_i|^2 = r_i^2 over i
        # removes |u|^2, leaving 2 qᵀq u = qᵀ(|q|^2 - r^2) (Σ q_i = 0).
        h = qx * qx + qy * qy - ranges * ranges
        hx = float(qx @ h)
        hy = float(qy @ h)
        ux = 0.5 * (syy * hx - sxy * hy) / det_s
        uy = 0.5 * (sxx * hy - sxy * hx) / det_s

    w = 1.0 / (sigma * sigma)
    # Stop once a step is negligible against the estimate's own uncertainty: its
    # Mahalanobis length under the information matrix below 1e-3 (or below float
    # resolution). Large-residual or weak geometry converges only linearly, and a
    # metric threshold would then refuse fixes that are already far inside their σ.
    tol2 = 1.0e-6
    converged = False
    n11 = n12 = n22 = 0.0
    cost_prev = math.inf
    px = py = step_x = step_y = 0.0
    best_x, best_y = ux, uy  # lowest-cost point evaluated: the answer if not converged
    for _ in range(iterations):
        dx = ux - qx
        dy = uy - qy
        # A point exactly on an anchor has no range gradient; a tiny floor keeps the
        # other rows usable and that row near zero.
        dist = np.maximum(np.hypot(dx, dy), 1.0e-12)
        e = ranges - dist
        we = w * e
        cost = float(we @ e)
        if cost > cost_prev:
            # Gauss-Newton overshot (large residuals, weak geometry): halve the step.
            step_x *= 0.5
            step_y *= 0.5
            ux = px + step_x
            uy = py + step_y
            continue
        cost_prev = cost
        best_x, best_y = ux, uy
        jx = dx / dist
        jy = dy / dist
        wjx = w * jx
        wjy = w * jy
        n11 = float(wjx @ jx)
        n12 = float(wjx @ jy)
        n22 = float(wjy @ jy)
        det_n = n11 * n22 - n12 * n12
        if not det_n > 1.0e-12 * (n11 + n22) ** 2:
            break
        g1 = float(jx @ we)
        g2 = float(jy @ we)
        step_x = (n22 * g1 - n12 * g2) / det_n
        step_y = (n11 * g2 - n12 * g1) / det_n
        px, py = ux, uy
        ux += step_x
        uy += step_y
        if not (math.isfinite(ux) and math.isfinite(uy)):
            break
        if (
            n11 * step_x * step_x + 2.0 * n12 * step_x * step_y + n22 * step_y * step_y <= tol2
            or math.hypot(step_x, step_y) <= 1.0e-12 * (1.0 + math.hypot(ux, uy))
        ):
            converged = True
            break

    if not converged:
        position = np.array([best_x + centre[0], best_y + centre[1]])
        if not np.all(np.isfinite(position)):
            position = _fallback(points, initial)
        return _bad_fix(position, _rms(points, ranges, position))
    position = np.array([ux + centre[0], uy + centre[1]])
    rms = _rms(points, ranges, position)
    # Information matrix from the last iterate: the final step was negligible, so the
    # Jacobian there equals the one at the solution to well within the noise.
    det_n = n11 * n22 - n12 * n12
    covariance = np.array([[n22, -n12], [-n12, n11]]) / det_n
    return PositionFix(position=position, covariance=covariance, residual_rms=rms, ok=True)


def _initial(initial: ArrayLike | None) -> FloatArray | None:
    if initial is None:
        return None
    guess = np.asarray(initial, dtype=np.float64)
    if guess.shape != (2,):
        raise ValueError(f"initial must have shape (2,), got {guess.shape}")
    return guess


def multilaterate(
    points: ArrayLike,
    ranges: ArrayLike,
    sigma: float | ArrayLike,
    initial: ArrayLike | None = None,
    iterations: int = 8,
) -> PositionFix:
    """Position from ranges to >= 3 known points, by weighted Gauss-Newton least squares.

    Parameters
    ----------
    points : array_like (M, 2) [m, world]
        Known positions of the modules/anchors ranged to.
    ranges : array_like (M,) [m]
        Measured ranges to them.
    sigma : float or array_like (M,) [m]
        1-σ range noise, > 0 (per range or common).
    initial : array_like (2,) [m, world], optional
        Initial guess (e.g. the prediction of a filter). Default: the linearised
        closed-form solution, from which the iteration is run too when a guess is given:
        of the two, the converged one of lower cost is returned.
    iterations : int
        Maximum Gauss-Newton iterations.

    Returns
    -------
    PositionFix
        ``ok = False`` (finite position, covariance ``BAD_FIX_VARIANCE · I``) when
        M < 3, the points are collinear, any input value is non-finite, a sigma is not
        positive, or the iteration converged neither from the guess nor from the
        closed-form start.

    Raises
    ------
    ValueError
        If the array shapes do not match (a programming error, unlike bad values).

    Notes
    -----
    Section 2 of the paper: "when the number of UWB modules >= 3 ... cooperative
    positioning". Minimises ``Σ (r_i - |x - p_i|)² / σ_i²``. The initial guess solves
    the linearised system obtained by subtracting the mean equation (the classic
    subtract-one-equation trick, symmetric in the points). A step that increases the
    cost is halved (each halving uses one iteration). Stops when a step is below
    1e-3 of the estimate's 1-σ (Mahalanobis length under ``Jᵀ W J``). Covariance
    ``(Jᵀ W J)⁻¹``, W = diag(σ⁻²) (= σ² (JᵀJ)⁻¹ for a common σ), the first-order
    (Cramér-Rao) covariance at the solution.

    Entries are not filtered here: any NaN gives ``ok = False``: filter missing
    measurements first. Collinear points leave a mirror ambiguity across their line, hence
    ``ok = False`` even though a least-squares minimum exists.
    """
    p = np.asarray(points, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or r.shape != (p.shape[0],):
        raise ValueError(f"points must be (M, 2) and ranges (M,), got {p.shape}, {r.shape}")
    s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), r.shape)
    guess = _initial(initial)
    if not (
        np.all(np.isfinite(p))
        and np.all(np.isfinite(r))
        and np.all(np.isfinite(s))
        and np.all(s > 0.0)
    ):
        return _bad_fix(_fallback(p, guess), math.inf)
    fix = _solve(p, r, s, guess, iterations)
    if guess is None:
        return fix
    # From a guess next to a point, Gauss-Newton can step across the tip of that range's
    # cone without converging, or converge into a local minimum of the cost beside it (a
    # 0.14 m residual 1 m from the target, three points: hypothesis, seed=379); the
    # closed-form start does not sit there. The lower cost of the two is the answer.
    other = _solve(p, r, s, None, iterations)
    if other.ok and (not fix.ok or _cost(p, r, s, other.position) < _cost(p, r, s, fix.position)):
        return other
    return fix


# --------------------------------------------------------------------------------------
# A neighbour's centre from the module-to-module ranges: eqs. (1)-(7) on both its modules
# --------------------------------------------------------------------------------------


class RelativeFix(msgspec.Struct, frozen=True):
    """One frame's fix of a neighbour's centre in the observer's body frame.

    Attributes
    ----------
    position : ndarray (2,) [m, observer body frame, origin at its centre D]
        The neighbour's centre D' (x forward, y towards the observer's module A).
    cov : ndarray (2, 2) [m²]
        First-order covariance of ``position``: ``σ² J Jᵀ``, J the Jacobian of the fix
        (eqs. (1)-(7)) with respect to the ranges used.
    distance : float [m]
        ``|position|``, the paper's distance feedback.
    bearing : float [rad]
        ``atan2(y, x)``: the bearing of D' seen from D, from the forward axis, positive
        towards A (the module docstring says how it differs from eq. (5)'s θ).
    distance_sigma : float [m]
        1-σ of ``distance`` (``cov`` projected on the line of sight).
    bearing_sigma : float [rad]
        1-σ of ``bearing`` (``cov`` projected across the line of sight, over distance).
    ranges_used : int
        Module-to-module ranges used, <= 4.
    mirror_ambiguous : bool
        Neither the neighbour's known heading nor the prior told the two mirror
        solutions apart (by at least one unit of log-likelihood); the front one, or the
        one nearer the prior, was taken.
    clamped : bool
        Some pair of ranges violated the triangle inequality and was projected onto
        the nearest consistent pair (C on the baseline's line).
    inconsistency : float [m]
        The largest such violation; compare with σ to tell noise from an outlier.
    measured : ndarray (2,) [m]
        What the ranges determine, free of the mirror and nearly unbiased: the distance
        ρ of the measured point from D and its coordinate along the own baseline y (the
        paper's l2 - l0/2, eq. (3)). The point is the neighbour's centre (both its
        modules ranged) or its one ranged module, at ``position + offset``.
    measured_cov : ndarray (2, 2) [m²]
        ``σ² J Jᵀ`` of ``measured``, J its Jacobian in the ranges used.
    offset : ndarray (2,) [m, observer body frame]
        The measured point minus the neighbour's centre (zero for the centre).
    xy, xy_cov, rho_y, rho_y_cov, offset_xy : tuples of float
        ``position``, ``cov``, ``measured``, ``measured_cov`` and ``offset`` as floats
        (covariances as their entries ``(xx, xy, yy)``), which they are built from on
        access.

    Notes
    -----
    Held as floats: one fix per ranged neighbour per frame, and its reader (the track,
    :meth:`agents.relative.RelativeTrack.update`) takes floats; numpy's array
    construction would cost more than the fix's arithmetic.
    """

    xy: tuple[float, float]
    xy_cov: tuple[float, float, float]
    distance: float
    bearing: float
    distance_sigma: float
    bearing_sigma: float
    ranges_used: int
    mirror_ambiguous: bool = False
    clamped: bool = False
    inconsistency: float = 0.0
    rho_y: tuple[float, float] = (0.0, 0.0)
    rho_y_cov: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_xy: tuple[float, float] = (0.0, 0.0)

    @property
    def position(self) -> FloatArray:
        """The neighbour's centre [m, body frame], (2,): eqs. (1)-(7)."""
        return np.array(self.xy)

    @property
    def cov(self) -> FloatArray:
        """Covariance of :attr:`position` [m²], (2, 2): eqs. (1)-(7) to first order."""
        return _symmetric(self.xy_cov)

    @property
    def measured(self) -> FloatArray:
        """(ρ, y) of the measured point [m], (2,): eqs. (3)-(4)."""
        return np.array(self.rho_y)

    @property
    def measured_cov(self) -> FloatArray:
        """Covariance of :attr:`measured` [m²], (2, 2): eqs. (3)-(4) to first order."""
        return _symmetric(self.rho_y_cov)

    @property
    def offset(self) -> FloatArray:
        """The measured point minus the neighbour's centre [m, body frame], (2,) (section 2)."""
        return np.array(self.offset_xy)


def _symmetric(entries: tuple[float, float, float]) -> FloatArray:
    """The (2, 2) symmetric matrix of entries ``(xx, xy, yy)``."""
    xx, xy, yy = entries
    return np.array([[xx, xy], [xy, yy]])


def _module_fix(a: float, b: float, l0: float) -> tuple[float, float, float]:
    """``(|x|, y, inconsistency)`` of one module C from D: eqs. (1)-(4), (6)-(7) exactly.

    Scalar, for speed (one call per module per neighbour per frame): ``y =
    (b² - a²)/(2 l0)``, ``x² = (a² + b²)/2 - l0²/4 - y²``; ranges that violate the
    triangle inequality put C on the baseline's line (``|x| = 0``). The tests check it
    against ``relative_position_checked`` of tests/agents/paper_equations.py.
    """
    # Python's max(u, v) is `v if v > u else u`: written out (this runs per module per
    # neighbour per frame), the same values to the bit, NaN and -0.0 included.
    negative = (0.0 if -a < 0.0 else -a) + (0.0 if -b < 0.0 else -b)
    a, b = (0.0 if a < 0.0 else a), (0.0 if b < 0.0 else b)
    short, long = l0 - a - b, abs(a - b) - l0
    worst = short if short > 0.0 else 0.0
    worst = long if long > worst else worst
    y = (b * b - a * a) / (2.0 * l0)
    if worst > _ROUNDING * (l0 + a + b) or negative > 0.0:
        return 0.0, y, worst + negative
    x2 = 0.5 * (a * a + b * b) - 0.25 * l0 * l0 - y * y
    return math.sqrt(0.0 if x2 < 0.0 else x2), y, worst


def _module_var_x(a: float, b: float, y: float, x: float, l0: float, sigma: float) -> float:
    """Variance of |x| of one module's fix (eqs. (1)-(4) from D), first order in (a, b).

    ``x² = a² - (y - l0/2)²`` with ``y = (b² - a²)/(2 l0)``; x enters squared, so on the
    baseline's line dx/d(a, b) is unbounded: |x| is floored at ``sqrt(2 σ g)`` (g the
    gradient norm of x²/2), where the spread of ``sqrt(x² + noise)`` saturates.
    """
    u = y - 0.5 * l0
    ga, gb = a + u * a / l0, -u * b / l0  # d(x²/2)/da, d(x²/2)/db
    g2 = ga * ga + gb * gb
    xe, floor = abs(x), math.sqrt(2.0 * sigma * math.sqrt(g2))
    xe = floor if floor > xe else xe  # max(|x|, floor, 1e-9), as in _module_fix
    xe = 1.0e-9 if xe < 1.0e-9 else xe
    var = sigma * sigma * g2 / (xe * xe)
    return 1.0e-12 if var < 1.0e-12 else var


def _measure(
    pairs: list[tuple[float, float]], l0: float, lp: float, sigma: float
) -> tuple[float, float, float, float, float]:
    """Distance ρ and baseline coordinate y of the measured point, and their covariance.

    ``pairs`` are the ranges ``(a_n, b_n)`` to each ranged module of the neighbour. Two
    modules: the centre, ``ρ² = Σ r²/4 - l0²/4 - l0'²/4`` (the parallelogram rule twice)
    and ``y = Σ_n (b_n² - a_n²)/(4 l0)`` (eq. (3) from D, averaged). One module:
    ``ρ² = (a² + b²)/2 - l0²/4``, ``y = (b² - a²)/(2 l0)``. ``E[r²] = r² + σ²``, so σ² is
    taken off ρ² and y needs nothing: both unbiased to first order, unlike a bearing.
    The covariance is ``σ² J Jᵀ``, J the Jacobian of (ρ, y) in the ranges, returned as
    its entries ``(ρρ, ρy, yy)``.
    """
    k = len(pairs)
    a, b = pairs[0]
    sq, diff = a * a + b * b, b * b - a * a
    if k == 2:  # the usual case, unrolled: the same sums in the same order
        a, b = pairs[1]
        sq, diff = sq + (a * a + b * b), diff + (b * b - a * a)
    else:
        for a, b in pairs[1:]:
            sq, diff = sq + (a * a + b * b), diff + (b * b - a * a)
    rho2 = sq / (2 * k) - 0.25 * l0 * l0 - sigma * sigma - (0.25 * lp * lp if k == 2 else 0.0)
    lat = diff / (2 * k * l0)
    rho = math.sqrt(0.0 if rho2 < 0.0 else rho2)  # max(., 0), as in _module_fix
    # dρ/dr = r / (2 k ρ); dy/da = -a / (k l0), dy/db = b / (k l0).
    cd = 1.0 / (2 * k * (1.0e-9 if rho < 1.0e-9 else rho))
    cl = 1.0 / (k * l0)
    s2 = sigma * sigma
    return rho, lat, s2 * (sq * cd * cd), s2 * (diff * cd * cl), s2 * (sq * cl * cl)


def _quadratic(vx: float, vy: float, cxx: float, cxy: float, cyx: float, cyy: float) -> float:
    """``vᵀ C v`` for a (2,) vector and a (2, 2) matrix, as floats (no numpy call)."""
    return (vx * cxx + vy * cyx) * vx + (vx * cxy + vy * cyy) * vy


def relative_fix(
    ranges: ArrayLike,
    l0: float,
    sigma: float,
    prior: ArrayLike | None = None,
    prior_sigma: float = 1.0,
    peer_heading: float | None = None,
    peer_l0: float | None = None,
) -> RelativeFix | None:
    """Fix a neighbour's centre in the own body frame from the module-to-module ranges.

    Parameters
    ----------
    ranges : array_like (2, 2) [m]
        ``ranges[m, n]`` from own module m (0 = A, 1 = B) to the neighbour's module n;
        NaN where not measured this frame.
    l0 : float [m]
        Own baseline |AB|, > 0.
    sigma : float [m]
        1-σ of one range, >= 0.
    prior : array_like (2,) [m, own body frame], optional
        Where the neighbour's centre is expected (a filter's prediction); decides the
        mirror when the geometry does not.
    prior_sigma : float [m]
        1-σ per axis of ``prior``.
    peer_heading : float [rad], optional
        The neighbour's heading relative to the own heading, ψ_j - ψ_i (from its
        broadcast). Places its modules about its centre: it decides the mirror when the
        two baselines are not parallel, and lets one module's fix place the centre.
    peer_l0 : float [m], optional
        The neighbour's baseline; default ``l0``.

    Returns
    -------
    RelativeFix or None
        None when no neighbour module was ranged by both own modules, or only one was
        and ``peer_heading`` is unknown.

    Notes
    -----
    Section 2 of the paper: eqs. (1)-(7) give each of the neighbour's modules C from its
    two ranges ``a = |AC|``, ``b = |BC|`` up to the mirror across the own baseline's line:
    ``|x| = l`` (eq. (4)/(7)), ``y = l2 - l0/2`` (eq. (3)), the exact form from D
    (:func:`_module_fix`). With both modules ranged the centre is their
    midpoint, its distance and baseline coordinate taken from all four ranges
    (:func:`_measure`); with one, that module minus its offset ``R(ψ_j - ψ_i)(0, ±l0'/2)``.
    Of the two mirror images the more likely is taken: the modules' own fixes must fit
    the neighbour's known heading, and the centre should be near ``prior``. The
    covariance is first order, ``σ² J Jᵀ`` with J the Jacobian of the fix in the ranges
    used; |x| enters squared, so near the baseline's line it is floored where the
    spread of ``sqrt(x² + noise)`` saturates.
    """
    r = np.asarray(ranges, dtype=np.float64)
    if r.shape != (2, 2):
        raise ValueError(f"ranges must have shape (2, 2), got {r.shape}")
    if not (math.isfinite(sigma) and sigma >= 0.0):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma!r}")
    pp = None if prior is None else np.asarray(prior, dtype=np.float64)
    pending = measure_fix(
        r.ravel().tolist(),
        l0,
        sigma,
        None if pp is None else (float(pp[0]), float(pp[1])),
        prior_sigma,
        peer_heading,
        peer_l0,
    )
    return None if pending is None else pending.fix


#: a prior of :func:`measure_fix` given as what makes it when the fix is resolved:
#: ``() -> (prior, prior σ)`` (a track's, :meth:`agents.relative.RelativeTrack.prior`)
LazyPrior = Callable[[], tuple[tuple[float, float], float]]

#: :class:`PendingFix`'s arguments of :func:`measure_fix`: (l0, σ, prior, prior σ, ψ_j - ψ_i,
#: l0', ranged modules, their range pairs)
_FixArgs = tuple[
    float,
    float,
    tuple[float, float] | LazyPrior | None,
    float,
    float | None,
    float,
    tuple[int, ...],
    list[tuple[float, float]],
]


class PendingFix:
    """A fix's measured part now, its mirror and bearing when first read.

    :func:`measure_fix` makes it from one neighbour's module ranges; :attr:`fix`
    finishes it into the :class:`RelativeFix` that :func:`relative_fix` returns, to the
    bit.

    Attributes
    ----------
    rho_y, rho_y_cov, offset_xy : tuples of float
        As in :class:`RelativeFix`: the distance and baseline coordinate of the measured
        point, their covariance entries, its offset from the neighbour's centre: all a
        track's update reads (:meth:`agents.relative.RelativeTrack.update`).

    Notes
    -----
    A follower fixes every ranged neighbour every frame, and its tracks fuse only what
    the ranges determine without the mirror (eqs. (3)-(4)); the mirror, the bearing and
    the fix's σ are read for the leader and the l-l reference only (§3's fix quality).
    Resolving those for the other neighbours was a third of an agent's step at 30 robots.
    """

    __slots__ = ("_args", "_fix", "offset_xy", "rho_y", "rho_y_cov")

    def __init__(
        self,
        args: _FixArgs,
        rho_y: tuple[float, float],
        rho_y_cov: tuple[float, float, float],
        offset_xy: tuple[float, float],
    ) -> None:
        self._args = args
        self.rho_y, self.rho_y_cov, self.offset_xy = rho_y, rho_y_cov, offset_xy
        self._fix: RelativeFix | None = None

    @property
    def fix(self) -> RelativeFix:
        """The fix (eqs. (1)-(7)): its mirror, position, bearing and σ resolved on first
        read, then kept."""
        if self._fix is None:
            self._fix = self._resolve()
        return self._fix

    @property
    def xy(self) -> tuple[float, float]:
        """:attr:`RelativeFix.xy` of :attr:`fix`: the centre, eqs. (1)-(7)."""
        return self.fix.xy

    @property
    def cov(self) -> FloatArray:
        """:attr:`RelativeFix.cov` of :attr:`fix`: eqs. (1)-(7) to first order."""
        return self.fix.cov

    def _resolve(self) -> RelativeFix:
        """The mirror image more likely given the heading and the prior, and its covariance.

        Notes
        -----
        Section 2 of the paper, eqs. (1)-(7): see :func:`relative_fix`.
        """
        l0, sigma, prior, prior_sigma, peer_heading, lp, usable, pairs = self._args
        if callable(prior):
            prior, prior_sigma = prior()
        rho, lat = self.rho_y
        m00, m01, m11 = self.rho_y_cov
        ox, oy = self.offset_xy
        s2 = sigma * sigma
        mods = []  # per ranged module n: (n, |x|, var(|x|) + σ², inconsistency)
        for n, (a, b) in zip(usable, pairs, strict=True):
            x, y, bad = _module_fix(a, b, l0)
            # var(|x|) scores the mirror against the heading only: not needed without one.
            var = 0.0 if peer_heading is None else _module_var_x(a, b, y, x, l0, sigma) + s2
            mods.append((n, x, var, bad))
        ax = 0.0 if peer_heading is None else -math.sin(peer_heading) * lp
        # Python's min/max written out (see _module_fix): lat_c = min(max(lat, -ρ), ρ), since
        # noise may put |y| beyond ρ: the point on the line.
        lat_c = -rho if -rho > lat else lat
        lat_c = rho if rho < lat_c else lat_c
        x2 = rho * rho - lat_c * lat_c
        x_abs = math.sqrt(0.0 if x2 < 0.0 else x2)
        prior_var = prior_sigma * prior_sigma
        prior_var = 1.0e-12 if prior_var < 1.0e-12 else prior_var
        heading = peer_heading is not None
        # -log-likelihood of each mirror image, sign +1 (front) then -1, as floats: the
        # modules' fit to the known heading, then the gap to the prior.
        cy = lat_c - oy
        cx = x_abs - ox
        score_p = 0.0
        if heading:
            for n, x, var, _ in mods:
                miss = abs(cx + (0.5 - n) * ax) - x
                score_p += 0.5 * miss * miss / var
        if prior is not None:
            score_p += 0.5 * ((cx - prior[0]) ** 2 + (cy - prior[1]) ** 2) / prior_var
        cx = -1.0 * x_abs - ox
        score_m = 0.0
        if heading:
            for n, x, var, _ in mods:
                miss = abs(cx + (0.5 - n) * ax) - x
                score_m += 0.5 * miss * miss / var
        if prior is not None:
            score_m += 0.5 * ((cx - prior[0]) ** 2 + (cy - prior[1]) ** 2) / prior_var
        sign = 1.0 if score_p <= score_m else -1.0
        px, py = sign * x_abs - ox, lat_c - oy
        # (x, y) of the measured point from (ρ, y): x = ±sqrt(ρ² - y²), floored near the line.
        v = rho * rho * m00 - 2 * rho * lat * m01 + lat * lat * m11
        spread = 2.0 * math.sqrt(0.0 if v < 0.0 else v)
        floor = math.sqrt(0.5 * spread)
        xe = floor if floor > x_abs else x_abs
        xe = 1.0e-9 if xe < 1.0e-9 else xe
        # cov = T M Tᵀ with T = [[t0, t1], [0, 1]] the Jacobian of (x, y) in (ρ, y).
        t0, t1 = sign * rho / xe, -sign * lat_c / xe
        c00 = (t0 * m00 + t1 * m01) * t0 + (t0 * m01 + t1 * m11) * t1
        c01 = t0 * m01 + t1 * m11
        dist = math.hypot(px, py)
        bearing = math.atan2(py, px)
        ux, uy = math.cos(bearing), math.sin(bearing)
        radial_var = m00 if len(usable) == 2 else _quadratic(ux, uy, c00, c01, c01, m11)
        across_var = _quadratic(-uy, ux, c00, c01, c01, m11)
        worst = mods[0][3] if len(mods) == 1 else max(mods[0][3], mods[1][3])
        clamped = False
        for _, x, _, bad in mods:
            clamped = clamped or (x == 0.0 and bad > 0.0)
        return RelativeFix(
            xy=(px, py),
            xy_cov=(c00, c01, m11),
            distance=dist,
            bearing=bearing,
            distance_sigma=math.sqrt(0.0 if radial_var < 0.0 else radial_var),
            bearing_sigma=math.sqrt(0.0 if across_var < 0.0 else across_var)
            / (1.0e-9 if dist < 1.0e-9 else dist),
            ranges_used=2 * len(usable),
            mirror_ambiguous=abs(score_p - score_m) < 1.0,
            clamped=clamped,
            inconsistency=worst,
            rho_y=(rho, lat),
            rho_y_cov=(m00, m01, m11),
            offset_xy=(ox, oy),
        )


def measure_fix(
    ranges: Sequence[float],
    l0: float,
    sigma: float,
    prior: tuple[float, float] | LazyPrior | None = None,
    prior_sigma: float = 1.0,
    peer_heading: float | None = None,
    peer_l0: float | None = None,
) -> PendingFix | None:
    """:func:`relative_fix` on plain floats, unchecked, in two stages: the per-frame path.

    Parameters
    ----------
    ranges : sequence of 4 floats [m]
        ``ranges[2 m + n]`` from own module m (0 = A, 1 = B) to the neighbour's module n,
        the (2, 2) matrix of :func:`relative_fix` row by row; NaN where not measured.
    l0, sigma, prior_sigma, peer_heading, peer_l0
        As for :func:`relative_fix` (sigma finite and >= 0 is not checked here).
    prior : (float, float) [m, own body frame] or callable, optional
        Or what makes ``(prior, prior_sigma)`` when the mirror is resolved (then
        ``prior_sigma`` is not read): only the fixes read resolve it (:class:`PendingFix`).

    Returns
    -------
    PendingFix or None
        None where :func:`relative_fix` returns None; else the measured point's distance,
        baseline coordinate and their covariance (eqs. (3)-(4), from all ranges used:
        :func:`_measure`) and its offset now, what a track fuses, with
        :attr:`PendingFix.fix` the whole fix, resolved when first read.

    Notes
    -----
    Section 2 of the paper, eqs. (1)-(7); see :func:`relative_fix`. The 2 x 2 algebra is
    written out in floats: one fix per ranged neighbour per frame, where numpy's call
    overhead would cost more than the arithmetic.
    """
    lp = l0 if peer_l0 is None else peer_l0
    aa, ab, ba, bb = ranges
    isfinite = math.isfinite
    use0, use1 = isfinite(aa) and isfinite(ba), isfinite(ab) and isfinite(bb)
    usable: tuple[int, ...]
    if use0 and use1:
        usable, pairs = (0, 1), [(aa, ba), (ab, bb)]
    elif use0 and peer_heading is not None:
        usable, pairs = (0,), [(aa, ba)]
    elif use1 and peer_heading is not None:
        usable, pairs = (1,), [(ab, bb)]
    else:
        return None
    rho, lat, m00, m01, m11 = _measure(pairs, l0, lp, sigma)
    # The neighbour's module n sits at its centre + (1/2 - n) along (A: +, B: -).
    ox = oy = 0.0
    if len(usable) == 1:
        assert peer_heading is not None
        ax, ay = -math.sin(peer_heading) * lp, math.cos(peer_heading) * lp
        ox, oy = (0.5 - usable[0]) * ax, (0.5 - usable[0]) * ay
    args = (l0, sigma, prior, prior_sigma, peer_heading, lp, usable, pairs)
    return PendingFix(args, (rho, lat), (m00, m01, m11), (ox, oy))
