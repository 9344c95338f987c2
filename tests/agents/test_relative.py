"""Relative localisation: the two-module fix of eqs. (1)-(7) and the tracking filter."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

import agents.brain
from agents.brain import TRACK_MARGIN, Brain
from agents.relative import RelativeTrack, held_velocity_sigma, range_matrices, rotate
from agents.uwb import relative_fix
from protocol.messages import RobotRange, SensorFrame
from protocol.robot import module_offsets
from protocol.scenario import load_scenario, resize

L0 = 0.3
FloatArray = NDArray[np.float64]


def true_ranges(own: np.ndarray, psi_own: float, peer: np.ndarray, psi_peer: float) -> np.ndarray:
    """(2, 2) exact module-to-module ranges [own module, peer module], world geometry."""
    oi = module_offsets(psi_own, L0)
    oj = module_offsets(psi_peer, L0)
    return np.array(
        [[float(np.linalg.norm(own + oi[m] - peer - oj[n])) for n in range(2)] for m in range(2)]
    )


# Neighbours in front of, behind, and to either side of the observer's baseline, with
# baselines crossed and parallel; the observer itself turned.
CASES = [
    ((1.2, 0.3), 0.0, 0.4),
    ((-1.0, 0.5), 0.0, -0.3),
    ((0.2, 1.5), 0.0, 1.0),
    ((-0.6, -1.04), 0.0, 2.5),
    ((2.0, -1.0), 0.7, 0.0),
    ((-1.5, -0.2), -2.0, 3.0),
]


@pytest.mark.parametrize(("peer", "psi_own", "psi_peer"), CASES)
def test_fix_is_exact_at_zero_noise_on_both_sides(
    peer: tuple[float, float], psi_own: float, psi_peer: float
) -> None:
    own = np.array([0.3, -0.2])
    rel_world = np.asarray(peer) - own
    ranges = true_ranges(own, psi_own, np.asarray(peer), psi_peer)
    fix = relative_fix(ranges, L0, 0.0, peer_heading=psi_peer - psi_own)
    assert fix is not None
    body = rotate(rel_world, -psi_own)
    np.testing.assert_allclose(fix.position, body, atol=1e-9)
    assert fix.distance == pytest.approx(float(np.hypot(*body)), abs=1e-9)
    assert fix.bearing == pytest.approx(math.atan2(body[1], body[0]), abs=1e-9)
    assert fix.ranges_used == 4
    assert not fix.mirror_ambiguous


@pytest.mark.parametrize("front", [True, False])
def test_parallel_baselines_mirror_is_decided_by_the_prior(front: bool) -> None:
    # Same heading: the mirror image across the own baseline fits the ranges equally well.
    peer = np.array([1.2 if front else -1.2, 0.4])
    ranges = true_ranges(np.zeros(2), 0.0, peer, 0.0)
    alone = relative_fix(ranges, L0, 0.0, peer_heading=0.0)
    assert alone is not None and alone.mirror_ambiguous
    prior = peer + np.array([0.3, -0.2])  # a rough prediction on the right side
    fix = relative_fix(ranges, L0, 0.0, prior=prior, prior_sigma=0.5, peer_heading=0.0)
    assert fix is not None and not fix.mirror_ambiguous
    np.testing.assert_allclose(fix.position, peer, atol=1e-9)


def test_one_module_and_missing_ranges() -> None:
    peer, psi = np.array([1.0, 0.5]), 0.6
    ranges = true_ranges(np.zeros(2), 0.0, peer, psi)
    ranges[0, 1] = math.nan  # module B of the neighbour seen by only one own module
    fix = relative_fix(ranges, L0, 0.0, prior=peer, peer_heading=psi)
    assert fix is not None and fix.ranges_used == 2
    np.testing.assert_allclose(fix.position, peer, atol=1e-9)
    ranges[1, 0] = math.nan
    assert relative_fix(ranges, L0, 0.1) is None


def _monte_carlo(peer: np.ndarray, sigma: float, n: int = 3000) -> tuple[object, np.ndarray]:
    exact = true_ranges(np.zeros(2), 0.0, peer, 0.0)
    lin = relative_fix(exact, L0, sigma, prior=peer, prior_sigma=0.3, peer_heading=0.0)
    assert lin is not None
    rng = np.random.default_rng(7)
    rows = []
    for _ in range(n):
        f = relative_fix(
            exact + rng.normal(0.0, sigma, (2, 2)),
            L0,
            sigma,
            prior=peer,
            prior_sigma=0.3,
            peer_heading=0.0,
        )
        assert f is not None
        turn = (f.bearing - lin.bearing + math.pi) % (2.0 * math.pi) - math.pi
        rows.append((f.distance, turn, *f.measured))
    return lin, np.array(rows)


@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0, 80.0, 90.0, 150.0])
def test_measured_sigma_matches_monte_carlo_everywhere(angle: float) -> None:
    """What the filter fuses, (ρ, y), has the σ of eqs. (1)-(7)'s Jacobian, and no bias."""
    peer = 1.2 * np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))])
    lin, mc = _monte_carlo(peer, 0.1)
    sd = np.sqrt(np.diag(lin.measured_cov))  # type: ignore[attr-defined]
    np.testing.assert_allclose(sd, mc[:, 2:].std(axis=0), rtol=0.2)
    truth = np.array([1.2, peer[1]])
    assert np.all(np.abs(mc[:, 2:].mean(axis=0) - truth) < 3 * sd / math.sqrt(len(mc)) + 2e-3)


@pytest.mark.parametrize("peer", [(1.2, 0.0), (1.0, 0.6), (0.85, 0.85), (-2.0, 1.0)])
def test_fix_sigma_matches_monte_carlo(peer: tuple[float, float]) -> None:
    """Distance and bearing σ within 20% of Monte Carlo at σ = 0.1 m, up to 45° off broadside.

    Nearer the baseline's axis the bearing's spread saturates (|y| <= ρ clips it), and the
    first-order σ overstates it; the filter fuses (ρ, y) instead (test above).
    """
    p = np.asarray(peer)
    lin, mc = _monte_carlo(p, 0.1)
    assert lin.distance_sigma == pytest.approx(float(mc[:, 0].std()), rel=0.2)  # type: ignore[attr-defined]
    assert lin.bearing_sigma == pytest.approx(float(mc[:, 1].std()), rel=0.2)  # type: ignore[attr-defined]
    # Distance is well determined (four ranges), the bearing is not (baseline l0 = 0.3 m).
    assert lin.distance_sigma < 0.6 * 0.1  # type: ignore[attr-defined]
    assert lin.bearing_sigma * lin.distance > 2.0 * lin.distance_sigma  # type: ignore[attr-defined]


def test_range_matrices_collects_four_ranges_per_robot() -> None:
    rr = [
        RobotRange(module=m, peer=j, peer_module=n, range_m=1.0 + m + 2 * n + 10 * j)
        for j in (0, 2)
        for m in (0, 1)
        for n in (0, 1)
    ]
    rr.append(RobotRange(module=0, peer=1, peer_module=0, range_m=5.0))  # own echo: ignored
    rr.append(RobotRange(module=0, peer=9, peer_module=0, range_m=5.0))  # outside: ignored
    mats = range_matrices(rr, robots=3, own=1)
    assert sorted(mats) == [0, 2]
    np.testing.assert_allclose(mats[2], [[21.0, 23.0], [22.0, 24.0]])


def test_track_stays_bounded_while_the_leader_is_silent() -> None:
    """Leader's broadcasts held for 10 s: the track runs on fixes and a stale v̄_0."""
    rng = np.random.default_rng(3)
    h, sigma = 0.1, 0.1
    own, lead = np.array([-0.6, 1.04]), np.zeros(2)
    psi = math.atan2(*(lead - own)[::-1])  # facing the leader
    track = RelativeTrack(
        lead - own + np.array([0.2, -0.2]), 0.5, velocity_sigma=0.03, gate_sigmas=4.0
    )
    errors = []
    held_dev = np.zeros(2)
    for k in range(400):
        t = k * h
        # Leader on a 4 m circle at 0.2 m/s, off its reference velocity by up to 0.03 m/s
        # (eq. (15): it broadcasts v̄_0, the deviation); the follower tracks the reference.
        v_ref = 0.2 * np.array([-math.sin(0.05 * t), math.cos(0.05 * t)])
        dev = 0.03 * np.array([math.sin(0.3 * t), math.cos(0.2 * t)])
        lead = lead + h * (v_ref + dev)
        own = own + h * v_ref
        if not 100 <= k < 200:  # 10 s without a broadcast: v̄_0 held, going stale
            held_dev, held_t = dev, t
        track.predict(v_ref + held_dev - v_ref, h, held_velocity_sigma(0.03, t - held_t))
        ranges = true_ranges(own, psi, lead, 0.0) + rng.normal(0.0, sigma, (2, 2))
        fix = relative_fix(
            ranges,
            L0,
            sigma,
            prior=rotate(track.r, -psi),
            prior_sigma=track.sigma_position,
            peer_heading=-psi,
        )
        assert fix is not None
        track.update(fix, psi)
        errors.append(float(np.hypot(*(track.r - (lead - own)))))
    err = np.array(errors)
    assert track.rejected < 10
    assert np.sqrt(np.mean(err[50:100] ** 2)) < 0.08  # broadcasts fresh
    assert err[100:200].max() < 0.25  # held for 10 s: bounded
    assert np.sqrt(np.mean(err[100:200] ** 2)) < 0.12
    assert track.sigma_position < 0.15


def test_followers_steer_by_their_own_fixes_without_anchors(loop: Any, scen: Any) -> None:
    """Fig. 1-2 in the loop: followers range no anchor, fix and track their neighbours."""
    sc = scen(localisation={"followers": "relative"})
    off = np.array(sc.formation.offsets[: sc.robots])
    facing = [0.0, *(math.atan2(*(off[0] - o)[::-1]) for o in off[1:])]
    lp = loop(sc, seed=2, headings=facing)
    shape = []
    fixed = np.zeros((sc.robots, sc.robots))  # frames in which i fixed j
    all_four = np.zeros(sc.robots)  # frames in which i's leader fix used both modules' ranges
    for _ in range(400):
        lp.step()
        for b in lp.brains[1:]:
            fixed[b.robot, list(b.fixes)] += 1
            if 0 in b.fixes:
                assert b.fixes[0].ranges_used in (2, 4)  # one module pair, or both
                all_four[b.robot] += b.fixes[0].ranges_used == 4
        if lp.t > 10.0:
            shape.append(lp.shape_errors())
    rmse = np.sqrt(np.mean(np.square(shape), axis=0))
    assert rmse[1:].max() < 0.1
    assert lp.broadcasts.sum() < 0.1 * 400 * sc.robots
    # The sim drops 5 % of the exchanges and a body blocks each link 5 % of the time
    # (its flagged ranges are left out): every neighbour is still fixed most of the time.
    others = ~np.eye(sc.robots, dtype=bool)
    assert fixed[1:][others[1:]].min() > 0.8 * 400
    # Dropped, outlying or NLOS-flagged ranges leave one module pair on some frames.
    assert all_four[1:].min() > 0.4 * 400
    for b in lp.brains[1:]:
        assert b.sources == ["robots", "odometry"]
        body = rotate(b.tracks[0].r, -lp.heading[b.robot])
        assert abs(math.atan2(body[1], body[0])) < 0.15  # the leader kept broadside
        assert b.tracks[0].updates > 300
    assert lp.brains[0].sources == ["anchors", "odometry", "lidar"]  # the sim scans always
    assert lp.brains[0].fixes == {}  # the leader tracks nobody


def test_scalar_module_fix_is_relative_position_checked() -> None:
    """The per-frame scalar form of eqs. (1)-(7) equals the library's vector form."""
    from paper_equations import relative_position_checked

    from agents.uwb import _module_fix

    rng = np.random.default_rng(11)
    a = rng.uniform(0.0, 3.0, 500)
    b = a + rng.uniform(-0.45, 0.45, 500)  # some beyond |a - b| <= l0: clamped
    ref = relative_position_checked(a, b, L0)
    for k in range(500):
        x, y, bad = _module_fix(float(a[k]), float(b[k]), L0)
        assert x == pytest.approx(abs(float(ref.x[k])), abs=1e-9)  # type: ignore[index]
        assert bad == pytest.approx(float(ref.inconsistency[k]), abs=1e-12)  # type: ignore[index]
        if not ref.clamped[k]:  # type: ignore[index]
            assert y == pytest.approx(float(ref.y[k]), abs=1e-9)  # type: ignore[index]


def test_formation_holds_while_the_leaders_broadcasts_are_withheld(loop: Any, scen: Any) -> None:
    """The leader silent for 10 s (its broadcasts dropped): followers keep steering on
    their fixes; the held v̄_0 goes stale, the tracks' error stays bounded."""
    sc = scen(localisation={"followers": "relative"})
    off = np.array(sc.formation.offsets[: sc.robots])
    facing = [0.0, *(math.atan2(*(off[0] - o)[::-1]) for o in off[1:])]
    lp = loop(sc, seed=4, headings=facing)
    track_err: list[float] = []
    shape: list[FloatArray] = []

    def silence(lp: Any) -> None:
        if 15.0 <= lp.t < 25.0:
            lp.pending = [m for m in lp.pending if m.robot != 0]
            for b in lp.brains[1:]:
                gap = lp.p[0] - lp.p[b.robot]
                track_err.append(float(np.hypot(*(b.tracks[0].r - gap))))
            shape.append(lp.shape_errors()[1:])

    lp.run(25.0, silence)
    assert len(track_err) == 100 * (sc.robots - 1)
    for b in lp.brains[1:]:  # the leader's last broadcast they hold is from before 15 s
        held = b.held_state(0, lp.k)
        assert held is not None and held.t < 15.0
    assert max(track_err) < 0.25
    assert float(np.sqrt(np.mean(np.square(shape)))) < 0.1
    assert all(b.tracks[0].rejected < 20 for b in lp.brains[1:])


def test_a_biased_leader_velocity_sample_does_not_drift_the_tracks(loop: Any, scen: Any) -> None:
    """Every leader broadcast's v̄_0 off by 0.03 m/s sideways (a noise sample of ~2.5 σ_v,
    held for seconds) while x̄_0 stays within its noise: the tracks predict with the
    soft-thresholded v̄_0, the reference's velocity, and do not dead-reckon the bias into
    their poorly observed bearing (0.03 m/s for 20 s would be 0.6 m)."""
    import msgspec

    sc = scen(localisation={"followers": "relative"})
    off = np.array(sc.formation.offsets[: sc.robots])
    facing = [0.0, *(math.atan2(*(off[0] - o)[::-1]) for o in off[1:])]
    lp = loop(sc, seed=4, headings=facing)
    track_err: list[float] = []

    def bias(lp: Any) -> None:
        lp.pending = [
            msgspec.structs.replace(m, v_bar=(m.v_bar[0], m.v_bar[1] + 0.03)) if m.robot == 0 else m
            for m in lp.pending
        ]
        if lp.t > 10.0:
            for b in lp.brains[1:]:
                gap = lp.p[0] - lp.p[b.robot]
                track_err.append(float(np.hypot(*(b.tracks[0].r - gap))))

    lp.run(30.0, bias)
    assert len(track_err) == 200 * (sc.robots - 1)
    assert max(track_err) < 0.1  # 0.07 m; dead-reckoning the held v̄_0: 0.30 m


@pytest.mark.parametrize("k", [0, 2])
def test_limited_neighbourhood_fixes_and_tracks_only_the_robots_read(
    loop: Any, scen: Any, k: int
) -> None:
    """With N_i(t) limited to the k nearest, a follower fixes, tracks and scores the leader
    and the TRACK_MARGIN k nearest candidates only (Brain._kept), every member of N_i(t)
    among them with a track of many fixes; without a limit, every ranged robot."""
    sc = scen(resize(load_scenario("circle"), 12), localisation={"followers": "relative"})
    sc = sc.with_overrides(control={"max_neighbours": k})
    seen: dict[int, set[int]] = {}

    class Spy(Brain):
        def _topology(self, frame: SensorFrame) -> Any:
            topo = super()._topology(frame)
            seen[self.robot] = {p.robot for p in topo.neighbours}
            return topo

    lp = loop(sc, seed=4)
    lp.brains = [Spy(sc, i) for i in range(sc.robots)]
    cap = 1 + TRACK_MARGIN * k if k else sc.robots - 1
    sizes = []
    for _ in range(80):
        lp.step()
        for b in lp.brains[1:]:
            assert 0 in b.tracks and 0 in b._fix_windows
            assert seen[b.robot] <= b.tracks.keys()  # N_i(t) is tracked ...
            # ... and little more: the 2k nearest, and for TRACK_HOLD_S those that were
            if k:
                used = b.tracks.keys() | b.fixes.keys() | b._fix_windows.keys()
                assert used <= b._kept_t.keys()
            sizes.append(len(b.tracks))
    # ties of the formation's distances (and noise) hold one or two more at times
    assert np.mean(sizes) <= (cap + 1 if k else cap) and max(sizes) <= cap + (3 if k else 0)
    for b in lp.brains[1:]:
        assert len(seen[b.robot]) == (k or sc.robots - 2)
        assert min(b.tracks[j].updates for j in seen[b.robot]) > 40  # long-kept tracks
        if not k:
            assert len(b.tracks) == sc.robots - 1
    rmse = np.sqrt(np.mean(np.square(lp.shape_errors()[1:])))
    assert rmse < 0.2


def test_a_fix_resolved_when_read_drives_the_loop_as_one_resolved_at_once(
    loop: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`measure_fix` leaves a fix's mirror, bearing and σ until they are read (the leader's
    and the l-l reference's fix quality, a restarting track), with the prior of the moment
    it was measured: resolving every fix at once must give the same run, to the bit."""
    sc = load_scenario("circle")  # relative followers

    def run() -> list[Any]:
        lp = loop(sc, seed=2)
        lp.run(15.0)
        fixes = {j: (f.xy, f.bearing_sigma) for j, f in lp.brains[1].fixes.items()}
        steps = [[(s.command.u, s.broadcast) for s in row] for row in lp.steps]
        return [steps, fixes, [b.mode_switches for b in lp.brains]]

    lazy = run()
    measure = agents.brain.measure_fix

    def eager(*args: Any, **kwargs: Any) -> Any:
        pending = measure(*args, **kwargs)
        if pending is not None:
            _ = pending.fix
        return pending

    monkeypatch.setattr(agents.brain, "measure_fix", eager)
    assert run() == lazy
    assert lazy[1] and sum(lazy[2]) > 0  # fixes were read, and the supervisor switched
