"""UWB two-way ranging between robots' modules and to fixed anchors, vectorised.

Every robot carries two modules, A at body (0, +l0/2) and B at (0, -l0/2) (the layout of
Fig. 1 of the paper: baseline l0, centre D). Every h, each module ranges every module of
every robot within ``uwb.max_range_m`` (the pairs come from a KD-tree, so the cost grows
about linearly in N) and every anchor within it. One two-way exchange gives one measured
distance, shared by both robots of a pair: these are the ranges a, b of eqs. (1)-(7).

Error model of one range with true module distance d (:func:`corrupt`)::

    r = | d + ε + b |,  ε ~ N(0, σ²),  b ~ Exp(nlos_bias_m) if NLOS else 0

NLOS with probability ``nlos_probability``, and always when the line of sight crosses an
obstacle (``obstacle_nlos``); with probability ``outlier_probability`` r is replaced by a
uniform draw in [0, max_range_m]; with probability ``dropout_probability``, or when
d > max_range_m, there is no measurement (NaN).

Link blockage (:class:`LinkBlockage`): a body between two robots (a person walking by or
standing, another robot) makes all four module ranges of the pair NLOS at once, for as
long as it stays. Each link is a two-state Markov chain, blocked ``blockage_fraction`` of
the time in episodes of mean length ``blockage_mean_s``: the time-correlated NLOS that
independent per-range draws cannot give.

NLOS flag (:func:`nlos_flags`): a DW1000-class chip reports the first-path and total
receive power; a large gap between them marks a likely NLOS range (Decawave APS006 Part
3). The test is imperfect: a truly NLOS range is flagged with probability
``nlos_detection_probability``, a line-of-sight one with ``nlos_false_alarm_probability``.

Pure: arrays, parameters and an ``np.random.Generator`` in, arrays out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from protocol.robot import MODULE_A, module_offsets
from protocol.scenario import UwbSpec
from sim.obstacles import Obstacles, expand

__all__ = [
    "AnchorRanges",
    "LinkBlockage",
    "RobotRanges",
    "bernoulli",
    "corrupt",
    "corrupt_flagged",
    "gaussian",
    "nlos_flags",
    "range_anchors",
    "range_robots",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: sign of each module's offset along the robot's left axis: A = +l0/2, B = -l0/2
MODULE_SIGN = np.array([1.0, -1.0])


def bernoulli(rng: np.random.Generator, n: int, prob: float) -> IntArray:
    """Indices in ``range(n)`` where an event of probability ``prob`` happens.

    For small ``prob`` the gaps between events are drawn (geometric), so the cost follows
    the number of events, not ``n``; the events are independent Bernoulli trials either way.
    """
    if prob <= 0.0 or n == 0:
        return np.zeros(0, dtype=np.int64)
    if prob >= 1.0:
        return np.arange(n, dtype=np.int64)
    if prob > 0.05:
        return np.flatnonzero(rng.random(n) < prob).astype(np.int64)
    mean = n * prob
    chunks: list[IntArray] = []
    last = -1
    while last < n - 1:
        gaps = rng.geometric(prob, size=int(mean + 6.0 * math.sqrt(mean) + 16))
        pos = last + np.cumsum(gaps)
        chunks.append(pos)
        last = int(pos[-1])
    out = np.concatenate(chunks)
    return out[out < n].astype(np.int64)


def gaussian(rng: np.random.Generator, n: int) -> NDArray[np.float32]:
    """``n`` standard normal draws, by the Box-Muller transform in float32.

    Exact Gaussian in distribution up to float32 resolution: the uniforms have 24 bits, so
    draws are bounded by ±5.8 (a tail of probability 8e-9 is cut). About three times
    faster than ``rng.standard_normal`` here (vectorised float32 log, sin and cos), which
    matters at ~10⁶ ranges per frame.
    """
    m = (n + 1) // 2
    u = rng.random(2 * m, dtype=np.float32)
    u1, u2 = u[:m], u[m:]
    np.subtract(np.float32(1.0), u1, out=u1)  # (0, 1]: log is finite
    np.log(u1, out=u1)
    u1 *= np.float32(-2.0)
    np.sqrt(u1, out=u1)
    u2 *= np.float32(2.0 * np.pi)
    out = np.empty(2 * m, dtype=np.float32)
    np.multiply(u1, np.cos(u2), out=out[:m])
    np.multiply(u1, np.sin(u2), out=out[m:])
    return out[:n]


def corrupt(
    true_r: FloatArray,
    spec: UwbSpec,
    rng: np.random.Generator,
    nlos: BoolArray | None = None,
) -> FloatArray:
    """Measured ranges from true module distances (the error model of this module).

    See :func:`corrupt_flagged`, which also says which ranges were NLOS.
    """
    return corrupt_flagged(true_r, spec, rng, nlos)[0]


def corrupt_flagged(
    true_r: FloatArray,
    spec: UwbSpec,
    rng: np.random.Generator,
    nlos: BoolArray | None = None,
) -> tuple[FloatArray, IntArray]:
    """Measured ranges from true module distances, and the indices of the NLOS ones.

    Parameters
    ----------
    true_r : (R,) [m]
    spec : UwbSpec
    rng : np.random.Generator
    nlos : (R,) bool, optional
        Ranges whose line of sight crosses an obstacle: always biased.

    Returns
    -------
    ranges : (R,) [m]
        NaN where nothing was measured (dropout, beyond ``max_range_m``).
    nlos : (B,) int
        Indices of the ranges that got an NLOS bias (before outliers and dropouts).
    """
    n = true_r.shape[0]
    r = gaussian(rng, n).astype(np.float64)
    r *= spec.sigma_m
    r += true_r  # float32 geometry is exact to ~1e-5 m: far below any σ
    biased = bernoulli(rng, n, spec.nlos_probability)
    if nlos is not None:
        mask = nlos.copy()
        mask[biased] = True
        biased = np.flatnonzero(mask)
    if biased.shape[0]:
        r[biased] += rng.exponential(spec.nlos_bias_m, size=biased.shape[0])
    out = bernoulli(rng, n, spec.outlier_probability)
    if out.shape[0]:
        r[out] = rng.uniform(0.0, spec.max_range_m, size=out.shape[0])
    np.abs(r, out=r)  # a two-way range is never negative
    np.copyto(r, np.nan, where=true_r > spec.max_range_m)
    r[bernoulli(rng, n, spec.dropout_probability)] = np.nan
    return r, biased


def nlos_flags(
    n: int, biased: IntArray, spec: UwbSpec, rng: np.random.Generator
) -> BoolArray | None:
    """The chip's NLOS flag for ``n`` ranges, of which ``biased`` are truly NLOS.

    Parameters
    ----------
    n : int
    biased : (B,) int
        Indices of the truly NLOS ranges (:func:`corrupt_flagged`).
    spec : UwbSpec
    rng : np.random.Generator

    Returns
    -------
    (n,) bool or None
        None when the model can flag nothing (both probabilities 0): no draw is made,
        so scenarios without the flag keep their random stream.

    Notes
    -----
    The first-path power test of Decawave APS006 Part 3 (receive minus first-path power
    above about 6 dB: likely NLOS), modelled as a detector with a detection and a false
    alarm probability (docs/scenario.md gives the figures and their sources).
    """
    pd, pf = spec.nlos_detection_probability, spec.nlos_false_alarm_probability
    if pd <= 0.0 and pf <= 0.0:
        return None
    flags = np.zeros(n, dtype=bool)
    flags[bernoulli(rng, n, pf)] = True
    truly = np.zeros(n, dtype=bool)
    truly[biased] = True
    flags[truly] = False
    flags[biased[rng.random(biased.shape[0]) < pd]] = True
    return flags


class LinkBlockage:
    """Which robot-robot links a body blocks, frame by frame.

    Parameters
    ----------
    spec : UwbSpec
        ``blockage_fraction`` f and ``blockage_mean_s`` T.
    period_s : float [s]
        Frame period h.

    Notes
    -----
    Per link, a two-state Markov chain stepped once per frame: a blocked link clears with
    probability ``q = 1 - exp(-h / T)`` (episodes of mean length about T), a clear one
    blocks with ``p = q f / (1 - f)``, so that the stationary blocked share is
    ``p / (p + q) = f``. A link is stepped only in frames where its robots range each
    other. Only the blocked links are stored (keys ``i * n + j``, i < j). With f = 0 no
    random number is drawn, so scenarios without blockage keep their random stream.
    """

    def __init__(self, spec: UwbSpec, period_s: float) -> None:
        f = spec.blockage_fraction
        self.leave = -math.expm1(-period_s / spec.blockage_mean_s)
        self.enter = self.leave * f / (1.0 - f)
        self._blocked: IntArray = np.zeros(0, dtype=np.int64)

    def step(self, keys: IntArray, rng: np.random.Generator) -> BoolArray:
        """Advance the links ``keys`` by one frame; return which are blocked now.

        Parameters
        ----------
        keys : (P,) int
            This frame's ranging pairs, ``i * n + j``.
        rng : np.random.Generator

        Returns
        -------
        (P,) bool
        """
        if self.enter <= 0.0 or keys.shape[0] == 0:
            return np.zeros(keys.shape[0], dtype=bool)
        was = np.isin(keys, self._blocked, assume_unique=True)
        u = rng.random(keys.shape[0])
        now = np.where(was, u >= self.leave, u < self.enter)
        # Links not ranged this frame keep their state.
        kept = self._blocked[~np.isin(self._blocked, keys, assume_unique=True)]
        self._blocked = np.union1d(kept, keys[now])
        return now


@dataclass(frozen=True)
class RobotRanges:
    """Ranges between robot pairs, each pair once (module-major, contiguous per module pair).

    ``ranges[a, b, k]`` is the distance module ``a`` of robot ``i[k]`` and module ``b``
    of robot ``j[k]`` measured (0 = A, 1 = B), NaN if none; ``nlos[a, b, k]`` marks a
    line of sight through an obstacle; ``flagged[a, b, k]`` is the chip's NLOS flag
    (:func:`nlos_flags`; None: the model flags nothing).
    """

    i: IntArray  #: (P,)
    j: IntArray  #: (P,)
    ranges: FloatArray  #: (2, 2, P) [m]
    nlos: BoolArray  #: (2, 2, P)
    flagged: BoolArray | None = None  #: (2, 2, P)


@dataclass(frozen=True)
class AnchorRanges:
    """Ranges from robots' modules to anchors, one row per (robot, anchor), sorted by robot.

    ``ranges[k, m]`` is what module ``m`` of robot ``robot[k]`` measured to anchor
    ``anchor[k]``, NaN if nothing.
    """

    robot: IntArray  #: (Q,)
    anchor: IntArray  #: (Q,)
    ranges: FloatArray  #: (Q, 2) [m]
    nlos: BoolArray  #: (Q, 2)


def _near_obstacles(
    p: FloatArray, obstacles: Obstacles, reach: float, tree: cKDTree | None = None
) -> tuple[IntArray, IntArray]:
    """CSR of obstacles near each robot: robot i's are ``obs[off[i]:off[i+1]]``."""
    ri, oi = obstacles.near(p, reach, tree)
    off = np.zeros(p.shape[0] + 1, dtype=np.int64)
    np.cumsum(np.bincount(ri, minlength=p.shape[0]), out=off[1:])
    return off, oi


def _segment_candidates(
    start: IntArray,
    end: IntArray | None,
    p: FloatArray,
    near_off: IntArray,
    near_obs: IntArray,
    obstacles: Obstacles,
    slack: float,
    end_xy: FloatArray | None = None,
) -> tuple[IntArray, IntArray]:
    """(segment, obstacle) candidates for centre segments ``p[start]`` → ``p[end]``.

    The end is a robot (``end``) or a fixed point (``end_xy``, (S, 2)). An obstacle is a
    candidate if it is near the start robot and its bounding circle, grown by ``slack``,
    comes closer to the centre segment than its radius: every module segment lies within
    ``slack`` of the centre segment. With robots at both ends, the obstacle must be near
    both, so pairs where either robot has no obstacle near are skipped at once.
    """
    count = near_off[1:] - near_off[:-1]
    n_start = count[start]
    if end is not None:
        sel = np.flatnonzero((n_start > 0) & (count[end] > 0))
    else:
        sel = np.flatnonzero(n_start > 0)
    if sel.shape[0] == 0:
        return sel, sel
    if int(n_start[sel].max()) == 1:  # the usual case: one obstacle near, no expansion
        seg = sel
        s = start[seg]
        obs = near_obs[near_off[s]]
    else:
        owner, rank = expand(n_start[sel])
        seg = sel[owner]
        s = start[seg]
        obs = near_obs[near_off[s] + rank]
    # float32: a conservative broad phase (the exact test follows), twice as fast.
    p32 = p.astype(np.float32)
    ax, ay = p32[s, 0], p32[s, 1]
    if end is not None:
        e = end[seg]
        dx, dy = p32[e, 0] - ax, p32[e, 1] - ay
    else:
        assert end_xy is not None
        dx = end_xy[seg, 0].astype(np.float32) - ax
        dy = end_xy[seg, 1].astype(np.float32) - ay
    c32 = obstacles.center.astype(np.float32)
    fx, fy = ax - c32[obs, 0], ay - c32[obs, 1]
    dd = np.maximum(dx * dx + dy * dy, np.float32(1e-12))
    t = np.clip(-(fx * dx + fy * dy) / dd, np.float32(0.0), np.float32(1.0))
    fx += t * dx
    fy += t * dy
    reach = (obstacles.radius[obs] + slack + 1e-3).astype(np.float32)
    keep = fx * fx + fy * fy < reach * reach
    return seg[keep], obs[keep]


def range_robots(
    p: FloatArray,
    heading: FloatArray,
    active: IntArray,
    spec: UwbSpec,
    rng: np.random.Generator,
    obstacles: Obstacles | None = None,
    near: tuple[IntArray, IntArray] | None = None,
    tree: cKDTree | None = None,
    blockage: LinkBlockage | None = None,
) -> RobotRanges:
    """Two-way ranges between the modules of every pair of active robots within range.

    Parameters
    ----------
    p : (N, 2) [m, world]
    heading : (N,) [rad, world]
    active : (A,) int
        Robots that range (lost ones do not).
    spec : UwbSpec
    rng : np.random.Generator
    obstacles : Obstacles, optional
        With ``spec.obstacle_nlos``, a line of sight through one makes the range NLOS.
    near : (off, obs), optional
        CSR of obstacles near each robot (see :func:`near_obstacles`); computed if None.
    tree : cKDTree, optional
        KD-tree of ``p[active]``; built if None.
    blockage : LinkBlockage, optional
        Stepped once here; a blocked pair's four module ranges are NLOS.

    Returns
    -------
    RobotRanges
    """
    if tree is None:
        tree = cKDTree(p[active])
    pairs = tree.query_pairs(spec.max_range_m, output_type="ndarray")
    if active.shape[0] == p.shape[0]:  # nobody lost: local index = robot id
        pi, pj = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    else:
        pi, pj = active[pairs[:, 0]].astype(np.int64), active[pairs[:, 1]].astype(np.int64)
    npair = pi.shape[0]
    # Module A's offset from the centre; B's is its negative (MODULE_SIGN).
    ox, oy = module_offsets(heading, spec.baseline_m)[:, MODULE_A].T
    # Module coordinates, (2 modules, N), in float32: twice as fast, and exact to ~1e-5 m
    # over a 100 m arena, far below any range noise.
    mx = np.stack([p[:, 0] + ox, p[:, 0] - ox]).astype(np.float32)
    my = np.stack([p[:, 1] + oy, p[:, 1] - oy]).astype(np.float32)
    true = np.empty((2, 2, npair), dtype=np.float32)
    tmp = np.empty(npair, dtype=np.float32)
    for a in range(2):
        ax, ay = mx[a][pi], my[a][pi]
        for b in range(2):
            o = true[a, b]
            np.subtract(mx[b][pj], ax, out=o)
            np.multiply(o, o, out=o)
            np.subtract(my[b][pj], ay, out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            o += tmp
            np.sqrt(o, out=o)

    nlos = np.zeros(4 * npair, dtype=bool)
    if obstacles is not None and len(obstacles) and spec.obstacle_nlos and npair:
        if near is None:
            near = near_obstacles(p, obstacles, spec)
        seg, obs = _segment_candidates(
            pi, pj, p, near[0], near[1], obstacles, 0.5 * spec.baseline_m
        )
        if seg.shape[0]:
            # The four module segments (a, b) of every candidate pair, module-major.
            k = seg.shape[0]
            ia, jb = np.repeat([0, 0, 1, 1], k), np.repeat([0, 1, 0, 1], k)
            i4, j4, s4 = np.tile(pi[seg], 4), np.tile(pj[seg], 4), np.tile(seg, 4)
            sa, sb = MODULE_SIGN[ia], MODULE_SIGN[jb]
            start = np.stack([p[i4, 0] + sa * ox[i4], p[i4, 1] + sa * oy[i4]], axis=1)
            end = np.stack([p[j4, 0] + sb * ox[j4], p[j4, 1] + sb * oy[j4]], axis=1)
            hit = obstacles.blocked(start, end, np.arange(4 * k), np.tile(obs, 4))
            nlos[((2 * ia + jb) * npair + s4)[hit]] = True
    if blockage is not None:
        nlos.reshape(4, npair)[:, blockage.step(pi * p.shape[0] + pj, rng)] = True
    meas, biased = corrupt_flagged(true.reshape(-1), spec, rng, nlos if nlos.any() else None)
    flags = nlos_flags(meas.shape[0], biased, spec, rng)
    return RobotRanges(
        pi,
        pj,
        meas.reshape(2, 2, npair),
        nlos.reshape(2, 2, npair),
        None if flags is None else flags.reshape(2, 2, npair),
    )


def near_obstacles(
    p: FloatArray, obstacles: Obstacles, spec: UwbSpec, tree: cKDTree | None = None
) -> tuple[IntArray, IntArray]:
    """Obstacles that may block a range of each robot: CSR ``(off (N+1,), obs)``.

    A module segment of robot i is at most ``max_range_m + l0`` long and starts within
    l0/2 of p_i, so only obstacles within ``max_range_m + 1.5 l0`` of p_i can cross it.
    """
    return _near_obstacles(p, obstacles, spec.max_range_m + 1.5 * spec.baseline_m, tree)


def range_anchors(
    p: FloatArray,
    heading: FloatArray,
    active: IntArray,
    anchors: FloatArray,
    anchor_tree: cKDTree | None,
    spec: UwbSpec,
    rng: np.random.Generator,
    obstacles: Obstacles | None = None,
    near: tuple[IntArray, IntArray] | None = None,
    tree: cKDTree | None = None,
) -> AnchorRanges:
    """Ranges from every active robot's two modules to every anchor within range.

    Parameters
    ----------
    p : (N, 2) [m, world]
    heading : (N,) [rad, world]
    active : (A,) int
    anchors : (M, 2) [m, world]
    anchor_tree : cKDTree of ``anchors`` (None when there are none)
    spec, rng, obstacles, near, tree
        As for :func:`range_robots`.

    Returns
    -------
    AnchorRanges
    """
    empty_i = np.zeros(0, dtype=np.int64)
    if anchor_tree is None or active.shape[0] == 0:
        return AnchorRanges(empty_i, empty_i, np.zeros((0, 2)), np.zeros((0, 2), dtype=bool))
    if tree is None:
        tree = cKDTree(p[active])
    reach = spec.max_range_m + 0.5 * spec.baseline_m
    if anchors.shape[0] * active.shape[0] <= 4096:
        ri = np.repeat(np.arange(active.shape[0]), anchors.shape[0])
        ai = np.tile(np.arange(anchors.shape[0]), active.shape[0])
    else:
        sdm = tree.sparse_distance_matrix(anchor_tree, reach, output_type="ndarray")
        order = np.argsort(sdm["i"], kind="stable")
        ri, ai = sdm["i"][order].astype(np.int64), sdm["j"][order].astype(np.int64)
    robot = active[ri].astype(np.int64)
    ox, oy = module_offsets(heading[robot], spec.baseline_m)[:, MODULE_A].T
    dx = anchors[ai, 0] - p[robot, 0]
    dy = anchors[ai, 1] - p[robot, 1]
    true = np.empty((robot.shape[0], 2))
    true[:, 0] = np.sqrt((dx - ox) ** 2 + (dy - oy) ** 2)
    true[:, 1] = np.sqrt((dx + ox) ** 2 + (dy + oy) ** 2)
    nlos = np.zeros(2 * robot.shape[0], dtype=bool)
    if obstacles is not None and len(obstacles) and spec.obstacle_nlos and robot.shape[0]:
        if near is None:
            near = near_obstacles(p, obstacles, spec)
        seg, obs = _segment_candidates(
            robot, None, p, near[0], near[1], obstacles, 0.5 * spec.baseline_m, anchors[ai]
        )
        if seg.shape[0]:
            s2 = np.repeat(seg, 2)
            sg = np.tile(MODULE_SIGN, seg.shape[0])
            rx, ry = p[robot[s2], 0], p[robot[s2], 1]
            mx, my = module_offsets(heading[robot[s2]], spec.baseline_m)[:, MODULE_A].T
            a = np.stack([rx + sg * mx, ry + sg * my], axis=1)
            b = np.stack([anchors[ai[s2], 0], anchors[ai[s2], 1]], axis=1)
            hit = obstacles.blocked(a, b, np.arange(s2.shape[0]), np.repeat(obs, 2))
            flat = (2 * s2 + np.tile(np.arange(2), seg.shape[0]))[hit]
            nlos[flat] = True
    meas = corrupt(true.reshape(-1), spec, rng, nlos if nlos.any() else None)
    return AnchorRanges(robot, ai, meas.reshape(-1, 2), nlos.reshape(-1, 2))
