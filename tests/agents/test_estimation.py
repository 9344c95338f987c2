"""Tests of agents.estimation: the EKF of Fig. 2 (ranging → estimate), eq. (8) and §2's
cooperative positioning with >= 3 modules as filter updates (anchors and neighbours)."""

from __future__ import annotations

import numpy as np

from agents.estimation import RangeEkf
from agents.linalg import solve
from protocol.robot import module_offsets
from protocol.scenario import EstimatorSpec

GATE = EstimatorSpec().gate_sigmas
ANCHORS = np.array([[-8.0, -8.0], [8.0, -8.0], [8.0, 8.0], [-8.0, 8.0]])
L0 = 0.3


def _anchor_update(ekf: RangeEkf, p: np.ndarray, rng: np.random.Generator, sigma: float) -> None:
    offs = module_offsets(0.0, L0)
    pts = np.repeat(ANCHORS, 2, axis=0)
    o = np.tile(offs, (len(ANCHORS), 1))
    r = np.linalg.norm(p + o - pts, axis=1) + rng.normal(0.0, sigma, len(pts))
    ekf.update(pts, r, o, np.zeros(2))


def test_predict_is_the_exact_double_integrator_eq_8() -> None:
    """eq. (8): x' = v, v' = u, discretised exactly over h."""
    ekf = RangeEkf(0.1, 0.02, 0.1, GATE)
    ekf.start_at(np.array([1.0, 2.0]), 0.1)
    ekf.x[2:] = [0.3, -0.1]
    u, h = np.array([0.5, 1.0]), 0.2
    ekf.predict(u, h)
    expected = [1.0 + 0.3 * h + 0.25 * h * h, 2.0 - 0.1 * h + 0.5 * h * h]
    np.testing.assert_allclose(ekf.position, expected)
    np.testing.assert_allclose(ekf.velocity, [0.3 + 0.5 * h, -0.1 + 1.0 * h])


def test_anchor_fusion_over_time_beats_one_fix() -> None:
    """>=3 modules (§2) fused over time (Fig. 2): far below the single-range noise."""
    rng = np.random.default_rng(3)
    ekf = RangeEkf(0.1, 0.02, 0.1, GATE)
    p = np.array([1.5, -2.0])
    for _ in range(100):
        ekf.predict(np.zeros(2), 0.1)
        _anchor_update(ekf, p, rng, 0.1)
    assert ekf.initialised
    assert np.linalg.norm(ekf.position - p) < 0.03
    assert ekf.sigma_position < 0.02  # the covariance the trigger's dead-band uses


def test_neighbour_ranges_locate_the_robot_without_anchors() -> None:
    """>=3 modules (§2): four module ranges to each of three neighbours fix the position."""
    rng = np.random.default_rng(4)
    truth = np.array([0.0, 0.0])
    peers = np.array([[1.2, 0.0], [-0.6, 1.04], [-0.6, -1.04]])
    ekf = RangeEkf(0.1, 0.02, 0.1, GATE)
    ekf.start_at(truth + np.array([0.3, -0.25]), 0.3)
    offs = module_offsets(0.0, L0)
    for _ in range(100):
        ekf.predict(np.zeros(2), 0.1)
        rows = [(j, a, b) for j in range(3) for a in range(2) for b in range(2)]
        own = np.array([offs[a] for _, a, _ in rows])
        peer_o = np.array([offs[b] for _, _, b in rows])
        ends = np.array([peers[j] for j, _, _ in rows])
        r = np.linalg.norm(truth + own - ends - peer_o, axis=1) + rng.normal(0, 0.1, len(rows))
        used = ekf.update_peers(ends, r, own, peer_o, np.full(len(rows), 1e-4))
        assert used == len(rows)
        ekf.update(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(2))
    assert np.linalg.norm(ekf.position - truth) < 0.05


def test_outliers_are_gated_and_counted() -> None:
    """§2 ranging with NLOS/outliers: the innovation gate rejects and counts them."""
    rng = np.random.default_rng(5)
    ekf = RangeEkf(0.1, 0.02, 0.1, GATE)
    p = np.array([0.5, 0.5])
    for _ in range(50):
        ekf.predict(np.zeros(2), 0.1)
        _anchor_update(ekf, p, rng, 0.1)
    before = ekf.position.copy()
    assert ekf.rejected == 0
    offs = module_offsets(0.0, L0)
    ekf.update(ANCHORS[:1], np.array([40.0]), offs[:1], None)  # a wild range
    assert ekf.rejected == 1
    np.testing.assert_allclose(ekf.position, before)
    # Inter-robot outliers are gated too.
    n = ekf.update_peers(
        np.array([[2.0, 0.5]]), np.array([9.0]), offs[:1], offs[:1], np.array([1e-4])
    )
    assert n == 0 and ekf.rejected == 2


def test_no_anchor_prior_and_non_finite_ranges() -> None:
    """Fig. 2 without anchors: a prior start; NaN ranges are skipped, not fused."""
    ekf = RangeEkf(0.1, 0.02, 0.1, GATE)
    ekf.update(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(2))
    assert not ekf.initialised
    ekf.start_at(np.array([3.0, 4.0]), 0.2)
    assert ekf.initialised and abs(ekf.sigma_position - 0.2) < 1e-9
    offs = module_offsets(0.0, L0)
    n = ekf.update_peers(np.array([[4.0, 4.0]]), np.array([np.nan]), offs[:1], offs[:1], np.ones(1))
    assert n == 0
    np.testing.assert_allclose(ekf.position, [3.0, 4.0])


def test_a_direct_measurement_corrects_by_slicing_to_the_bit() -> None:
    """Fig. 2's odometry and relative placement (direct measurements of the velocity and
    the position) go through :meth:`RangeEkf._correct_part`, which slices P where the
    general update multiplies by a 0/1 H: the same state and covariance, bit for bit, on
    random filters."""
    rng = np.random.default_rng(7)
    rows = {"velocity": [2, 3], "position": [0, 1]}
    for _ in range(200):
        a = rng.normal(size=(4, 4)) * rng.choice([1e-3, 1.0, 30.0])
        P = a @ a.T + 1e-6 * np.eye(4)
        x, innov = rng.normal(size=4), rng.normal(size=2)
        b = rng.normal(size=(2, 2)) * 0.1
        R = b @ b.T + 1e-4 * np.eye(2)
        for name, idx in rows.items():
            general, sliced = RangeEkf(0.1, 0.02, 0.1, GATE), RangeEkf(0.1, 0.02, 0.1, GATE)
            for ekf in (general, sliced):
                ekf.x, ekf.P, ekf.initialised = x.copy(), P.copy(), True
            H = np.eye(4)[idx]
            general._correct(innov, H, R)
            part = slice(idx[0], idx[1] + 1)
            sliced._correct_part(innov, part, R, P[part, part] + R)
            assert general.x.tobytes() == sliced.x.tobytes(), name
            assert general.P.tobytes() == sliced.P.tobytes(), name


def test_odometry_alone_is_the_general_update_with_no_anchor_ranges() -> None:
    """A follower without anchors fuses only its odometry (`update_odometry`): the same
    filter as `update` with empty anchor ranges; a non-finite reading is ignored."""
    a, b = RangeEkf(0.1, 0.02, 0.1, GATE), RangeEkf(0.1, 0.02, 0.1, GATE)
    for ekf in (a, b):
        ekf.start_at(np.array([1.0, -2.0]), 0.2)
    for k in range(20):
        odom = np.array([0.3 + 0.01 * k, -0.1])
        for ekf in (a, b):
            ekf.predict(np.array([0.1, 0.0]), 0.1)
        a.update(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), odom)
        b.update_odometry(odom)
    assert a.x.tobytes() == b.x.tobytes() and a.P.tobytes() == b.P.tobytes()
    before = b.x.copy()
    b.update_odometry(np.array([np.nan, 0.0]))
    assert b.x.tobytes() == before.tobytes()


def test_the_filters_products_are_matmul_to_the_bit() -> None:
    """The filter multiplies with ``a.dot(b)``, half the cost of ``a @ b`` on a 4 x 4: the
    same BLAS calls, so a prediction (eq. (8)) and a Joseph-form correction give what
    their ``@`` forms give, bit for bit, on random filters."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        a = rng.normal(size=(4, 4)) * rng.choice([1e-3, 1.0, 30.0])
        P = a @ a.T + 1e-6 * np.eye(4)
        x, u, innov = rng.normal(size=4), rng.normal(size=2), rng.normal(size=3)
        H = rng.normal(size=(3, 4))
        b = rng.normal(size=(3, 3)) * 0.1
        R = b @ b.T + 1e-4 * np.eye(3)
        ekf = RangeEkf(0.1, 0.02, 0.1, GATE)
        ekf.x, ekf.P, ekf.initialised = x.copy(), P.copy(), True
        F, G, Q = ekf._transition(0.1)
        ekf.predict(u, 0.1)
        x, P = F @ x + G @ u, F @ P @ F.T + Q
        assert ekf.x.tobytes() == x.tobytes() and ekf.P.tobytes() == P.tobytes()
        ekf._correct(innov, H, R)
        K = solve(H @ P @ H.T + R, H @ P).T
        IKH = np.eye(4) - K @ H
        x, P = x + K @ innov, IKH @ P @ IKH.T + K @ R @ K.T
        assert ekf.x.tobytes() == x.tobytes() and ekf.P.tobytes() == P.tobytes()
