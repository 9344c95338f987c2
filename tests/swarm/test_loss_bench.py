"""``swarm bench loss``: every (trigger, loss) pair run, and loss.json in its type."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec

from protocol.scenario import load_scenario
from swarm.loss import LossReport, bench_loss


def test_each_trigger_at_each_loss_rate_is_a_row_of_loss_json(tmp_path: Path) -> None:
    sc = load_scenario("circle").with_overrides(duration_s=2.0, warmup_s=0.5)
    rows = bench_loss(sc, tmp_path, levels=(0.0, 50.0), echo=False)
    assert [(r["trigger"], r["loss_percent"]) for r in rows] == [
        ("guarded", 0.0),
        ("guarded", 50.0),
        ("periodic", 0.0),
        ("periodic", 50.0),
    ]
    lossless, lossy = rows[2], rows[3]  # periodic: a broadcast a frame, about half lost
    assert lossless["loss_dropped"] == 0 < lossy["loss_dropped"]
    assert lossy["state_messages"] + lossy["loss_dropped"] == lossless["state_messages"]
    path = tmp_path / "loss.json"
    report = msgspec.json.decode(path.read_bytes(), type=LossReport)
    assert next(iter(json.loads(path.read_text()))) == "schema"
    assert [msgspec.to_builtins(r) for r in report.rows] == rows
