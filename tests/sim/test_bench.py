"""`swarm bench sim` (a smoke test: the timings themselves are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import numpy as np
import pytest

from sim.world import World
from swarm.bench import SimBenchReport, bench_scenario, check_targets
from swarm.cli import main


def test_bench_sim_writes_rows(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        ["bench", "sim", "--sizes", "10", "100", "--min-time", "0.05", "--out", str(tmp_path)]
    )
    assert rc == 0
    path = tmp_path / "sim.json"
    doc = json.loads(path.read_text())
    assert [r["robots"] for r in doc["rows"]] == [10, 100]
    assert all(r["step_ms"] > 0 for r in doc["rows"])
    # The file is a SimBenchReport, the tag first, then the keys as they always were.
    report = msgspec.json.decode(path.read_bytes(), type=SimBenchReport)
    assert list(doc) == ["schema", "rows", "workload", "numpy", "msgspec"]
    assert doc["schema"] == "swarm.sim/1"
    assert [r.robots for r in report.rows] == [10, 100] and report.numpy == np.__version__
    assert list(doc["rows"][0]) == [
        "robots",
        "step_ms",
        "sense_ms",
        "physics_ms",
        "reps",
        "module_ranges",
        "anchor_ranges",
        "lidar_rays",
    ]
    assert doc["workload"]["dynamics"] == report.workload.dynamics == "omni"
    assert list(doc["workload"]) == [
        "spacing_m",
        "uwb_max_range_m",
        "anchor_spacing_m",
        "obstacle_cell_m",
        "lidar_every",
        "dynamics",
        "timing",
    ]
    out = capsys.readouterr().out
    assert "ratio" in out and "10->100" in out


def test_bench_sim_keeps_its_file_when_stdout_is_gone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # `swarm bench sim | head -3`: the reader goes away before the table is printed.
    def closed(*args: object, **kwargs: object) -> None:
        raise BrokenPipeError

    monkeypatch.setattr("builtins.print", closed)
    monkeypatch.setattr("swarm.cli.os.dup2", lambda fd, fd2: None)  # keep pytest's stdout
    argv = ["bench", "sim", "--sizes", "10", "--min-time", "0.05", "--out", str(tmp_path)]
    assert main(argv) == 1  # as every command on a closed pipe
    doc = msgspec.json.decode((tmp_path / "sim.json").read_bytes(), type=SimBenchReport)
    assert [r.robots for r in doc.rows] == [10]


def test_bench_world_is_dense_and_uses_every_sensor() -> None:
    sc = bench_scenario(400)
    w = World(sc, np.random.default_rng(0))
    b = w.sense(0.0)
    assert sc.dynamics.model == "omni" and sc.uwb.max_range_m == 6.0
    per_robot = b.robot.i.size * 2 / 400  # each pair serves both robots
    assert 25 < per_robot < 50  # ~48 neighbours inside, fewer at the edges
    assert b.anchors.robot.size > 0 and b.lidar.shape == (40, 180)
    assert b.robot.nlos.any()  # some lines of sight cross the obstacles
    assert (b.lidar < sc.lidar.max_range_m).any()


def test_check_targets() -> None:
    rows = [{"robots": 1000, "step_ms": 4.0}, {"robots": 10000, "step_ms": 70.0}]
    lines = check_targets(rows)
    assert any("1000 robots < 5 ms: 4.00 ms, met" in s for s in lines)
    assert any("MISSED" in s for s in lines)
