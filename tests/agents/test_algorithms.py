"""Tests of agents.algorithms: the three traditional formation algorithms of §3 (leader-
follower l-φ and l-l, behaviour-based, virtual structure) and eq. (11), each used alone."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from msgspec.structs import replace

from agents.algorithms import (
    ALGORITHMS,
    Algorithm,
    BehaviourBased,
    ConsensusLaw,
    Context,
    Gains,
    LeaderFollowerLL,
    LeaderFollowerLPhi,
    Peer,
    VirtualStructure,
    make_algorithm,
)
from agents.avoidance import Obstacle
from protocol.scenario import AvoidanceSpec, ControlSpec

REF = np.array([1.2, 0.0])  # own slot: leader at the origin + offset (1.2, 0)
LEADER_REF = np.zeros(2)


def _leader(xb: tuple[float, float] = (0.3, -0.2)) -> Peer:
    return Peer(0, np.array(xb), np.zeros(2), LEADER_REF, 0.0, 1.2, "leader_follower")


GAINS = Gains.from_spec(ControlSpec(), AvoidanceSpec())


def _ctx(x: np.ndarray, v: np.ndarray, **kw: object) -> Context:
    """Robot i on its slot's reference, the scenario's default gains (``weights`` apart)."""
    weights = kw.pop("weights", None)
    gains = GAINS if weights is None else replace(GAINS, weights=weights)
    base: dict[str, object] = {
        "x_bar": x,
        "v_bar": v,
        "ref": REF,
        "v_ref": np.array([0.2, 0.0]),
        "a_ref": np.zeros(2),
        "heading": 0.0,
        "neighbours": (),
        "pin": None,
        "obstacle": None,
        "gains": gains,
    }
    base.update(kw)
    return Context(**base)  # type: ignore[arg-type]


def _settle(algo: Algorithm, seconds: float = 30.0, **kw: object) -> np.ndarray:
    """A single double integrator (eq. (8)) driven by the algorithm alone; returns x̄."""
    x, v, h = np.array([0.4, 0.3]), np.zeros(2), 0.05
    for _ in range(round(seconds / h)):
        u = algo.control(_ctx(x, v, **kw)).u
        x, v = x + v * h + 0.5 * u * h * h, v + u * h
    return x


def test_consensus_eq_11_follows_the_leader_where_it_is() -> None:
    """eq. (11), §3 leader-follower: the follower keeps its offset to the displaced leader."""
    x = _settle(ConsensusLaw(), pin=_leader())
    np.testing.assert_allclose(x, [0.3, -0.2], atol=1e-3)


def test_virtual_structure_holds_its_slot_without_a_leader() -> None:
    """§3 virtual structure: the slot on the reference path, no leader needed."""
    x = _settle(VirtualStructure(), pin=None)
    np.testing.assert_allclose(x, [0.0, 0.0], atol=1e-3)


def test_l_phi_converges_and_matches_eq_11_to_first_order() -> None:
    """§3 leader-follower l-φ: distance and bearing to the leader."""
    x = _settle(LeaderFollowerLPhi(), pin=_leader())
    np.testing.assert_allclose(x, [0.3, -0.2], atol=1e-3)
    small = np.array([1e-4, -2e-4])
    ctx = _ctx(small, np.zeros(2), pin=_leader((0.0, 0.0)))
    u_lphi = LeaderFollowerLPhi().control(ctx).u
    u_cons = ConsensusLaw().control(ctx).u
    np.testing.assert_allclose(u_lphi, u_cons, rtol=0.01, atol=1e-8)


def test_l_l_holds_the_distances_to_two_neighbours() -> None:
    """§3 leader-follower l-l: distances to two neighbours."""
    other = Peer(2, np.zeros(2), np.zeros(2), np.array([-0.6, 1.04]), 0.25, 1.8, "")
    algo = LeaderFollowerLL()
    x = _settle(algo, 90.0, pin=_leader((0.0, 0.0)), neighbours=(other,))
    pos = x + REF
    assert abs(np.linalg.norm(pos - LEADER_REF) - 1.2) < 1e-3
    assert abs(np.linalg.norm(pos - other.ref) - np.linalg.norm(REF - other.ref)) < 1e-3
    # Fewer than two robots held: falls back to l-φ.
    x1 = _settle(algo, pin=_leader())
    np.testing.assert_allclose(x1, [0.3, -0.2], atol=1e-3)


def test_behaviour_based_goal_is_the_slot_beside_a_swerving_leader_section_4() -> None:
    """§3 behaviour-based, §4: while the leader announces a manoeuvre, the goal (own slot
    beside it) and formation keeping (eq. (11)) agree whatever the weights, so a follower
    keeps the shape while the leader leaves its path; otherwise the goal is the slot of
    the reference path, and equal weights settle half-way."""
    swerving = msgspec.structs.replace(_leader(), u_bar=np.zeros(2))
    for w in ([1.0, 1.0, 1.0, 1.0], [1.0, 0.0, 0.0, 0.0], [0.25, 1.0, 1.0, 1.0]):
        x = _settle(BehaviourBased(), pin=swerving, weights=np.array(w))
        np.testing.assert_allclose(x, [0.3, -0.2], atol=1e-3)
    w = np.array([1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(
        _settle(BehaviourBased(), pin=_leader(), weights=w), [0.15, -0.1], atol=1e-3
    )
    x_goal = _settle(BehaviourBased(), pin=_leader(), weights=np.array([1.0, 0.0, 0, 0]))
    np.testing.assert_allclose(x_goal, [0.0, 0.0], atol=1e-3)


def test_behaviour_based_blends_goal_and_formation_by_weights() -> None:
    """§3 behaviour-based: the goal beside a swerving leader sees it alone, formation
    keeping its neighbours too (eq. (11)); blended, each pulls with its weight times its
    stiffness."""
    other = Peer(2, np.array([0.4, 0.0]), np.zeros(2), np.array([-0.6, 1.04]), 1.0, 1.8, "")
    swerving = Peer(0, np.zeros(2), np.zeros(2), LEADER_REF, 0.0, 1.2, "behaviour", np.zeros(2))
    kw = {"pin": swerving, "neighbours": (other,)}
    x_goal = _settle(BehaviourBased(), weights=np.array([1.0, 0.0, 0.0, 0.0]), **kw)
    x_form = _settle(BehaviourBased(), weights=np.array([0.0, 1.0, 0.0, 0.0]), **kw)
    x_both = _settle(BehaviourBased(), weights=np.array([1.0, 1.0, 0.0, 0.0]), **kw)
    np.testing.assert_allclose(x_goal, [0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(x_form, [0.2, 0.0], atol=1e-3)  # pinning 1, a_ij 1: half-way
    # goal: x (towards 0); formation: 2x - 0.4 (towards 0.2, stiffness c_i0 + a_ij = 2)
    np.testing.assert_allclose(x_both, [0.4 / 3.0, 0.0], atol=1e-3)


@pytest.mark.parametrize("name", ["consensus", "l-phi", "l-l", "behaviour"])
def test_followers_feed_the_leaders_manoeuvre_forward(name: str) -> None:
    """The leader's announced ū_0 enters every pinned law as feed-forward (docs/design.md,
    "Manoeuvres"): at zero error the follower accelerates exactly with the leader."""
    lead = Peer(
        0, np.zeros(2), np.zeros(2), LEADER_REF, 0.0, 1.2, "behaviour", np.array([0.1, -0.3])
    )
    other = Peer(2, np.zeros(2), np.zeros(2), np.array([-0.6, 1.04]), 0.25, 1.8, "")
    ctx = _ctx(np.zeros(2), np.zeros(2), pin=lead, neighbours=(other,))
    np.testing.assert_allclose(make_algorithm(name).control(ctx).u, [0.1, -0.3], atol=1e-12)
    leaderless = _ctx(np.zeros(2), np.zeros(2), pin=None)
    np.testing.assert_allclose(VirtualStructure().control(leaderless).u, [0.0, 0.0], atol=1e-12)


def test_behaviour_based_adds_obstacle_and_collision_terms_section_4() -> None:
    """§3/§4: with an obstacle inside the safety distance the push is added to the task."""
    ob = Obstacle(0.5, np.array([-1.0, 0.0]), 3)
    ctx = _ctx(np.zeros(2), np.zeros(2), obstacle=ob)
    assert BehaviourBased().control(ctx).u[0] < -1.0
    near = Peer(3, np.zeros(2), np.zeros(2), REF + np.array([0.3, 0.0]), 0.25, 0.3, "")
    ctx2 = _ctx(np.zeros(2), np.zeros(2), neighbours=(near,), pin=_leader((0.0, 0.0)))
    assert BehaviourBased().control(ctx2).u[0] < -0.5


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_every_algorithm_is_usable_alone_section_3(name: str) -> None:
    """§3 "modular": one interface; each algorithm alone brings the robot to rest near its slot."""
    algo = make_algorithm(name)
    assert algo.name == name
    x = _settle(algo, pin=_leader((0.0, 0.0)))
    assert np.linalg.norm(x) < 1e-2
    with pytest.raises(ValueError, match="unknown algorithm"):
        make_algorithm("nope")
