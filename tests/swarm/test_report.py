import asyncio
import json

import msgspec
import numpy as np
import pytest

from agents.shell import run_agents
from protocol.bus import Sample
from protocol.codec import encode
from protocol.keys import Keys
from protocol.memory_bus import MemoryHub
from protocol.messages import AgentStatus, SimEvent, SimReport, StateBroadcast, Truth
from protocol.paths import formation_reference
from protocol.scenario import load_scenario
from sim.shell import run_sim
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
    "step_cpu_ms",  # appended (issue 9, what a frame costs in CPU)
    "turnaround_p50_ms",  # appended (issue 9, where the latency goes)
    "turnaround_p99_ms",
    "turnaround_max_ms",
    "compiled_core",  # appended (issue 9, the compiled core)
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
    "agents_cpu_s",  # appended (issue 9, what a frame costs in CPU)
    "sim_cpu_s",
    "swarm_cpu_s",
    "cpu_ms_per_frame",
    "step_cpu_ms",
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


class _FakeCpu:
    """A CPU clock that advances by ``step`` [s] at every reading."""

    def __init__(self, step: float) -> None:
        self.now, self.step = 0.0, step

    def __call__(self) -> float:
        self.now += self.step
        return self.now


def test_cpu_per_frame_adds_the_processes_once_each() -> None:
    sc = load_scenario("circle")
    keys = Keys("t")
    tap = Tap(keys, sc.robots, sc.frames, cpu=_FakeCpu(0.5))  # start 0.5, report 1.0
    tap.consume(Sample(keys.clock, encode(SimEvent("start", 0, 0.0, frames=sc.frames))))
    report = SimReport(sc.frames, [0] * sc.robots, [None] * sc.robots, 0, 1.0, cpu_s=2.0)
    tap.consume(Sample(keys.clock, encode(report)))
    # Robots 0-1 in one process, 2-3 in another: each process's CPU on its lowest robot.
    for i, process_cpu in [(0, 3.0), (1, None), (2, 4.0), (3, None)]:
        status = AgentStatus(
            i, sc.frames, sc.duration_s, 0, 0, "m", 0, 0, True, step_cpu_ms=1.0 + i,
            process_cpu_s=process_cpu,
        )  # fmt: skip
        tap.consume(Sample(keys.status(i), encode(status)))
    s = build_summary(sc, tap, transport="zenoh", wall_s=1.0)
    tot = s.totals
    assert (tot.agents_cpu_s, tot.sim_cpu_s, tot.swarm_cpu_s) == (7.0, 2.0, 0.5)
    assert tot.cpu_ms_per_frame == round(1e3 * 9.5 / sc.frames, 3)
    assert tot.step_cpu_ms == 2.5
    assert [r.step_cpu_ms for r in s.robots] == [1.0, 2.0, 3.0, 4.0]
    line = format_table(s).splitlines()[-1]
    per_frame = 1e3 / sc.frames
    assert line.startswith(f"CPU per frame {9.5 * per_frame:.1f} ms: 4 agents {7 * per_frame:.1f}")
    assert f"sim {2 * per_frame:.1f}" in line and "Brain.step 2.50 ms per robot" in line
    # On the memory transport the swarm process is the whole run.
    mem = build_summary(sc, tap, transport="memory", wall_s=1.0)
    assert mem.totals.cpu_ms_per_frame == round(1e3 * 0.5 / sc.frames, 3)
    assert "one process" in format_table(mem).splitlines()[-1]


def test_the_sim_and_each_hosting_process_report_their_cpu_once() -> None:
    """A run of the real shells on the in-memory bus, the robots hosted two per "process",
    each with its own fake CPU clock: the lowest robot of each carries that process's CPU
    from its first frame, the sim its stepping loop's, every robot its steps' CPU."""
    sc = load_scenario("circle").with_overrides(duration_s=1.0, warmup_s=0.5)
    keys = Keys("cpu")
    clocks = {"sim": _FakeCpu(0.25), "a": _FakeCpu(1.0), "b": _FakeCpu(2.0)}

    async def main() -> Tap:
        hub = MemoryHub()
        tap = Tap(keys, sc.robots, sc.frames)
        tapping = tap.subscribe(hub.bus())
        hosts = [
            run_agents(hub.bus(), sc, keys, [0, 1], process_cpu=clocks["a"]),
            run_agents(hub.bus(), sc, keys, [2, 3], process_cpu=clocks["b"]),
        ]
        agents = [asyncio.create_task(h) for h in hosts]
        await run_sim(hub.bus(), sc, keys, cpu=clocks["sim"])
        await asyncio.gather(*agents)
        await asyncio.wait_for(tap.finals.wait(), 5.0)
        tapping.cancel()
        await asyncio.gather(tapping, return_exceptions=True)
        return tap

    tap = asyncio.run(main())
    st = tap.status
    # Each clock read twice, at the first frame and at the final status: one step each.
    assert [st[i].process_cpu_s for i in range(4)] == [1.0, None, 2.0, None]
    assert tap.report is not None and tap.report.cpu_s == 0.25
    assert all(st[i].step_cpu_ms is not None and st[i].step_cpu_ms > 0 for i in range(4))
    tot = build_summary(sc, tap, transport="zenoh", wall_s=1.0).totals
    assert (tot.agents_cpu_s, tot.sim_cpu_s) == (3.0, 0.25)


def test_cpu_per_frame_is_null_when_a_process_did_not_say() -> None:
    sc = load_scenario("circle")
    keys = Keys("t")
    tap = Tap(keys, sc.robots, sc.frames)  # no CPU clock: the swarm process's is unknown
    _feed(tap, keys, sc, {0: 1, 1: 1, 2: 1, 3: 1})
    s = build_summary(sc, tap, transport="zenoh", wall_s=1.0)
    assert s.totals.cpu_ms_per_frame is None and s.totals.swarm_cpu_s is None
    assert not format_table(s).splitlines()[-1].startswith("CPU")
    # A replay gives the recorded swarm CPU back, but the sim reported none here.
    again = build_summary(sc, tap, transport="zenoh", wall_s=1.0, swarm_cpu_s=0.2)
    assert again.totals.swarm_cpu_s == 0.2 and again.totals.cpu_ms_per_frame is None


def test_periodic_messages_stop_at_a_robot_s_loss() -> None:
    sc = load_scenario("circle")
    keys = Keys("t")
    tap = Tap(keys, sc.robots, sc.frames)
    tap.consume(Sample(keys.clock, encode(SimEvent("lost", 300, 30.0, robot=2))))
    s = build_summary(sc, tap, transport="memory", wall_s=1.0)
    assert s.robots[2].lost_at_s == 30.0
    assert s.totals.periodic_messages == 3 * sc.frames + 300
    assert np.isnan(tap.truth_t).all() and s.totals.frames_recorded == 0


def test_the_table_prints_a_loss_time_as_the_frame_s_time() -> None:
    sc = load_scenario("circle")
    keys = Keys("t")
    tap = Tap(keys, sc.robots, sc.frames)
    k = 117  # k * h = 11.700000000000001
    tap.consume(Sample(keys.clock, encode(SimEvent("lost", k, k * sc.period_s, robot=2))))
    s = build_summary(sc, tap, transport="memory", wall_s=1.0)
    assert s.robots[2].lost_at_s == k * sc.period_s  # summary.json keeps it exactly
    row = format_table(s).splitlines()[4]
    assert row.split()[0] == "2" and row.endswith("     11.7"), row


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


def test_a_deferring_tap_counts_everything_even_when_stopped_while_it_waits() -> None:
    """``defer_s`` (the realtime clock's) delays the counting from a frame's start, its
    ground truth, and loses nothing: what is queued when the tap is cancelled mid-wait is
    counted too. What comes without a frame's start is counted at once."""
    keys = Keys("defer")
    state = encode(StateBroadcast(1, 1, 0, 0.0, (0.0, 0.0), (0.0, 0.0), 0.1, "m", "first"))
    truth = encode(Truth(0, 0.0, [(0.0, 0.0)] * 2, [(0.0, 0.0)] * 2, [0.0, 0.0]))

    async def main() -> tuple[int, int, int]:
        hub = MemoryHub()
        tap = Tap(keys, 2, 10)
        tap.defer_s = 60.0  # never over within this test
        tapping = tap.subscribe(hub.bus())
        bus = hub.bus()
        bus.publish(keys.state(1), state)
        await asyncio.sleep(0.01)
        at_once = tap.samples
        bus.publish(keys.truth, truth)
        for _ in range(3):
            bus.publish(keys.state(1), state)
        await asyncio.sleep(0.01)  # the tap woke on the frame's start and waits
        while_waiting = tap.samples
        tapping.cancel()
        await asyncio.gather(tapping, return_exceptions=True)
        return at_once, while_waiting, tap.samples

    assert asyncio.run(main()) == (1, 1, 5)
