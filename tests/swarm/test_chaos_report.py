"""chaos.json in its type: the fault table and the run's facts (the 90 s run itself is
`swarm bench chaos`'s, not the suite's)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import msgspec
import pytest

import swarm.chaos as chaos
from protocol.scenario import load_scenario


def test_bench_chaos_writes_every_fault_and_fact_in_its_type(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    faults = chaos.schedule()
    faults[0].injected_s, faults[0].detected_after_s, faults[0].recovered_after_s = 12.0, 0.07, 3.9
    faults[-1].note = "not injected (the run ended first)"
    facts: dict[str, Any] = {
        "loss_dropped": 14,
        "frames_recorded": 900,
        "frames": 900,
        "deadline_misses": None,
        "final_status": [True, True, False, True],
        "modes": [[], ["61.2 l-phi->l-l: fix"], [], []],
    }

    async def run(sc: object, out: Path) -> tuple[list[chaos.Fault], dict[str, Any]]:
        return faults, facts

    monkeypatch.setattr(chaos, "_chaos", run)
    assert chaos.bench_chaos(load_scenario("circle"), tmp_path) is faults
    path = tmp_path / "chaos.json"
    report = msgspec.json.decode(path.read_bytes(), type=chaos.ChaosReport)
    doc = json.loads(path.read_text())
    assert next(iter(doc)) == "schema"
    assert [f.name for f in report.faults] == [f.name for f in faults]
    assert report.faults[0].recovered_after_s == 3.9 and report.faults[1].injected_s is None
    assert {k: doc[k] for k in facts} == facts


def test_the_table_names_each_columns_clock_and_a_loss_window_has_no_recovery() -> None:
    loss = chaos.Fault("30% loss", "loss", 57.0, None, 10.0, injected_s=57.0)
    loss.recovered_after_s = 10.0  # chaos.json keeps the window's length there
    head, _, row = chaos.format_report([loss]).splitlines()
    assert "detected_wall_s" in head and "recovered_sim_s" in head
    assert row.split()[3:5] == ["-", "-"], row
