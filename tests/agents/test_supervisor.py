"""Tests of agents.supervisor: the state-switching mechanism of §3 (composite information,
hysteresis, minimum dwell, every switch counted and logged with its reason)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from agents.supervisor import Situation, Supervisor
from protocol.scenario import AvoidanceSpec, SupervisorSpec, TriggerSpec

HEARTBEAT_S = TriggerSpec().heartbeat_s  # the neighbours' maximum silence (§3 rules)

AV = AvoidanceSpec()  # safety 1.5 m, robot safety 0.6 m


def _sup(leader: bool = False, **kw: object) -> Supervisor:
    return Supervisor(SupervisorSpec(**kw), AV, leader=leader)


def _lead(t: float, d: float) -> Situation:
    return Situation(heartbeat_s=HEARTBEAT_S, t=t, is_leader=True, obstacle_distance=d)


def _fol(t: float, **kw: object) -> Situation:
    base: dict[str, object] = {"leader_age": 0.0, "leader_distance": 1.2}
    base.update(kw)
    return Situation(heartbeat_s=HEARTBEAT_S, t=t, is_leader=False, **base)  # type: ignore[arg-type]


def test_leader_enters_avoidance_at_once_and_leaves_with_hysteresis_section_3_4() -> None:
    """§3/§4: obstacle inside the safety distance → behaviour at once; back beyond 1.3 d_s."""
    s = _sup(True)
    assert s.update(_lead(0.0, 3.0)) is None
    sw = s.update(_lead(0.1, 1.4))
    assert sw is not None and sw.new == "behaviour" and "obstacle" in sw.reason
    assert s.update(_lead(0.2, 1.6)) is None  # inside the release band: stays
    assert s.update(_lead(5.0, 1.9)) is None
    sw = s.update(_lead(5.1, 2.5))
    assert sw is not None and sw.new == "leader_follower"
    assert s.switches == 2 and len(s.log) == 2
    assert str(s.log[0]).startswith("0.1 leader_follower->behaviour: obstacle at 1.40 m")


def test_min_dwell_delays_a_non_urgent_switch_section_3() -> None:
    """§3: no chatter: a non-urgent switch waits for the minimum dwell time."""
    s = _sup(True, min_dwell_s=2.0)
    s.update(_lead(0.0, 1.0))
    assert s.update(_lead(1.0, 5.0)) is None  # clear, but dwell not over
    assert s.mode == "behaviour"
    assert s.update(_lead(2.0, 5.0)) is not None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.2, 4.0), min_size=10, max_size=400))
def test_switches_are_bounded_on_any_obstacle_signal_section_3(ds: list[float]) -> None:
    """§3: whatever the lidar says, at most one exit per dwell time (and one entry each)."""
    s = _sup(True, min_dwell_s=2.0, log_size=1024)  # keeps every switch of the run
    h = 0.1
    for k, d in enumerate(ds):
        s.update(_lead(k * h, d))
    horizon = len(ds) * h
    assert s.switches <= 2 * (math.floor(horizon / 2.0) + 1)
    exits = [w for w in s.log if w.new == "leader_follower"]
    entries = {w.t: w for w in s.log if w.new == "behaviour"}
    for w in exits:  # every exit comes at least a dwell after the entry before it
        before = [t for t in entries if t < w.t]
        assert w.t - max(before) >= 2.0 - 1e-9


def test_followers_mirror_the_leaders_avoidance_from_its_broadcast_mode_section_3() -> None:
    """§3: neighbours' modes are composite information (StateBroadcast.mode)."""
    s = _sup()
    sw = s.update(_fol(0.0, neighbour_modes={0: "behaviour"}))
    assert sw is not None and sw.new == "behaviour" and "leader" in sw.reason
    assert s.update(_fol(1.0, neighbour_modes={0: "leader_follower"})) is None  # dwell
    sw = s.update(_fol(2.5, neighbour_modes={0: "leader_follower"}))
    assert sw is not None and sw.new == "l-phi"


def test_formation_error_hysteresis_section_3() -> None:
    """§3: formation error above 0.6 m → behaviour; back only below 0.3 m."""
    s = _sup()
    assert s.update(_fol(0.0, formation_error=0.5)) is None
    assert s.update(_fol(1.0, formation_error=0.7)) is not None
    assert s.update(_fol(5.0, formation_error=0.4)) is None
    assert s.update(_fol(6.0, formation_error=0.2)) is not None


def test_leader_lost_goes_leaderless_at_once_section_3() -> None:
    """§3: leader liveness: lost → virtual structure (urgent: no dwell)."""
    s = _sup()
    s.update(_fol(0.0, formation_error=0.7))
    sw = s.update(_fol(0.1, leader_lost=True))
    assert sw is not None and sw.new == "virtual_structure" and "liveliness" in sw.reason
    s2 = _sup(leaderless="new_leader")
    sw2 = s2.update(_fol(0.0, leader_age=30.0))
    assert sw2 is not None and sw2.new == "new_leader" and "no leader state" in sw2.reason


def test_leader_silent_while_neighbours_are_leaderless_section_3() -> None:
    """§3: neighbours' modes + leader age: a silent leader the others gave up on."""
    s = _sup()
    modes = {1: "virtual_structure", 2: "virtual_structure"}
    assert s.update(_fol(0.0, leader_age=12.0, neighbour_modes=modes)) is None
    sw = s.update(_fol(0.1, leader_age=16.0, neighbour_modes=modes))
    assert sw is not None and sw.new == "virtual_structure"


def test_leader_distance_out_of_range_section_3() -> None:
    """§3: leader distance: beyond comm range and silent for a heartbeat → leaderless."""
    s = _sup()
    sit = _fol(0.0, leader_distance=math.inf, comm_range=30.0, leader_age=11.0)
    sw = s.update(sit)
    assert sw is not None and "out of range" in sw.reason


def test_robot_too_close_is_urgent_section_3() -> None:
    """§3: robot-robot distance: collision avoidance at once."""
    s = _sup()
    s.update(_fol(0.0, formation_error=0.7))
    s.update(_fol(3.0, formation_error=0.0))
    sw = s.update(_fol(3.1, nearest_robot=0.4))
    assert sw is not None and sw.new == "behaviour" and "robot at" in sw.reason


def test_disabled_supervisor_never_switches_section_3() -> None:
    """§3: the switching can be turned off (a baseline)."""
    s = _sup(enabled=False)
    assert s.update(_fol(0.0, leader_lost=True)) is None and s.mode == "l-phi"
