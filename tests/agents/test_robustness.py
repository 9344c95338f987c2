"""Odd but well-formed input never crashes a brain (Fig. 2's inputs: sensor frames and held
broadcasts), the held states of eq. (14) survive agent restarts, and scenarios the agents
cannot run are refused when loaded."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

import agents.brain
import agents.estimation
import agents.references
from agents.algorithms import BehaviourBased, ConsensusLaw, VirtualStructure
from agents.brain import Brain
from agents.estimation import RangeEkf
from agents.references import FrameReferences
from agents.supervisor import LEADERLESS, Situation, Supervisor
from agents.trigger import (
    DynamicTrigger,
    Eq14Trigger,
    GuardedTrigger,
    PaperTrigger,
    PeriodicTrigger,
    make_trigger,
)
from protocol.messages import AnchorRange, LidarScan, RobotRange, SensorFrame, StateBroadcast
from protocol.scenario import (
    AvoidanceSpec,
    ControlSpec,
    EstimatorSpec,
    Scenario,
    ScenarioError,
    SupervisorSpec,
    TriggerSpec,
    load_scenario,
)

HEARTBEAT_S = TriggerSpec().heartbeat_s  # the neighbours' maximum silence (§3 rules)


def _state(robot: int, seq: int, frame: int, t: float | None = None, **kw: Any) -> StateBroadcast:
    fields: dict[str, Any] = {
        "x_bar": (0.0, 0.0),
        "v_bar": (0.0, 0.0),
        "sigma_x": 0.02,
        "mode": "leader_follower",
        "reason": "threshold",
    }
    fields.update(kw)
    return StateBroadcast(robot, seq, frame, frame * 0.1 if t is None else t, **fields)


def _empty(robot: int, frame: int, t: float | None = None, **kw: Any) -> SensorFrame:
    return SensorFrame(robot, frame, frame * 0.1 if t is None else t, [], [], (0.0, 0.0), 0.0, **kw)


# -- 1. stale frames and odd messages ------------------------------------------------


def test_duplicate_and_older_frames_are_dropped_and_counted(loop: Any, scen: Any) -> None:
    """Fig. 2 loop: a repeated or older sensor frame is dropped (the trigger of eq. (14)
    needs strictly increasing time), counted, and the next new frame runs normally."""
    lp = loop(scen(), seed=1)
    lp.run(2.0)
    b = lp.brains[1]
    last = lp.steps[-1][1]
    assert last is not None
    k = lp.k - 1
    dup = msgspec.structs.replace(lp.frame(1), frame=k, t=k * lp.sc.period_s)
    assert b.step(dup) is None  # the same frame again
    assert b.step(msgspec.structs.replace(dup, frame=k - 5, t=dup.t - 0.5)) is None
    assert b.step(msgspec.structs.replace(dup, frame=k + 1)) is None  # time did not advance
    assert b.step(msgspec.structs.replace(dup, t=dup.t + 0.05)) is None  # frame did not
    assert b.stale_frames == 4 and b.dropped == 4
    lp.run(1.0)  # frames move on again: no error
    assert b.stale_frames == 4
    assert lp.errors()[1:].max() < 0.2


def test_odd_messages_never_raise_and_bad_ones_are_counted(loop: Any, scen: Any) -> None:
    """Fig. 2's inputs at their odd extremes: nothing raises out of step/receive."""
    lp = loop(scen(), seed=1)
    lp.run(1.0)
    lead, fol = lp.brains[0], lp.brains[1]
    k = lp.k
    t = k * lp.sc.period_s
    for b in (lead, fol):
        b.receive(_state(99, 1, k - 1))  # unknown robot id
        b.receive(_state(2, 10**12, 10**9, t=1e8))  # far in the future, absurd seq
        b.receive(_state(3, 7, k - 1, x_bar=(1e6, -1e6), v_bar=(1e6, 1e6), sigma_x=1e6))
    assert lead.rejected_states == fol.rejected_states == 2
    frames = [
        _empty(0, k, lidar=LidarScan(-math.pi, 0.1, 8.0, [])),  # a lidar scan of 0 rays
        _empty(0, k + 1, lidar=LidarScan(-math.pi, 0.1, 8.0, [0.0, 1e5, 8.0])),
        _empty(0, k + 2),  # no ranges at all
        SensorFrame(
            0,
            k + 3,
            t + 0.3,
            [RobotRange(0, 0, 0, 1.0), RobotRange(7, 99, 9, 0.0), RobotRange(1, 1, 1, 1e5)],
            [AnchorRange(0, 1000, 3.0), AnchorRange(5, 0, 0.0), AnchorRange(1, 2, 1e5)],
            (1e6, -1e6),
            1e6,
        ),
        _empty(0, k + 4, t=1e9),  # a huge time step
        _empty(0, k + 5, t=1e9 + 0.1),
    ]
    for f in frames:
        for robot, b in ((0, lead), (1, fol)):
            st = b.step(msgspec.structs.replace(f, robot=robot))
            assert st is not None
            assert all(math.isfinite(u) for u in st.command.u)
    assert fol.stale_frames == lead.stale_frames == 0


def test_states_held_before_the_first_frame_that_are_dated_ahead_are_refused(scen: Any) -> None:
    """eq. (14) zero-order hold: a far-future broadcast received before the robot's first
    frame must not keep the real ones out."""
    b = Brain(scen(), 1)
    b.receive(_state(2, 10**12, 10**9, t=1e8))
    b.step(_empty(1, 1))
    assert b.rejected_states == 1 and 2 not in b.held
    b.receive(_state(2, 1, 1))
    assert b.held_state(2, 2) is not None


# -- 3. held neighbour states --------------------------------------------------------


def test_a_restarted_neighbour_is_heard_again_eq_14(scen: Any) -> None:
    """eq. (14): a restarted agent numbers its broadcasts from 1 again; its later frames
    replace what is held."""
    b = Brain(scen(), 1)
    for s in range(1, 6):
        b.receive(_state(2, s, s))
    b.receive(_state(2, 1, 40, x_bar=(0.5, 0.0)))  # restarted at frame 40
    st = b.held_state(2, 41)
    assert st is not None and st.frame == 40 and st.x_bar == (0.5, 0.0)
    b.receive(_state(2, 2, 41))
    st = b.held_state(2, 42)
    assert st is not None and st.frame == 41


def test_one_huge_sequence_number_does_not_silence_a_robot_eq_14(scen: Any) -> None:
    """eq. (14): a broadcast with an absurd seq must not hide the robot's next ones."""
    b = Brain(scen(), 1)
    b.receive(_state(2, 1, 1))
    b.receive(_state(2, 10**12, 2))
    b.receive(_state(2, 3, 3))
    st = b.held_state(2, 4)
    assert st is not None and st.frame == 3


def test_held_state_uses_only_earlier_frames_eq_14(scen: Any) -> None:
    """eq. (14) deterministic hold: a broadcast for frame k is not used at frame k, whatever
    the order the two held ones arrived in."""
    b = Brain(scen(), 1)
    b.receive(_state(2, 4, 5))
    b.receive(_state(2, 5, 6))
    st = b.held_state(2, 6)
    assert st is not None and st.frame == 5
    c = Brain(scen(), 1)
    c.receive(_state(2, 9, 6))
    c.receive(_state(2, 10, 3))  # newer seq, older frame (late, from a past incarnation)
    st = c.held_state(2, 7)
    assert st is not None and st.frame == 6
    assert c.held_state(2, 6) is not None and c.held_state(2, 6).frame == 3  # type: ignore[union-attr]
    assert c.held_state(2, 3) is None


def test_a_lost_robot_that_comes_back_is_used_again_eq_9(scen: Any) -> None:
    """eqs. (9), (11): N_i(t) is time-varying; a robot whose token reappears rejoins it."""
    b = Brain(scen(), 1)
    b.mark_lost(2)
    assert 2 in b.lost
    b.mark_alive(2)
    assert 2 not in b.lost
    b.mark_alive(3)  # never lost: nothing happens
    assert not b.lost


# -- 2. scenario validation ------------------------------------------------------------


def _load(tmp_path: Path, text: str) -> Scenario:
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\n' + text)
    return load_scenario(p)


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ('[trigger]\nrule = "paper"\nalpha = 0.0\n', "alpha > 0"),
        ('[trigger]\nrule = "paper"\nbeta = 0.0\n', "beta > 0"),
        ("[trigger]\nmin_interval_s = 12.0\nheartbeat_s = 10.0\n", "must not exceed"),
        ("[trigger]\nheartbeat_s = inf\n", "finite"),
        ("[trigger]\ndynamic_theta = inf\n", "finite"),
        ("[control]\nk1 = inf\n", "finite"),
        ("[control]\npinning = inf\n", "finite"),
        ("[estimator]\ngate_sigmas = inf\n", "finite"),
        ("[supervisor]\nmin_dwell_s = inf\n", "finite"),
        ("[supervisor]\nerror_exit_m = 1.0\nerror_enter_m = 0.5\n", "hysteresis"),
        ("[avoidance]\ngain = inf\n", "finite"),
    ],
)
def test_scenarios_the_agents_cannot_run_are_refused_at_load(
    tmp_path: Path, text: str, reason: str
) -> None:
    """eqs. (12)-(14) and §3: refused with the file, the section and the reason."""
    section = text.split("]")[0].lstrip("[")
    with pytest.raises(ScenarioError, match=rf"s\.toml: field {section}: .*{reason}"):
        _load(tmp_path, text)


@pytest.mark.parametrize(
    "spec", [ControlSpec, TriggerSpec, EstimatorSpec, SupervisorSpec, AvoidanceSpec]
)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_agent_sections_refuse_nan_and_infinity_everywhere(spec: type, bad: float) -> None:
    """Every float field of the agents' sections (eqs. (11)-(14), §3, §4)."""
    default = spec()
    checked = 0
    for f in msgspec.structs.fields(spec):
        if not isinstance(getattr(default, f.name), float):
            continue
        with pytest.raises((msgspec.ValidationError, ValueError)):
            msgspec.convert({f.name: bad}, spec)
        checked += 1
    assert checked


@pytest.mark.parametrize(
    ("rule", "cls"),
    [
        ("paper", PaperTrigger),
        ("eq14", Eq14Trigger),
        ("guarded", GuardedTrigger),
        ("dynamic", DynamicTrigger),
        ("periodic", PeriodicTrigger),
    ],
)
def test_every_valid_trigger_spec_builds_its_rule(rule: str, cls: type) -> None:
    """eqs. (12)-(14): what the schema accepts, every rule builds; unused fields are ignored."""
    sc = load_scenario("circle").with_overrides(
        trigger={"rule": rule, "heartbeat_s": 2.0, "min_interval_s": 2.0}
    )
    assert type(make_trigger(sc.trigger, 0.1, 0.0)) is cls
    assert type(Brain(sc, 1).trigger) is cls


TRIGGER_CLASSES = {
    "paper": PaperTrigger,
    "eq14": Eq14Trigger,
    "guarded": GuardedTrigger,
    "dynamic": DynamicTrigger,
    "periodic": PeriodicTrigger,
}


@pytest.mark.parametrize("rule", sorted(TRIGGER_CLASSES))
def test_make_trigger_builds_only_the_rule_asked_for(
    monkeypatch: pytest.MonkeyPatch, rule: str
) -> None:
    """eqs. (12)-(14): no throw-away triggers are built, and the one built is the rule's."""

    def boom(*_: Any, **__: Any) -> None:
        raise AssertionError("built a trigger that was not asked for")

    for other, cls in TRIGGER_CLASSES.items():
        if other != rule:
            monkeypatch.setattr(cls, "__init__", boom)
    assert type(make_trigger(TriggerSpec(rule=rule), 0.1, 0.0)) is TRIGGER_CLASSES[rule]


def test_mode_switch_is_broadcast_despite_min_interval_section_3(loop: Any, scen: Any) -> None:
    """§3: neighbours switch on each other's modes, so the switch goes out at once."""
    sc = scen(
        path={"kind": "line", "center": (-4.0, 0.0), "phase": 0.0, "speed": 0.2},
        trigger={"min_interval_s": 8.0},
        duration_s=60.0,
    )
    lp = loop(sc, seed=1, obstacles=[((0.0, 0.0), 0.5)])
    lp.run(30.0)
    lead = lp.brains[0]
    assert lead.mode_switches >= 1
    reasons = []
    for w in lead.supervisor.log:
        st = lp.steps[round(w.t / sc.period_s)][0].broadcast
        assert st is not None and st.mode == w.new
        reasons.append(st.reason)
    assert "mode" in reasons  # forced inside the minimum interval


@pytest.mark.parametrize("setting", ["all", "read"])
def test_a_switch_no_neighbour_reads_goes_out_with_the_next_broadcast_section_3(
    loop: Any, scen: Any, setting: str
) -> None:
    """trigger.switch_broadcast = "read" (the default): only the switches a neighbour acts
    on are broadcast at once; a follower's others wait for its next broadcast, carrying
    the mode. "all": every switch at once."""
    sc = scen(localisation={"followers": "relative"}, trigger={"switch_broadcast": setting})
    lp = loop(sc, seed=1)
    lp.run(60.0)
    # No manoeuvre in circle: the ū clause of _announces is the obstacle test's.
    assert all(s.broadcast is None or s.broadcast.u_bar is None for f in lp.steps for s in f)
    waited = 0
    for i, brain in enumerate(lp.brains):
        log = list(brain.supervisor.log)
        assert len(log) == brain.mode_switches  # the log holds every switch of the run
        for w, after in itertools.zip_longest(log, log[1:]):
            k = round(w.t / sc.period_s)
            st = lp.steps[k][i].broadcast
            # Read by a neighbour: the leader's, leaderless modes, and l-l when the own
            # l-l reference has the higher id (it is the one that reads it).
            ll_read = "l-l" in (w.old, w.new) and (brain._ll_reference(i) or 0) > i
            read = i == 0 or bool({w.old, w.new} & LEADERLESS) or ll_read
            if setting == "all" or read:
                assert st is not None and st.mode == w.new
                continue
            waited += 1
            assert st is None or st.reason != "mode"
            # The next broadcast says the new mode, unless the robot switched again first.
            nxt = next((s[i].broadcast for s in lp.steps[k:] if s[i].broadcast), None)
            if nxt is not None and (after is None or nxt.t < after.t):
                assert nxt.mode == w.new
    assert (waited > 0) == (setting == "read")


def test_a_switch_that_starts_or_ends_a_manoeuvre_goes_out_at_once_section_4(
    loop: Any, scen: Any
) -> None:
    """With "read", a follower's switch into or out of behaviour-based mode that starts or
    ends its manoeuvre broadcast (ū, held to second order) goes out at once: otherwise its
    neighbours would extrapolate an acceleration it no longer makes."""
    sc = scen("obstacle", localisation={"followers": "relative"})
    assert sc.trigger.switch_broadcast == "read"
    lp = loop(sc, seed=1)
    lp.run(60.0)
    started = ended = 0
    for i, brain in enumerate(lp.brains[1:], start=1):
        for w in brain.supervisor.log:
            k = round(w.t / sc.period_s)
            st = lp.steps[k][i].broadcast
            sent = [f[i].broadcast for f in lp.steps[:k] if f[i].broadcast is not None]
            u_sent = bool(sent) and sent[-1].u_bar is not None
            if u_sent and w.new != "behaviour":  # only behaviour-based mode manoeuvres
                assert st is not None and st.u_bar is None, w
                ended += 1
            elif st is not None and st.u_bar is not None and not u_sent:
                assert st.mode == w.new == "behaviour", w
                started += 1
            elif st is not None and st.reason == "mode":  # announced for another reason
                assert {w.old, w.new} & LEADERLESS or "l-l" in (w.old, w.new), w
    assert started > 0 and ended > 0


# -- 5.-7. shared code, hot path, bounded state -----------------------------------------


def test_one_module_layout_and_no_dead_state() -> None:
    """§2 / Fig. 1: the module layout lives in protocol.robot only; no unused counters,
    no unbounded switch history (§3: the log is bounded by supervisor.log_size)."""
    assert not hasattr(agents.estimation, "module_offsets")
    assert not hasattr(RangeEkf(0.1, 0.02, 0.1, EstimatorSpec().gate_sigmas), "restarts")
    s = Supervisor(SupervisorSpec(min_dwell_s=0.0, log_size=4), AvoidanceSpec())
    for k in range(40):
        s.update(
            Situation(
                heartbeat_s=HEARTBEAT_S, t=k * 0.1, is_leader=True, obstacle_distance=1.0 + (k % 2)
            )
        )
    assert s.switches == 40 and len(s.log) == 4
    assert not hasattr(s, "history")


def test_first_fix_uses_every_range_in_one_multilateration_section_2() -> None:
    """§2: ranges from module offset o to anchor a are ranges from the centre to a - o;
    the first fix is one least-squares solve over all of them."""
    anchors = np.array([[-8.0, -8.0], [8.0, -8.0], [8.0, 8.0], [-8.0, 8.0]])
    p = np.array([1.0, -2.0])
    offs = np.array([[0.0, 0.15], [0.0, -0.15]])
    pts = np.repeat(anchors, 2, axis=0)
    o = np.tile(offs, (4, 1))
    r = np.linalg.norm(p + o - pts, axis=1)
    ekf = RangeEkf(0.05, 0.02, 0.1, EstimatorSpec().gate_sigmas)
    ekf.update(pts[:3], r[:3], o[:3], None)  # three ranges, two modules, two anchors
    assert ekf.initialised
    np.testing.assert_allclose(ekf.position, p, atol=1e-6)


def test_step_evaluates_each_reference_once_per_frame(
    loop: Any, scen: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fig. 2 hot path: every robot's formation reference in one pass, one σ and no new
    algorithm objects per frame."""
    lp = loop(scen(), seed=1)
    lp.run(3.0)
    calls: list[float] = []
    real = agents.references.formation_references

    def counting(sc: Scenario, t: float, sample: Any = None, offsets: Any = None) -> Any:
        calls.append(t)
        return real(sc, t, sample, offsets)

    sig = {"n": 0}
    real_sigma = RangeEkf.sigma_position

    def sigma(self: RangeEkf) -> float:
        sig["n"] += 1
        return float(real_sigma.fget(self))  # type: ignore[attr-defined]

    def no_new(*_: Any, **__: Any) -> None:
        raise AssertionError("an algorithm object was built in the loop")

    monkeypatch.setattr(agents.references, "formation_references", counting)
    monkeypatch.setattr(RangeEkf, "sigma_position", property(sigma))
    for cls in (BehaviourBased, ConsensusLaw, VirtualStructure):
        monkeypatch.setattr(cls, "__init__", no_new)
    b = lp.brains[1]
    f = lp.frame(1)
    assert len(f.robot_ranges) == 12  # four module ranges to each of three robots
    assert sorted(b.held) == [0, 2, 3]
    b.step(f)
    assert calls == [f.t]
    assert sig["n"] == 1
    lp.brains[0].step(lp.frame(0))  # the leader's path (virtual structure) too


def test_hosted_brains_share_one_reference_evaluation_per_frame(
    loop: Any, scen: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The robots one process hosts share one :class:`FrameReferences`: every robot's
    reference is evaluated once per frame for all of them, and their steps are the same,
    bit for bit, as with a reference evaluation each."""
    sc = scen()
    own, shared = loop(sc, seed=2), loop(sc, seed=2)
    refs = FrameReferences(sc)
    shared.brains = [Brain(sc, i, refs) for i in range(sc.robots)]
    calls: list[float] = []
    real = agents.references.formation_references

    def counting(sc: Scenario, t: float, sample: Any = None, offsets: Any = None) -> Any:
        calls.append(t)
        return real(sc, t, sample, offsets)

    for _ in range(30):
        a = own.step()
        monkeypatch.setattr(agents.references, "formation_references", counting)
        b = shared.step()
        monkeypatch.undo()
        assert [s.command.u for s in a if s] == [s.command.u for s in b if s]
        assert [s.broadcast for s in a if s] == [s.broadcast for s in b if s]
    assert calls == [k * sc.period_s for k in range(30)]


def test_a_rejoining_neighbour_gets_a_fresh_broadcast(loop: Any, scen: Any) -> None:
    """Issue 11, rejoin: a neighbour whose token comes back is sent this robot's state at
    the next frame (reason "rejoin"), not only when the trigger next fires."""
    lp = loop(scen(), seed=4)
    lp.run(12.0)
    b = lp.brains[1]
    b.mark_lost(2)
    lp.run(1.0)
    b.mark_alive(2)
    assert 2 not in b.lost
    steps = lp.step()
    out = steps[1]
    assert out is not None and out.broadcast is not None and out.broadcast.reason == "rejoin"
    assert b.trigger.counts["rejoin"] == 1
    b.mark_alive(3)  # never lost: nothing to resend
    again = lp.step()[1]
    assert again is not None
    assert again.broadcast is None or again.broadcast.reason != "rejoin"
    assert b.trigger.counts["rejoin"] == 1
