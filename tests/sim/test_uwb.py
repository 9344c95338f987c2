"""UWB ranging: the measured statistics match the configured error model."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from protocol.robot import module_offsets
from protocol.scenario import ObstacleSpec, Scenario, UwbSpec
from sim.obstacles import Obstacles
from sim.shell import sensor_frames
from sim.uwb import LinkBlockage, bernoulli, corrupt, gaussian, range_anchors, range_robots
from sim.world import World

N = 200_000  # samples per statistic: standard errors well below the tolerances


def scenario(**kw: object) -> Scenario:
    return msgspec.convert({"name": "t", **kw}, Scenario)


def test_noise_sigma_and_mean() -> None:
    rng = np.random.default_rng(1)
    spec = UwbSpec(sigma_m=0.1)
    r = corrupt(np.full(N, 5.0), spec, rng)
    err = r - 5.0
    se = 0.1 / math.sqrt(N)
    assert abs(err.mean()) < 5 * se
    # std of a sample std ≈ σ / sqrt(2N)
    assert abs(err.std() - 0.1) < 5 * 0.1 / math.sqrt(2 * N)
    # Gaussian shape: kurtosis 3 (its standard error is sqrt(24/N))
    assert abs(np.mean(err**4) / err.var() ** 2 - 3.0) < 5 * math.sqrt(24 / N)


@pytest.mark.parametrize("p_nlos", [0.3, 1.0])
def test_nlos_bias(p_nlos: float) -> None:
    rng = np.random.default_rng(2)
    spec = UwbSpec(sigma_m=0.05, nlos_probability=p_nlos, nlos_bias_m=0.4)
    err = corrupt(np.full(N, 5.0), spec, rng) - 5.0
    # Mixture mean p·b, variance σ² + p·b²(2 - p) (Exp(b): mean b, variance b²).
    var = 0.05**2 + p_nlos * 0.4**2 * (2 - p_nlos)
    assert abs(err.mean() - p_nlos * 0.4) < 5 * math.sqrt(var / N)
    assert err.mean() > 0  # NLOS is a positive bias
    if p_nlos == 1.0:
        assert abs(np.median(err) - 0.4 * math.log(2)) < 0.01


def test_dropout_and_outlier_rates() -> None:
    rng = np.random.default_rng(3)
    spec = UwbSpec(
        sigma_m=0.01, dropout_probability=0.1, outlier_probability=0.05, max_range_m=20.0
    )
    r = corrupt(np.full(N, 5.0), spec, rng)
    lost = np.isnan(r)
    assert abs(lost.mean() - 0.1) < 5 * math.sqrt(0.1 * 0.9 / N)
    far = np.abs(r[~lost] - 5.0) > 0.1  # outliers: uniform in [0, 20]: 99% of them far
    expect = 0.05 * (1 - 0.2 / 20.0)
    assert abs(far.mean() - expect) < 5 * math.sqrt(expect / N)
    assert np.all(r[~lost] >= 0.0) and np.all(r[~lost] <= 20.0 + 0.1)


def test_max_range() -> None:
    rng = np.random.default_rng(4)
    r = corrupt(np.array([1.0, 9.9, 10.1, 50.0]), UwbSpec(sigma_m=0.0, max_range_m=10.0), rng)
    assert r[0] == 1.0 and r[1] == pytest.approx(9.9)
    assert np.isnan(r[2]) and np.isnan(r[3])


@pytest.mark.parametrize("p", [0.0, 0.001, 0.03, 0.2, 1.0])
def test_bernoulli_rate(p: float) -> None:
    rng = np.random.default_rng(5)
    idx = bernoulli(rng, N, p)
    assert np.all(np.diff(idx) > 0) and (idx.size == 0 or (idx[0] >= 0 and idx[-1] < N))
    assert abs(idx.size / N - p) <= 5 * math.sqrt(p * (1 - p) / N) + 1e-12


def test_gaussian() -> None:
    z = gaussian(np.random.default_rng(6), N + 1).astype(np.float64)
    assert z.shape == (N + 1,)
    assert abs(z.mean()) < 5 / math.sqrt(N)
    assert abs(z.std() - 1.0) < 5 / math.sqrt(2 * N)
    assert abs(np.mean(np.abs(z) > 2.0) - 0.0455) < 0.003


def test_robot_ranges_are_module_distances() -> None:
    """Four module pairs per robot pair, at the geometry of Fig. 1, within range only."""
    p = np.array([[0.0, 0.0], [3.0, 0.0], [100.0, 0.0]])
    heading = np.array([0.0, math.pi / 2, 0.0])
    spec = UwbSpec(sigma_m=0.0, baseline_m=0.4, max_range_m=10.0)
    rr = range_robots(p, heading, np.arange(3), spec, np.random.default_rng(0))
    assert rr.i.tolist() == [0] and rr.j.tolist() == [1]
    # Robot 0 heading 0: A at (0, 0.2), B at (0, -0.2).
    # Robot 1 heading 90°: A at (2.8, 0), B at (3.2, 0).
    a0, b0 = np.array([0.0, 0.2]), np.array([0.0, -0.2])
    a1, b1 = np.array([2.8, 0.0]), np.array([3.2, 0.0])
    expect = [
        [np.linalg.norm(a0 - a1), np.linalg.norm(a0 - b1)],
        [np.linalg.norm(b0 - a1), np.linalg.norm(b0 - b1)],
    ]
    np.testing.assert_allclose(rr.ranges[:, :, 0], expect, atol=1e-5)


def test_anchor_ranges() -> None:
    p = np.array([[0.0, 0.0]])
    anchors = np.array([[4.0, 0.0], [0.0, 50.0]])
    from scipy.spatial import cKDTree

    spec = UwbSpec(sigma_m=0.0, baseline_m=0.3, max_range_m=10.0)
    ar = range_anchors(
        p, np.zeros(1), np.arange(1), anchors, cKDTree(anchors), spec, np.random.default_rng(0)
    )
    got = {(int(a), m): float(ar.ranges[k, m]) for k, a in enumerate(ar.anchor) for m in range(2)}
    assert got[(0, 0)] == pytest.approx(math.hypot(4.0, 0.15), abs=1e-9)
    assert got[(0, 1)] == pytest.approx(math.hypot(4.0, 0.15), abs=1e-9)
    assert all(math.isnan(got[(1, m)]) for m in range(2) if (1, m) in got)


def test_range_through_an_obstacle_is_nlos_biased() -> None:
    """A wall between two robots biases every range; a clear line of sight does not."""
    wall = ObstacleSpec(kind="polygon", points=[(1.9, -3.0), (2.1, -3.0), (2.1, 3.0), (1.9, 3.0)])
    post = ObstacleSpec(kind="circle", center=(0.0, 5.0), radius=0.5)
    obs = Obstacles([wall, post])
    p = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0], [0.0, 7.0], [-5.0, 0.0]])
    spec = UwbSpec(sigma_m=0.02, nlos_bias_m=0.5, max_range_m=30.0)
    rng = np.random.default_rng(7)
    errs: dict[tuple[int, int], list[float]] = {}
    blocked = {(0, 1), (0, 3), (1, 2), (1, 4), (2, 3)}  # through the wall or the post
    clear = {(0, 2), (0, 4), (1, 3), (2, 4), (3, 4)}
    exact = range_robots(p, np.zeros(5), np.arange(5), UwbSpec(sigma_m=0.0), rng)
    for _ in range(1000):
        rr = range_robots(p, np.zeros(5), np.arange(5), spec, rng, obs)
        for k, (i, j) in enumerate(zip(rr.i, rr.j, strict=True)):
            key = (int(min(i, j)), int(max(i, j)))
            assert bool(rr.nlos[:, :, k].all()) == (key in blocked), key
            assert bool(rr.nlos[:, :, k].any()) == (key in blocked), key
            errs.setdefault(key, []).extend((rr.ranges[:, :, k] - exact.ranges[:, :, k]).ravel())
    assert set(errs) == blocked | clear
    for key in blocked:  # Exp(0.5) bias: mean 0.5, 4000 samples → se 0.008
        assert abs(np.mean(errs[key]) - 0.5) < 0.04, key
    for key in clear:
        assert abs(np.mean(errs[key])) < 0.003, key


def test_world_sense_respects_dropout_and_offsets() -> None:
    sc = scenario(
        robots=30,
        formation={
            "offsets": [(float(i % 6), float(i // 6)) for i in range(30)],
            "initial_error_m": 0.0,
        },
        uwb={"sigma_m": 0.1, "dropout_probability": 0.2, "max_range_m": 30.0},
        arena={"anchors": [(-8.0, -8.0), (8.0, 8.0)]},
    )
    w = World(sc, np.random.default_rng(0))
    b = w.sense(0.0)
    assert b.robot.i.size == 30 * 29 // 2
    assert abs(np.isnan(b.robot.ranges).mean() - 0.2) < 0.03
    # Robot i's view: every other robot, symmetric values with its peers' views.
    mod, peer, peer_mod, r = b.robot_ranges_of(3)
    assert set(peer.tolist()) <= set(range(30)) - {3}
    m2, p2, pm2, r2 = b.robot_ranges_of(int(peer[0]))
    k = np.flatnonzero((p2 == 3) & (m2 == peer_mod[0]) & (pm2 == mod[0]))
    assert r2[k[0]] == r[0]  # one two-way exchange, shared
    # Robot 5's anchor view: its rows of the batch, both modules, NaN (dropouts) left out.
    mine = b.anchors.ranges[b.anchors.robot == 5]
    assert mine.shape == (2, 2)
    _, _, ar = b.anchor_ranges_of(5)
    np.testing.assert_array_equal(np.sort(ar), np.sort(mine[np.isfinite(mine)]))


def test_every_robots_view_from_one_pass_is_its_pairs_own_module_first() -> None:
    """SensorBatch.robot_views (one pass over all pairs) gives each robot, in its pairs'
    order, the four module ranges of each pair with its own module first, NaN left out:
    the per-robot definition, written out here in plain Python."""
    sc = scenario(
        robots=12,
        formation={"offsets": [(float(i % 4), float(i // 4)) for i in range(12)]},
        uwb={"sigma_m": 0.1, "dropout_probability": 0.3, "max_range_m": 2.5},
        arena={"anchors": [(-3.0, -3.0), (3.0, 3.0), (0.0, 5.0)]},
    )
    b = World(sc, np.random.default_rng(4)).sense(0.0)
    rr, npair = b.robot, b.robot.i.shape[0]
    for i in range(sc.robots):
        want = []
        for q in b.order[b.offsets[i] : b.offsets[i + 1]].tolist():
            k, fwd = (q, True) if q < npair else (q - npair, False)
            peer = int(rr.j[k] if fwd else rr.i[k])
            for own in (0, 1):
                for other in (0, 1):
                    r = float(rr.ranges[own, other, k] if fwd else rr.ranges[other, own, k])
                    if np.isfinite(r):
                        want.append((own, peer, other, r, False))
        got = list(zip(*(a.tolist() for a in b.robot_view_of(i)), strict=True))
        assert got == want, i
        amod, anc, ar = (a.tolist() for a in b.anchor_ranges_of(i))
        rows = np.flatnonzero(b.anchors.robot == i).tolist()
        awant = [
            (m, int(b.anchors.anchor[k]), float(b.anchors.ranges[k, m]))
            for k in rows
            for m in (0, 1)
            if np.isfinite(b.anchors.ranges[k, m])
        ]
        assert list(zip(amod, anc, ar, strict=True)) == awant, i
    assert b.robot_views.bounds[-1] == int(np.isfinite(rr.ranges).sum()) * 2


def test_views_of_a_world_with_every_robot_lost_are_empty() -> None:
    """No live robot, so no pair was ranged (a router restart loses every robot): the
    views and the frames built from them are empty, not an error."""
    sc = scenario(robots=3, formation={"offsets": [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]})
    w = World(sc, np.random.default_rng(0))
    for i in range(3):
        w.deactivate(i)
    b = w.sense(0.0)
    assert b.robot_views.bounds == [0, 0, 0, 0]
    assert all(len(a) == 0 for a in b.robot_view_of(1))
    assert sensor_frames(b, 0, []) == {}


def test_world_range_statistics_end_to_end() -> None:
    """Through World.sense: σ, NLOS bias and dropout rate of the delivered ranges."""
    sc = scenario(
        robots=2,
        formation={"offsets": [(0.0, 0.0), (3.0, 0.0)]},
        uwb={
            "sigma_m": 0.1,
            "nlos_probability": 0.2,
            "nlos_bias_m": 0.3,
            "dropout_probability": 0.1,
        },
    )
    w = World(sc, np.random.default_rng(11))
    mods = w.p[:, None, :] + module_offsets(w.heading, sc.uwb.baseline_m)
    true = np.linalg.norm(mods[0][:, None, :] - mods[1][None, :, :], axis=-1)  # (2, 2)
    frames = 4_000
    got = np.stack([w.sense(0.1 * k).robot.ranges[:, :, 0] for k in range(frames)])
    err = got - true
    lost = np.isnan(err)
    n = err.size
    assert abs(lost.mean() - 0.1) < 5 * math.sqrt(0.09 / n)
    e = err[~lost]
    var = 0.1**2 + 0.2 * 0.3**2 * (2 - 0.2)
    assert abs(e.mean() - 0.2 * 0.3) < 5 * math.sqrt(var / e.size)
    # The line-of-sight part: below the median the bias rarely matters; check σ robustly
    # on a run without NLOS.
    sc0 = sc.with_overrides(uwb=UwbSpec(sigma_m=0.1))
    w0 = World(sc0, np.random.default_rng(12))
    mods0 = w0.p[:, None, :] + module_offsets(w0.heading, 0.3)
    true0 = np.linalg.norm(mods0[0][:, None, :] - mods0[1][None, :, :], axis=-1)
    e0 = np.stack([w0.sense(0.0).robot.ranges[:, :, 0] for _ in range(frames)]) - true0
    assert abs(e0.std() - 0.1) < 5 * 0.1 / math.sqrt(2 * e0.size)
    assert abs(e0.mean()) < 5 * 0.1 / math.sqrt(e0.size)


def test_link_blockage_share_and_episode_length() -> None:
    """Stationary blocked share f and mean episode length T of the Markov chain."""
    h, f, T = 0.1, 0.05, 1.5
    blockage = LinkBlockage(UwbSpec(blockage_fraction=f, blockage_mean_s=T), h)
    rng = np.random.default_rng(3)
    keys = np.arange(200, dtype=np.int64)
    frames = np.array([blockage.step(keys, rng) for _ in range(3000)])  # (K, links)
    assert abs(frames.mean() - f) < 0.005
    starts = (frames[1:] & ~frames[:-1]).sum()
    mean_len_s = frames[1:].sum() / starts * h
    # Discrete episodes last 1/q frames on average, q = 1 - exp(-h/T).
    assert mean_len_s == pytest.approx(h / -math.expm1(-h / T), rel=0.1)


def test_link_blockage_makes_all_module_ranges_of_a_pair_nlos() -> None:
    p = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]])
    spec = UwbSpec(sigma_m=0.0, nlos_bias_m=0.5, blockage_fraction=0.5, blockage_mean_s=1.0)
    blockage = LinkBlockage(spec, 0.1)
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(20):
        rr = range_robots(p, np.zeros(4), np.arange(4), spec, rng, blockage=blockage)
        per_pair = rr.nlos.reshape(4, -1)
        assert (per_pair.all(axis=0) | ~per_pair.any(axis=0)).all()  # all four or none
        seen += int(per_pair.all(axis=0).sum())
    assert 0 < seen < 20 * 6


def test_no_blockage_draws_nothing() -> None:
    """Scenarios without blockage keep their random stream."""
    rng = np.random.default_rng(5)
    LinkBlockage(UwbSpec(), 0.1).step(np.arange(10, dtype=np.int64), rng)
    assert rng.random() == np.random.default_rng(5).random()
