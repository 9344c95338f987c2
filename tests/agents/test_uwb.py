"""Tests of the paper's eqs. (1)-(7) (tests/agents/paper_equations.py) and of multilaterate."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from paper_equations import (
    bearing_from_centre,
    multilaterate_modules,
    paper_feedback,
    relative_position,
    relative_position_checked,
    resolve_mirror_by_history,
    resolve_mirror_by_range,
)

from agents.uwb import BAD_FIX_VARIANCE, PositionFix, multilaterate

TOL = 1e-9  # [m] / [rad]

# Configurations: baseline 0.1-1 m, C within 10 m of D and at least 5 cm off the baseline's
# line. Closer to the line x is ill-conditioned in the ranges (x enters squared, so a
# relative range rounding ε moves x by ~ sqrt(ε)·range): a property of the problem.
baselines = st.floats(0.1, 1.0)
forward = st.floats(0.05, 10.0)
lateral = st.floats(-10.0, 10.0)
angles = st.floats(-math.pi, math.pi)


def ranges_to(cx: float, cy: float, l0: float) -> tuple[float, float]:
    """Ranges a = |AC|, b = |BC| for C at body (cx, cy), A = (0, l0/2), B = (0, -l0/2)."""
    return math.hypot(cx, cy - l0 / 2), math.hypot(cx, cy + l0 / 2)


def rot(psi: float) -> NDArray[np.float64]:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def module_ranges(
    d: NDArray[np.float64], heading: float, l0: float, c_body: NDArray[np.float64]
) -> tuple[float, float]:
    """Ranges a = |AC|, b = |BC| for a robot at ``d`` with ``heading`` and C at ``c_body``."""
    r = rot(heading)
    c_w = d + r @ c_body
    a = float(np.linalg.norm(c_w - (d + r @ np.array([0.0, l0 / 2]))))
    b = float(np.linalg.norm(c_w - (d + r @ np.array([0.0, -l0 / 2]))))
    return a, b


# --------------------------------------------------------------------------------------
# Exact body-frame position
# --------------------------------------------------------------------------------------


@given(l0=baselines, fx=forward, y=lateral, front=st.booleans())
def test_relative_position_reproduces_c_both_sides(
    l0: float, fx: float, y: float, front: bool
) -> None:
    x = fx if front else -fx
    a, b = ranges_to(x, y, l0)
    got_x, got_y = relative_position(a, b, l0, front=front)
    assert isinstance(got_x, float) and isinstance(got_y, float)
    assert got_x == pytest.approx(x, abs=TOL)
    assert got_y == pytest.approx(y, abs=TOL)
    fix = relative_position_checked(a, b, l0, front=front)
    assert not fix.clamped and fix.valid
    assert fix.x == got_x and fix.y == got_y
    assert fix.inconsistency == pytest.approx(0.0, abs=1e-12)


@given(l0=baselines, fx=forward, y=lateral)
def test_mirror_point_is_the_other_solution(l0: float, fx: float, y: float) -> None:
    a, b = ranges_to(fx, y, l0)
    xf, yf = relative_position(a, b, l0, front=True)
    xb, yb = relative_position(a, b, l0, front=False)
    assert xb == -xf and yb == yf
    assert xb < 0


@given(l0=baselines, fx=forward, y=lateral)
def test_swapping_ranges_mirrors_y(l0: float, fx: float, y: float) -> None:
    a, b = ranges_to(fx, y, l0)
    x1, y1 = relative_position(a, b, l0)
    x2, y2 = relative_position(b, a, l0)
    assert x2 == pytest.approx(x1, abs=1e-12)
    assert y2 == pytest.approx(-y1, abs=1e-12)


@given(
    l0=baselines,
    fx=forward,
    y=lateral,
    front=st.booleans(),
    robot_xy=st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    psi=angles,
    shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
    spin=angles,
)
def test_invariant_under_world_translation_and_rotation(
    l0: float,
    fx: float,
    y: float,
    front: bool,
    robot_xy: tuple[float, float],
    psi: float,
    shift: tuple[float, float],
    spin: float,
) -> None:
    c_body = np.array([fx if front else -fx, y])

    def body_fix(d: NDArray[np.float64], heading: float) -> tuple[float, float]:
        return relative_position(*module_ranges(d, heading, l0, c_body), l0, front=front)

    d0 = np.array(robot_xy)
    x0, y0 = body_fix(d0, psi)
    # Move the whole world rigidly: the robot pose moves with it.
    d1 = rot(spin) @ d0 + np.array(shift)
    x1, y1 = body_fix(d1, psi + spin)
    assert x0 == pytest.approx(c_body[0], abs=TOL) and y0 == pytest.approx(c_body[1], abs=TOL)
    assert x1 == pytest.approx(x0, abs=TOL) and y1 == pytest.approx(y0, abs=TOL)


def test_vectorised_inputs_match_scalar_calls() -> None:
    rng = np.random.default_rng(1)
    l0 = 0.3
    xs = rng.uniform(0.1, 5, 50)
    ys = rng.uniform(-5, 5, 50)
    a = np.hypot(xs, ys - l0 / 2)
    b = np.hypot(xs, ys + l0 / 2)
    x, y = relative_position(a, b, l0)
    assert isinstance(x, np.ndarray) and x.shape == (50,)
    np.testing.assert_allclose(x, xs, atol=TOL)
    np.testing.assert_allclose(y, ys, atol=TOL)
    fb = paper_feedback(a, b, l0)
    assert isinstance(fb.l, np.ndarray) and fb.l.shape == (50,)
    for i in (0, 17, 49):
        one = paper_feedback(float(a[i]), float(b[i]), l0)
        assert isinstance(one.theta, float)
        assert one.theta == pytest.approx(float(np.asarray(fb.theta)[i]), abs=1e-15)
    # Broadcasting: one range set, several baselines.
    fix = relative_position_checked(a[:3, None], b[:3, None], np.array([l0, l0]))
    assert np.shape(fix.x) == (3, 2) and np.shape(fix.clamped) == (3, 2)


def test_bad_baseline_is_refused() -> None:
    for bad in (0.0, -0.3, math.nan, math.inf):
        with pytest.raises(ValueError):
            relative_position(1.0, 1.0, bad)
        with pytest.raises(ValueError):
            paper_feedback(1.0, 1.0, bad)
    with pytest.raises(ValueError):
        paper_feedback(1.0, 1.0, 0.3, side="left")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------
# The paper's formulas, eqs. (1)-(7)
# --------------------------------------------------------------------------------------


def angle_between(u: NDArray[np.float64], v: NDArray[np.float64]) -> float:
    return math.atan2(abs(float(u[0] * v[1] - u[1] * v[0])), float(u @ v))


@given(l0=baselines, fx=forward, y=lateral, front=st.booleans())
def test_paper_feedback_ccw_eqs_1_to_5(l0: float, fx: float, y: float, front: bool) -> None:
    x = fx if front else -fx
    a, b = ranges_to(x, y, l0)
    fb = paper_feedback(a, b, l0, side="ccw")
    pa, pb, pc = np.array([0, l0 / 2]), np.array([0, -l0 / 2]), np.array([x, y])
    assert fb.alpha == pytest.approx(angle_between(pa - pb, pc - pb), abs=TOL)  # angle at B
    assert fb.beta == pytest.approx(angle_between(pb - pa, pc - pa), abs=TOL)  # angle at A
    rx, ry = relative_position(a, b, l0, front=front)
    assert fb.l == pytest.approx(abs(rx), abs=TOL)  # perpendicular distance to the line
    assert fb.l2 == pytest.approx(ry + l0 / 2, abs=TOL)  # measured from B towards A
    # θ: bearing of C seen from B, from the forward axis, positive towards A.
    assert fb.theta == pytest.approx(math.atan2(y + l0 / 2, abs(x)), abs=TOL)
    # As printed, θ = π/2 - arctan(l/l2); it agrees wherever l2 > 0.
    if fb.l2 > 1e-3:
        assert fb.theta == pytest.approx(math.pi / 2 - math.atan(fb.l / fb.l2), abs=TOL)


@given(l0=baselines, fx=forward, y=lateral, front=st.booleans())
def test_paper_feedback_cw_eqs_6_7(l0: float, fx: float, y: float, front: bool) -> None:
    x = fx if front else -fx
    a, b = ranges_to(x, y, l0)
    fb = paper_feedback(a, b, l0, side="cw")
    assert fb.l == pytest.approx(abs(x), abs=TOL)  # eq. (7): a sin β
    assert fb.l2 == pytest.approx(l0 / 2 - y, abs=TOL)  # eq. (6): a cos β, from A
    assert fb.l2 == pytest.approx(a * math.cos(fb.beta), abs=1e-12)
    assert fb.theta == pytest.approx(math.atan2(l0 / 2 - y, abs(x)), abs=TOL)
    # The clockwise case is the counterclockwise one with A and B exchanged.
    sw = paper_feedback(b, a, l0, side="ccw")
    assert (fb.l, fb.l2, fb.theta) == pytest.approx((sw.l, sw.l2, sw.theta), abs=1e-12)
    assert (fb.alpha, fb.beta) == pytest.approx((sw.beta, sw.alpha), abs=1e-12)


@given(l0=baselines, fx=forward, y=lateral)
def test_theta_relation_to_bearing_from_centre(l0: float, fx: float, y: float) -> None:
    a, b = ranges_to(fx, y, l0)
    phi = bearing_from_centre(a, b, l0)
    assert phi == pytest.approx(math.atan2(y, fx), abs=TOL)
    rho = math.hypot(fx, y)
    h = l0 / 2
    ccw = paper_feedback(a, b, l0, "ccw").theta
    cw = paper_feedback(a, b, l0, "cw").theta
    assert isinstance(ccw, float) and isinstance(cw, float)
    expected_ccw = math.atan2(h * math.cos(phi), rho + h * math.sin(phi))
    expected_cw = math.atan2(h * math.cos(phi), rho - h * math.sin(phi))
    assert ccw - phi == pytest.approx(expected_ccw, abs=TOL)
    assert cw + phi == pytest.approx(expected_cw, abs=TOL)
    if rho > h:
        assert abs(ccw - phi) <= math.asin(h / rho) + TOL


def test_theta_converges_to_centre_bearing_with_distance() -> None:
    l0 = 0.3
    phi = math.radians(30.0)
    diffs = []
    for ratio in (1.0, 3.0, 10.0, 100.0, 1000.0):
        rho = ratio * l0
        x, y = rho * math.cos(phi), rho * math.sin(phi)
        a, b = ranges_to(x, y, l0)
        diffs.append(abs(float(paper_feedback(a, b, l0).theta) - phi))
        assert bearing_from_centre(a, b, l0) == pytest.approx(phi, abs=TOL)
    # Monotone, and ~ (l0 / 2ρ) cos φ far away.
    assert all(d1 > d2 for d1, d2 in itertools.pairwise(diffs))
    assert diffs[-1] == pytest.approx(0.5 / 1000 * math.cos(phi), rel=1e-3)
    assert math.degrees(diffs[0]) > 10  # at ρ = l0 the paper's θ is far from the bearing


def test_back_bearing_is_behind() -> None:
    a, b = ranges_to(-2.0, 0.5, 0.3)
    phi = bearing_from_centre(a, b, 0.3, front=False)
    assert phi == pytest.approx(math.atan2(0.5, -2.0), abs=TOL)
    assert abs(phi) > math.pi / 2


# --------------------------------------------------------------------------------------
# Noisy ranges violating the triangle inequality
# --------------------------------------------------------------------------------------


@given(a=st.floats(0.0, 1e3), b=st.floats(0.0, 1e3), l0=st.floats(1e-3, 10.0), front=st.booleans())
def test_any_finite_ranges_give_finite_results(a: float, b: float, l0: float, front: bool) -> None:
    fix = relative_position_checked(a, b, l0, front=front)
    assert math.isfinite(fix.x) and math.isfinite(fix.y) and fix.valid
    violated = a + b < l0 * (1 - 1e-9) or abs(a - b) > l0 * (1 + 1e-9) + 1e-9 * (a + b)
    if violated:
        assert fix.clamped and fix.x == 0.0 and fix.inconsistency > 0
    fb = paper_feedback(a, b, l0, side="ccw" if front else "cw")
    assert all(math.isfinite(v) for v in (fb.alpha, fb.beta, fb.l, fb.l2, fb.theta))
    assert math.isfinite(bearing_from_centre(a, b, l0, front=front))


def test_violations_are_projected_and_reported() -> None:
    l0 = 0.3
    # Ranges too short: a + b < l0 -> C between the modules, y = (b - a)/2.
    fix = relative_position_checked(0.1, 0.15, l0)
    assert fix.clamped and fix.x == 0.0
    assert fix.y == pytest.approx(0.025) and fix.inconsistency == pytest.approx(0.05)
    # Difference too long: |a - b| > l0 -> on the line beyond the nearer module, |y| limited.
    fix = relative_position_checked(2.0, 1.5, l0)
    assert fix.clamped and fix.x == 0.0
    assert fix.y == pytest.approx(-1.75) and fix.inconsistency == pytest.approx(0.2)
    assert abs(float(fix.y)) < abs((1.5**2 - 2.0**2) / (2 * l0))  # the raw formula overstates it
    # A negative range (noise around zero) is raised to 0 and reported.
    fix = relative_position_checked(-0.01, 0.3, l0)
    assert fix.clamped and math.isfinite(fix.x) and fix.inconsistency == pytest.approx(0.01)
    # relative_position gives the same projected point.
    assert relative_position(2.0, 1.5, l0) == pytest.approx((0.0, -1.75))
    # Non-finite ranges: NaN out, flagged invalid, never clamped silently.
    fix = relative_position_checked(math.nan, 1.0, l0)
    assert not fix.valid and not fix.clamped and math.isnan(fix.x)
    vec = relative_position_checked(np.array([1.0, 0.1, math.inf]), np.array([1.1, 0.1, 1]), l0)
    np.testing.assert_array_equal(vec.clamped, [False, True, False])
    np.testing.assert_array_equal(vec.valid, [True, True, False])


def test_projection_is_continuous_across_the_boundary() -> None:
    l0 = 0.3
    for a, b in ((1.0, 1.3), (0.1, 0.2), (0.2, 0.1)):  # on |a-b| = l0 or a+b = l0
        inside = relative_position_checked(a, b, l0)
        for eps in (1e-9, -1e-9):
            near = relative_position_checked(a, b + eps, l0)
            assert near.y == pytest.approx(inside.y, abs=1e-8)
            assert near.x == pytest.approx(inside.x, abs=1e-4)  # sqrt(eps) near the line


def test_extreme_and_non_finite_ranges() -> None:
    # Finite inputs of any magnitude: finite outputs (scaled internally, no overflow).
    for a, b, l0 in ((1e300, 1e300, 1.0), (1e308, 1e308, 1e308), (0.0, 5e-324, 1.0)):
        fix = relative_position_checked(a, b, l0)
        fb = paper_feedback(a, b, l0)
        values = (fix.x, fix.y, fb.alpha, fb.beta, fb.l, fb.l2, fb.theta)
        assert all(math.isfinite(float(v)) for v in values)
    assert relative_position_checked(1e300, 1e300, 1.0).x == pytest.approx(1e300)
    # Non-finite: NaN in every field, quietly (warnings are errors in this suite).
    for bad in (math.nan, math.inf, -math.inf):
        fb = paper_feedback(bad, 1.0, 0.3)
        assert all(math.isnan(float(v)) for v in (fb.alpha, fb.beta, fb.l, fb.l2, fb.theta))
        assert math.isnan(bearing_from_centre(1.0, bad, 0.3))
        assert not relative_position_checked(bad, 1.0, 0.3).valid


def test_exactly_collinear_consistent_ranges_are_not_flagged() -> None:
    l0 = 0.3
    for y in (0.0, 0.1, 0.15, 2.0, -5.0):
        a, b = ranges_to(0.0, y, l0)
        fix = relative_position_checked(a, b, l0)
        assert not fix.clamped and fix.x == pytest.approx(0.0, abs=1e-7)
        assert fix.y == pytest.approx(y, abs=1e-12)


# --------------------------------------------------------------------------------------
# Mirror (front/back) ambiguity
# --------------------------------------------------------------------------------------

L0 = 0.3
THIRD = np.array([0.25, 0.0])  # third module ahead of D, off the baseline's line


def candidates(x: float, y: float) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    a, b = ranges_to(x, y, L0)
    xf, yf = relative_position(a, b, L0, front=True)
    xb, yb = relative_position(a, b, L0, front=False)
    return np.array([xf, yf]), np.array([xb, yb]), math.hypot(x - THIRD[0], y - THIRD[1])


def test_third_module_picks_the_true_side() -> None:
    for true_x in (1.5, -1.5):
        front, back, r3 = candidates(true_x, 0.4)
        choice = resolve_mirror_by_range(front, back, THIRD, r3 + 0.01, sigma=0.05)
        assert choice.front == (true_x > 0)
        assert not choice.ambiguous
        np.testing.assert_allclose(choice.position, [true_x, 0.4], atol=TOL)
        assert min(choice.score_front, choice.score_back) == pytest.approx(0.01, abs=1e-9)


def test_third_module_reports_ambiguous_within_noise() -> None:
    front, back, r3 = candidates(1.5, 0.4)
    # Separation of the predicted ranges ~ 2·x·0.25/r ≈ 0.48 m: a 0.5 m σ cannot decide.
    assert resolve_mirror_by_range(front, back, THIRD, r3, sigma=0.5).ambiguous
    # A range midway between both predictions fits both equally.
    mid = 0.5 * (np.hypot(*(front - THIRD)) + np.hypot(*(back - THIRD)))
    choice = resolve_mirror_by_range(front, back, THIRD, mid, sigma=0.01)
    assert choice.ambiguous
    # A third module on the baseline's line cannot see the mirror at all.
    on_line = np.array([0.0, 0.3])
    r_line = float(np.hypot(*(front - on_line)))
    assert resolve_mirror_by_range(front, back, on_line, r_line, sigma=0.01).ambiguous
    # No measurement: ambiguous, not guessed.
    assert resolve_mirror_by_range(front, back, THIRD, math.nan, sigma=0.05).ambiguous
    with pytest.raises(ValueError):
        resolve_mirror_by_range(front, back, THIRD, r3, sigma=0.0)


def test_third_module_batch() -> None:
    xs = np.array([1.0, -2.0, 3.0])
    ys = np.array([0.5, -0.5, 2.0])
    a = np.hypot(xs, ys - L0 / 2)
    b = np.hypot(xs, ys + L0 / 2)
    xf, yf = relative_position(a, b, L0, front=True)
    front = np.stack([xf, yf], axis=-1)
    back = front * np.array([-1.0, 1.0])
    r3 = np.hypot(xs - THIRD[0], ys - THIRD[1])
    choice = resolve_mirror_by_range(front, back, THIRD, r3, sigma=0.02)
    np.testing.assert_array_equal(choice.front, [True, False, True])
    np.testing.assert_array_equal(choice.ambiguous, [False, False, False])
    np.testing.assert_allclose(choice.position, np.stack([xs, ys], axis=-1), atol=TOL)


def test_history_picks_the_nearer_candidate() -> None:
    front, back, _ = candidates(-1.2, 0.8)
    previous = np.array([-1.1, 0.75])  # last frame's estimate, moved a little since
    choice = resolve_mirror_by_history(front, back, previous, tolerance=0.1)
    assert not choice.front and not choice.ambiguous
    np.testing.assert_allclose(choice.position, [-1.2, 0.8], atol=TOL)
    assert choice.score_back == pytest.approx(math.hypot(0.1, 0.05))


def test_history_reports_ambiguous() -> None:
    front, back, _ = candidates(1.2, 0.8)
    # Previous estimate on the baseline's line: equidistant from both mirrors.
    choice = resolve_mirror_by_history(front, back, np.array([0.0, 0.8]), tolerance=0.05)
    assert choice.ambiguous
    # Nearer to front, but by less than the tolerance (which covers motion and noise).
    choice = resolve_mirror_by_history(front, back, np.array([0.01, 0.8]), tolerance=0.5)
    assert choice.front and choice.ambiguous
    # No history.
    choice = resolve_mirror_by_history(front, back, np.array([math.nan, math.nan]), 0.05)
    assert choice.ambiguous and choice.score_front == math.inf


# --------------------------------------------------------------------------------------
# Multilateration
# --------------------------------------------------------------------------------------


def true_ranges(points: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(np.hypot(points[:, 0] - x[0], points[:, 1] - x[1]), dtype=np.float64)


def assert_bad(fix: PositionFix) -> None:
    assert not fix.ok
    assert fix.position.shape == (2,) and np.all(np.isfinite(fix.position))
    np.testing.assert_array_equal(fix.covariance, np.eye(2) * BAD_FIX_VARIANCE)


@settings(max_examples=60)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(3, 10),
    with_initial=st.booleans(),
)
# Found by hypothesis: a target and a guess 0.9 m from one of three points, where
# Gauss-Newton from the guess did not converge (now retried from the closed form).
@example(seed=823, m=3, with_initial=True)
# And one where it converged from the guess into a local minimum 1 m from the target
# (residual 0.14 m): now the closed-form start's, of lower cost, is taken.
@example(seed=379, m=3, with_initial=True)
def test_multilaterate_exact_without_noise(seed: int, m: int, with_initial: bool) -> None:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-10, 10, (m, 2)) + rng.uniform(-100, 100, 2)
    target = points.mean(axis=0) + rng.uniform(-8, 8, 2)
    centre = points.mean(axis=0)
    spread = np.linalg.eigvalsh(np.cov((points - centre).T, bias=True))
    assume(spread[0] >= 0.05 * spread[1])  # nearly collinear draws: too ill-posed for 1e-6
    initial = target + rng.uniform(-1, 1, 2) if with_initial else None
    fix = multilaterate(points, true_ranges(points, target), 0.1, initial=initial)
    assert fix.ok
    np.testing.assert_allclose(fix.position, target, atol=1e-6)
    assert fix.residual_rms < 1e-6
    assert fix.covariance.shape == (2, 2)
    np.testing.assert_allclose(fix.covariance, fix.covariance.T)
    assert np.all(np.linalg.eigvalsh(fix.covariance) > 0)


def test_multilaterate_not_ok_cases() -> None:
    square = np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]])
    target = np.array([3.0, 4.0])
    r = true_ranges(square, target)
    for m in (0, 1, 2):
        fix = multilaterate(square[:m], r[:m], 0.1)
        assert_bad(fix)
    # Collinear points: mirror solutions across the line, so not ok.
    line = np.array([[0.0, 0], [1, 1], [2, 2], [5, 5], [9, 9]])
    assert_bad(multilaterate(line, true_ranges(line, target), 0.1))
    assert_bad(multilaterate(line[:3], true_ranges(line[:3], target), 0.1))
    # Non-finite values or a non-positive sigma: not ok, initial guess returned.
    guess = np.array([1.0, 1.0])
    bad_r = r.copy()
    bad_r[2] = math.nan
    fix = multilaterate(square, bad_r, 0.1, initial=guess)
    assert_bad(fix)
    np.testing.assert_array_equal(fix.position, guess)
    bad_p = square.copy()
    bad_p[1, 0] = math.inf
    assert_bad(multilaterate(bad_p, r, 0.1))
    assert_bad(multilaterate(square, r, np.array([0.1, 0.1, 0.0, 0.1])))
    assert_bad(multilaterate(square, r, math.nan))
    # Not converged within the iteration budget, from the guess nor from the closed form
    # (noisy ranges: the closed form is not their solution).
    noisy = r + np.array([0.3, -0.2, 0.1, -0.3])
    assert_bad(multilaterate(square, noisy, 0.1, initial=[40.0, -30.0], iterations=1))
    # From the closed form when the guess does not converge: exact ranges, one iteration.
    assert multilaterate(square, r, 0.1, initial=[40.0, -30.0], iterations=1).ok
    # Shape errors are programming errors.
    with pytest.raises(ValueError):
        multilaterate(square, r[:3], 0.1)


def test_multilaterate_recovers_from_a_poor_initial_guess() -> None:
    square = np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]])
    target = np.array([3.0, 4.0])
    r = true_ranges(square, target)
    fix = multilaterate(square, r, 0.1, initial=[400.0, -300.0], iterations=40)
    assert fix.ok
    np.testing.assert_allclose(fix.position, target, atol=1e-6)
    # Outside the anchors' hull, weaker geometry: still exact, with a larger covariance.
    far = np.array([30.0, -12.0])
    fix_far = multilaterate(square, true_ranges(square, far), 0.1)
    assert fix_far.ok
    np.testing.assert_allclose(fix_far.position, far, atol=1e-6)
    inside = multilaterate(square, r, 0.1)
    assert np.trace(fix_far.covariance) > 3 * np.trace(inside.covariance)


def test_multilaterate_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(20240611)
    points = np.array([[0.0, 0], [8, 0], [8, 6], [0, 6], [4, -2]])
    sigma = np.array([0.05, 0.10, 0.08, 0.15, 0.05])
    target = np.array([5.5, 1.0])
    clean = true_ranges(points, target)
    n = 2000
    estimates = np.empty((n, 2))
    predicted = None
    for i in range(n):
        fix = multilaterate(points, clean + rng.normal(0.0, sigma), sigma)
        assert fix.ok
        estimates[i] = fix.position
        if predicted is None:
            predicted = fix.covariance
    assert predicted is not None
    sample = np.cov(estimates.T)
    # Whitened by the predicted covariance the spread should be the identity.
    w = np.linalg.inv(np.linalg.cholesky(predicted))
    np.testing.assert_allclose(w @ sample @ w.T, np.eye(2), atol=0.2)
    # And the predicted covariance is the one at the truth, (Jᵀ W J)⁻¹.
    u = (target - points) / clean[:, None]
    at_truth = np.linalg.inv(u.T @ (u / sigma[:, None] ** 2))
    np.testing.assert_allclose(predicted, at_truth, rtol=0.2)
    assert np.linalg.norm(estimates.mean(axis=0) - target) < 0.01


def module_offsets(l0: float, psi: float) -> NDArray[np.float64]:
    lateral_axis = (l0 / 2) * np.array([-math.sin(psi), math.cos(psi)])
    return np.stack([lateral_axis, -lateral_axis])  # A then B


def test_multilaterate_modules_recovers_centre() -> None:
    anchors = np.array([[0.0, 0], [12, 0], [12, 9], [0, 9]])
    centre = np.array([4.0, 6.5])
    l0, psi = 0.3, 0.7
    offsets = module_offsets(l0, psi)
    ranges = np.stack([true_ranges(anchors, centre + o) for o in offsets])  # (K=2, M=4)
    fix = multilaterate_modules(anchors, ranges, offsets, 0.1)
    assert fix.ok
    np.testing.assert_allclose(fix.position, centre, atol=1e-6)
    # Two modules give twice the information of one (eight ranges instead of four).
    single = multilaterate(anchors, ranges[0], 0.1)
    assert np.trace(fix.covariance) < 0.6 * np.trace(single.covariance)


def test_multilaterate_modules_skips_missing_ranges() -> None:
    anchors = np.array([[0.0, 0], [12, 0], [12, 9], [0, 9]])
    centre = np.array([7.0, 2.0])
    offsets = module_offsets(0.4, -2.0)
    ranges = np.stack([true_ranges(anchors, centre + o) for o in offsets])
    ranges[0, 1] = math.nan
    ranges[1, 3] = math.nan
    ranges[1, 0] = math.nan
    fix = multilaterate_modules(anchors, ranges, offsets, np.array([0.1, 0.1, 0.2, 0.1]))
    assert fix.ok
    np.testing.assert_allclose(fix.position, centre, atol=1e-6)
    # One own module with zero offset is plain multilateration over the measured ranges:
    # it finds module A itself, with the Cramér-Rao covariance σ² (JᵀJ)⁻¹ of its three
    # anchors (J's rows: unit vectors from each anchor to the module), computed here.
    one = multilaterate_modules(anchors, ranges[:1], np.zeros((1, 2)), 0.1)
    module_a = centre + offsets[0]
    assert one.ok
    np.testing.assert_allclose(one.position, module_a, atol=1e-6)
    used = anchors[[0, 2, 3]]  # anchor 1 is missing for module A
    jac = (module_a - used) / np.linalg.norm(module_a - used, axis=1)[:, None]
    np.testing.assert_allclose(one.covariance, 0.1**2 * np.linalg.inv(jac.T @ jac), rtol=1e-6)
    # Fewer than three usable ranges: not ok.
    sparse = np.full_like(ranges, math.nan)
    sparse[0, 0] = ranges[0, 0]
    sparse[1, 2] = ranges[1, 2]
    assert_bad(multilaterate_modules(anchors, sparse, offsets, 0.1))
    with pytest.raises(ValueError):
        multilaterate_modules(anchors, ranges.T, offsets, 0.1)


@given(
    l0=baselines,
    desired=st.tuples(forward, lateral),
    actual=st.tuples(forward, lateral),
    robot_xy=st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    psi=angles,
    shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
    spin=angles,
)
def test_formation_error_from_ranges_is_invariant_under_translation_and_rotation(
    l0: float,
    desired: tuple[float, float],
    actual: tuple[float, float],
    robot_xy: tuple[float, float],
    psi: float,
    shift: tuple[float, float],
    spin: float,
) -> None:
    """The formation error a robot measures from its two modules' ranges (eqs. (1)-(5):
    where the neighbour's module is, against where the formation wants it) does not
    change when the whole world is translated and rotated."""
    c_body = np.array(actual)

    def error(d: NDArray[np.float64], heading: float) -> float:
        x, y = relative_position(*module_ranges(d, heading, l0, c_body), l0, front=True)
        return math.hypot(x - desired[0], y - desired[1])

    d0 = np.array(robot_xy)
    e0 = error(d0, psi)
    e1 = error(rot(spin) @ d0 + np.array(shift), psi + spin)
    assert e0 == pytest.approx(math.dist(actual, desired), abs=1e-6)
    assert e1 == pytest.approx(e0, abs=1e-6)
