import numpy as np

from protocol.bus import Sample
from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import AgentStatus, SimEvent, SimReport, StateBroadcast, Truth
from protocol.paths import formation_reference
from protocol.scenario import load_scenario
from swarm.report import build_summary, format_table
from swarm.tap import Tap


def _feed(tap: Tap, keys: Keys, sc, broadcasts: dict[int, int]) -> None:  # type: ignore[no-untyped-def]
    for k in range(sc.frames):
        t = k * sc.period_s
        pos = [tuple(formation_reference(sc, i, t).position.tolist()) for i in range(sc.robots)]
        vel = [(0.0, 0.0)] * sc.robots
        tap.consume(Sample(keys.truth, encode(Truth(k, t, pos, vel, [0.0] * sc.robots))))
    for i, count in broadcasts.items():
        for s in range(count):
            st = StateBroadcast(i, s + 1, s, 0.0, (0, 0), (0, 0), 0.01, "m", "threshold")
            tap.consume(Sample(keys.state(i), encode(st)))
    tap.consume(Sample(keys.state(1), b"\x00junk"))
    tap.consume(Sample(keys.clock, encode(SimEvent("end", sc.frames, sc.duration_s))))
    tap.consume(
        Sample(
            keys.clock,
            encode(SimReport(sc.frames, [0] * sc.robots, [None] * sc.robots, 0, 1.0)),
        )
    )
    for i in range(sc.robots):
        status = AgentStatus(i, sc.frames, sc.duration_s, broadcasts[i], 0, "m", 0, 0, final=True)
        tap.consume(Sample(keys.status(i), encode(status)))


def test_summary_schema_and_counts_come_from_the_tap() -> None:
    sc = load_scenario("circle")
    keys = Keys("t")
    tap = Tap(keys, sc.robots, sc.frames)
    sent = {0: 6, 1: 30, 2: 12, 3: 0}
    _feed(tap, keys, sc, sent)
    assert tap.finals.is_set()
    s = build_summary(sc, tap, transport="memory", wall_s=1.0)
    assert s["schema"] == "swarm.summary/1"
    for key in (
        "scenario",
        "trigger",
        "seed",
        "duration_s",
        "period_s",
        "transport",
        "clock",
        "uwb_sigma_m",
        "robots",
        "totals",
    ):
        assert key in s
    assert [r["state_messages"] for r in s["robots"]] == [6, 30, 12, 0]
    assert [r["triggers"] for r in s["robots"]] == [6, 30, 12, 0]
    assert s["robots"][0]["role"] == "leader" and s["robots"][1]["role"] == "follower"
    assert all(r["rmse_m"] == 0.0 for r in s["robots"])
    tot = s["totals"]
    assert tot["state_messages"] == 48
    assert tot["periodic_messages"] == 4 * sc.frames
    assert tot["message_ratio"] == round(48 / (4 * sc.frames), 6)
    assert tot["invalid_messages_at_tap"] == 1
    table = format_table(s)
    assert "follower" in table and "ratio 0.0200" in table


def test_periodic_messages_stop_at_a_robot_s_loss() -> None:
    sc = load_scenario("circle")
    keys = Keys("t")
    tap = Tap(keys, sc.robots, sc.frames)
    tap.consume(Sample(keys.clock, encode(SimEvent("lost", 300, 30.0, robot=2))))
    s = build_summary(sc, tap, transport="memory", wall_s=1.0)
    assert s["robots"][2]["lost_at_s"] == 30.0
    assert s["totals"]["periodic_messages"] == 3 * sc.frames + 300
    assert np.isnan(tap.truth_t).all() and s["totals"]["frames_recorded"] == 0
