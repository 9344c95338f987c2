import json
from pathlib import Path

from protocol.scenario import load_scenario
from swarm.bandwidth import compare, format_table


def test_compare_runs_both_triggers_per_size_and_writes_comm_json(tmp_path: Path) -> None:
    rows = compare(load_scenario("circle"), [4, 6], 10.0, tmp_path, transport="memory")
    assert [r["robots"] for r in rows] == [4, 6]
    for r in rows:
        assert r["periodic_messages"] == r["robots"] * 100  # one per robot per frame
        assert 0 < r["event_messages"] < r["periodic_messages"]
        assert r["message_ratio"] == r["event_messages"] / r["periodic_messages"]
        assert r["event_rmse_m"] < 0.5 and r["periodic_rmse_m"] < 0.5
    assert json.loads((tmp_path / "comm.json").read_text())["rows"] == rows
    assert (tmp_path / "6-periodic" / "summary.json").exists()
    assert "msg_ratio" in format_table(rows)
