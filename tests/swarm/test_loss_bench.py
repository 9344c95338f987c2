"""``swarm bench loss``: every (trigger, loss) pair run, and loss.json in its type."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import msgspec
import pytest

import swarm.loss
from protocol.scenario import load_scenario
from swarm.loss import LossReport, bench_loss
from swarm.schemas import ReportError
from swarm.summary import Summary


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


def test_a_row_its_type_refuses_stops_the_bench_after_that_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def bad_row(trigger: str, loss: float, s: Summary) -> dict[str, Any]:
        return {**row_of(trigger, loss, s), "state_messages": -1}

    row_of = swarm.loss._row
    monkeypatch.setattr(swarm.loss, "_row", bad_row)
    sc = load_scenario("circle").with_overrides(duration_s=1.0, warmup_s=0.5)
    with pytest.raises(ReportError, match="guarded-0: its row does not fit LossRow"):
        bench_loss(sc, tmp_path, levels=(0.0, 50.0), echo=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["guarded-0"]  # one run, not four
