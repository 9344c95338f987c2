"""Tests of agents.trigger: eqs. (12)-(14) of the paper and the guarded/dynamic variants."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from agents.formation import consensus_errors
from agents.trigger import (
    RULES,
    DynamicTrigger,
    Eq14Trigger,
    Firing,
    GuardedTrigger,
    PaperTrigger,
    PeriodicTrigger,
    Trigger,
    TriggerInput,
    delta_sigma,
    hold,
    hold_decay,
    make_trigger,
    resolve_deadband,
)
from protocol.scenario import ScenarioError, TriggerSpec, load_scenario

H = 0.1  # [s] frame period
NEVER = 1e9  # [s] a heartbeat longer than any test: none (the schema has no infinity)
DURATION = 600.0  # [s]
N_FRAMES = round(DURATION / H)
SIGMA_X = 0.05  # [m]
SIGMA_V = 0.02  # [m/s]

# --------------------------------------------------------------------------- helpers


def vec(*xs: float) -> NDArray[np.float64]:
    return np.array(xs, dtype=np.float64)


def inp(
    t: float,
    dx: Sequence[float] = (0.0, 0.0),
    dv: Sequence[float] = (0.0, 0.0),
    x: Sequence[float] = (0.0, 0.0),
    v: Sequence[float] = (0.0, 0.0),
    sx: float = 0.0,
    sv: float = 0.0,
    sdx: float = 0.0,
    sdv: float = 0.0,
) -> TriggerInput:
    return TriggerInput(t, vec(*dx), vec(*dv), vec(*x), vec(*v), sx, sv, sdx, sdv)


def noisy_signal(
    seed: int,
    n: int = N_FRAMES,
    h: float = H,
    step_at: int | None = None,
    step: Sequence[float] | NDArray[np.float64] = (0.0, 0.0),
    step_v: Sequence[float] | NDArray[np.float64] = (0.0, 0.0),
) -> list[TriggerInput]:
    """A robot holding formation: small true error plus Gaussian estimation noise.

    δ_x = 0.01 m + N(0, σ_x²) per axis, δ_v likewise with σ_v, state x̄ and v̄ the same.
    From frame ``step_at`` on, the state (and δ, by (deg + c) = 2) jumps by ``step``.
    """
    rng = np.random.default_rng(seed)
    true_x = np.array([0.01, -0.005])
    true_v = np.array([0.002, 0.0])
    dx = true_x + rng.normal(0.0, SIGMA_X, size=(n, 2))
    dv = true_v + rng.normal(0.0, SIGMA_V, size=(n, 2))
    x = true_x + rng.normal(0.0, SIGMA_X, size=(n, 2))
    v = true_v + rng.normal(0.0, SIGMA_V, size=(n, 2))
    if step_at is not None:
        x[step_at:] += np.asarray(step)
        dx[step_at:] += 2.0 * np.asarray(step)
        v[step_at:] += np.asarray(step_v)
        dv[step_at:] += 2.0 * np.asarray(step_v)
    return [TriggerInput(k * h, dx[k], dv[k], x[k], v[k], SIGMA_X, SIGMA_V) for k in range(n)]


def run(trigger: Trigger, inputs: Iterable[TriggerInput]) -> list[tuple[float, str]]:
    fired: list[tuple[float, str]] = []
    for i in inputs:
        f = trigger.decide(i)
        if f is not None:
            assert trigger.last is i
            fired.append((i.t, f.reason))
    return fired


def gaps(fired: list[tuple[float, str]]) -> NDArray[np.float64]:
    return np.diff(np.array([t for t, _ in fired]))


def assert_counts_add_up(trigger: Trigger, fired: list[tuple[float, str]]) -> None:
    assert sum(trigger.counts.values()) == len(fired)
    by_reason = Counter(r for _, r in fired)
    for reason, n in trigger.counts.items():
        assert by_reason.get(reason, 0) == n
    assert set(by_reason) <= set(trigger.counts)
    assert trigger.counts["first"] == 1


# --------------------------------------------------------------------------- noise: Zeno vs guarded


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_guarded_on_noise_is_sparse_bounded_and_heartbeats(seed: int) -> None:
    signal = noisy_signal(seed)
    paper = PaperTrigger(TriggerSpec(alpha=0.2, beta=0.2))
    guarded = GuardedTrigger(
        TriggerSpec(alpha=0.2, beta=0.2, deadband_sigmas=3.0, heartbeat_s=10.0), H, 0.0
    )
    fired_p = run(paper, signal)
    fired_g = run(guarded, signal)

    # The paper's rule chatters on noise (Zeno, bounded only by the frame period).
    assert len(fired_p) > 0.7 * N_FRAMES
    # The guarded rule fires far less on the same signal.
    assert len(fired_g) <= len(fired_p) / 5
    # Never twice within a frame period, never silent longer than the heartbeat
    # (including the tail of the run).
    g = gaps(fired_g)
    assert g.min() >= H - 1e-9
    assert g.max() <= 10.0 + 1e-9
    assert signal[-1].t - fired_g[-1][0] <= 10.0 + 1e-9
    assert fired_g[0] == (0.0, "first")
    assert_counts_add_up(paper, fired_p)
    assert_counts_add_up(guarded, fired_g)
    assert paper.frames == guarded.frames == N_FRAMES


def test_guarded_with_strong_deadband_only_heartbeats_on_exact_frames() -> None:
    # Time accumulated by repeated addition drifts (100 * 0.1 != 10.0): the epsilon in the
    # comparison must still catch the heartbeat on the 100th frame, not the 101st.
    rng = np.random.default_rng(5)
    g = GuardedTrigger(TriggerSpec(deadband_sigmas=50.0, heartbeat_s=10.0), H, 0.0)
    t = 0.0
    fired: list[tuple[float, str]] = []
    for k in range(3001):
        x = rng.normal(0.0, SIGMA_X, 2)
        f = g.decide(TriggerInput(t, x, x / 10, x, x / 10, SIGMA_X, SIGMA_V))
        if f is not None:
            fired.append((float(k), f.reason))
        t += H
    assert fired[0] == (0.0, "first")
    assert [k for k, _ in fired] == [float(100 * i) for i in range(31)]
    assert {r for _, r in fired[1:]} == {"heartbeat"}
    assert g.counts == {"first": 1, "threshold": 0, "heartbeat": 30}


@pytest.mark.parametrize("min_interval", [0.1, 0.5, 2.0])
def test_guarded_min_interval(min_interval: float) -> None:
    signal = noisy_signal(9, n=2000)
    g = GuardedTrigger(
        TriggerSpec(deadband_sigmas=0.0, alpha=0.0, beta=0.0, min_interval_s=min_interval), H, 0.0
    )
    fired = run(g, signal)
    assert gaps(fired).min() >= min_interval - 1e-9
    # With no dead-band at all it fires as often as it may: every min_interval.
    np.testing.assert_allclose(gaps(fired), min_interval, atol=1e-9)


def test_guarded_without_heartbeat_can_stay_silent() -> None:
    g = GuardedTrigger(TriggerSpec(heartbeat_s=NEVER), H, 0.0)
    fired = run(g, [inp(k * H) for k in range(1000)])
    assert fired == [(0.0, "first")]


# --------------------------------------------------------------------------- step changes


@pytest.mark.parametrize("seed", range(6))
def test_step_change_fires_guarded_at_that_frame(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    for _ in range(5):
        k_jump = int(rng.integers(50, 1500))
        direction = rng.normal(size=2)
        direction /= np.linalg.norm(direction)
        for min_interval in (0.0, H):
            signal = noisy_signal(seed, n=k_jump + 5, step_at=k_jump, step=10 * SIGMA_X * direction)
            g = GuardedTrigger(TriggerSpec(min_interval_s=min_interval), H, 0.0)
            for i in signal[:k_jump]:
                g.decide(i)
            f = g.decide(signal[k_jump])
            assert f == Firing("threshold")
            assert g.last is signal[k_jump]


def test_velocity_step_fires_guarded_and_dynamic() -> None:
    k = 700
    signal = noisy_signal(4, n=k + 1, step_at=k, step_v=(10 * SIGMA_V, 0.0))
    for trig in (GuardedTrigger(TriggerSpec(), H, 0.0), DynamicTrigger(TriggerSpec(), H, 0.0)):
        fired = run(trig, signal)
        assert fired[-1] == (signal[k].t, "threshold")


@pytest.mark.parametrize("seed", range(4))
def test_step_change_fires_dynamic_at_that_frame(seed: int) -> None:
    k_jump = 1234 + 17 * seed
    signal = noisy_signal(seed, n=k_jump + 1, step_at=k_jump, step=(0.0, -10 * SIGMA_X))
    d = DynamicTrigger(TriggerSpec(), H, 0.0)
    fired = run(d, signal)
    assert fired[-1] == (signal[k_jump].t, "threshold")


# --------------------------------------------------------------------------- the paper's rule


def test_paper_rule_exact_values() -> None:
    p = PaperTrigger(TriggerSpec(alpha=0.5, beta=0.5))
    assert p.margins(inp(0.0)) is None
    assert p.decide(inp(0.0, dx=(1.0, 0.0))) == Firing("first")
    # e = 0.4, α‖δ(t_k)‖ = 0.5: f_x = -0.1; δ_v unchanged at 0: f_v = 0, not > 0.
    i1 = inp(0.1, dx=(1.4, 0.0))
    m = p.margins(i1)
    assert m is not None
    assert m[0] == pytest.approx(-0.1) and m[1] == 0.0
    assert p.decide(i1) is None
    # e = 0.6 > 0.5: fires; δ(t_k) becomes 1.6.
    i2 = inp(0.2, dx=(1.6, 0.0))
    assert p.decide(i2) == Firing("threshold")
    assert p.last is i2
    # e = 0.8 = α‖δ(t_k)‖ exactly: f_x = 0, not > 0.
    i3 = inp(0.3, dx=(1.6, 0.8))
    m = p.margins(i3)
    assert m == (0.0, 0.0)
    assert p.decide(i3) is None
    # Just above: fires.
    assert p.decide(inp(0.4, dx=(1.6, 0.8000001))) == Firing("threshold")
    # δ_v(t_k) = 0: the threshold is zero and any change at all fires (Zeno).
    assert p.decide(inp(0.5, dx=(1.6, 0.8000001), dv=(0.0, 1e-12))) == Firing("threshold")
    assert p.counts == {"first": 1, "threshold": 3}
    assert p.frames == 6


def test_paper_rule_uses_delta_not_state() -> None:
    p = PaperTrigger(TriggerSpec(alpha=0.1, beta=0.1))
    p.decide(inp(0.0, dx=(1.0, 1.0), dv=(1.0, 1.0)))
    # The broadcast state moves a lot but δ does not: the paper's rule does not fire.
    assert p.decide(inp(0.1, dx=(1.0, 1.0), dv=(1.0, 1.0), x=(5.0, 5.0), v=(3.0, 0.0))) is None


def test_paper_rule_never_fires_again_on_a_constant_delta() -> None:
    p = PaperTrigger(TriggerSpec(alpha=0.2, beta=0.2))
    fired = run(p, [inp(k * H, dx=(0.3, 0.1), dv=(0.0, 0.0)) for k in range(500)])
    assert fired == [(0.0, "first")]


finite = st.floats(-10.0, 10.0, allow_nan=False, width=64)
pair = st.tuples(finite, finite)


@settings(max_examples=200, deadline=None, database=None)
@given(
    st.lists(st.tuples(pair, pair), min_size=1, max_size=40),
    st.floats(0.01, 2.0),
    st.floats(0.01, 2.0),
)
def test_paper_rule_fires_exactly_when_f_positive(
    seq: list[tuple[tuple[float, float], tuple[float, float]]], alpha: float, beta: float
) -> None:
    p = PaperTrigger(TriggerSpec(alpha=alpha, beta=beta))
    held: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    for k, (dx, dv) in enumerate(seq):
        i = inp(k * H, dx=dx, dv=dv)
        fired = p.decide(i)
        if held is None:
            assert fired == Firing("first")
        else:
            f_x = np.linalg.norm(i.delta_x - held[0]) - alpha * np.linalg.norm(held[0])
            f_v = np.linalg.norm(i.delta_v - held[1]) - beta * np.linalg.norm(held[1])
            expected = bool(f_x > 0 or f_v > 0)
            assert (fired is not None) == expected
            if fired is not None:
                assert fired.reason == "threshold"
        if fired is not None:
            held = (i.delta_x, i.delta_v)
    assert sum(p.counts.values()) == p.counts["first"] + p.counts["threshold"]


# --------------------------------------------------------------------------- eq14: (12)-(14) + ε


def test_delta_sigma_hand_computed() -> None:
    """σ_δ² = (Σa + c)² σ_i² + Σ a_j² σ_j² + c² σ_0² (eq. (11) is linear in the estimates)."""
    # gain 0.25 + 0.25 + 1 = 1.5: 0.15² + 0.05² + 0.025² + 0.05² = 0.028125
    got = delta_sigma(0.1, [0.25, 0.25], [0.2, 0.1], pinning=1.0, pin_sigma=0.05)
    assert got == pytest.approx(math.sqrt(0.028125), rel=1e-12)
    # The leader: pinned to its reference path (σ_0 = 0), no neighbours: c σ_i.
    assert delta_sigma(0.04, pinning=1.0) == pytest.approx(0.04)
    assert delta_sigma(0.0) == 0.0
    with pytest.raises(ValueError, match="2 weights but 1"):
        delta_sigma(0.1, [0.1, 0.2], [0.1])
    with pytest.raises(ValueError, match=">= 0"):
        delta_sigma(0.1, [-0.1], [0.1])
    with pytest.raises(ValueError, match="own_sigma"):
        delta_sigma(math.nan)


def test_delta_sigma_matches_the_spread_of_eq_11_on_sampled_estimates() -> None:
    """Monte Carlo through :func:`consensus_errors`: the per-axis std of δ is σ_δ."""
    rng = np.random.default_rng(7)
    n = 40_000
    w = np.array([0.3, 0.2, 0.25])
    s_nb = np.array([0.05, 0.12, 0.08])
    s_own, c, s0 = 0.06, 1.0, 0.1
    own = rng.normal(0.0, s_own, (n, 2))
    nb = rng.normal(0.0, 1.0, (n, 3, 2)) * s_nb[None, :, None]
    pin = rng.normal(0.0, s0, (n, 2))
    # δ relative to the pinning node, as the consensus law forms it (agents/algorithms.py).
    deltas = np.array(
        [
            consensus_errors(own[k] - pin[k], own[k], nb[k] - pin[k], nb[k], w, c)[0]
            for k in range(n)
        ]
    )
    expected = delta_sigma(s_own, w, s_nb, c, s0)
    assert deltas.std(axis=0) == pytest.approx([expected, expected], rel=0.02)


def test_eq14_exact_values() -> None:
    """f = ‖e‖ - α‖δ(t_k)‖ - d σ_δ, e = δ(t) - δ(t_k): hand-computed thresholds."""
    e = Eq14Trigger(TriggerSpec(alpha=0.2, beta=0.5, noise_sigmas=3.0, heartbeat_s=10.0))
    assert e.margins(inp(0.0)) is None
    assert e.decide(inp(0.0, dx=(0.3, 0.4), dv=(0.0, 0.2), sdx=0.01, sdv=0.002)) == Firing("first")
    # x: α‖δ(t_k)‖ = 0.2 * 0.5 = 0.1, ε_x = 3 * 0.01 = 0.03: threshold 0.13.
    # v: β‖δ(t_k)‖ = 0.5 * 0.2 = 0.1, ε_v = 3 * 0.002 = 0.006: threshold 0.106.
    i1 = inp(0.1, dx=(0.3, 0.52), dv=(0.0, 0.2), sdx=0.01, sdv=0.002)
    assert e.noise(i1) == pytest.approx((0.03, 0.006))
    m = e.margins(i1)
    assert m is not None and m == pytest.approx((0.12 - 0.13, -0.106))
    assert e.decide(i1) is None
    # The broadcast state moves a lot but δ does not: eq14 watches δ, as the paper does.
    assert e.decide(inp(0.2, dx=(0.3, 0.4), dv=(0.0, 0.2), x=(5, 5), sdx=0.01)) is None
    # ‖e_x‖ = 0.14 > 0.13: fires; δ(t_k) becomes (0.3, 0.54).
    i3 = inp(0.3, dx=(0.3, 0.54), dv=(0.0, 0.2), sdx=0.01, sdv=0.002)
    assert e.decide(i3) == Firing("threshold") and e.last is i3
    # ‖e_v‖ = 0.11 > 0.106 while δ_x is unchanged: fires on the velocity channel.
    i4 = inp(0.4, dx=(0.3, 0.54), dv=(0.0, 0.31), sdx=0.01, sdv=0.002)
    m4 = e.margins(i4)
    assert m4 is not None and m4[1] == pytest.approx(0.11 - 0.106)
    assert e.decide(i4) == Firing("threshold")
    # A larger σ_δ this frame raises ε: the same e_x = 0.2 is noise at σ_δ = 0.05.
    assert e.decide(inp(0.5, dx=(0.3, 0.74), dv=(0.0, 0.31), sdx=0.05)) is None
    assert e.counts == {"first": 1, "threshold": 2, "heartbeat": 0}


def test_eq14_fires_when_a_neighbour_broadcast_moves_delta() -> None:
    """As in the paper, e_ix moves with a neighbour's broadcast; the guarded rule does not."""
    e, g = (
        Eq14Trigger(TriggerSpec(noise_sigmas=3.0)),
        GuardedTrigger(TriggerSpec(deadband_sigmas=3.0), H, 0.0),
    )
    first = inp(0.0, dx=(0.05, 0.0), sx=0.01, sdx=0.015)
    moved = inp(0.1, dx=(0.15, 0.0), sx=0.01, sdx=0.015)  # own x̄ unchanged, δ by 0.1
    for trig in (e, g):
        trig.decide(first)
    assert e.decide(moved) == Firing("threshold")
    assert g.decide(moved) is None


@settings(max_examples=100, deadline=None, database=None)
@given(
    st.lists(st.tuples(pair, pair), min_size=1, max_size=40),
    st.floats(0.01, 2.0),
    st.floats(0.01, 2.0),
)
def test_eq14_without_noise_term_or_heartbeat_is_the_paper_rule(
    seq: list[tuple[tuple[float, float], tuple[float, float]]], alpha: float, beta: float
) -> None:
    """d = 0 and no heartbeat: exactly eqs. (12)-(14) as PaperTrigger implements them."""
    e = Eq14Trigger(TriggerSpec(alpha=alpha, beta=beta, noise_sigmas=0.0, heartbeat_s=NEVER))
    p = PaperTrigger(TriggerSpec(alpha=alpha, beta=beta))
    for k, (dx, dv) in enumerate(seq):
        i = inp(k * H, dx=dx, dv=dv, sdx=0.3, sdv=0.3)  # σ_δ ignored when d = 0
        assert e.decide(i) == p.decide(i)


@pytest.mark.parametrize(("d", "seed"), [(2.0, 0), (3.0, 1)])
def test_eq14_noise_term_false_alarm_rate_is_as_stated(d: float, seed: int) -> None:
    """Independent δ noise of σ_δ per axis, α = 0: fires on ≈ exp(-d²/4) of the frames.

    (At d = 4 the rate is right on average too, but a reference δ(t_k) near the mean
    lasts long, so 30,000 frames do not pin it to 10 %.)
    """
    rng = np.random.default_rng(seed)
    n, s = 30_000, 0.02
    dx = rng.normal(0.0, s, (n, 2))
    e = Eq14Trigger(TriggerSpec(alpha=0.0, beta=0.0, noise_sigmas=d, heartbeat_s=NEVER))
    fired = run(e, (inp(k * H, dx=dx[k], sdx=s, sdv=s) for k in range(n)))
    rate = (len(fired) - 1) / (n - 1)
    assert rate == pytest.approx(math.exp(-(d**2) / 4.0), rel=0.1)


def test_eq14_heartbeat_and_min_interval() -> None:
    """A robot whose δ never changes still broadcasts every heartbeat_s (it is not dead)."""
    e = Eq14Trigger(TriggerSpec(heartbeat_s=2.0, min_interval_s=0.5))
    fired = run(e, [inp(k * H, dx=(0.3, 0.1), sdx=0.01) for k in range(101)])
    assert fired == [
        (0.0, "first"),
        *[(pytest.approx(2.0 * j), "heartbeat") for j in (1, 2, 3, 4, 5)],
    ]
    # A jump 0.2 s after a broadcast waits for min_interval_s, then fires.
    e2 = Eq14Trigger(TriggerSpec(heartbeat_s=2.0, min_interval_s=0.5))
    e2.decide(inp(0.0))
    assert e2.decide(inp(0.2, dx=(1.0, 0.0))) is None
    assert e2.decide(inp(0.5, dx=(1.0, 0.0))) == Firing("threshold")


def test_make_trigger_builds_eq14_with_its_own_noise_factor() -> None:
    spec = TriggerSpec(
        rule="eq14", alpha=0.3, noise_sigmas=2.5, deadband_sigmas=9.0, heartbeat_s=4.0
    )
    e = make_trigger(spec, H, 0.0)
    assert isinstance(e, Eq14Trigger)
    assert (e.alpha, e.noise_sigmas, e.heartbeat_s) == (0.3, 2.5, 4.0)


def test_guarded_hold_deadband_counts_in_the_hold_errors_sigma() -> None:
    """deadband_sigma = "hold": d √(σ(t)² + σ(t_k)²), σ(t_k) from the broadcast frame."""
    g = GuardedTrigger(
        TriggerSpec(alpha=0.5, beta=0.5, deadband_sigmas=2.0, heartbeat_s=10.0), H, 0.0
    )
    assert g.decide(inp(0.0, dx=(0.2, 0.0), sx=0.05, sv=0.01)) == Firing("first")
    m = g.margins(inp(0.1, dx=(0.2, 0.0), sx=0.05, sv=0.01))
    assert m == pytest.approx(
        (-(0.1 + 2.0 * math.hypot(0.05, 0.05)), -2.0 * math.hypot(0.01, 0.01))
    )
    m = g.margins(inp(0.1, dx=(0.2, 0.0), sx=0.12, sv=0.02))  # the estimate got worse
    assert m == pytest.approx((-(0.1 + 2.0 * 0.13), -2.0 * math.hypot(0.01, 0.02)))


def test_auto_deadband_is_hold_in_small_swarms_and_estimate_in_larger_ones() -> None:
    assert TriggerSpec().deadband_sigma == "hold"  # the default: with the decaying hold
    spec = TriggerSpec(deadband_sigma="auto")
    assert resolve_deadband(spec, 4).deadband_sigma == "hold"
    assert resolve_deadband(spec, 5).deadband_sigma == "estimate"
    fixed = TriggerSpec(deadband_sigma="hold")
    assert resolve_deadband(fixed, 30) is fixed


@pytest.mark.parametrize(
    ("band", "exponent"), [("hold", 2.0), ("estimate", 4.0)], ids=["hold", "estimate"]
)
def test_guarded_false_alarm_rate_on_independent_noise(band: str, exponent: float) -> None:
    """A still robot whose estimate has independent noise of σ per axis, α = β = 0, d = 2:
    its hold error (σ√2 per axis) crosses d σ√2 on exp(-d²/2) of the frames ("hold"),
    d σ on exp(-d²/4) ("estimate")."""
    rng = np.random.default_rng(3)
    n, s, d = 30_000, 0.02, 2.0
    x = rng.normal(0.0, s, (n, 2))
    g = GuardedTrigger(
        TriggerSpec(alpha=0.0, beta=0.0, deadband_sigmas=d, deadband_sigma=band, heartbeat_s=NEVER),
        H,
        0.0,
    )
    fired = run(g, (inp(k * H, x=x[k], sx=s, sv=1.0) for k in range(n)))
    rate = (len(fired) - 1) / (n - 1)
    assert rate == pytest.approx(math.exp(-(d**2) / exponent), rel=0.15)


# --------------------------------------------------------------------------- guarded: exact


def test_guarded_threshold_exact_values() -> None:
    g = GuardedTrigger(
        TriggerSpec(
            alpha=0.5, beta=0.5, deadband_sigmas=2.0, deadband_sigma="estimate", heartbeat_s=10.0
        ),
        H,
        0.0,
    )
    assert g.decide(inp(0.0, dx=(0.2, 0.0), x=(1.0, 1.0), sx=0.05, sv=0.01)) == Firing("first")
    # threshold_x = 0.5 * 0.2 + 2 * 0.05 = 0.2; threshold_v = 0 + 2 * 0.01 = 0.02
    still = inp(0.1, dx=(0.2, 0.0), x=(1.0, 1.0), sx=0.05, sv=0.01)  # no hold error
    assert g.margins(still) == pytest.approx((-0.2, -0.02))  # minus the thresholds
    i = inp(0.1, dx=(0.2, 0.0), x=(1.0, 1.15), sx=0.05, sv=0.01)
    m = g.margins(i)
    assert m is not None and m[0] == pytest.approx(-0.05)
    assert g.decide(i) is None
    # δ changes a lot (a neighbour broadcast) but x̄ did not: the guarded rule holds.
    assert g.decide(inp(0.2, dx=(5.0, 5.0), x=(1.0, 1.0), sx=0.05, sv=0.01)) is None
    # x̄ moves 0.25 > 0.2: fires.
    assert g.decide(inp(0.3, dx=(0.2, 0.0), x=(1.25, 1.0), sx=0.05, sv=0.01)) == Firing("threshold")
    # v̄ moves 0.03 > 0.02: fires.
    assert g.decide(inp(0.4, x=(1.25, 1.0), v=(0.0, 0.03), sx=0.05, sv=0.01)) == Firing("threshold")
    assert g.counts == {"first": 1, "threshold": 2, "heartbeat": 0}


def test_guarded_threshold_takes_precedence_over_heartbeat_and_min_interval_blocks_both() -> None:
    g = GuardedTrigger(
        TriggerSpec(deadband_sigmas=1.0, heartbeat_s=1.0, min_interval_s=0.5), H, 0.0
    )
    g.decide(inp(0.0, sx=0.1))
    assert g.decide(inp(0.3, x=(5.0, 0.0), sx=0.1)) is None  # too soon
    assert g.decide(inp(0.5, x=(5.0, 0.0), sx=0.1)) == Firing("threshold")
    assert g.decide(inp(1.5, x=(9.0, 0.0), sx=0.1)) == Firing("threshold")  # not heartbeat
    assert g.decide(inp(2.5, x=(9.0, 0.0), sx=0.1)) == Firing("heartbeat")


# --------------------------------------------------------------------------- manoeuvre hold


def test_hold_is_zero_order_without_u_and_the_double_integrator_with_it() -> None:
    """After eq. (14): zero-order hold; with an announced ū, eq. (8) run forward."""
    x, v = hold((1.0, 2.0), (0.5, -0.5), None, 3.0, 5.0)
    np.testing.assert_array_equal(x, [1.0, 2.0])
    np.testing.assert_array_equal(v, [0.5, -0.5])
    x, v = hold((1.0, 2.0), (0.5, -0.5), (0.2, 0.0), 2.0, 5.0)
    np.testing.assert_allclose(x, [1.0 + 1.0 + 0.4, 2.0 - 1.0])  # x + vτ + ½uτ²
    np.testing.assert_allclose(v, [0.5 + 0.4, -0.5])
    x, v = hold((1.0, 2.0), (0.5, -0.5), (0.2, 0.0), -1.0, 5.0)  # a future broadcast: as sent
    np.testing.assert_allclose(x, [1.0, 2.0])
    # Beyond the horizon (a lost broadcast): held where the extrapolation ended.
    late = hold((1.0, 2.0), (0.5, -0.5), (0.2, 0.0), 60.0, 2.0)
    at_horizon = hold((1.0, 2.0), (0.5, -0.5), (0.2, 0.0), 2.0, 2.0)
    for got, want in zip(late, at_horizon, strict=True):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("rule", ["guarded", "dynamic"])
def test_a_manoeuvre_followed_as_announced_stays_silent_and_a_change_fires(rule: str) -> None:
    """A robot accelerating at the ū it announced: its neighbours' second-order hold is
    exact, so the hold error stays 0 until the hold's horizon ends; the same motion
    without ū fires at once; a change of acceleration fires."""
    spec = TriggerSpec(rule=rule, deadband_sigmas=3.0, heartbeat_s=10.0, hold_horizon_s=8.0)
    u = vec(0.2, 0.0)

    def state(t: float, accel: NDArray[np.float64]) -> TriggerInput:
        return TriggerInput(
            t, vec(0.3, 0), vec(0.2, 0), 0.5 * accel * t * t, accel * t, 0.01, 0.01, state_u=u
        )

    trig = make_trigger(spec, H, 0.0)
    fired = run(trig, [state(k * H, u) for k in range(50)])
    assert fired == [(0.0, "first")]
    plain = make_trigger(spec, H, 0.0)
    zoh = [
        TriggerInput(k * H, vec(0.3, 0), vec(0.2, 0), 0.5 * u * (k * H) ** 2, u * k * H, 0.01, 0.01)
        for k in range(50)
    ]
    assert len(run(plain, zoh)) > 5
    trig2 = make_trigger(spec, H, 0.0)
    swerve = [state(k * H, u if k < 20 else vec(0.2, 0.3)) for k in range(50)]
    assert any(t > 2.0 and r == "threshold" for t, r in run(trig2, swerve))
    short = make_trigger(TriggerSpec(rule=rule, deadband_sigmas=3.0, hold_horizon_s=2.0), H, 0.0)
    fired = run(short, [state(k * H, u) for k in range(50)])
    assert fired[0] == (0.0, "first") and 2.0 < fired[1][0] < 3.0  # the hold ended at 2 s


# --------------------------------------------------------------------------- decaying hold


def test_the_decaying_hold_returns_the_velocity_to_the_reference_one_frame_after_sending() -> None:
    """hold = "decay": v̄_k e^(-s/T), x̄_k + v̄_k T (1 - e^(-s/T)), s = τ - h; as sent at
    the next frame (s <= 0), and the position it settles at is x̄_k + v̄_k T."""
    x, v = hold((1.0, 2.0), (0.5, -0.5), None, H, 5.0, decay_s=1.0, fresh_s=H)
    np.testing.assert_array_equal(x, [1.0, 2.0])
    np.testing.assert_array_equal(v, [0.5, -0.5])
    x, v = hold((1.0, 2.0), (0.5, -0.5), None, 1.0 + H, 5.0, decay_s=1.0, fresh_s=H)
    e = math.exp(-1.0)
    np.testing.assert_allclose(v, [0.5 * e, -0.5 * e], rtol=1e-12)
    np.testing.assert_allclose(x, [1.0 + 0.5 * (1 - e), 2.0 - 0.5 * (1 - e)], rtol=1e-12)
    # No horizon: the decaying hold is bounded by itself (x̄_k + v̄_k T), unlike ū's.
    x, v = hold((1.0, 2.0), (0.5, -0.5), None, 600.0, 2.0, decay_s=1.0, fresh_s=H)
    np.testing.assert_allclose(x, [1.5, 1.5], rtol=1e-12)
    np.testing.assert_allclose(v, [0.0, 0.0], atol=1e-200)
    # An announced ū keeps the second-order hold whatever the decay.
    assert hold((1.0, 2.0), (0.5, 0.0), (0.2, 0.0), 2.0, 5.0, decay_s=1.0)[0].tolist() == [
        pytest.approx(2.4),
        2.0,
    ]
    # Followers only: the leader tracks its path, outside the formation loop.
    assert hold_decay(TriggerSpec(hold="decay", hold_decay_s=0.7), robot=2) == 0.7
    assert hold_decay(TriggerSpec(hold="decay", hold_decay_s=0.7), robot=0) == 0.0
    assert hold_decay(TriggerSpec(hold="manoeuvre", hold_decay_s=0.7), robot=2) == 0.0


@pytest.mark.parametrize("rule", ["guarded", "dynamic"])
def test_a_transient_that_decays_as_held_stays_silent_and_zero_order_fires(rule: str) -> None:
    """A robot whose velocity deviation dies out with the hold's T, after one broadcast:
    its neighbours' decaying hold is exact, so its trigger stays silent; held zero-order
    the same motion fires."""
    v0, t_c = vec(0.3, -0.2), 1.0

    def state(t: float) -> TriggerInput:
        s = max(t - H, 0.0)  # the motion as the hold models it, from one frame on
        e = math.exp(-s / t_c)
        return TriggerInput(t, vec(0.0, 0), vec(0.0, 0), v0 * t_c * (1 - e), v0 * e, 0.01, 0.01)

    frames = [state(k * H) for k in range(100)]
    spec = TriggerSpec(rule=rule, deadband_sigmas=3.0, heartbeat_s=NEVER)
    assert run(make_trigger(spec, period_s=H, decay_s=t_c), frames) == [(0.0, "first")]
    assert len(run(make_trigger(spec, period_s=H, decay_s=0.0), frames)) > 3


def test_while_announcing_a_manoeuvre_the_threshold_is_the_deadband_alone() -> None:
    """The relative terms α‖δ(t_k)‖, β‖δ(t_k)‖ measure the robot's own error; while it
    manoeuvres on purpose (ū announced) its neighbours need its state to the dead-band."""
    g = GuardedTrigger(
        TriggerSpec(alpha=0.5, beta=0.5, deadband_sigmas=2.0, heartbeat_s=10.0), H, 0.0
    )
    first = TriggerInput(
        0.0, vec(1.0, 0), vec(0.4, 0), vec(0, 0), vec(0, 0), 0.05, 0.01, state_u=vec(0.0, 0.0)
    )
    g.decide(first)
    still = TriggerInput(0.1, vec(1.0, 0), vec(0.4, 0), vec(0, 0), vec(0, 0), 0.05, 0.01)
    band = 2.0 * math.sqrt(2.0)  # 2 σ of the hold error: σ(t) = σ(t_k)
    assert g.margins(still) == pytest.approx((-0.05 * band, -0.01 * band))  # no 0.5 + 0.2
    g2 = GuardedTrigger(
        TriggerSpec(alpha=0.5, beta=0.5, deadband_sigmas=2.0, heartbeat_s=10.0), H, 0.0
    )
    g2.decide(TriggerInput(0.0, vec(1.0, 0), vec(0.4, 0), vec(0, 0), vec(0, 0), 0.05, 0.01))
    assert g2.margins(still) == pytest.approx((-0.5 - 0.05 * band, -0.2 - 0.01 * band))


def test_trigger_input_checks_state_u() -> None:
    with pytest.raises(ValueError, match="state_u"):
        TriggerInput(0.0, vec(0, 0), vec(0, 0), vec(0, 0), vec(0, 0), state_u=vec(0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="state_u"):
        TriggerInput(0.0, vec(0, 0), vec(0, 0), vec(0, 0), vec(0, 0), state_u=vec(math.nan, 0))


# --------------------------------------------------------------------------- dynamic


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dynamic_on_noise(seed: int) -> None:
    signal = noisy_signal(seed)
    paper = PaperTrigger(TriggerSpec(alpha=0.2, beta=0.2))
    guarded = GuardedTrigger(TriggerSpec(alpha=0.2, beta=0.2), H, 0.0)
    dynamic = DynamicTrigger(TriggerSpec(alpha=0.2, beta=0.2), H, 0.0)
    fired_p = run(paper, signal)
    fired_g = run(guarded, signal)

    fired_d: list[tuple[float, str]] = []
    etas = []
    for i in signal:
        before = dynamic.last
        f = dynamic.decide(i)
        etas.append(dynamic.eta)
        if f is None:
            continue
        fired_d.append((i.t, f.reason))
        if f.reason == "threshold":
            # η >= 0, so it fires only where the static (guarded) condition holds.
            assert before is not None
            thr_x = 0.2 * np.linalg.norm(before.delta_x) + 3.0 * i.sigma_x
            thr_v = 0.2 * np.linalg.norm(before.delta_v) + 3.0 * i.sigma_v
            assert (
                np.linalg.norm(i.state_x - before.state_x) > thr_x
                or np.linalg.norm(i.state_v - before.state_v) > thr_v
            )
    eta = np.array(etas)
    assert np.all(eta >= 0.0)
    assert eta.max() > 0.0
    assert len(fired_d) <= len(fired_p)
    assert len(fired_d) <= len(fired_g)
    g = gaps(fired_d)
    assert g.min() >= H - 1e-9
    assert g.max() <= 10.0 + 1e-9
    assert_counts_add_up(dynamic, fired_d)


def test_dynamic_with_huge_theta_is_the_guarded_rule() -> None:
    signal = noisy_signal(8, n=3000)
    fired_g = run(GuardedTrigger(TriggerSpec(), H, 0.0), signal)
    fired_d = run(DynamicTrigger(TriggerSpec(dynamic_theta=1e12), H, 0.0), signal)
    assert fired_d == fired_g


def test_dynamic_eta_stays_nonnegative_with_coarse_steps() -> None:
    # h (λ + 1/θ) = 0.5 * (10 + 10) = 10 > 1: the Euler step overshoots and is projected.
    rng = np.random.default_rng(1)
    d = DynamicTrigger(
        TriggerSpec(dynamic_lambda=10.0, dynamic_theta=0.1, deadband_sigmas=1.0),
        eta0=1.0,
        period_s=H,
        decay_s=0.0,
    )
    for k in range(2000):
        x = rng.normal(0.0, SIGMA_X, 2)
        d.decide(TriggerInput(0.5 * k, x, x, x, x, SIGMA_X, SIGMA_V))
        assert min(d.eta) >= 0.0


def test_dynamic_budget_absorbs_a_marginal_crossing() -> None:
    # After a quiet period η has saved budget; a small crossing of the threshold passes,
    # where the guarded rule fires at once.
    kw = {
        "alpha": 0.0,
        "beta": 0.0,
        "deadband_sigmas": 1.0,
        "deadband_sigma": "estimate",
        "heartbeat_s": NEVER,
    }
    d = DynamicTrigger(TriggerSpec(**kw, dynamic_lambda=0.1, dynamic_theta=1.0), H, 0.0)
    g = GuardedTrigger(TriggerSpec(**kw), H, 0.0)
    seq = [inp(k * H, sx=0.1, sv=0.1) for k in range(100)]
    seq.append(inp(100 * H, x=(0.11, 0.0), sx=0.1, sv=0.1))
    fired_d = run(d, seq)
    fired_g = run(g, seq)
    assert fired_g[-1] == (seq[-1].t, "threshold")
    assert fired_d == [(0.0, "first")]
    # η_x: starts at 0, grows by h (−λη + 0.01) per frame.
    eta_x = 0.0
    for _ in range(100):
        eta_x += H * (-0.1 * eta_x + 0.1**2)
    assert d.eta[0] == pytest.approx(eta_x)


# --------------------------------------------------------------------------- periodic


def test_periodic_fires_every_frame() -> None:
    signal = noisy_signal(0, n=500)
    p = PeriodicTrigger()
    fired = run(p, signal)
    assert len(fired) == 500 == p.frames
    assert fired[0][1] == "first" and {r for _, r in fired[1:]} == {"periodic"}
    assert p.counts == {"first": 1, "periodic": 499}
    assert_counts_add_up(p, fired)


# --------------------------------------------------------------------------- contracts


@pytest.mark.parametrize("rule", RULES)
def test_make_trigger_builds_every_rule(rule: str) -> None:
    trig = make_trigger(TriggerSpec(rule=rule), H, 0.0)
    assert trig.decide(inp(0.0)) == Firing("first")
    assert trig.counts["first"] == 1
    expected = {
        "paper": PaperTrigger,
        "eq14": Eq14Trigger,
        "guarded": GuardedTrigger,
        "dynamic": DynamicTrigger,
        "periodic": PeriodicTrigger,
    }[rule]
    assert type(trig) is expected


def test_make_trigger_passes_parameters() -> None:
    g = make_trigger(
        TriggerSpec(
            rule="guarded", alpha=0.3, heartbeat_s=4.0, deadband_sigmas=1.5, min_interval_s=1
        ),
        H,
        0.0,
    )
    assert isinstance(g, GuardedTrigger)
    assert (g.alpha, g.heartbeat_s, g.deadband_sigmas, g.min_interval_s) == (0.3, 4.0, 1.5, 1.0)
    d = make_trigger(TriggerSpec(rule="dynamic", dynamic_lambda=2.0, dynamic_theta=0.5), H, 0.0)
    assert isinstance(d, DynamicTrigger)
    assert (d.dynamic_lambda, d.dynamic_theta, d.eta) == (2.0, 0.5, (0.0, 0.0))
    assert DynamicTrigger(TriggerSpec(), eta0=0.1, period_s=H, decay_s=0.0).eta == (0.1, 0.1)
    with pytest.raises(ValueError, match="eta0"):
        DynamicTrigger(TriggerSpec(), eta0=-1.0, period_s=H, decay_s=0.0)


@pytest.mark.parametrize(
    ("rule", "kwargs", "match"),
    [
        ("zeno", {}, "rule"),
        ("Paper", {}, "rule"),
        ("paper", {"alpha": 0.0}, "alpha"),
        ("paper", {"beta": -1.0}, "beta"),
        ("guarded", {"alpha": -0.1}, "alpha"),
        ("guarded", {"alpha": math.nan}, "alpha"),
        ("guarded", {"heartbeat_s": 0.0}, "heartbeat_s"),
        ("guarded", {"heartbeat_s": math.nan}, "heartbeat_s"),
        ("guarded", {"deadband_sigmas": -1.0}, "deadband_sigmas"),
        ("guarded", {"min_interval_s": -0.1}, "min_interval_s"),
        ("guarded", {"min_interval_s": 20.0, "heartbeat_s": 10.0}, "min_interval_s"),
        ("dynamic", {"dynamic_lambda": 0.0}, "dynamic_lambda"),
        ("dynamic", {"dynamic_theta": -1.0}, "dynamic_theta"),
        ("dynamic", {"dynamic_theta": math.inf}, "dynamic_theta"),
        ("guarded", {"heartbeat_s": math.inf}, "heartbeat_s"),
        # Parameters another rule would use are validated too.
        ("paper", {"heartbeat_s": -1.0}, "heartbeat_s"),
        ("periodic", {"dynamic_lambda": -1.0}, "dynamic_lambda"),
    ],
)
def test_trigger_schema_refuses(rule: str, kwargs: dict[str, float], match: str) -> None:
    """The one validation of the trigger's settings: the schema, at load and on override.

    Every field is checked whatever the rule, so one record can build any rule; the rules
    themselves (and :func:`make_trigger`) check nothing again.
    """
    with pytest.raises(ScenarioError, match=match):
        load_scenario("circle").with_overrides(trigger={"rule": rule, **kwargs})


@pytest.mark.parametrize("rule", RULES)
def test_a_rule_that_says_it_ignores_delta_sigma_does(rule: str) -> None:
    """The brain computes σ_δ (two delta_sigma calls a frame) only for a rule that reads
    it: any other must decide the same with σ_δ 0 as with σ_δ the noise's."""
    spec = TriggerSpec(rule=rule, alpha=0.1, beta=0.1)  # type: ignore[arg-type]
    signal = noisy_signal(3)
    quiet = [
        TriggerInput(i.t, i.delta_x, i.delta_v, i.state_x, i.state_v, i.sigma_x, i.sigma_v)
        for i in signal
    ]
    noisy = [
        TriggerInput(
            i.t, i.delta_x, i.delta_v, i.state_x, i.state_v, i.sigma_x, i.sigma_v, 0.2, 0.1
        )
        for i in signal
    ]
    trig = make_trigger(spec, H, 0.0)
    same = run(make_trigger(spec, H, 0.0), quiet) == run(make_trigger(spec, H, 0.0), noisy)
    assert same != trig.reads_delta_sigma
    assert trig.reads_delta_sigma == (rule == "eq14")


@pytest.mark.parametrize(
    "trig",
    [
        PaperTrigger(TriggerSpec(alpha=0.1, beta=0.1)),
        GuardedTrigger(TriggerSpec(), H, 0.0),
        PeriodicTrigger(),
    ],
)
def test_time_must_increase(trig: Trigger) -> None:
    trig.decide(inp(1.0))
    with pytest.raises(ValueError, match="increase"):
        trig.decide(inp(1.0))
    with pytest.raises(ValueError, match="increase"):
        trig.decide(inp(0.5))


def test_state_dimension_must_not_change() -> None:
    g = GuardedTrigger(TriggerSpec(), H, 0.0)
    g.decide(inp(0.0))
    three = vec(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="dimension"):
        g.decide(TriggerInput(0.1, three, three, three, three))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t": math.nan}, "t must be finite"),
        ({"delta_x": vec(0.0, math.nan)}, "delta_x must be finite"),
        ({"state_v": vec(0.0, 0.0, 0.0)}, "state_v has shape"),
        ({"state_x": np.zeros((2, 2))}, "1-D"),
        ({"sigma_x": -0.1}, "sigma_x"),
        ({"sigma_v": math.inf}, "sigma_v"),
    ],
)
def test_trigger_input_validation(kwargs: dict[str, object], match: str) -> None:
    base: dict[str, object] = {
        "t": 0.0,
        "delta_x": vec(0.0, 0.0),
        "delta_v": vec(0.0, 0.0),
        "state_x": vec(0.0, 0.0),
        "state_v": vec(0.0, 0.0),
        "sigma_x": 0.0,
        "sigma_v": 0.0,
    }
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        TriggerInput(**base)  # type: ignore[arg-type]


def test_trigger_input_copies_and_freezes_arrays() -> None:
    x = vec(1.0, 2.0)
    i = TriggerInput(0.0, x, x, x, x, 0.1, 0.1)
    x[0] = 99.0  # the caller reuses its buffer
    assert i.state_x[0] == 1.0
    with pytest.raises(ValueError):
        i.state_x[0] = 5.0
    g = GuardedTrigger(TriggerSpec(), H, 0.0)
    g.decide(i)
    assert g.last is not None and g.last.state_x.tolist() == [1.0, 2.0]


def test_firing_rejects_unknown_reason() -> None:
    with pytest.raises(ValueError, match="reason"):
        Firing("bored")  # type: ignore[arg-type]


@pytest.mark.parametrize("rule", RULES)
def test_forced_mode_broadcast_is_a_trigger_instant(rule: str) -> None:
    """eq. (14) + §3: a supervisor switch broadcasts; the hold error restarts from it."""
    trig = make_trigger(TriggerSpec(rule=rule), H, 0.0)
    assert trig.decide(inp(0.0, x=(0.0, 0.0))) is not None  # "first"
    moved = inp(0.1, dx=(1.0, 0.0), x=(1.0, 0.0), sx=0.01, sv=0.01)
    f = trig.force(moved)  # called directly: every rule, whatever decide() would do
    assert f.reason == "mode"
    assert trig.counts["mode"] == 1 and trig.counts["first"] == 1
    assert sum(trig.counts.values()) == 2
    assert trig.last is moved
    assert trig.frames == 1  # a forced broadcast is not a frame evaluated
    if rule != "periodic":
        # The hold error is now measured from the forced broadcast: the same 1 m step a
        # frame later differs from it by nothing, so no rule fires (measured from the
        # first broadcast at 0, every event rule would fire "threshold" on it).
        assert trig.decide(inp(0.2, dx=(1.0, 0.0), x=(1.0, 0.0), sx=0.01, sv=0.01)) is None
        assert trig.last is moved


def test_brain_feeds_eq14_the_sigma_of_delta_from_its_held_neighbours(loop: Any, scen: Any) -> None:
    """Fig. 2 + eqs. (11)-(14): the σ_δ the brain gives the eq14 rule is delta_sigma of the
    own σ, the a_ij and the σ the neighbours (and the leader) broadcast."""
    sc = scen(trigger={"rule": "eq14"})
    lp = loop(sc, seed=1)
    b = lp.brains[1]
    assert isinstance(b.trigger, Eq14Trigger) and b.trigger.noise_sigmas == 3.0
    a = sc.control.neighbour_weight  # binary weights, 2 neighbours: under the cap
    checked = 0
    for _ in range(150):
        out = lp.step()
        frame = lp.k - 1
        if lp.t < 2.0 or out[1] is None or out[1].broadcast is None:
            continue
        last = b.trigger.last
        assert last is not None and last.t == pytest.approx(out[1].broadcast.t)
        held = [b.held_state(j, frame) for j in (0, 2, 3)]
        assert all(h is not None for h in held)
        s0, s2, s3 = (h.sigma_x for h in held if h is not None)
        expected = delta_sigma(last.sigma_x, [a, a], [s2, s3], sc.control.pinning, s0)
        assert last.sigma_delta_x == pytest.approx(expected, rel=1e-12)
        assert last.sigma_delta_x > sc.control.pinning * last.sigma_x
        checked += 1
    assert checked >= 2
    # The leader has no neighbours and is pinned to its path: σ_δ = c σ_0.
    last0 = lp.brains[0].trigger.last
    assert last0 is not None
    assert last0.sigma_delta_x == pytest.approx(sc.control.pinning * last0.sigma_x)
