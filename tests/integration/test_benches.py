"""The transport, latency and step benchmarks end to end, small (their numbers are not
checked: timings belong in benchmarks, not tests; what is checked is that they measure and
write, in the types `swarm schema` documents)."""

import json
import os
from pathlib import Path
from typing import Any

import msgspec
import pytest
from harness import REQUIRE_ENV

from agents.accel import compiled_dir
from swarm.cli import main
from swarm.sched_trace import check_perf
from swarm.schemas import file_type


def _read(path: Path, name: str) -> Any:
    """File ``path`` as JSON, once it decoded as the type of ``swarm schema name``."""
    report = msgspec.json.decode(path.read_bytes(), type=file_type(name))
    doc = json.loads(path.read_text())
    assert doc["schema"] == type(report).__struct_config__.tag
    return doc


def test_bench_transport_writes_both_paths(tmp_path: Path) -> None:
    assert main(["bench", "transport", "--messages", "2000", "--pings", "50",
                 "--repeats", "1", "--out", str(tmp_path)]) == 0  # fmt: skip
    r = _read(tmp_path / "transport.json", "transport")
    for key in ("raw_msgs_per_s", "protocol_msgs_per_s", "raw_rtt_us_p50", "protocol_rtt_us_p50"):
        assert r[key] > 0, r
    assert r["payload_bytes"] > 50


def test_bench_latency_pairs_every_frame_with_its_command(tmp_path: Path) -> None:
    assert main(["bench", "latency", "--robots", "3", "--duration", "2",
                 "--out", str(tmp_path)]) == 0  # fmt: skip
    (row,) = _read(tmp_path / "latency.json", "latency")["rows"]
    assert row["robots"] == 3
    # At most every robot's every frame (2 s at h = 0.1 s, plus the last). Not "nearly
    # all": on the realtime clock an agent that falls behind skips to the newest frame, so
    # a loaded machine pairs fewer (50 of 60 under four busy loops). The pairing itself is
    # tests/swarm/test_latency.py's.
    assert 3 <= row["samples"] <= 3 * 21
    assert 0 < row["p50_ms"] <= row["p99_ms"] <= row["max_ms"]
    # Timed by the router's own stamps (zenoh's router stamps what it takes in), with the
    # observing client's callback times beside them.
    assert row["clock"] == "router"
    assert 0 < row["observer_p50_ms"] <= row["observer_p99_ms"]
    # The robots' own steps, from their final statuses (all three reported one).
    assert 0 < row["step_p50_ms"] <= row["step_p99_ms"]
    # and their turnarounds, which hold the steps
    assert row["step_p50_ms"] <= row["turnaround_p50_ms"] <= row["turnaround_p99_ms"]
    assert row["step_p99_ms"] <= row["turnaround_p99_ms"]


def test_bench_latency_sched_accounts_each_frames_window_core_by_core(tmp_path: Path) -> None:
    try:
        check_perf()
    except RuntimeError as exc:
        pytest.skip(str(exc))
    assert main(["bench", "latency", "--robots", "2", "--duration", "2", "--sched",
                 "--out", str(tmp_path)]) == 0  # fmt: skip
    (row,) = _read(tmp_path / "latency.json", "latency")["rows"]
    sched = row["sched"]
    assert sched is not None and sched["frames"] >= 1 and sched["cores"] >= 1
    for frame in (sched["median"], sched["p99"]):
        # Both robots' agents computed inside their frame's window, on the cores it had.
        assert frame["cpu_ms"]["agents"] > 0
        assert 0 < frame["busy"] <= 1.0 + 1e-3
    assert sched["median"]["window_ms"] <= sched["p99"]["window_ms"]
    assert Path(sched["timeline"]).read_bytes()[:4] == b"\x89PNG"
    assert Path(sched["trace"]).stat().st_size > 0


def test_bench_step_replays_both_builds_and_both_reproduce_the_run(tmp_path: Path) -> None:
    # The recording is made here, on the memory transport, by this process's pure Python
    # (tests/conftest.py): the compiled child reproducing it is a check across builds too.
    assert main(["bench", "step", "--robots", "3", "--duration", "2", "--repeat", "1",
                 "--out", str(tmp_path)]) == 0  # fmt: skip
    report = _read(tmp_path / "step.json", "step")
    assert report["recording"] == str(tmp_path / "run" / "run.mcap")
    assert (report["robots"], report["frames"]) == (3, 3 * 20)
    builds = [r["build"] for r in report["rows"]]
    # the compiled child only where `make` built the core, which CI requires
    built = compiled_dir() is not None
    assert built or not os.environ.get(REQUIRE_ENV), f"{REQUIRE_ENV} is set: no compiled core"
    assert builds == (["compiled", "pure"] if built else ["pure"])
    assert (report["compiled_over_pure"] is not None) == built
    for r in report["rows"]:
        assert r["steps"] == r["commands"] == 3 * 20
        assert r["cpu_ms"] > 0 and 0 < r["p50_ms"] <= r["p99_ms"]
        assert r["commands_differing"] == r["broadcasts_differing"] == 0
        assert r["broadcasts"] > 0


def test_bench_step_fails_on_a_run_it_cannot_reproduce(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Broadcasts lost before the bus (--loss) are not in the recording, so the replay's
    # brains hold what the live ones never received.
    assert main(["run", "circle", "--duration", "2", "--transport", "memory", "--quiet",
                 "--loss", "30", "--out", str(tmp_path / "lossy")]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["bench", "step", "--recording", str(tmp_path / "lossy" / "run.mcap"),
                 "--repeat", "1", "--out", str(tmp_path / "out")]) == 1  # fmt: skip
    assert "the replay differs from the recording" in capsys.readouterr().err
    rows = json.loads((tmp_path / "out" / "step.json").read_text())["rows"]
    assert all(r["commands_differing"] > 0 for r in rows)
