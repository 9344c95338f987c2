"""Eqs. (1)-(7) of the paper as printed: the reference the run time is tested against.

The run time (:mod:`agents.uwb`) fixes a neighbour's centre with the scalar, exact form of
these equations from the centre D (:func:`agents.uwb.relative_fix`) and never evaluates
the angles α, β or the bearing θ of eq. (5). The tests keep the literal, vectorised
equations here, with the pieces they need made explicit, and check the run time against
them:

* :func:`paper_feedback`: α, β, l, l2, θ exactly as eqs. (1)-(7) print them;
* :func:`relative_position`, :func:`relative_position_checked`: the exact body-frame
  position of a module C from D, and how ranges that violate the triangle inequality
  are projected;
* :func:`bearing_from_centre`: the bearing from D, against which eq. (5)'s θ (seen from
  an end of the baseline) is compared;
* :func:`resolve_mirror_by_range`, :func:`resolve_mirror_by_history`: the front/back
  ambiguity of a two-module fix resolved by a third module or by continuity;
* :func:`multilaterate_modules`: cooperative positioning (>= 3 ranges) from several own
  modules with known offsets, on :func:`agents.uwb.multilaterate`'s solver.

Frames and conventions are those of :mod:`agents.uwb`: body frame with origin D, x forward,
y along the baseline towards A, ``A = (0, +l0/2)``, ``B = (0, -l0/2)``; C is a module of
another robot, ``a = |AC|`` and ``b = |BC|``. ``paper_feedback(a, b, l0, "cw")`` equals
``paper_feedback(b, a, l0, "ccw")`` with α and β exchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.uwb import _ROUNDING, PositionFix, _bad_fix, _fallback, _initial, _solve

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
FloatOrArray = float | FloatArray
BoolOrArray = bool | BoolArray


def _scalar(*values: ArrayLike) -> bool:
    return all(np.ndim(v) == 0 for v in values)


def _out(value: FloatArray, scalar: bool) -> FloatOrArray:
    return float(value) if scalar else value


def _out_bool(value: BoolArray, scalar: bool) -> BoolOrArray:
    return bool(value) if scalar else value


def _baseline(l0: ArrayLike) -> FloatArray:
    base = np.asarray(l0, dtype=np.float64)
    # A bad baseline is a configuration error, not a measurement: refuse it loudly.
    if not np.all(np.isfinite(base) & (base > 0.0)):
        raise ValueError(f"baseline l0 must be finite and > 0, got {l0!r}")
    return base


def _pow2_scale(*values: FloatArray) -> FloatArray:
    # Power of two near the largest magnitude: dividing by it is exact.
    with np.errstate(invalid="ignore"):
        biggest = np.fmax(np.fmax(np.abs(values[0]), np.abs(values[1])), np.abs(values[2]))
    _, exponent = np.frexp(biggest)
    return np.asarray(np.ldexp(1.0, exponent - 1), dtype=np.float64)


def _safe_cos(num: FloatArray, den: FloatArray) -> FloatArray:
    # Law of cosines with noisy ranges can leave [-1, 1]; a zero range makes the angle
    # undefined, and cos = 1 (angle 0) then gives l = l2 = 0, the right point. A
    # subnormal denominator may overflow the ratio; the clip then gives the right limit.
    with np.errstate(over="ignore", invalid="ignore"):
        ratio = np.divide(num, den, out=np.ones_like(num), where=den > 0.0)
    return np.clip(ratio, -1.0, 1.0)


# --------------------------------------------------------------------------------------
# Eqs. (1)-(7): the paper's two-module feedback, as written
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PaperFeedback:
    """The paper's two-module quantities, eqs. (1)-(7).

    Fields are floats for scalar inputs, arrays of the broadcast input shape otherwise.

    Attributes
    ----------
    alpha : float or ndarray [rad]
        ∠ABC, the angle at module B, eq. (1).
    beta : float or ndarray [rad]
        ∠BAC, the angle at module A, eq. (2).
    l : float or ndarray [m]
        Perpendicular distance of C from the baseline's line, eq. (4) or (7); ``= |x|``.
    l2 : float or ndarray [m]
        Foot of that perpendicular, signed, measured from B towards A (eq. (3), ``"ccw"``)
        or from A towards B (eq. (6), ``"cw"``).
    theta : float or ndarray [rad]
        Bearing of C from the forward axis seen from B (``"ccw"``, positive towards A) or
        from A (``"cw"``, positive towards B), eq. (5); in [-π/2, π/2].

    Notes
    -----
    Implements eqs. (1)-(7) of the paper; see the module docstring for the frame.
    """

    alpha: FloatOrArray
    beta: FloatOrArray
    l: FloatOrArray  # noqa: E741 - the paper's name for the perpendicular distance
    l2: FloatOrArray
    theta: FloatOrArray


def paper_feedback(
    a: ArrayLike, b: ArrayLike, l0: ArrayLike, side: Literal["ccw", "cw"] = "ccw"
) -> PaperFeedback:
    """The paper's angles, distances and bearing from two ranges.

    Parameters
    ----------
    a : float or array_like [m]
        Range |AC| from module A (body ``(0, +l0/2)``) to module C.
    b : float or array_like [m]
        Range |BC| from module B (body ``(0, -l0/2)``) to module C.
    l0 : float or array_like [m]
        Baseline |AB|, > 0.
    side : {"ccw", "cw"}
        ``"ccw"``: eqs. (3)-(5), measured from B. ``"cw"``: eqs. (6)-(7) (and (5) with
        them), measured from A.

    Returns
    -------
    PaperFeedback
        α, β, l, l2, θ; floats for scalar inputs, arrays (broadcast shape) otherwise.

    Raises
    ------
    ValueError
        If ``l0`` is not finite and positive, or ``side`` is unknown.

    Notes
    -----
    Implements eqs. (1)-(7) of the paper. Two documented departures, both only where the
    formulas as printed are undefined:

    * the arccos arguments of eqs. (1)-(2) are clipped to [-1, 1] (noisy ranges violate
      the triangle inequality) and negative ranges to 0, so finite non-negative ranges
      give finite results; a zero range gives angle 0 (C on that module); a non-finite
      range gives NaN in every field;
    * eq. (5)'s ``arctan(l / l2)`` is evaluated as ``atan2(l, l2)``: identical for
      l2 > 0, and it stays correct (θ < 0) when the foot of the perpendicular falls
      behind the reference module (l2 <= 0), where the printed form jumps by π or
      divides by zero.

    With C exactly on the baseline's line (x = 0) the angles are ill-conditioned in the
    ranges (arccos near ±1); :func:`relative_position` is the better-conditioned form.
    """
    if side not in ("ccw", "cw"):
        raise ValueError(f"side must be 'ccw' or 'cw', got {side!r}")
    scalar = _scalar(a, b, l0)
    base = _baseline(l0)
    ra = np.asarray(a, dtype=np.float64)
    rb = np.asarray(b, dtype=np.float64)
    ra, rb, base = np.broadcast_arrays(ra, rb, base)
    valid = np.isfinite(ra) & np.isfinite(rb)
    ra = np.maximum(ra, 0.0)
    rb = np.maximum(rb, 0.0)

    # The cosines are scale-free: evaluate them in power-of-two-scaled units (exact) so
    # squaring cannot overflow for any finite range.
    scale = _pow2_scale(ra, rb, base)
    ua, ub, ul = ra / scale, rb / scale, base / scale
    with np.errstate(invalid="ignore"):  # NaN/inf ranges give NaN, quietly
        alpha = np.arccos(_safe_cos(ub * ub + ul * ul - ua * ua, 2.0 * ub * ul))  # (1)
        beta = np.arccos(_safe_cos(ua * ua + ul * ul - ub * ub, 2.0 * ua * ul))  # (2)
        if side == "ccw":
            l2 = rb * np.cos(alpha)  # (3)
            dist = rb * np.sin(alpha)  # (4)
        else:
            l2 = ra * np.cos(beta)  # (6)
            dist = ra * np.sin(beta)  # (7)
        theta = 0.5 * np.pi - np.arctan2(dist, l2)  # (5), gamma = atan2(l, l2)
    alpha, beta, dist, l2, theta = (
        np.where(valid, v, np.nan) for v in (alpha, beta, dist, l2, theta)
    )
    return PaperFeedback(
        alpha=_out(alpha, scalar),
        beta=_out(beta, scalar),
        l=_out(dist, scalar),
        l2=_out(l2, scalar),
        theta=_out(theta, scalar),
    )


# --------------------------------------------------------------------------------------
# Exact body-frame position of C from D
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModuleFix:
    """Body-frame position of module C from two ranges, with how the ranges were handled.

    Fields are floats/bools for scalar inputs, arrays of the broadcast shape otherwise.

    Attributes
    ----------
    x : float or ndarray [m, body]
        Forward coordinate of C; >= 0 for ``front=True``, <= 0 otherwise.
    y : float or ndarray [m, body]
        Coordinate of C along the baseline, positive towards A.
    clamped : bool or ndarray
        True where the ranges were inconsistent (triangle inequality violated beyond
        rounding, or a negative range) and were projected onto the nearest consistent
        pair; C is then on the baseline's line (x = 0).
    inconsistency : float or ndarray [m]
        Size of the violation: ``max(0, l0 - a - b, |a - b| - l0)`` plus the magnitude
        of any negative range; 0 for consistent ranges. Compare it with the range noise
        to tell noise from an outlier.
    valid : bool or ndarray
        False where a range was not finite; x and y are NaN there (and only there).

    Notes
    -----
    Result type of :func:`relative_position_checked`, section 2 / eqs. (1)-(7).
    """

    x: FloatOrArray
    y: FloatOrArray
    clamped: BoolOrArray
    inconsistency: FloatOrArray
    valid: BoolOrArray


def _fix(
    a: ArrayLike, b: ArrayLike, l0: ArrayLike, front: bool
) -> tuple[FloatArray, FloatArray, BoolArray, FloatArray, BoolArray]:
    base = _baseline(l0)
    ra = np.asarray(a, dtype=np.float64)
    rb = np.asarray(b, dtype=np.float64)
    ra, rb, base = np.broadcast_arrays(ra, rb, base)
    valid = np.isfinite(ra) & np.isfinite(rb)
    negative = np.maximum(-ra, 0.0) + np.maximum(-rb, 0.0)
    ra = np.maximum(ra, 0.0)
    rb = np.maximum(rb, 0.0)

    # Work in power-of-two-scaled units (exact) so no product below can overflow.
    scale = _pow2_scale(ra, rb, base)
    ua, ub, ul = ra / scale, rb / scale, base / scale
    s = ua + ub
    d = ub - ua
    too_short = ul - s  # > 0: C would have to be nearer both modules than l0 allows
    too_long = np.abs(d) - ul  # > 0: range difference exceeds the baseline
    # (l0 -+ (b - a)) / l0: both in [0, 2] for consistent ranges. Guarded division: l0 can
    # only underflow to 0 in scaled units when it is < 2^-1074 of the ranges, and then
    # consistency forces a = b, so (b - a) / l0 -> 0 and both ratios -> 1.
    with np.errstate(invalid="ignore"):  # NaN ranges flow through to NaN, flagged invalid
        positive = ul > 0.0
        q_minus = np.divide(ul - d, ul, out=np.ones_like(ul), where=positive)
        q_plus = np.divide(ul + d, ul, out=np.ones_like(ul), where=positive)
        # Nearest consistent pair in range space (orthogonal projection onto the
        # boundary): keep a+b and set |a-b| = l0, or keep a-b and set a+b = l0. Both put
        # C on the baseline's line, and both agree with the exact formula on the boundary.
        y = scale * np.where(
            too_long > 0.0,
            np.sign(d) * s / 2.0,
            np.where(too_short > 0.0, d / 2.0, (q_plus - 1.0) * s / 2.0),
        )
        # x^2 = (a^2+b^2)/2 - l0^2/4 - y^2, factored to avoid cancellation.
        x2 = (s - ul) * (s + ul) / 4.0 * q_minus * q_plus
        projected = (too_long > 0.0) | (too_short > 0.0)
        x = np.where(projected, 0.0, scale * np.sqrt(np.maximum(x2, 0.0)))
        worst = np.maximum(np.maximum(too_short, too_long), 0.0)
        clamped = (worst > _ROUNDING * (ul + s)) | (negative > 0.0)
        violation = scale * worst
    if not front:
        x = -x
    # Non-finite ranges: NaN everywhere (not a half-meaningful number), flagged invalid.
    x = np.where(valid, x, np.nan)
    y = np.where(valid, y, np.nan)
    return x, y, clamped & valid, np.where(valid, violation + negative, np.nan), valid


@overload
def relative_position(a: float, b: float, l0: float, front: bool = True) -> tuple[float, float]: ...
@overload
def relative_position(
    a: ArrayLike, b: ArrayLike, l0: ArrayLike, front: bool = True
) -> tuple[FloatOrArray, FloatOrArray]: ...
def relative_position(
    a: ArrayLike, b: ArrayLike, l0: ArrayLike, front: bool = True
) -> tuple[FloatOrArray, FloatOrArray]:
    """Exact body-frame position ``(x, y)`` of module C from ranges a = |AC|, b = |BC|.

    Parameters
    ----------
    a : float or array_like [m]
        Range from module A, body ``(0, +l0/2)``.
    b : float or array_like [m]
        Range from module B, body ``(0, -l0/2)``.
    l0 : float or array_like [m]
        Baseline |AB|, > 0.
    front : bool
        Which of the two mirror solutions: ``x >= 0`` (True) or ``x <= 0`` (False).

    Returns
    -------
    x, y : float or ndarray [m, body]
        Floats for scalar inputs, arrays of the broadcast shape otherwise.

    Raises
    ------
    ValueError
        If ``l0`` is not finite and positive.

    Notes
    -----
    Section 2 of the paper, eqs. (1)-(4) solved exactly from D instead of B::

        y = (b² - a²) / (2 l0),   x = ±sqrt(max(0, (a² + b²)/2 - l0²/4 - y²))

    so ``|x|`` is the paper's l (eq. (4)/(7)) and ``y + l0/2`` its l2 (eq. (3)).
    Inconsistent ranges are projected as in :func:`relative_position_checked` (same
    x, y); use that function to learn whether they were.

    Conditioning: as C approaches the baseline's line, x is fixed by the ranges only to
    about ``sqrt(ε) · range`` (ε the relative range error), since x enters squared.
    """
    x, y, _, _, _ = _fix(a, b, l0, front)
    scalar = _scalar(a, b, l0)
    return _out(x, scalar), _out(y, scalar)


def relative_position_checked(
    a: ArrayLike, b: ArrayLike, l0: ArrayLike, front: bool = True
) -> ModuleFix:
    """Body-frame position of C with a report of how inconsistent ranges were handled.

    Parameters
    ----------
    a : float or array_like [m]
        Range from module A, body ``(0, +l0/2)``.
    b : float or array_like [m]
        Range from module B, body ``(0, -l0/2)``.
    l0 : float or array_like [m]
        Baseline |AB|, > 0.
    front : bool
        Mirror solution with ``x >= 0`` (True) or ``x <= 0`` (False).

    Returns
    -------
    ModuleFix
        x, y [m, body], clamped, inconsistency [m], valid.

    Raises
    ------
    ValueError
        If ``l0`` is not finite and positive.

    Notes
    -----
    Section 2 of the paper (eqs. (1)-(7)); the paper assumes consistent ranges. Noisy
    ranges may violate the triangle inequality ``|a - b| <= l0 <= a + b``; then
    ``(a, b)`` is replaced by the nearest consistent pair in range space (orthogonal
    projection onto the violated boundary):

    * ``|a - b| > l0``: keep ``a + b``, set ``|a - b| = l0``, giving
      ``x = 0, y = sign(b - a)(a + b)/2`` (C on the line, beyond the nearer module);
      this limits |y|, which the raw formula would overstate;
    * ``a + b < l0``: keep ``a - b``, set ``a + b = l0``, giving
      ``x = 0, y = (b - a)/2`` (C between the modules).

    Negative ranges are first raised to 0. Both projections coincide with the exact
    formula on the boundary, so the result is continuous in (a, b). For finite inputs
    the result is never NaN; NaN/inf ranges give NaN and ``valid = False``.
    """
    x, y, clamped, inconsistency, valid = _fix(a, b, l0, front)
    scalar = _scalar(a, b, l0)
    return ModuleFix(
        x=_out(x, scalar),
        y=_out(y, scalar),
        clamped=_out_bool(clamped, scalar),
        inconsistency=_out(inconsistency, scalar),
        valid=_out_bool(valid, scalar),
    )


@overload
def bearing_from_centre(a: float, b: float, l0: float, front: bool = True) -> float: ...
@overload
def bearing_from_centre(
    a: ArrayLike, b: ArrayLike, l0: ArrayLike, front: bool = True
) -> FloatOrArray: ...
def bearing_from_centre(
    a: ArrayLike, b: ArrayLike, l0: ArrayLike, front: bool = True
) -> FloatOrArray:
    """Bearing of C seen from the centre D, from the forward axis, positive towards A.

    Parameters
    ----------
    a, b : float or array_like [m]
        Ranges |AC| and |BC|.
    l0 : float or array_like [m]
        Baseline |AB|, > 0.
    front : bool
        Mirror solution: front (bearing in [-π/2, π/2]) or back (|bearing| >= π/2).

    Returns
    -------
    float or ndarray [rad]
        ``φ = atan2(y, x)`` of :func:`relative_position`, in (-π, π].

    Notes
    -----
    The centre-based counterpart of the paper's θ, eq. (5), which is seen from module B
    (``"ccw"``) or A (``"cw"``). For a front C at distance ρ = |DC|::

        θ_ccw - φ = atan2((l0/2) cos φ, ρ + (l0/2) sin φ)
        θ_cw  + φ = atan2((l0/2) cos φ, ρ - (l0/2) sin φ)

    bounded by ``arcsin(l0 / 2ρ)``: negligible for ρ ≫ l0, several degrees at a few l0.
    """
    x, y, _, _, _ = _fix(a, b, l0, front)
    return _out(np.arctan2(y, x), _scalar(a, b, l0))


# --------------------------------------------------------------------------------------
# Front/back (mirror) ambiguity
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MirrorChoice:
    """Which of the two mirror candidates was chosen, and whether the choice is reliable.

    For a single candidate pair (inputs of shape (2,)) the flags and scores are Python
    bools/floats; for batches of shape (..., 2) they are arrays of shape (...).

    Attributes
    ----------
    position : ndarray (..., 2) [m, body]
        The better-scoring candidate (the front one on an exact tie). It is given even
        when ``ambiguous`` so a caller can use it with low confidence, never silently.
    front : bool or ndarray
        True where the front candidate was chosen.
    ambiguous : bool or ndarray
        True where the two scores are within the stated noise/tolerance, or the
        evidence is not finite: the choice is then not supported by the data.
    score_front, score_back : float or ndarray [m]
        Misfit of each candidate: |measured - predicted range| for
        :func:`resolve_mirror_by_range`, distance to the previous estimate for
        :func:`resolve_mirror_by_history`. Smaller is better; inf if not computable.

    Notes
    -----
    Resolves the front/back ambiguity of eqs. (1)-(7) (section 2 of the paper), where
    two modules determine C only up to reflection in the baseline's line.
    """

    position: FloatArray
    front: BoolOrArray
    ambiguous: BoolOrArray
    score_front: FloatOrArray
    score_back: FloatOrArray


def _choose(
    front: FloatArray, back: FloatArray, e_front: FloatArray, e_back: FloatArray, margin: float
) -> MirrorChoice:
    finite = np.isfinite(e_front) & np.isfinite(e_back)
    e_front = np.where(np.isfinite(e_front), e_front, np.inf)
    e_back = np.where(np.isfinite(e_back), e_back, np.inf)
    pick_front = e_front <= e_back
    with np.errstate(invalid="ignore"):  # inf - inf: already flagged by `finite`
        ambiguous = ~finite | ~(np.abs(e_front - e_back) >= margin)
    position = np.where(pick_front[..., None], front, back)
    scalar = pick_front.ndim == 0
    return MirrorChoice(
        position=position,
        front=_out_bool(pick_front, scalar),
        ambiguous=_out_bool(ambiguous, scalar),
        score_front=_out(e_front, scalar),
        score_back=_out(e_back, scalar),
    )


def _pair(front: ArrayLike, back: ArrayLike) -> tuple[FloatArray, FloatArray]:
    f = np.asarray(front, dtype=np.float64)
    k = np.asarray(back, dtype=np.float64)
    if f.shape[-1:] != (2,) or k.shape[-1:] != (2,):
        raise ValueError("candidates must have shape (..., 2)")
    f, k = np.broadcast_arrays(f, k)
    return f, k


def resolve_mirror_by_range(
    front: ArrayLike,
    back: ArrayLike,
    module: ArrayLike,
    measured_range: ArrayLike,
    sigma: float,
    margin: float = 2.0,
) -> MirrorChoice:
    """Resolve front/back with the range from a third module of the same robot.

    Parameters
    ----------
    front, back : array_like (..., 2) [m, body]
        The two mirror candidates for C (e.g. ``relative_position(a, b, l0, True/False)``).
    module : array_like (2,) or (..., 2) [m, body]
        Body-frame position of the third module (off the baseline's line, or it cannot
        tell the mirrors apart).
    measured_range : float or array_like (...) [m]
        Its measured range to C; NaN means no measurement (result ambiguous).
    sigma : float [m]
        1-σ range noise, > 0.
    margin : float
        Ambiguity threshold in units of sigma: ambiguous when the two candidates' range
        misfits differ by less than ``margin * sigma``.

    Returns
    -------
    MirrorChoice
        Scores are |measured - predicted| [m] per candidate.

    Raises
    ------
    ValueError
        If sigma or margin is not finite and positive, or shapes are wrong.

    Notes
    -----
    Section 2 of the paper: with >= 3 modules the position is determined ("cooperative
    positioning"); this is the minimal use of the third range. For candidates
    ``(±x, y)`` and a module at ``(m_x, m_y)`` the predicted ranges differ by
    ``4 |x · m_x| / (r_front + r_back)``, so a third module near the baseline's line
    (m_x ≈ 0) or a C near it (x ≈ 0) gives ``ambiguous = True``.
    """
    if not (math.isfinite(sigma) and sigma > 0.0 and math.isfinite(margin) and margin > 0.0):
        raise ValueError("sigma and margin must be finite and > 0")
    f, k = _pair(front, back)
    m = np.asarray(module, dtype=np.float64)
    if m.shape[-1:] != (2,):
        raise ValueError("module must have shape (2,) or (..., 2)")
    r = np.asarray(measured_range, dtype=np.float64)
    pred_f = np.hypot(f[..., 0] - m[..., 0], f[..., 1] - m[..., 1])
    pred_b = np.hypot(k[..., 0] - m[..., 0], k[..., 1] - m[..., 1])
    with np.errstate(invalid="ignore"):  # NaN range: flagged ambiguous by _choose
        e_f = np.abs(r - pred_f)
        e_b = np.abs(r - pred_b)
    return _choose(f, k, e_f, e_b, margin * sigma)


def resolve_mirror_by_history(
    front: ArrayLike,
    back: ArrayLike,
    previous: ArrayLike,
    tolerance: float,
) -> MirrorChoice:
    """Resolve front/back by continuity with the previous body-frame estimate of C.

    Parameters
    ----------
    front, back : array_like (..., 2) [m, body]
        The two mirror candidates for C at this frame.
    previous : array_like (2,) or (..., 2) [m, body]
        The previous estimate of C, already expressed in the *current* body frame (the
        caller compensates its own motion with odometry). NaN means no history
        (result ambiguous).
    tolerance : float [m]
        Ambiguous when the two candidates' distances to ``previous`` differ by less than
        this; it should cover the relative motion since ``previous`` plus the noise.

    Returns
    -------
    MirrorChoice
        Scores are the distances [m] of each candidate to ``previous``.

    Raises
    ------
    ValueError
        If tolerance is not finite and >= 0, or shapes are wrong.

    Notes
    -----
    Section 2 of the paper (eqs. (1)-(7) give C only up to the mirror). For mirror
    candidates ``(±x, y)`` the distances differ by ``4 |x · x_prev| / (d_front + d_back)``
    (≈ 2 |x_prev| when ``previous`` is near a candidate), so the history decides only
    while C stays clearly off the baseline's line.
    """
    if not (math.isfinite(tolerance) and tolerance >= 0.0):
        raise ValueError("tolerance must be finite and >= 0")
    f, k = _pair(front, back)
    p = np.asarray(previous, dtype=np.float64)
    if p.shape[-1:] != (2,):
        raise ValueError("previous must have shape (2,) or (..., 2)")
    d_f = np.hypot(f[..., 0] - p[..., 0], f[..., 1] - p[..., 1])
    d_b = np.hypot(k[..., 0] - p[..., 0], k[..., 1] - p[..., 1])
    return _choose(f, k, d_f, d_b, tolerance)


# --------------------------------------------------------------------------------------
# Cooperative positioning from several own modules
# --------------------------------------------------------------------------------------


def multilaterate_modules(
    anchor_points: ArrayLike,
    ranges: ArrayLike,
    module_offsets: ArrayLike,
    sigma: float | ArrayLike,
    initial: ArrayLike | None = None,
    iterations: int = 8,
) -> PositionFix:
    """Robot centre D from the ranges each of its own K modules measured to M points.

    Parameters
    ----------
    anchor_points : array_like (M, 2) [m, world]
        Known positions of the anchors (or other robots' modules) ranged to.
    ranges : array_like (K, M) [m]
        ``ranges[k, m]`` from own module k to point m; non-finite (NaN: no
        measurement) entries are skipped.
    module_offsets : array_like (K, 2) [m, world]
        Offset of each own module from D, in world axes. For the two-module robot with
        heading ψ: ``±(l0/2)(-sin ψ, cos ψ)`` (A with +, B with -).
    sigma : float or array_like broadcastable to (K, M) [m]
        1-σ range noise, > 0 where a range is used.
    initial : array_like (2,) [m, world], optional
        Initial guess for D.
    iterations : int
        Maximum Gauss-Newton iterations.

    Returns
    -------
    PositionFix
        Position of D; ``ok = False`` when fewer than 3 ranges are usable, the
        geometry is degenerate, a used entry has a non-finite point/offset or a
        non-positive sigma, or no convergence.

    Raises
    ------
    ValueError
        If the array shapes do not match.

    Notes
    -----
    Section 2 of the paper, cooperative positioning with >= 3 modules, extended to
    several own modules with known offsets: module k at ``D + o_k`` measures
    ``|D + o_k - p_m| = |D - (p_m - o_k)|``, i.e. a range to the virtual point
    ``p_m - o_k``; :func:`multilaterate` then solves for D over all used pairs.
    """
    p = np.asarray(anchor_points, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    o = np.asarray(module_offsets, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or o.ndim != 2 or o.shape[1] != 2:
        raise ValueError(f"anchor_points and module_offsets must be (., 2): {p.shape}, {o.shape}")
    if r.shape != (o.shape[0], p.shape[0]):
        raise ValueError(f"ranges must be (K, M) = {(o.shape[0], p.shape[0])}, got {r.shape}")
    s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), r.shape)
    guess = _initial(initial)

    used = np.isfinite(r)
    virtual = p[None, :, :] - o[:, None, :]  # (K, M, 2)
    vp = virtual[used]
    vr = r[used]
    vs = s[used]
    if not (np.all(np.isfinite(vp)) and np.all(np.isfinite(vs)) and np.all(vs > 0.0)):
        return _bad_fix(_fallback(vp[np.all(np.isfinite(vp), axis=1)], guess), math.inf)
    return _solve(vp, vr, vs, guess, iterations)
