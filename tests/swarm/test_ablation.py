"""`swarm bench ablation`: the same run with the supervisor switching and with each
algorithm pinned, one row each (memory transport here; the command defaults to zenoh)."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest

from protocol.exitcode import ExitCode
from protocol.scenario import load_scenario
from swarm.ablation import CONFIGS, AblationReport, ablation, best_single, variant, verdict
from swarm.cli import main


def test_variant_pins_the_followers_and_keeps_the_rest() -> None:
    sc = load_scenario("circle")
    for _, mode in CONFIGS:
        v = variant(sc, mode)
        assert v.supervisor.fixed_mode == mode
        assert v.seed == sc.seed and v.uwb == sc.uwb and v.duration_s == sc.duration_s
    assert variant(sc, "leader_follower").control.follower_law == "consensus"


def test_ablation_runs_each_configuration_and_writes_the_table(tmp_path: Path) -> None:
    sc = load_scenario("obstacle").with_overrides(duration_s=8.0, warmup_s=2.0)
    configs = (("switching", ""), ("virtual_structure", "virtual_structure"))
    rows = ablation(sc, tmp_path, "memory", configs)
    assert [r["config"] for r in rows] == ["switching", "virtual_structure"]
    assert rows[1]["switches"] == 0  # pinned: the followers never switch
    assert all(r["state_messages"] > 0 and r["formation_rmse_m"] is not None for r in rows)
    doc = json.loads((tmp_path / "ablation.json").read_text())
    assert doc["rows"] == rows and doc["seed"] == sc.seed and doc["transport"] == "memory"
    assert (tmp_path / "switching" / "summary.json").exists()
    assert doc["best_single"]["formation"] == "virtual_structure"
    # the file is an AblationReport: its tag first, then the keys as they always were
    assert list(doc) == ["schema", "scenario", "seed", "transport", "clock", "rows", "best_single"]
    assert doc["schema"] == "swarm.ablation/1"
    report = msgspec.json.decode((tmp_path / "ablation.json").read_bytes(), type=AblationReport)
    assert [r.config for r in report.rows] == ["switching", "virtual_structure"]
    assert report.best_single.formation == "virtual_structure"


def test_best_single_and_verdict() -> None:
    rows = [
        {"config": "switching", "formation_rmse_m": 0.05, "state_messages": 100},
        {"config": "l-phi", "formation_rmse_m": 0.06, "state_messages": 90},
        {"config": "l-l", "formation_rmse_m": None, "state_messages": 120},
    ]
    b = best_single(rows)
    assert b == {
        "formation": "l-phi",
        "messages": "l-phi",
        "switching_beats_formation": True,
        "switching_beats_messages": False,
    }
    assert verdict(rows) == (
        "switching beats the best single algorithm on formation RMSE (l-phi: 0.0500 against "
        "0.0600 m) and does not beat it on state messages (l-phi: 100 against 90)"
    )


def test_cli_refuses_an_unknown_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["bench", "ablation", "no-such-scenario", "--transport", "memory"])
        == ExitCode.SCENARIO
    )
    assert "error" in capsys.readouterr().err
