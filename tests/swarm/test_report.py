import json

import msgspec
import numpy as np
import pytest

from protocol.bus import Sample
from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import AgentStatus, SimEvent, SimReport, StateBroadcast, Truth
from protocol.paths import formation_reference
from protocol.scenario import load_scenario
from swarm.report import build_summary, format_table
from swarm.summary import decode_summary, encode_summary, summary_schema
from swarm.tap import Tap

#: summary.json's keys in order, as they were when the summary was a dict (schema /1)
SUMMARY_KEYS = [
    "schema",
    "scenario",
    "trigger",
    "trigger_rule",
    "seed",
    "robots_count",
    "duration_s",
    "period_s",
    "transport",
    "clock",
    "uwb_sigma_m",
    "error_reference",
    "robots",
    "totals",
    "messages_by_key",
]
ROBOT_KEYS = [
    "id",
    "role",
    "rmse_m",
    "max_error_m",
    "state_messages",
    "state_bytes",
    "triggers",
    "heartbeats",
    "mode_switches",
    "dropped_messages",
    "deadline_misses",
    "lost_at_s",
    "final_status",
    "sources",
    "rejected_ranges",
    "switch_log",
    "formation_rmse_m",
    "formation_max_m",
    "loss_dropped",  # appended (issue 11, --loss)
    "rejoined_at_s",  # appended (issue 11, rejoin)
    "rmse_after_rejoin_m",
    "braked_frames",  # appended (issue 11, partition)
    "step_p50_ms",  # appended (issue 9, what a frame costs)
    "step_p99_ms",
    "step_max_ms",
]
TOTALS_KEYS = [
    "state_messages",
    "state_bytes",
    "periodic_messages",
    "message_ratio",
    "follower_rmse_m",
    "sensor_messages",
    "sensor_bytes",
    "command_messages",
    "frames_recorded",
    "frames",
    "invalid_messages_at_tap",
    "tap_overflowed",
    "sim_dropped_messages",
    "deadline_misses",
    "sim_wall_s",
    "sim_behind_max_s",
    "command_delay_max_s",
    "wall_s",
    "follower_formation_rmse_m",
    "rtf",
    "loss_dropped",  # appended (issue 11, --loss)
]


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
    doc = json.loads(encode_summary(s))
    assert list(doc) == SUMMARY_KEYS and doc["schema"] == "swarm.summary/1"
    assert list(doc["robots"][0]) == ROBOT_KEYS and list(doc["totals"]) == TOTALS_KEYS
    assert decode_summary(encode_summary(s)) == s
    assert [r.state_messages for r in s.robots] == [6, 30, 12, 0]
    assert [r.triggers for r in s.robots] == [6, 30, 12, 0]
    assert s.robots[0].role == "leader" and s.robots[1].role == "follower"
    assert all(r.rmse_m == 0.0 for r in s.robots)
    tot = s.totals
    assert tot.state_messages == 48
    assert tot.periodic_messages == 4 * sc.frames
    assert tot.message_ratio == round(48 / (4 * sc.frames), 6)
    assert tot.invalid_messages_at_tap == 1
    table = format_table(s)
    assert "follower" in table and "ratio 0.0200" in table


def test_periodic_messages_stop_at_a_robot_s_loss() -> None:
    sc = load_scenario("circle")
    keys = Keys("t")
    tap = Tap(keys, sc.robots, sc.frames)
    tap.consume(Sample(keys.clock, encode(SimEvent("lost", 300, 30.0, robot=2))))
    s = build_summary(sc, tap, transport="memory", wall_s=1.0)
    assert s.robots[2].lost_at_s == 30.0
    assert s.totals.periodic_messages == 3 * sc.frames + 300
    assert np.isnan(tap.truth_t).all() and s.totals.frames_recorded == 0


def test_the_run_s_own_fields_follow_and_are_left_out_when_unset() -> None:
    sc = load_scenario("circle")
    s = build_summary(sc, Tap(Keys("t"), sc.robots, sc.frames), transport="memory", wall_s=1.0)
    live = msgspec.structs.replace(
        s, swarm_id="t", process_exit_codes={}, process_peak_rss_mb={"sim": 50.0}
    )
    keys = list(json.loads(encode_summary(live)))
    assert keys == [*SUMMARY_KEYS, "swarm_id", "process_exit_codes", "process_peak_rss_mb"]
    assert "replayed_from" not in keys and "swarm_id" not in json.loads(encode_summary(s))


def test_a_file_that_is_not_a_summary_is_refused() -> None:
    sc = load_scenario("circle")
    doc = json.loads(
        encode_summary(build_summary(sc, Tap(Keys("t"), 4, sc.frames), transport="m", wall_s=1.0))
    )
    doc["totals"]["state_messages"] = -1
    with pytest.raises(msgspec.ValidationError, match="state_messages"):
        decode_summary(json.dumps(doc))
    with pytest.raises(msgspec.ValidationError, match="schema"):
        decode_summary(json.dumps(dict(doc, schema="swarm.summary/0")))


def test_the_schema_describes_every_field() -> None:
    defs = summary_schema()["$defs"]
    for name in ("Summary", "RobotResult", "Totals"):
        props = defs[name]["properties"]
        undescribed = [
            k for k, v in props.items() if k != "schema" and "description" not in json.dumps(v)
        ]
        assert not undescribed, (name, undescribed)
    assert defs["Totals"]["properties"]["state_messages"]["minimum"] == 0
