import json
from pathlib import Path

import msgspec
import pytest

from protocol.scenario import Scenario, load_scenario
from swarm.bandwidth import (
    GOAL_MESSAGE_RATIO,
    BandwidthReport,
    check_goals,
    format_means,
    format_table,
    mean_rows,
    plot,
    run_bandwidth,
)
from swarm.cli import build_parser


def test_bandwidth_runs_every_trigger_per_size_with_ratios_to_periodic(tmp_path: Path) -> None:
    rows, means = run_bandwidth(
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
    assert {r["seed"] for r in rows} == {load_scenario("circle").seed}
    path = tmp_path / "bandwidth.json"
    doc = json.loads(path.read_text())
    assert doc["rows"] == rows and doc["means"] == means
    # The file is a BandwidthReport: the tag first, then every key the dicts have, in order.
    report = msgspec.json.decode(path.read_bytes(), type=BandwidthReport)
    assert doc["schema"] == "swarm.bandwidth/1"
    assert list(doc) == [
        "schema",
        "rows",
        "means",
        "scenario",
        "seed",
        "seeds",
        "duration_s",
        "transport",
        "goals",
        "created",
    ]
    assert all(list(d) == list(r) for d, r in zip(doc["rows"], rows, strict=True))
    assert all(list(d) == list(m) for d, m in zip(doc["means"], means, strict=True))
    assert [msgspec.structs.asdict(r) for r in report.rows] == rows
    assert report.transport == "memory" and report.seeds == [report.seed]
    assert report.goals.message_ratio_max == GOAL_MESSAGE_RATIO
    # One seed: each mean is its one run.
    for m, r in zip(means, rows, strict=True):
        assert m["rmse_ratio"] == r["rmse_ratio"] and m["rmse_ratio_max"] == r["rmse_ratio"]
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
    ) -> tuple[list[object], list[object]]:
        seen.append(duration_s)
        return [], []

    monkeypatch.setattr(swarm.bandwidth, "run_bandwidth", fake_run)
    monkeypatch.setattr(swarm.bandwidth, "plot", lambda rows, path, means: path)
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

    def fake_run(
        scenario: Scenario, sizes: list[int], *a: object, **k: object
    ) -> tuple[list[object], list[object]]:
        seen.extend(variant(scenario, n, 10.0, "guarded").control.neighbour_velocity for n in sizes)
        return [], []

    monkeypatch.setattr(swarm.bandwidth, "run_bandwidth", fake_run)
    monkeypatch.setattr(swarm.bandwidth, "plot", lambda rows, path, means: path)
    base = ["bench", "bandwidth", "--robots", "4,40", "--out", str(tmp_path)]
    for extra in ([], ["--neighbour-velocity", "bounded"]):
        args = build_parser().parse_args(base + extra)
        assert args.func(args) == 0
    default = load_scenario("circle").control.neighbour_velocity
    assert seen == [default, default, "bounded", "bounded"]


def test_bench_bandwidth_takes_the_hold_and_deadband_settings_to_every_size(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`--hold manoeuvre --deadband auto` gives back the zero-order hold's table;
    `--switch-broadcast all` broadcasts every mode switch at once, not only the ones
    neighbours read."""
    import swarm.bandwidth
    from swarm.bandwidth import variant

    seen: list[tuple[str, str, str]] = []

    def fake_run(
        scenario: Scenario, sizes: list[int], *a: object, **k: object
    ) -> tuple[list[object], list[object]]:
        for n in sizes:
            trig = variant(scenario, n, 10.0, "guarded").trigger
            seen.append((trig.hold, trig.deadband_sigma, trig.switch_broadcast))
        return [], []

    monkeypatch.setattr(swarm.bandwidth, "run_bandwidth", fake_run)
    monkeypatch.setattr(swarm.bandwidth, "plot", lambda rows, path, means: path)
    base = ["bench", "bandwidth", "--robots", "4,40", "--out", str(tmp_path)]
    for extra in ([], ["--hold", "manoeuvre", "--deadband", "auto", "--switch-broadcast", "all"]):
        args = build_parser().parse_args(base + extra)
        assert args.func(args) == 0
    assert seen == [("decay", "hold", "read")] * 2 + [("manoeuvre", "auto", "all")] * 2


def test_bandwidth_over_several_seeds_gives_each_seeds_ratio_and_the_means(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = "bench bandwidth --robots 4 --triggers guarded --seeds 2,1,2 --duration 10"
    argv += " --transport memory --out"
    args = build_parser().parse_args([*argv.split(), str(tmp_path)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    path = tmp_path / "bandwidth.json"
    doc = json.loads(path.read_text())
    rows, (mean,) = doc["rows"], doc["means"]
    assert doc["schema"] == "swarm.bandwidth/1"
    report = msgspec.json.decode(path.read_bytes(), type=BandwidthReport)
    assert report.seed is None and [m.seeds for m in report.means] == [[2, 1]]
    assert [msgspec.structs.asdict(m) for m in report.means] == doc["means"]
    assert doc["seeds"] == [2, 1] and doc["seed"] is None  # a repeated seed runs once
    assert [(r["trigger"], r["seed"]) for r in rows] == [("guarded", 2), ("guarded", 1)]
    assert rows[0]["rmse_m"] != rows[1]["rmse_m"]  # each seed its own noise
    periodic = [
        json.loads((tmp_path / f"4-periodic-seed{s}" / "summary.json").read_text())["totals"]
        for s in (2, 1)
    ]
    for r, base in zip(rows, periodic, strict=True):  # each seed against its own periodic run
        assert r["rmse_ratio"] == round(r["rmse_m"] / base["follower_rmse_m"], 4)
    assert mean["seeds"] == [2, 1]
    assert mean["rmse_m"] == round((rows[0]["rmse_m"] + rows[1]["rmse_m"]) / 2, 4)
    base_rmse = (periodic[0]["follower_rmse_m"] + periodic[1]["follower_rmse_m"]) / 2
    assert mean["rmse_ratio"] == round((rows[0]["rmse_m"] + rows[1]["rmse_m"]) / 2 / base_rmse, 4)
    assert mean["rmse_ratio_max"] == max(r["rmse_ratio"] for r in rows)
    assert mean["message_ratio_max"] == max(r["message_ratio"] for r in rows)
    assert "means over the seeds" in out and "rmse_worst" in out
    (goal,) = [line for line in out.splitlines() if line.startswith("goal")]
    assert "(mean of 2 seeds)" in goal and f"{mean['rmse_ratio']:.2f}x" in goal
    worst = mean["message_ratio_max"], mean["rmse_ratio_max"]
    assert f"worst seeds: messages {worst[0]:.4f}x, RMSE {worst[1]:.2f}x" in goal
    assert (tmp_path / "bandwidth.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_means_need_every_seeds_periodic_run_and_every_value() -> None:
    def row(trigger: str, seed: int, rmse: float | None, msgs: float) -> dict[str, object]:
        return {
            "robots": 4,
            "trigger": trigger,
            "seed": seed,
            "messages_per_robot": msgs,
            "bytes_per_robot": msgs * 90,
            "bytes_per_s_per_robot": msgs * 1.5,
            "rmse_m": rmse,
            "formation_rmse_m": rmse,
            "wall_s": 1.0,
            "rtf": 10.0,
            "cpu_ms_per_frame": None,
            "message_ratio": msgs / 600,
            "rmse_ratio": None if rmse is None else rmse / 0.04,
        }

    periodic = [row("periodic", 1, 0.04, 600), row("periodic", 2, 0.06, 600)]
    event = [row("guarded", 1, 0.05, 12), row("guarded", 2, 0.03, 6)]
    _, mean = mean_rows(periodic + event)
    assert mean["rmse_ratio"] == round(0.04 / 0.05, 4)  # the mean over the mean, not of ratios
    assert mean["message_ratio"] == round(9 / 600, 4)
    assert mean["cpu_ms_per_frame"] is None  # a run without it: no mean
    assert "msg_worst" in format_means([mean])
    (alone,) = mean_rows(event)  # no periodic runs: no ratios of means
    assert alone["rmse_ratio"] is None and alone["rmse_ratio_max"] == 0.05 / 0.04
    _, gap = mean_rows([*periodic, row("guarded", 1, None, 12), event[1]])
    assert gap["rmse_m"] is None and gap["rmse_ratio"] is None and gap["rmse_ratio_max"] is None
