"""The transport and latency benchmarks end to end, small (their numbers are not checked:
timings belong in benchmarks, not tests; what is checked is that they measure and write)."""

import json
from pathlib import Path

from agents.accel import compiled_dir
from swarm.cli import main


def test_bench_transport_writes_both_paths(tmp_path: Path) -> None:
    assert main(["bench", "transport", "--messages", "2000", "--pings", "50",
                 "--repeats", "1", "--out", str(tmp_path)]) == 0  # fmt: skip
    r = json.loads((tmp_path / "transport.json").read_text())
    for key in ("raw_msgs_per_s", "protocol_msgs_per_s", "raw_rtt_us_p50", "protocol_rtt_us_p50"):
        assert r[key] > 0, r
    assert r["payload_bytes"] > 50


def test_bench_latency_pairs_every_frame_with_its_command(tmp_path: Path) -> None:
    assert main(["bench", "latency", "--robots", "3", "--duration", "2",
                 "--out", str(tmp_path)]) == 0  # fmt: skip
    (row,) = json.loads((tmp_path / "latency.json").read_text())["rows"]
    assert row["robots"] == 3
    # At most every robot's every frame (2 s at h = 0.1 s, plus the last). Not "nearly
    # all": on the realtime clock an agent that falls behind skips to the newest frame, so
    # a loaded machine pairs fewer (50 of 60 under four busy loops). The pairing itself is
    # tests/swarm/test_latency.py's.
    assert 3 <= row["samples"] <= 3 * 21
    assert 0 < row["p50_ms"] <= row["p99_ms"] <= row["max_ms"]
    # The robots' own steps, from their final statuses (all three reported one).
    assert 0 < row["step_p50_ms"] <= row["step_p99_ms"]
    # and their turnarounds, which hold the steps
    assert row["step_p50_ms"] <= row["turnaround_p50_ms"] <= row["turnaround_p99_ms"]
    assert row["step_p99_ms"] <= row["turnaround_p99_ms"]


def test_bench_step_replays_both_builds_and_both_reproduce_the_run(tmp_path: Path) -> None:
    # The recording is made here, on the memory transport, by this process's pure Python
    # (tests/conftest.py): the compiled child reproducing it is a check across builds too.
    assert main(["bench", "step", "--robots", "3", "--duration", "2", "--repeat", "1",
                 "--out", str(tmp_path)]) == 0  # fmt: skip
    report = json.loads((tmp_path / "step.json").read_text())
    assert report["recording"] == str(tmp_path / "run" / "run.mcap")
    assert (report["robots"], report["frames"]) == (3, 3 * 20)
    builds = [r["build"] for r in report["rows"]]
    # the compiled child only where `make` built the core (CI: SWARM_REQUIRE_COMPILED)
    built = compiled_dir() is not None
    assert builds == (["compiled", "pure"] if built else ["pure"])
    assert (report["compiled_over_pure"] is not None) == built
    for r in report["rows"]:
        assert r["steps"] == r["commands"] == 3 * 20
        assert r["commands_differing"] == r["broadcasts_differing"] == 0
        assert r["broadcasts"] > 0
