"""``swarm bench latency``'s pairing of sensor frames with their commands, and its
latency.json (swarm/latency.py)."""

import json
from pathlib import Path
from typing import Any

import msgspec
import pytest

from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import Command, SensorFrame
from protocol.scenario import Scenario, load_scenario
from protocol.transport_bench import Arrival
from swarm import latency
from swarm.latency import LatencyReport, latencies_ms
from swarm.schemas import ReportError

KEYS = Keys("latency-test")


def _frame(robot: int, frame: int) -> bytes:
    return encode(SensorFrame(robot, frame, 0.1 * frame, [], [], (0.0, 0.0), 0.0))


def _at(key: str, t: float, payload: bytes, routed: bool = True) -> Arrival:
    """A sample the router stamped at ``t`` [s] and the observer's callback saw 1 ms after it,
    plus 3 ms more for a command (the callback waiting for the GIL)."""
    late = 0.001 + (0.003 if key.endswith("/cmd") else 0.0)
    return Arrival(key, t + late, payload, round(t * 1e9) + 10**18 if routed else None)


def test_each_frame_is_paired_with_the_first_command_for_it() -> None:
    """Latency = first arrival of the command for (robot, frame) minus the first arrival of
    that frame, by the router's stamps; frames without a command, commands without a
    frame, junk and other keys are left out."""
    records = [
        _at(KEYS.sensors(1), 0.000, _frame(1, 1)),
        _at(KEYS.sensors(1), 0.100, _frame(1, 2)),  # skipped by the agent: no command
        _at(KEYS.sensors(1), 0.200, _frame(1, 3)),
        _at(KEYS.sensors(1), 0.250, _frame(1, 3)),  # a duplicate: the first arrival counts
        _at(KEYS.sensors(2), 0.000, _frame(2, 1)),
        _at(KEYS.cmd(1), 0.002, encode(Command(1, 1, (0.0, 0.0)))),
        _at(KEYS.cmd(1), 0.205, encode(Command(1, 3, (0.0, 0.0)))),
        _at(KEYS.cmd(1), 0.300, encode(Command(1, 3, (0.1, 0.0)))),  # a later one: ignored
        _at(KEYS.cmd(2), 0.004, encode(Command(2, 1, (0.0, 0.0)))),
        _at(KEYS.cmd(2), 0.500, encode(Command(2, 9, (0.0, 0.0)))),  # no such frame seen
        _at(KEYS.cmd(1), 0.600, b"\xc1 junk"),
        _at(KEYS.clock, 0.700, b"not a robot key"),
    ]
    assert sorted(latencies_ms(records)) == pytest.approx([2.0, 4.0, 5.0])
    # The observer's callback times, each command's 3 ms later than the router's.
    assert sorted(latencies_ms(records, "observer")) == pytest.approx([5.0, 7.0, 8.0])


def test_a_sample_the_router_did_not_stamp_leaves_its_pair_to_the_observer() -> None:
    """A command stamped by another node (its session had timestamping on) has no router
    time: by the router's clock its frame has no latency, by the observer's it has."""
    records = [
        _at(KEYS.sensors(1), 0.000, _frame(1, 1)),
        _at(KEYS.cmd(1), 0.002, encode(Command(1, 1, (0.0, 0.0))), routed=False),
    ]
    assert latencies_ms(records) == []
    assert latencies_ms(records, "observer") == pytest.approx([5.0])


def test_a_command_seen_before_its_frame_is_not_a_latency() -> None:
    """A command stamped before its frame is refused."""
    records = [
        _at(KEYS.cmd(1), 0.000, encode(Command(1, 1, (0.0, 0.0)))),
        _at(KEYS.sensors(1), 0.010, _frame(1, 1)),
    ]
    assert latencies_ms(records) == []


def _fake_row(n: int) -> dict[str, Any]:
    """A row as ``_measure`` returns it; the second size's run lost its accounting."""
    ok = n == 3
    return {
        "robots": n,
        "p50_ms": 0.8,
        "p99_ms": 1.5,
        "max_ms": 2.25,
        "samples": 20 * n,
        "deadline_misses": 0 if ok else None,
        "sim_command_delay_max_ms": 1.9 if ok else None,
        "sim_behind_max_ms": 0.3 if ok else None,
        "step_p50_ms": 0.2 if ok else None,
        "step_p99_ms": 0.4 if ok else None,
        "turnaround_p50_ms": 0.3 if ok else None,
        "turnaround_p99_ms": 0.6 if ok else None,
        "run_error": None if ok else "the sim's report never arrived",
        "clock": "router",
        "observer_p50_ms": 1.1,
        "observer_p99_ms": 2.5,
        "sched": None,
    }


def _run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, fake: Any) -> list[dict[str, Any]]:
    def measure(
        sc: Scenario, n: int, duration_s: float, out_dir: Path, hosts: Any, perf: Any
    ) -> Any:
        return fake(n)

    monkeypatch.setattr(latency, "_measure", measure)
    return latency.run_latency(load_scenario("circle"), [3, 5], 2.0, tmp_path)


def test_latency_json_is_a_latency_report(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The rows written as returned, after the schema tag, each key in its place."""
    rows = _run(monkeypatch, tmp_path, _fake_row)
    path = tmp_path / "latency.json"
    doc = json.loads(path.read_text())
    assert list(doc) == ["schema", "rows", "scenario", "duration_s", "clock"]
    assert doc["schema"] == "swarm.latency/1"
    assert doc["rows"] == rows and [list(r) for r in doc["rows"]] == [list(r) for r in rows]
    assert (doc["scenario"], doc["duration_s"], doc["clock"]) == ("circle", 2.0, "realtime")
    report = msgspec.json.decode(path.read_bytes(), type=LatencyReport)
    assert [msgspec.to_builtins(r) for r in report.rows] == rows


def test_latency_json_refuses_a_row_it_does_not_describe(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A missing key or a wrong value stops the bench as that size's run ends
    (swarm.schemas.checked_row), not a later reader of the file."""

    def missing(n: int) -> dict[str, Any]:
        row = _fake_row(n)
        del row["run_error"]
        return row

    with pytest.raises(ReportError, match="run_error"):
        _run(monkeypatch, tmp_path, missing)
    with pytest.raises(ReportError, match="p99_ms"):
        _run(monkeypatch, tmp_path, lambda n: {**_fake_row(n), "p99_ms": -1.0})
    assert not (tmp_path / "latency.json").exists()
