"""Tests of eqs. (9)-(10) of the paper: a robot's own row (agents.topology) and the
matrix form the other tests use as their reference model (tests/agents/graphs.py)."""

from __future__ import annotations

import numpy as np
import pytest
from graphs import (
    adjacency,
    convex_laplacian,
    is_connected_to_leader,
    laplacian,
    neighbours,
    pinned_laplacian,
    pinning_matrix,
    reachable_from_leader,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.typing import NDArray

from agents.topology import cap_total_weight, edge_weights, nearest_neighbours

# --------------------------------------------------------------------------- strategies

coords = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def point_sets(draw: st.DrawFn, max_n: int = 25) -> NDArray[np.float64]:
    n = draw(st.integers(0, max_n))
    arr: NDArray[np.float64] = draw(hnp.arrays(np.float64, (n, 2), elements=coords))
    return arr


@st.composite
def symmetric_adjacency(draw: st.DrawFn, max_n: int = 8) -> NDArray[np.float64]:
    n = draw(st.integers(1, max_n))
    w = draw(hnp.arrays(np.float64, (n, n), elements=st.floats(0.0, 5.0, width=64)))
    keep = draw(hnp.arrays(np.bool_, (n, n)))
    a = np.triu(np.where(keep, w, 0.0), k=1)
    out: NDArray[np.float64] = a + a.T
    return out


# --------------------------------------------------------------------------- adjacency


def test_adjacency_binary_hand_made() -> None:
    p = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0], [10.0, 10.0]])
    a = adjacency(p, comm_range=5.0)
    expected = np.array(
        [
            [0, 1, 1, 0],  # d(0,2) = 5 exactly: within range (inclusive)
            [1, 0, 1, 0],
            [1, 1, 0, 0],
            [0, 0, 0, 0],
        ],
        dtype=np.float64,
    )
    np.testing.assert_array_equal(a, expected)
    assert a.dtype == np.float64


def test_adjacency_distance_weight_profile() -> None:
    r = 10.0
    d = np.array([1.0, 5.0, 7.5, 9.999, 10.0, 10.5])
    a = np.array(
        [adjacency(np.array([[0.0, 0.0], [di, 0.0]]), r, weight="distance")[0, 1] for di in d]
    )
    # 1 inside half the range, 1/2 at three quarters (raised cosine), -> 0 at the range.
    np.testing.assert_allclose(a[:2], 1.0)
    np.testing.assert_allclose(a[2], 0.5, atol=1e-12)
    assert 0.0 < a[3] < 1e-6
    assert a[4] == 0.0 and a[5] == 0.0
    # monotone non-increasing in distance
    dd = np.linspace(0.0, 11.0, 200)
    w = [adjacency(np.array([[0.0, 0.0], [x, 0.0]]), r, weight="distance")[0, 1] for x in dd]
    assert np.all(np.diff(w) <= 1e-15)


def test_adjacency_inner_fraction() -> None:
    p = np.array([[0.0, 0.0], [2.0, 0.0]])
    assert adjacency(p, 10.0, weight="distance", inner_fraction=0.0)[0, 1] < 1.0
    assert adjacency(p, 10.0, weight="distance", inner_fraction=0.3)[0, 1] == 1.0


@settings(max_examples=60, deadline=None, database=None)
@given(point_sets(), st.floats(0.5, 30.0), st.sampled_from(["binary", "distance"]))
def test_adjacency_symmetric_zero_diagonal_nonnegative(
    p: NDArray[np.float64], r: float, weight: str
) -> None:
    a = adjacency(p, r, weight=weight)  # type: ignore[arg-type]
    n = p.shape[0]
    assert a.shape == (n, n)
    np.testing.assert_array_equal(a, a.T)
    np.testing.assert_array_equal(np.diag(a), 0.0)
    assert np.all(a >= 0.0) and np.all(a <= 1.0)


@settings(max_examples=60, deadline=None, database=None)
@given(point_sets(), st.floats(0.5, 30.0), st.data())
def test_alive_masking_zeroes_rows_and_columns(
    p: NDArray[np.float64], r: float, data: st.DataObject
) -> None:
    n = p.shape[0]
    alive = data.draw(hnp.arrays(np.bool_, (n,)))
    full = adjacency(p, r)
    masked = adjacency(p, r, alive=alive)
    dead = ~alive
    assert np.all(masked[dead, :] == 0.0) and np.all(masked[:, dead] == 0.0)
    # Between alive robots nothing changes.
    np.testing.assert_array_equal(masked[np.ix_(alive, alive)], full[np.ix_(alive, alive)])


def test_dead_robots_may_have_nan_positions() -> None:
    p = np.array([[0.0, 0.0], [np.nan, np.nan], [1.0, 0.0]])
    alive = np.array([True, False, True])
    a = adjacency(p, 2.0, alive=alive)
    np.testing.assert_array_equal(a, [[0, 0, 1], [0, 0, 0], [1, 0, 0]])
    with pytest.raises(ValueError, match="finite"):
        adjacency(p, 2.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"positions": np.zeros((3, 2)), "comm_range": 0.0}, "comm_range"),
        ({"positions": np.zeros((3, 2)), "comm_range": np.inf}, "comm_range"),
        ({"positions": np.zeros(3), "comm_range": 1.0}, "shape"),
        ({"positions": np.zeros((3, 2)), "comm_range": 1.0, "alive": np.ones(2, bool)}, "alive"),
        ({"positions": np.zeros((3, 2)), "comm_range": 1.0, "alive": np.ones(3)}, "boolean"),
        ({"positions": np.zeros((3, 2)), "comm_range": 1.0, "weight": "gauss"}, "weight"),
        (
            {"positions": np.zeros((3, 2)), "comm_range": 1.0, "inner_fraction": 1.0},
            "inner_fraction",
        ),
    ],
)
def test_adjacency_rejects_bad_input(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        adjacency(**kwargs)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- Laplacian


def test_laplacian_hand_made() -> None:
    a = np.array([[0.0, 2.0, 0.0], [2.0, 0.0, 0.5], [0.0, 0.5, 0.0]])
    lap = laplacian(a)
    np.testing.assert_array_equal(lap, [[2.0, -2.0, 0.0], [-2.0, 2.5, -0.5], [0.0, -0.5, 0.5]])


@settings(max_examples=100, deadline=None, database=None)
@given(symmetric_adjacency())
def test_laplacian_rows_sum_to_zero_symmetric_psd(a: NDArray[np.float64]) -> None:
    lap = laplacian(a)
    np.testing.assert_allclose(lap.sum(axis=1), 0.0, atol=1e-12)
    np.testing.assert_array_equal(lap, lap.T)
    eig = np.linalg.eigvalsh(lap)
    assert eig.min() >= -1e-9 * max(1.0, float(np.abs(a).sum()))
    # l_ij = -a_ij off the diagonal, l_ii = Σ_j a_ij
    off = ~np.eye(a.shape[0], dtype=bool)
    np.testing.assert_array_equal(lap[off], -a[off])
    np.testing.assert_allclose(np.diag(lap), a.sum(axis=1))


def test_laplacian_directed_rows_sum_to_zero() -> None:
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    lap = laplacian(a)
    np.testing.assert_array_equal(lap.sum(axis=1), 0.0)


@pytest.mark.parametrize(
    ("a", "match"),
    [
        (np.zeros((2, 3)), "square"),
        (np.array([[0.0, -1.0], [-1.0, 0.0]]), ">= 0"),
        (np.array([[1.0, 1.0], [1.0, 0.0]]), "diagonal"),
        (np.array([[0.0, np.nan], [1.0, 0.0]]), "finite"),
    ],
)
def test_laplacian_rejects_bad_adjacency(a: NDArray[np.float64], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        laplacian(a)


# --------------------------------------------------------------------------- pinning


def test_pinning_matrix_and_pinned_laplacian_sign() -> None:
    a = np.array([[0.0, 1.0], [1.0, 0.0]])
    c = np.array([0.5, 0.0])
    np.testing.assert_array_equal(pinning_matrix(c), [[0.5, 0.0], [0.0, 0.0]])
    h = pinned_laplacian(a, c)
    # eq. (16): -k1 Σ a_ij (x̄_i - x̄_j) - k1 c_i0 x̄_i = -k1 [(L + C) x̄]_i
    np.testing.assert_array_equal(h, laplacian(a) + pinning_matrix(c))
    x_bar = np.array([0.3, -0.2])
    k1 = 2.0
    eq16 = np.array([-k1 * (a[i] @ (x_bar[i] - x_bar)) - k1 * c[i] * x_bar[i] for i in range(2)])
    np.testing.assert_allclose(-k1 * h @ x_bar, eq16)


def test_pinning_rejects_bad_gains() -> None:
    with pytest.raises(ValueError, match="c_i0"):
        pinning_matrix(np.array([1.0, -0.1]))
    with pytest.raises(ValueError, match="shape"):
        pinning_matrix(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="shape"):
        pinned_laplacian(np.zeros((2, 2)), np.zeros(3))


@settings(max_examples=100, deadline=None, database=None)
@given(symmetric_adjacency(), st.data())
def test_connected_to_leader_iff_pinned_laplacian_positive_definite(
    a: NDArray[np.float64], data: st.DataObject
) -> None:
    n = a.shape[0]
    c = data.draw(hnp.arrays(np.float64, (n,), elements=st.sampled_from([0.0, 0.5, 1.0])))
    # Keep weights away from tiny values so the eigenvalue test is well conditioned.
    a = np.where(a > 0.1, a, 0.0)
    h = pinned_laplacian(a, c)
    min_eig = float(np.linalg.eigvalsh(h).min())
    connected = is_connected_to_leader(a, c)
    if connected:
        assert min_eig > 1e-12
    else:
        assert min_eig < 1e-9


def test_reachability_hand_made_directed_chain() -> None:
    # 0 <- leader, 1 listens to 0, 2 listens to 1, 3 listens to nobody.
    a = np.zeros((4, 4))
    a[1, 0] = 1.0
    a[2, 1] = 1.0
    a[0, 3] = 1.0  # 0 listens to 3: does not help 3.
    c = np.array([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(reachable_from_leader(a, c), [True, True, True, False])
    assert not is_connected_to_leader(a, c)
    # Robot 3 lost: the rest is connected.
    alive = np.array([True, True, True, False])
    assert is_connected_to_leader(a, c, alive=alive)
    # Losing the relay 1 cuts 2 off.
    alive = np.array([True, False, True, True])
    np.testing.assert_array_equal(
        reachable_from_leader(a, c, alive=alive), [True, False, False, False]
    )
    # Direction matters: reversed edges, leader reaches only 0.
    np.testing.assert_array_equal(reachable_from_leader(a.T, c), [True, False, False, True])


def test_reachability_edge_cases() -> None:
    assert is_connected_to_leader(np.zeros((0, 0)), np.zeros(0))
    assert not is_connected_to_leader(np.zeros((2, 2)), np.zeros(2))
    assert is_connected_to_leader(np.zeros((2, 2)), np.ones(2))


# --------------------------------------------------------------------------- eq. (10)


@st.composite
def convex_mixes(draw: st.DrawFn) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    n = draw(st.integers(1, 6))
    m = draw(st.integers(1, 5))
    raw = draw(hnp.arrays(np.float64, (m,), elements=st.floats(0.01, 10.0, width=64)))
    etas = raw / raw.sum()
    laps = []
    for _ in range(m):
        w = draw(hnp.arrays(np.float64, (n, n), elements=st.floats(0.0, 3.0, width=64)))
        a = np.triu(w, k=1)
        laps.append(laplacian(a + a.T))
    return etas, laps


@settings(max_examples=100, deadline=None, database=None)
@given(convex_mixes())
def test_convex_laplacian_is_a_laplacian(
    mix: tuple[NDArray[np.float64], list[NDArray[np.float64]]],
) -> None:
    etas, laps = mix
    lap = convex_laplacian(etas, laps)
    np.testing.assert_allclose(lap, sum(e * lp for e, lp in zip(etas, laps, strict=True)))
    np.testing.assert_allclose(lap.sum(axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(lap, lap.T, atol=1e-12)
    assert np.linalg.eigvalsh(lap).min() >= -1e-9
    # Off-diagonal entries stay <= 0 and the result lies between the extreme entries.
    stack = np.stack(laps)
    assert np.all(lap <= stack.max(axis=0) + 1e-12)
    assert np.all(lap >= stack.min(axis=0) - 1e-12)
    # The same with a (m, N, N) array.
    np.testing.assert_array_equal(convex_laplacian(etas, stack), lap)


def test_convex_laplacian_single_term_is_identity() -> None:
    lap = laplacian(np.array([[0.0, 1.0], [1.0, 0.0]]))
    np.testing.assert_array_equal(convex_laplacian([1.0], [lap]), lap)


@pytest.mark.parametrize(
    ("etas", "n_mats", "match"),
    [
        ([0.5, 0.6], 2, "sum to 1"),
        ([1.0, 0.0], 2, "> 0"),
        ([1.5, -0.5], 2, "> 0"),
        ([], 0, "non-empty"),
        ([0.5, 0.5], 3, "2 weights"),
        ([np.nan, 1.0], 2, "finite"),
    ],
)
def test_convex_laplacian_rejects_bad_weights(etas: list[float], n_mats: int, match: str) -> None:
    mats = [np.zeros((2, 2))] * n_mats
    with pytest.raises(ValueError, match=match):
        convex_laplacian(etas, mats)


def test_convex_laplacian_rejects_mismatched_matrices() -> None:
    with pytest.raises(ValueError, match="square"):
        convex_laplacian([0.5, 0.5], [np.zeros((2, 2)), np.zeros((3, 3))])


# --------------------------------------------------------------------------- neighbours


def test_neighbours() -> None:
    a = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.0], [0.3, 0.0, 0.0]])
    assert neighbours(a, 0).tolist() == [2]
    assert neighbours(a, 1).tolist() == []
    assert neighbours(a, 0).dtype == np.int64
    with pytest.raises(ValueError, match="out of range"):
        neighbours(a, 3)


def test_edge_weights_one_row_of_the_adjacency_eq_9() -> None:
    """eq. (9): a robot's own a_ij(t) from its measured ranges, against values by hand."""
    pos = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 7.0], [12.0, 0.0], [0.0, -10.0]])
    d = np.linalg.norm(pos[1:] - pos[0], axis=1)  # 3, 7, 12, 10 m; range 10 m
    # binary: 1 within range (10 m included), 0 beyond
    np.testing.assert_array_equal(edge_weights(d, 10.0, "binary"), [1.0, 1.0, 0.0, 1.0])
    # distance: 1 up to r0 = 5 m; at 7 m s = (7 - 5) / (10 - 5) = 0.4 and
    # (1 + cos(0.4 π)) / 2 = (1 + 0.309017) / 2 = 0.654508; 0 at and beyond the range
    np.testing.assert_allclose(
        edge_weights(d, 10.0, "distance"), [1.0, 0.6545084971874737, 0.0, 0.0], atol=1e-12
    )
    # inner_fraction 0.2: r0 = 2 m; at 3 m s = 1/8, (1 + cos(π/8)) / 2 = 0.961940
    np.testing.assert_allclose(
        edge_weights(d[:1], 10.0, "distance", inner_fraction=0.2), [0.9619397662556434]
    )
    assert edge_weights(np.array([np.nan, np.inf]), 10.0, "binary").tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="unknown weight"):
        edge_weights(np.ones(1), 1.0, "x")  # type: ignore[arg-type]


def test_cap_total_weight_shrinks_only_above_the_cap() -> None:
    w = np.full(3, 0.25)
    np.testing.assert_array_equal(cap_total_weight(w, 0.75), w)  # 4 robots: untouched
    many = cap_total_weight(np.full(19, 0.25), 0.75)
    assert many.sum() == pytest.approx(0.75)
    np.testing.assert_allclose(many, 0.75 / 19)
    assert cap_total_weight(np.zeros(0), 0.75).shape == (0,)
    with pytest.raises(ValueError, match="total"):
        cap_total_weight(w, -1.0)


def test_nearest_neighbours_keeps_the_k_nearest_in_their_order() -> None:
    d = [5.0, 1.0, 3.0, 1.0, 9.0]
    assert nearest_neighbours(d, 0).tolist() == [0, 1, 2, 3, 4]  # 0: no limit
    assert nearest_neighbours(d, 2).tolist() == [1, 3]
    assert nearest_neighbours(d, 3).tolist() == [1, 2, 3]
    assert nearest_neighbours(d, 9).tolist() == [0, 1, 2, 3, 4]
    assert nearest_neighbours([], 3).tolist() == []
    with pytest.raises(ValueError):
        nearest_neighbours(d, -1)
