import json
from pathlib import Path

import pytest

from protocol.scenario import Scenario, load_scenario
from swarm.bandwidth import check_goals, format_table, plot, run_bandwidth
from swarm.cli import build_parser


def test_bandwidth_runs_every_trigger_per_size_with_ratios_to_periodic(tmp_path: Path) -> None:
    rows = run_bandwidth(
        load_scenario("circle"), [4, 6], ["guarded", "periodic"], 10.0, tmp_path, transport="memory"
    )
    assert [(r["robots"], r["trigger"]) for r in rows] == [
        (4, "periodic"),
        (4, "guarded"),
        (6, "periodic"),
        (6, "guarded"),
    ]
    for r in rows:
        if r["trigger"] == "periodic":
            assert r["messages_per_robot"] == 100  # one per robot per frame
            assert r["message_ratio"] == 1.0 and r["rmse_ratio"] == 1.0
        else:
            assert 0 < r["message_ratio"] < 0.5
            base = next(b for b in rows if b["robots"] == r["robots"] and b is not r)
            assert r["rmse_ratio"] == round(r["rmse_m"] / base["rmse_m"], 4)
            assert r["bytes_per_robot"] > 0 and r["rtf"] > 0
        for key in ("formation_rmse_m", "wall_s", "bytes_per_s_per_robot", "cpu_ms_per_frame"):
            assert r[key] is not None
    assert json.loads((tmp_path / "bandwidth.json").read_text())["rows"] == rows
    assert (tmp_path / "6-periodic" / "summary.json").exists()
    assert "msg_ratio" in format_table(rows)
    assert len(check_goals(rows)) == 2  # one per event-triggered row
    png = plot(rows, tmp_path / "bandwidth.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_comm_is_an_alias_of_bench_bandwidth() -> None:
    args = build_parser().parse_args(["bench", "comm", "--robots", "4,10", "--triggers", "paper"])
    assert args.bench in ("comm", "bandwidth") and args.robots == [4, 10]
    assert args.triggers == ["paper"]


def test_bench_bandwidth_runs_the_scenarios_length_unless_told(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A short run counts mostly the first broadcasts and the warm-up, and flatters the
    # event trigger's accuracy: the default is the scenario's own length.
    import swarm.bandwidth

    seen: list[float] = []

    def fake_run(
        scenario: object,
        sizes: object,
        triggers: object,
        duration_s: float,
        *a: object,
        **k: object,
    ) -> list[dict[str, object]]:
        seen.append(duration_s)
        return []

    monkeypatch.setattr(swarm.bandwidth, "run_bandwidth", fake_run)
    monkeypatch.setattr(swarm.bandwidth, "plot", lambda rows, path: path)
    base = ["bench", "bandwidth", "--robots", "4", "--triggers", "guarded", "--out", str(tmp_path)]
    for extra in ([], ["--duration", "12"]):
        args = build_parser().parse_args(base + extra)
        assert args.func(args) == 0
    assert seen == [load_scenario("circle").duration_s, 12.0]


def test_bench_bandwidth_takes_the_neighbours_velocity_setting_to_every_size(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import swarm.bandwidth
    from swarm.bandwidth import variant

    seen: list[str] = []

    def fake_run(scenario: Scenario, sizes: list[int], *a: object, **k: object) -> list[object]:
        seen.extend(variant(scenario, n, 10.0, "guarded").control.neighbour_velocity for n in sizes)
        return []

    monkeypatch.setattr(swarm.bandwidth, "run_bandwidth", fake_run)
    monkeypatch.setattr(swarm.bandwidth, "plot", lambda rows, path: path)
    base = ["bench", "bandwidth", "--robots", "4,40", "--out", str(tmp_path)]
    for extra in ([], ["--neighbour-velocity", "bounded"]):
        args = build_parser().parse_args(base + extra)
        assert args.func(args) == 0
    default = load_scenario("circle").control.neighbour_velocity
    assert seen == [default, default, "bounded", "bounded"]


def test_bench_bandwidth_takes_the_hold_and_deadband_settings_to_every_size(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`--hold manoeuvre --deadband auto` gives back the zero-order hold's table."""
    import swarm.bandwidth
    from swarm.bandwidth import variant

    seen: list[tuple[str, str]] = []

    def fake_run(scenario: Scenario, sizes: list[int], *a: object, **k: object) -> list[object]:
        for n in sizes:
            trig = variant(scenario, n, 10.0, "guarded").trigger
            seen.append((trig.hold, trig.deadband_sigma))
        return []

    monkeypatch.setattr(swarm.bandwidth, "run_bandwidth", fake_run)
    monkeypatch.setattr(swarm.bandwidth, "plot", lambda rows, path: path)
    base = ["bench", "bandwidth", "--robots", "4,40", "--out", str(tmp_path)]
    for extra in ([], ["--hold", "manoeuvre", "--deadband", "auto"]):
        args = build_parser().parse_args(base + extra)
        assert args.func(args) == 0
    assert seen == [("decay", "hold")] * 2 + [("manoeuvre", "auto")] * 2
