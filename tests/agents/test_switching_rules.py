"""The composite-information switching rules of §3: l-φ versus l-l on the leader fix's
quality, leader unseen, pinned modes; each with its hysteresis, dwell and logged reason.
No wall clock: time comes from the situations."""

from __future__ import annotations

import itertools
import math
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.relative import range_matrices
from agents.supervisor import (
    FixQuality,
    FixWindow,
    Situation,
    Supervisor,
    fix_quality,
    ll_sigma,
)
from agents.uwb import relative_fix
from protocol.messages import RobotRange
from protocol.scenario import AvoidanceSpec, SupervisorSpec, TriggerSpec

HEARTBEAT_S = TriggerSpec().heartbeat_s  # the neighbours' maximum silence (§3 rules)

AV = AvoidanceSpec()
L0, SIGMA = 0.3, 0.1


def _sup(leader: bool = False, **kw: object) -> Supervisor:
    return Supervisor(SupervisorSpec(**kw), AV, leader=leader)


def _fol(t: float, lphi: float, ll: float = 0.1, **kw: object) -> Situation:
    base: dict[str, object] = {"leader_age": 0.0, "leader_distance": 1.2}
    base.update(kw)
    return Situation(
        heartbeat_s=HEARTBEAT_S, t=t, is_leader=False, lphi_sigma=lphi, ll_sigma=ll, **base
    )  # type: ignore[arg-type]


def test_bearing_poor_enters_l_l_and_leaves_with_hysteresis_section_3() -> None:
    """l-φ → l-l above 1.25 × E_ll; stays between 0.8 and 1.25; back below 0.8."""
    s = _sup()
    assert s.mode == "l-phi"
    assert s.update(_fol(0.0, lphi=0.12)) is None  # ratio 1.2: inside the band
    sw = s.update(_fol(0.1, lphi=0.13))  # ratio 1.3
    assert sw is not None and (sw.old, sw.new) == ("l-phi", "l-l")
    assert "bearing poor" in sw.reason and "1.30 > 1.25" in sw.reason
    assert s.update(_fol(5.0, lphi=0.09)) is None  # ratio 0.9: l-l kept (hysteresis)
    sw = s.update(_fol(5.1, lphi=0.07))
    assert sw is not None and sw.new == "l-phi" and "leader fix good" in sw.reason
    assert s.switches == 2 and [w.new for w in s.log] == ["l-l", "l-phi"]


def test_l_phi_l_l_switches_wait_for_the_dwell_section_3() -> None:
    s = _sup(min_dwell_s=2.0)
    assert s.update(_fol(0.0, lphi=0.2)) is not None  # → l-l
    assert s.update(_fol(1.0, lphi=0.01)) is None  # wants l-φ, dwell not over
    assert s.mode == "l-l"
    sw = s.update(_fol(2.0, lphi=0.01))
    assert sw is not None and sw.new == "l-phi"


def test_the_reason_names_the_ranges_seen_section_3() -> None:
    s = _sup()
    sw = s.update(_fol(0.0, lphi=0.5, leader_ranges=3, leader_flagged=2, leader_rejected=1))
    assert sw is not None
    assert "3/4 leader ranges, 2 NLOS-flagged, 1 rejected" in sw.reason


def test_l_l_unavailable_when_its_reference_holds_distances_to_us_section_3() -> None:
    """Two robots in l-l on each other could rotate about the leader unobserved."""
    s = _sup()
    assert s.update(_fol(0.0, lphi=0.5, ll_blocked="robot 1 is in l-l on this robot")) is None
    assert s.mode == "l-phi"
    sw = s.update(_fol(0.1, lphi=0.5))
    assert sw is not None and sw.new == "l-l"
    sw = s.update(_fol(3.0, lphi=0.5, ll_blocked="robot 1 is in l-l on this robot"))
    assert sw is not None and sw.new == "l-phi" and "l-l unavailable" in sw.reason


def test_unknown_fix_quality_keeps_the_current_law_section_3() -> None:
    s = _sup()
    assert s.update(_fol(0.0, lphi=math.nan)) is None and s.mode == "l-phi"
    s.update(_fol(0.1, lphi=0.5))
    assert s.mode == "l-l"
    assert s.update(_fol(5.0, lphi=math.nan)) is None and s.mode == "l-l"


def test_no_l_l_alternative_keeps_l_phi_section_3() -> None:
    s = _sup()
    assert s.update(_fol(0.0, lphi=5.0, ll=math.inf)) is None and s.mode == "l-phi"


def test_leader_unseen_goes_leaderless_at_once_and_returns_section_3() -> None:
    s = _sup(min_dwell_s=2.0)
    assert s.update(_fol(0.0, lphi=0.01, leader_unseen_s=0.9)) is None
    sw = s.update(_fol(0.1, lphi=0.01, leader_unseen_s=1.1))
    assert sw is not None and sw.new == "virtual_structure" and "unseen" in sw.reason
    assert s.update(_fol(1.0, lphi=0.01)) is None  # seen again, dwell not over
    sw = s.update(_fol(2.1, lphi=0.01))
    assert sw is not None and sw.new == "l-phi" and sw.reason.startswith("leader back")


def test_behaviour_returns_to_the_better_law_section_3() -> None:
    s = _sup()
    s.update(_fol(0.0, lphi=0.01, formation_error=0.7))
    assert s.mode == "behaviour"
    sw = s.update(_fol(3.0, lphi=0.2, formation_error=0.1))  # ratio 2 > 1
    assert sw is not None and sw.new == "l-l" and "formation recovered" in sw.reason


def test_fixed_mode_pins_followers_not_the_leader_section_3() -> None:
    f = _sup(fixed_mode="virtual_structure")
    assert f.mode == "virtual_structure"
    assert f.update(_fol(0.0, lphi=5.0, nearest_robot=0.1)) is None
    assert f.mode == "virtual_structure" and f.switches == 0
    lead = _sup(True, fixed_mode="l-l")
    assert lead.mode == "leader_follower"
    sw = lead.update(
        Situation(heartbeat_s=HEARTBEAT_S, t=0.0, is_leader=True, obstacle_distance=1.0)
    )
    assert sw is not None and sw.new == "behaviour"


def test_without_composite_the_nominal_mode_is_the_follower_law_section_3() -> None:
    s = _sup(composite=False)
    assert s.mode == "leader_follower"
    assert s.update(_fol(0.0, lphi=5.0)) is None
    s.update(_fol(0.1, lphi=5.0, formation_error=0.7))
    sw = s.update(_fol(5.0, lphi=5.0))
    assert sw is not None and sw.new == "leader_follower"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=10, max_size=300))
def test_any_fix_quality_signal_switches_with_reasons_and_dwell_section_3(
    ratios: list[float],
) -> None:
    s = _sup(min_dwell_s=2.0, log_size=1024)
    for k, r in enumerate(ratios):
        s.update(_fol(0.1 * k, lphi=0.2 * r, ll=0.1))
    times = [w.t for w in s.log]
    assert all(w.reason and w.new in ("l-phi", "l-l") for w in s.log)
    assert all(b - a >= 2.0 - 1e-9 for a, b in itertools.pairwise(times))


# ---------------------------------------------------------------- the fix quality


def _ranges(
    rho: float,
    phi: float,
    sigma: float = 0.0,
    rng: np.random.Generator | None = None,
    nlos: tuple[bool, ...] = (False,) * 4,
) -> list[RobotRange]:
    """Module ranges to robot 0 at distance ρ and bearing φ (body frame), same heading."""
    c = rho * np.array([math.cos(phi), math.sin(phi)])
    own = [np.array([0.0, L0 / 2]), np.array([0.0, -L0 / 2])]
    out = []
    k = 0
    for m, a in enumerate(own):
        for pm, b in enumerate(own):
            r = float(np.hypot(*(c + b - a)))
            if rng is not None:
                r += sigma * float(rng.standard_normal())
            out.append(RobotRange(m, 0, pm, r, nlos[k]))
            k += 1
    return out


def _quality(rr: list[RobotRange]) -> FixQuality:
    """The fix quality of robot 0 from the ranges, as Brain computes it (same headings)."""
    fix = relative_fix(
        range_matrices(rr, 2, 1).get(0, np.full((2, 2), np.nan)), L0, SIGMA, peer_heading=0.0
    )
    return fix_quality(fix, rr, 0, SIGMA)


def test_bearing_sigma_follows_the_two_module_geometry_eqs_1_7() -> None:
    """σ_φ ≈ σ / (l0 cos φ) for the two module pairs together (ρ ≫ l0)."""
    for phi in (0.0, math.radians(45)):
        q = _quality(_ranges(5.0, phi))
        expected = SIGMA / (L0 * math.cos(phi))
        assert q.bearing_info > 0.0 and q.ranges == 4 and q.flagged == 0
        assert abs(1.0 / math.sqrt(q.bearing_info) - expected) < 0.1 * expected
        assert abs(q.distance - 5.0) < 0.01
        assert abs(q.distance_info - 4 / SIGMA**2) < 1e-9


def test_bearing_sigma_against_monte_carlo_eqs_1_7() -> None:
    rng = np.random.default_rng(5)
    phi = math.radians(30)
    q = _quality(_ranges(3.0, phi))
    est = []
    for _ in range(4000):
        rr = _ranges(3.0, phi, 0.01, rng)  # small σ: the linearisation holds
        xs = [math.atan2(*reversed(_fix_xy(rr, pm))) for pm in (0, 1)]
        est.append(np.mean(xs))
    predicted = 0.01 / SIGMA / math.sqrt(q.bearing_info)
    assert abs(np.std(est) - predicted) < 0.2 * predicted


def _fix_xy(rr: list[RobotRange], pm: int) -> tuple[float, float]:
    from agents.uwb import relative_position

    a = next(r.range_m for r in rr if r.module == 0 and r.peer_module == pm)
    b = next(r.range_m for r in rr if r.module == 1 and r.peer_module == pm)
    x, y = relative_position(a, b, L0)
    return float(x), float(y)


def test_flagged_ranges_leave_the_bearing_more_than_the_distance_eqs_1_7() -> None:
    """One flagged range takes its module pair out of the fix, only itself out of the distance."""
    q = _quality(_ranges(2.0, 0.0, nlos=(True, False, False, False)))
    assert q.flagged == 1 and q.ranges == 4
    full = _quality(_ranges(2.0, 0.0))
    assert 0.3 * full.bearing_info < q.bearing_info < 0.7 * full.bearing_info  # one pair left
    assert q.distance_info == pytest.approx(3 / SIGMA**2)
    blocked = _quality(_ranges(2.0, 0.0, nlos=(True, False, False, True)))
    assert blocked.bearing_info == 0.0 and blocked.distance_info == pytest.approx(2 / SIGMA**2)


def test_an_outlier_fix_is_rejected_and_an_axis_fix_gives_little_bearing_eqs_1_7() -> None:
    rr = _ranges(2.0, 0.0)
    rr[0] = msgspec.structs.replace(rr[0], range_m=rr[0].range_m + 1.0)
    q = _quality(rr)
    assert q.rejected == 4 and q.distance_info == 0.0 and q.bearing_info == 0.0
    axis = _quality(_ranges(2.0, math.pi / 2))
    assert axis.bearing_info < 0.5 * _quality(_ranges(2.0, 0.0)).bearing_info
    assert axis.distance_info > 0.0


def test_no_ranges_no_fix_section_3() -> None:
    assert fix_quality(None, [], 0, SIGMA) == FixQuality()


def test_fix_window_sums_information_section_3() -> None:
    w = FixWindow(4)
    for _ in range(3):
        w.add(FixQuality(distance=1.0, distance_info=100.0, bearing_info=25.0))
    assert not w.full
    w.add(FixQuality(distance=1.0, distance_info=100.0, bearing_info=25.0))
    assert w.full
    assert w.distance_sigma == pytest.approx(0.05) and w.bearing_sigma == pytest.approx(0.1)
    for _ in range(4):
        w.add(FixQuality())
    assert w.bearing_sigma == math.inf


def test_ll_sigma_geometry_and_stiffness_section_3() -> None:
    assert ll_sigma(0.1, 0.1, 0.0, math.pi / 2) == pytest.approx(0.1)
    g = math.radians(30)
    sensing = ll_sigma(0.1, 0.1, 0.0, g, stiffness=False)
    assert sensing == pytest.approx(0.1 / math.sqrt(1 - math.cos(g)))
    assert ll_sigma(0.1, 0.1, 0.0, g) == pytest.approx(sensing / (1 - math.cos(g)))
    assert ll_sigma(0.1, 0.1, 0.1, 0.0) == math.inf


# ---------------------------------------------------------------- in the loop


def test_leader_on_the_baseline_axis_switches_to_l_l_with_its_reason_section_3(
    loop: Any, scen: Any
) -> None:
    """Follower 1 sits where the leader lies on its module baseline's axis (headings 0,
    baseline along world y, the leader straight below): its bearing is poor, so it goes
    l-l; follower 2 sees the leader broadside and stays l-φ."""
    offsets = [(0.0, 0.0), (0.0, 1.2), (1.2, 0.0), (-1.2, 0.0)]
    lp = loop(scen(formation={"offsets": offsets}), seed=4, headings=[0.0] * 4)
    lp.run(15.0)
    one, two = lp.brains[1], lp.brains[2]
    assert one.mode == "l-l" and one.mode_switches >= 1
    assert "bearing poor" in one.switch_log[0]
    assert two.mode == "l-phi" and two.mode_switches == 0
    assert lp.errors()[1:].max() < 0.3
