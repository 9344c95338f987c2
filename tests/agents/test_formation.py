"""Tests of agents.formation: the law of eq. (11) (typos fixed, delay τ <= h) and the
closed-loop error dynamics of eqs. (15)-(16) as a gain/stability check."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from graphs import adjacency, error_dynamics_matrix, pinned_laplacian
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.brain import Brain
from agents.formation import (
    consensus_errors,
    delayed_feedback,
    formation_input,
    sampled_spectral_radius,
)

OFFSETS = np.array([[1.2, 0.0], [-0.6, 1.04], [-0.6, -1.04]])


def _h(weight: float = 0.25, pin: float = 1.0) -> np.ndarray:
    a = adjacency(OFFSETS, 30.0) * weight
    return pinned_laplacian(a, np.full(3, pin))


def test_eq_11_delta_terms_in_error_coordinates_with_typos_fixed() -> None:
    """eq. (11): δ_ix = Σ a_ij (x̄_i - x̄_j) + c_i0 x̄_i; δ_iv uses v_i - v_0 (not x_0)."""
    x = np.array([0.2, -0.1])
    v = np.array([0.05, 0.0])
    xs = np.array([[0.1, 0.0], [0.0, 0.3]])
    vs = np.array([[0.0, 0.01], [0.02, 0.0]])
    w = np.array([0.5, 0.25])
    dx, dv = consensus_errors(x, v, xs, vs, w, 2.0)
    np.testing.assert_allclose(dx, 0.5 * (x - xs[0]) + 0.25 * (x - xs[1]) + 2.0 * x)
    np.testing.assert_allclose(dv, 0.5 * (v - vs[0]) + 0.25 * (v - vs[1]) + 2.0 * v)
    # The printed v_i(t) - x_0(t) would make δ_iv depend on the position: it does not.
    _, dv2 = consensus_errors(x + 5.0, v, xs + 5.0, vs, w, 2.0)
    np.testing.assert_allclose(dv2, 0.5 * (v - vs[0]) + 0.25 * (v - vs[1]) + 2.0 * v)


def test_eq_11_input_feeds_forward_and_saturates() -> None:
    """eq. (11): u = a_ref - k1 δx - k2 δv, saturated at max_accel."""
    u = formation_input(np.array([0.1, 0.0]), np.array([0.0, 0.1]), 1.0, 2.0, np.ones(2), 10.0)
    np.testing.assert_allclose(u, [0.9, 0.8])
    u = formation_input(np.array([100.0, 0.0]), np.zeros(2), 1.0, 2.0, np.zeros(2), 2.0)
    np.testing.assert_allclose(u, [-2.0, 0.0])


def test_eq_11_delay_tau_interpolates_and_is_bounded_by_h() -> None:
    """eq. (11): δ evaluated at t_k - τ with 0 <= τ <= h."""
    cur, prev = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    np.testing.assert_allclose(delayed_feedback(cur, prev, 0.0, 0.1), cur)
    np.testing.assert_allclose(delayed_feedback(cur, prev, 0.1, 0.1), prev)
    np.testing.assert_allclose(delayed_feedback(cur, prev, 0.05, 0.1), [0.5, 0.5])
    with pytest.raises(ValueError, match="τ"):
        delayed_feedback(cur, prev, 0.2, 0.1)


def test_eq_11_brain_refuses_a_delay_above_h(scen: Callable[..., Any]) -> None:
    """eq. (11): τ <= h (the UWB refresh period)."""
    with pytest.raises(ValueError, match="delay"):
        Brain(scen(control={"delay_s": 0.2}), 1)


def test_eq_16_error_dynamics_eigenvalues_are_the_roots_per_mode() -> None:
    """eqs. (15)-(16): λ² + k2 μ λ + k1 μ = 0 for every eigenvalue μ of H = L + C."""
    k1, k2 = 1.0, 1.8
    H = _h()
    lam = np.sort_complex(np.linalg.eigvals(error_dynamics_matrix(H, k1, k2)))
    roots = np.sort_complex(
        np.concatenate([np.roots([1.0, k2 * m, k1 * m]) for m in np.linalg.eigvalsh(H)])
    )
    np.testing.assert_allclose(lam, roots, atol=1e-9)
    assert lam.real.max() < -0.3  # the default gains: well damped


def test_eq_16_unpinned_graph_is_not_asymptotically_stable() -> None:
    """eqs. (15)-(16): without pinning (C = 0) H is singular: a marginal mode remains."""
    lam = np.linalg.eigvals(error_dynamics_matrix(_h(pin=0.0), 1.0, 1.8))
    assert np.isclose(lam.real.max(), 0.0, atol=1e-6)  # a Jordan block at 0


@settings(max_examples=60, deadline=None)
@given(mu=st.floats(0.05, 2.0), frac=st.floats(0.0, 1.0))
def test_eq_16_sampled_delayed_loop_is_stable_for_default_gains(mu: float, frac: float) -> None:
    """eqs. (11), (16): sampled at h = 0.1 s with any delay τ in [0, h], k1 = 1, k2 = 1.8."""
    assert sampled_spectral_radius(mu, 1.0, 1.8, 0.1, frac * 0.1) < 1.0


def test_eq_16_gain_check_too_high_gains_are_unstable_when_sampled() -> None:
    """eq. (16) as a gain check: the continuous loop is stable for any k > 0; sampling is not."""
    assert sampled_spectral_radius(1.75, 1.0, 1.8, 0.1, 0.1) < 1.0
    assert sampled_spectral_radius(1.75, 400.0, 60.0, 0.1, 0.1) > 1.0


def test_eq_16_closed_loop_decays_as_predicted(loop: Any, scen: Callable[..., Any]) -> None:
    """eqs. (15)-(16): noise-free brains in the loop decay at least as fast as 2x the slowest
    predicted mode (the EKF and the zero-order holds add only small lags), with τ = h."""
    sc = scen(
        control={"delay_s": 0.1},
        trigger={"rule": "periodic"},
        path={"kind": "line", "speed": 0.2},
        uwb={"sigma_m": 0.001},
        odometry={"sigma_v": 0.001},
        supervisor={"enabled": False},
    )
    lp = loop(sc, seed=2, noise=False, initial_error=0.3)
    for _ in range(5):
        lp.step()
    e0 = float(lp.errors()[1:].max())
    lp.run(15.0)
    e1 = float(lp.errors()[1:].max())
    H = _h()
    slowest = float((-np.linalg.eigvals(error_dynamics_matrix(H, 1.0, 1.8)).real).min())
    assert e1 < 0.01
    assert e1 <= e0 * np.exp(-0.5 * slowest * 15.0) + 2e-3
