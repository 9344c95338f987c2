"""`swarm experiment`: variants, the table beside the paper's, the report and its files."""

from __future__ import annotations

import re
from pathlib import Path

import msgspec
import pytest

from protocol.keys import Keys
from protocol.scenario import load_scenario
from swarm.cli import main
from swarm.experiment import EXPERIMENTS, format_table, run_experiments, variants
from swarm.report import build_summary
from swarm.tap import Tap


def test_variants_share_the_seed_and_differ_only_in_the_trigger() -> None:
    v = variants(load_scenario("sine"), seed=7, duration_s=20.0)
    ev, pe = v["event"], v["periodic"]
    assert ev.seed == pe.seed == 7 and ev.duration_s == pe.duration_s == 20.0
    assert ev.clock.mode == pe.clock.mode == "lockstep"
    assert pe.trigger.rule == "periodic" and ev.trigger.rule == "guarded"
    assert ev.formation == pe.formation and ev.uwb == pe.uwb


@pytest.fixture(scope="module")
def circle_report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exp")
    run_experiments(["circle"], out, duration_s=4.0, transport="memory", command="test")
    return out


def test_experiment_writes_every_file_the_report_links(circle_report: Path) -> None:
    report = (circle_report / "report.md").read_text()
    assert "gives the live per-robot results: yes" in report
    links = re.findall(r"\]\(([^)]+)\)", report)
    assert len(links) == 10  # 3 pictures, 2 files, 5 of the periodic run
    for link in links:
        assert (circle_report / link).is_file(), link
    for name in ("summary.json", "run.mcap", "trajectories.png", "error.png", "events.png"):
        assert (circle_report / "circle" / name).is_file()
        assert (circle_report / "circle" / "periodic" / name).is_file()


def test_table_sits_beside_the_papers_and_names_both_counts(circle_report: Path) -> None:
    report = (circle_report / "report.md").read_text()
    assert "mode switches" in report and "state broadcasts" in report
    assert "compared with our **mode switches**" in report
    rows = [line for line in report.splitlines() if line.startswith("| robot ")]
    assert [r.split("|")[2].strip() for r in rows] == ["6", "8", "9"]
    assert [r.split("|")[5].strip() for r in rows] == ["0.124", "0.119", "0.131"]
    # event / periodic in each measured cell; periodic sends every frame (4 s at 0.1 s)
    assert all(r.split("|")[4].strip().endswith("/ 40") for r in rows), rows


def test_experiment_prints_tables_and_wall_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "experiment",
            "obstacle",
            "--out",
            str(tmp_path),
            "--duration",
            "2",
            "--transport",
            "memory",
        ]
    )
    assert code == 0
    out = capsys.readouterr()
    assert "Table 3, formation obstacle avoidance" in out.out
    assert re.search(r"wall time: \d+\.\d s for 2 runs", out.out)
    assert "[1/2] obstacle (Table 3), event" in out.err and "[2/2] done in" in out.err
    assert out.err.count("replay of run.mcap identical") == 2
    report = (tmp_path / "report.md").read_text()
    assert (
        f"`swarm experiment obstacle --out {tmp_path} --duration 2.0 --transport memory`" in report
    )


def test_format_table_shows_missing_values_as_dashes() -> None:
    from swarm.experiment import ExperimentResult

    sc = msgspec.structs.replace(load_scenario("obstacle"), robots=2)
    # a tap that saw nothing: no status, no sim report, no truth
    summary = build_summary(sc, Tap(Keys("t"), 2, sc.frames), transport="memory", wall_s=1.0)

    res = ExperimentResult("obstacle", EXPERIMENTS["obstacle"], Path("."), summary, summary, 0.0)
    table = format_table(res)
    assert "| robot 1 | 4 | - / - | 0 / 0 | - | - / - | - / - |" in table
