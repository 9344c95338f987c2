"""Brain-level closed-loop tests: Fig. 2 (ranging → estimation → formation feedback →
trigger), the supervisor of §3 in the loop (leader lost), and the leader's obstacle
avoidance of §4 with a synthetic lidar."""

from __future__ import annotations

import ast
import copy
import importlib
import inspect
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from agents.brain import Brain
from agents.supervisor import FOLLOWING
from protocol.paths import formation_reference


def test_fig2_loop_holds_the_formation_with_few_broadcasts(loop: Any, scen: Any) -> None:
    """Fig. 2 and eqs. (12)-(14) in the loop: ranges → EKF → eq. (11) → trigger."""
    lp = loop(scen(), seed=1)
    errs = []
    for _ in range(300):
        lp.step()
        if lp.t > 10.0:
            errs.append(lp.errors())
    rmse = np.sqrt(np.mean(np.square(errs), axis=0))
    assert rmse[1:].max() < 0.05
    assert lp.broadcasts.sum() < 0.15 * 300 * 4  # far fewer than periodic
    assert all(b.sources == ["anchors", "robots", "odometry"] for b in lp.brains[1:])
    assert lp.brains[0].sources == ["anchors", "odometry", "lidar"]  # the sim scans always


def test_broadcast_is_in_error_coordinates_eq_15(loop: Any, scen: Any) -> None:
    """eq. (15): x̄_i = x_i - x_0(t) - x_di, v̄_i = v_i - v_0(t), plus heading and mode."""
    lp = loop(scen(trigger={"rule": "periodic"}), seed=1)
    lp.run(3.0)
    b = lp.brains[2]
    st = lp.steps[-1][2].broadcast
    ref = formation_reference(lp.sc, 2, st.t)
    np.testing.assert_allclose(st.x_bar, b.ekf.position - ref.position, atol=1e-12)
    np.testing.assert_allclose(st.v_bar, b.ekf.velocity - ref.velocity, atol=1e-12)
    assert st.mode == "l-phi"
    # The heading it measured: the sim's face_leader heading, held by the yaw controller.
    assert st.heading != 0.0 and st.heading == pytest.approx(float(lp.heading[2]), abs=0.01)
    assert st.sigma_x == pytest.approx(b.ekf.sigma_position)  # what the dead-band uses


def test_lockstep_is_deterministic_for_a_seed(loop: Any, scen: Any) -> None:
    """Fig. 2: a pure brain: the same inputs give the same commands and broadcasts."""
    runs = []
    for _ in range(2):
        lp = loop(scen(), seed=7)
        lp.run(8.0)
        runs.append((lp.broadcasts.tolist(), [s.command.u for s in lp.steps[-1] if s]))
    assert runs[0] == runs[1]


@pytest.mark.parametrize("law", ["consensus", "l-phi", "l-l"])
def test_each_follower_law_holds_the_formation_section_3(loop: Any, scen: Any, law: str) -> None:
    """§3 leader-follower (eq. (11), l-φ, l-l) in the loop, each alone."""
    lp = loop(scen(control={"follower_law": law}, supervisor={"composite": False}), seed=3)
    lp.run(25.0)
    # l-l holds distances only: the weakly conditioned direction wanders more under noise.
    assert lp.errors()[1:].max() < (0.2 if law == "l-l" else 0.1)


def test_leader_lost_followers_go_leaderless_and_keep_tracking_section_3(
    loop: Any, scen: Any
) -> None:
    """§3: the leader is lost → followers switch to the virtual structure, not stall."""
    lp = loop(scen(), seed=2)
    lp.run(12.0)
    assert lp.brains[0].mode == "leader_follower"
    assert all(b.mode in FOLLOWING for b in lp.brains[1:])
    lp.lose(0)
    lp.run(20.0)
    for b in lp.brains[1:]:
        assert b.mode == "virtual_structure"
        assert b.mode_switches == 1
        assert "liveliness" in b.switch_log[-1]
    assert lp.errors()[1:].max() < 0.1
    v_ref = formation_reference(lp.sc, 1, lp.t).velocity
    for i in (1, 2, 3):  # moving along the path at the reference speed: not stalled
        assert np.linalg.norm(lp.v[i] - v_ref) < 0.05
        assert np.linalg.norm(lp.v[i]) > 0.15


def test_leader_lost_new_leader_option_section_3(loop: Any, scen: Any) -> None:
    """§3: leaderless alternative: the lowest id left leads; the formation holds."""
    lp = loop(scen(supervisor={"leaderless": "new_leader"}), seed=2)
    lp.run(10.0)
    lp.lose(0)
    lp.run(20.0)
    assert all(b.mode == "new_leader" for b in lp.brains[1:])
    assert lp.errors()[1:].max() < 0.1


def _obstacle_run(loop: Any, scen: Any, seconds: float = 50.0) -> tuple[Any, float]:
    sc = scen(
        path={"kind": "line", "center": (-4.0, 0.0), "phase": 0.0, "speed": 0.2},
        duration_s=60.0,
    )
    obstacle = ((0.0, 0.0), 0.5)
    lp = loop(sc, seed=1, obstacles=[obstacle])
    clearance = np.inf
    for _ in range(round(seconds / sc.period_s)):
        lp.step()
        clearance = min(clearance, float(np.linalg.norm(lp.p[0])) - 0.5)
    return lp, clearance


def test_leader_enters_and_leaves_avoidance_with_bounded_switches_section_4(
    loop: Any, scen: Any
) -> None:
    """§4 (Fig. 4) and §3: an obstacle on the leader's path: it enters behaviour-based
    avoidance, passes without touching it, leaves it and returns to its unchanged task;
    the followers switch with it on its broadcast mode; every count is bounded."""
    lp, clearance = _obstacle_run(loop, scen)
    lead = lp.brains[0]
    hist = lead.supervisor.log
    assert [w.new for w in hist][:2] == ["behaviour", "leader_follower"]
    assert 2 <= lead.mode_switches <= 4
    assert lead.mode == "leader_follower"
    assert clearance > 0.3  # never closer than 30 cm to the obstacle's surface
    peak = max(float(np.linalg.norm(s[0].x_bar)) for s in lp.steps if s[0] is not None)
    assert peak > 0.5  # it did leave the path to go round
    assert lp.errors()[0] < 0.1  # and came back to the same task
    for b in lp.brains[1:]:
        assert "behaviour" in [w.new for w in b.supervisor.log]
        assert b.mode_switches <= 4 and b.mode in FOLLOWING
    # Every switch was broadcast at once, carrying the new mode.
    for w in hist:
        k = round(w.t / lp.sc.period_s)
        st = lp.steps[k][0].broadcast
        assert st is not None and st.mode == w.new


def test_followers_hold_the_shape_round_the_obstacle_section_4(loop: Any, scen: Any) -> None:
    """§4: "maintain the team shape": relative to the leader the formation stays tight."""
    lp, _ = _obstacle_run(loop, scen, seconds=45.0)
    worst = max(float(lp_err) for lp_err in lp.shape_errors()[1:])
    assert worst < 0.15


@pytest.mark.parametrize("hold", ["manoeuvre", "zero"])
def test_the_leader_announces_its_manoeuvre_and_followers_hold_it(
    loop: Any, scen: Any, hold: str
) -> None:
    """docs/design.md, "Manoeuvres": in behaviour-based avoidance the leader's broadcasts
    carry ū_0 = u_0 - a_ref; a follower holds them to second order (eq. (8) run forward)
    and its laws feed ū_0 forward; on its path, or with ``trigger.hold = "zero"`` (the
    paper's), every broadcast is held zero-order."""
    sc = scen(
        path={"kind": "line", "center": (-4.0, 0.0), "phase": 0.0, "speed": 0.2},
        duration_s=60.0,
        trigger={"hold": hold},
    )
    lp = loop(sc, seed=1, obstacles=[((0.0, 0.0), 0.5)])
    lp.run(25.0)
    sent = [s[0].broadcast for s in lp.steps if s[0] is not None and s[0].broadcast]
    announced = [st for st in sent if st.u_bar is not None]
    assert all(st.mode == "behaviour" for st in announced)
    if hold == "zero":
        assert not announced
        return
    assert len(announced) >= 2 and any(np.hypot(*st.u_bar) > 0.05 for st in announced)
    assert all(st.u_bar is None for st in sent if st.mode != "behaviour")
    follower = lp.brains[1]
    st = follower.held_state(0, follower._frame + 1)
    assert st is not None and st.u_bar is not None
    peer = follower._peer(st, 0.0, 1.0, relative=False)
    tau = follower._t - st.t
    assert tau > 0.0
    u = np.array(st.u_bar)
    np.testing.assert_allclose(peer.v_bar, np.array(st.v_bar) + u * tau, atol=1e-12)
    np.testing.assert_allclose(
        peer.x_bar, np.array(st.x_bar) + np.array(st.v_bar) * tau + 0.5 * u * tau**2, atol=1e-12
    )
    np.testing.assert_array_equal(peer.u_bar, u)
    # The followers going with the swerve announce theirs, in behaviour-based mode only.
    going = [s[1].broadcast for s in lp.steps if s[1] is not None and s[1].broadcast]
    assert any(st.u_bar is not None for st in going)
    assert all(st.mode == "behaviour" for st in going if st.u_bar is not None)


def test_followers_in_behaviour_mode_announce_nothing_while_the_leader_tracks(
    loop: Any, scen: Any
) -> None:
    """docs/design.md, "Manoeuvres": pinned to behaviour-based mode on `circle`, where
    the leader never swerves, followers hold zero-order (their deviation is noise)."""
    lp = loop(scen(supervisor={"fixed_mode": "behaviour"}), seed=1)
    lp.run(15.0)
    sent = [s.broadcast for row in lp.steps for s in row if s is not None and s.broadcast]
    assert sent and all(st.u_bar is None for st in sent)
    assert all(b.mode == "behaviour" for b in lp.brains[1:])


def test_no_anchors_formation_error_relative_to_the_leader_is_bounded(loop: Any, scen: Any) -> None:
    """§2 / Fig. 2 without anchors: neighbour ranges + odometry keep the shape."""
    lp = loop(scen(arena={"anchors": []}), seed=4)
    lp.run(30.0)
    assert lp.shape_errors()[1:].max() < 0.2
    assert all("anchors" not in b.sources for b in lp.brains)
    assert all("robots" in b.sources for b in lp.brains[1:])


def test_delayed_control_still_tracks_eq_11(loop: Any, scen: Any) -> None:
    """eq. (11) with τ = h: the formation holds."""
    lp = loop(scen(control={"delay_s": 0.1}), seed=5)
    lp.run(20.0)
    assert lp.errors()[1:].max() < 0.1


def test_paper_sampling_holds_delta_between_own_triggers_eq_11(loop: Any, scen: Any) -> None:
    """eq. (11) literally: δ held from the robot's own last trigger t_k^i (periodic here)."""
    lp = loop(scen(control={"sample": "trigger"}, trigger={"rule": "periodic"}), seed=5)
    lp.run(20.0)
    assert lp.errors()[1:].max() < 0.1


def test_brain_rejects_bad_robot_ids(scen: Any) -> None:
    """Fig. 2: one brain per robot 0..N-1."""
    with pytest.raises(ValueError, match="outside"):
        Brain(scen(), 4)


def test_agents_never_read_ground_truth() -> None:
    """docs/design.md: agents never read ground truth, nor import the sim."""
    root = Path(__file__).resolve().parents[2] / "agents"
    for path in root.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert not (node.module or "").startswith("sim"), path
                assert all(a.name != "Truth" for a in node.names), path
            if isinstance(node, ast.Import):
                assert all(not a.name.startswith("sim") for a in node.names), path


BRAIN_MODULES = [
    "agents.brain",
    "agents.estimation",
    "agents.formation",
    "agents.algorithms",
    "agents.supervisor",
    "agents.avoidance",
    "agents.topology",
    "agents.trigger",
    "agents.uwb",
]
CITES = ("eq.", "eqs.", "Eq.", "Eqs.", "§", "Section", "section", "Fig.")


def _public_callables(modname: str) -> list[tuple[str, Callable[..., Any]]]:
    mod = importlib.import_module(modname)
    out: list[tuple[str, Callable[..., Any]]] = []
    for name in getattr(mod, "__all__", []):
        obj = getattr(mod, name)
        if inspect.isfunction(obj):
            out.append((f"{modname}.{name}", obj))
        elif inspect.isclass(obj) and obj.__module__ == modname:
            for mname, m in vars(obj).items():
                if mname.startswith("_"):
                    continue
                f = m.fget if isinstance(m, property) else m
                if inspect.isfunction(f):
                    out.append((f"{modname}.{name}.{mname}", f))
    return out


@pytest.mark.parametrize("modname", BRAIN_MODULES)
def test_every_public_function_cites_the_paper(modname: str) -> None:
    """Every row: each public function of the brain has a docstring citing its equation or
    section (numpydoc; the test checks the citation)."""
    missing = [
        n for n, f in _public_callables(modname) if not any(c in (f.__doc__ or "") for c in CITES)
    ]
    assert not missing, missing


@pytest.mark.parametrize("setting", ["bounded", "reference", "held"])
def test_neighbour_velocity_in_the_law_eq_11(loop: Any, scen: Any, setting: str) -> None:
    """Eq. (11)'s δ_iv with event-triggered v̄_j (``control.neighbour_velocity``).

    A follower neighbour's held v̄_j that its silence contradicts (0.3 m/s off, 2 s old,
    while its x̄_j stayed within its dead-band) must not bias the damping term:
    ``bounded`` cuts it to dead-band / age, ``reference`` takes 0, ``held`` (the paper's
    zero-order hold) passes it on. The track still predicts with it in every case.
    """
    sc = scen(
        control={"follower_law": "consensus", "neighbour_velocity": setting},
        supervisor={"composite": False},
        localisation={"followers": "relative"},
        trigger={"hold": "manoeuvre"},  # zero-order without ū (the decaying hold: below)
    )
    lp = loop(sc, seed=1)
    lp.run(5.0)
    frame = lp.frame(1)
    st = lp.brains[1].held_state(2, frame.frame)
    assert st is not None and st.u_bar is None
    age = 2.0
    bogus = msgspec.structs.replace(
        st, seq=st.seq + 1, t=frame.t - age, v_bar=(st.v_bar[0] + 0.3, st.v_bar[1])
    )
    held, stale = copy.deepcopy(lp.brains[1]), copy.deepcopy(lp.brains[1])
    stale.receive(bogus)
    a, b = held.step(frame), stale.step(frame)
    assert a is not None and b is not None
    du = float(np.hypot(*np.subtract(b.command.u, a.command.u)))
    peer = next(p for p in stale._topology(frame).neighbours if p.robot == 2)
    v = float(np.hypot(*peer.v_bar))
    # 4 robots: the "hold" dead-band, 3 √2 σ_x, over the 2 s since the broadcast.
    bound = sc.trigger.deadband_sigmas * np.sqrt(2.0) * st.sigma_x / age
    if setting == "held":
        np.testing.assert_allclose(peer.v_bar, bogus.v_bar)
        assert du > 0.1  # k2 a_12 Δv̄_2 through δ_iv: 1.8 x 0.25 x 0.3 m/s²
    else:
        assert v == (pytest.approx(bound) if setting == "bounded" else 0.0)
        assert v < 0.2 * float(np.hypot(*bogus.v_bar))
        # Left: k2 a_12 times the bound, and the track's prediction with v̄_2 (0.03 m over
        # the frame) through δ_ix.
        assert du < 0.05


def test_the_decaying_hold_drives_the_law_and_the_track_alike(loop: Any, scen: Any) -> None:
    """``trigger.hold = "decay"``: a follower neighbour's 2 s old v̄_j reaches eq. (11)'s
    δ_iv and its track's prediction as ``v̄_j e^(-(2 - h)/T)``, x̄_j as its integral;
    "manoeuvre", and the leader's broadcast either way, pass v̄_j on as sent."""
    sc = scen(
        supervisor={"composite": False},
        localisation={"followers": "relative"},
        trigger={"hold": "decay", "hold_decay_s": 0.8},
    )
    lp = loop(sc, seed=1)
    lp.run(5.0)
    frame = lp.frame(1)
    st = lp.brains[1].held_state(2, frame.frame)
    assert st is not None and st.u_bar is None
    age, t_c = 2.0, sc.trigger.hold_decay_s
    old = msgspec.structs.replace(
        st, seq=st.seq + 1, t=frame.t - age, v_bar=(st.v_bar[0] + 0.3, st.v_bar[1])
    )
    brain = copy.deepcopy(lp.brains[1])
    brain.receive(old)
    assert brain.step(frame) is not None
    e = math.exp(-(age - sc.period_s) / t_c)
    want_v = np.multiply(old.v_bar, e)
    np.testing.assert_allclose(brain._held(old)[1], want_v, rtol=1e-12)
    np.testing.assert_allclose(brain._track_v_bar(old), want_v, rtol=1e-12)
    np.testing.assert_allclose(
        brain._held(old)[0], np.add(old.x_bar, np.multiply(old.v_bar, t_c * (1 - e))), rtol=1e-12
    )
    peer = next(p for p in brain._topology(frame).neighbours if p.robot == 2)
    np.testing.assert_allclose(peer.v_bar, want_v, rtol=1e-12)
    zoh = Brain(sc.with_overrides(trigger={"hold": "manoeuvre"}), 1)
    zoh._t = brain._t
    np.testing.assert_array_equal(zoh._held(old)[1], old.v_bar)
    assert zoh._track_v_bar(old) == old.v_bar
    # The leader's broadcasts stay zero-order (it tracks its path, outside the loop).
    lead = lp.brains[1].held_state(0, frame.frame)
    assert lead is not None and lead.u_bar is None
    lead = msgspec.structs.replace(lead, seq=lead.seq + 1, t=frame.t - age)
    np.testing.assert_array_equal(brain._held(lead)[1], lead.v_bar)
    assert brain.trigger.hold_decay_s == t_c and lp.brains[0].trigger.hold_decay_s == 0.0


def test_the_leaders_track_does_not_go_stale_with_its_silence(loop: Any, scen: Any) -> None:
    """Section 2's tracks: a follower neighbour's held velocity goes stale with its
    broadcast's age, the leader's does not (the track predicts it with the reference's
    velocity plus its soft-thresholded deviation), so its σ is one frame's."""
    sc = scen(supervisor={"composite": False}, localisation={"followers": "relative"})
    lp = loop(sc, seed=1)
    lp.run(5.0)
    frame = lp.frame(1)
    brain = lp.brains[1]
    lead, peer = brain.held_state(0, frame.frame), brain.held_state(2, frame.frame)
    assert lead is not None and peer is not None
    old = 4.0
    stale_lead = msgspec.structs.replace(lead, t=brain._t - old)
    stale_peer = msgspec.structs.replace(peer, t=brain._t - old)
    assert brain._age(stale_lead) == sc.period_s
    assert brain._age(stale_peer) == pytest.approx(old)
    # Through the tracks' prediction: the leader's track grows its P as for a fresh
    # broadcast however old the held one is.
    fresh_brain, stale_brain = copy.deepcopy(brain), copy.deepcopy(brain)
    stale_brain.receive(msgspec.structs.replace(stale_lead, seq=lead.seq + 1))
    nxt = lp.frame(1)
    fresh_brain._advance(nxt)
    stale_brain._advance(nxt)
    fresh_brain._fix_neighbours(nxt)
    stale_brain._fix_neighbours(nxt)
    np.testing.assert_allclose(stale_brain.tracks[0].P, fresh_brain.tracks[0].P, rtol=1e-12)
