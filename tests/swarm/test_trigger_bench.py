"""``swarm run --paper-literal``, ``--rule eq14`` and ``swarm bench trigger``."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest

from protocol.exitcode import ExitCode
from protocol.scenario import load_scenario
from swarm.cli import build_parser, main, resolve_scenario
from swarm.summary import read_summary
from swarm.trigger_bench import (
    TriggerReport,
    TriggerVerdict,
    compare_triggers,
    format_verdict,
    paper_literal,
    verdict,
)


def _resolve(*argv: str):  # type: ignore[no-untyped-def]
    return resolve_scenario(build_parser().parse_args(["run", *argv]))


def _diff(a: object, b: object, path: str = "") -> set[str]:
    """The dotted field paths where two builtins trees differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return {p for k in a.keys() | b.keys() for p in _diff(a.get(k), b.get(k), f"{path}.{k}")}
    return set() if a == b else {path.lstrip(".")}


@pytest.mark.parametrize("name", ["circle", "sine", "obstacle"])
def test_paper_literal_sets_exactly_what_it_claims(name: str) -> None:
    """eqs. (11)-(14) as written: the paper rule, zero-order hold, u held from t_k, τ = h/2;
    nothing else."""
    base = load_scenario(name)
    lit = _resolve(name, "--paper-literal")
    assert lit.trigger.rule == "paper"
    assert lit.trigger.hold == "zero"
    assert lit.control.sample == "trigger"
    assert lit.control.delay_s == pytest.approx(base.period_s / 2)
    assert 0.0 < lit.control.delay_s <= base.period_s  # eq. (11): 0 <= τ <= h, τ > 0
    changed = _diff(msgspec.to_builtins(base), msgspec.to_builtins(lit))
    assert changed == {"trigger.rule", "trigger.hold", "control.sample", "control.delay_s"}
    assert msgspec.to_builtins(paper_literal(base)) == msgspec.to_builtins(lit)


def test_paper_literal_is_documented_in_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--paper-literal" in out
    claims = ("trigger.rule = paper", "trigger.hold = zero", "control.sample = trigger")
    for claim in (*claims, "control.delay_s = h/2"):
        assert claim in out


def test_paper_literal_refuses_a_second_rule(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--paper-literal", "--rule", "eq14"]) == 2
    assert main(["run", "--paper-literal", "--trigger", "periodic"]) == 2
    assert "--paper-literal" in capsys.readouterr().err


def test_rule_eq14_is_a_choice() -> None:
    sc = _resolve("--rule", "eq14")
    assert sc.trigger.rule == "eq14" and sc.trigger.noise_sigmas == 3.0


def _row(case: str, config: str, msgs: int, rmse: float) -> dict[str, object]:
    return {"case": case, "config": config, "state_messages": msgs, "follower_rmse_m": rmse}


def test_verdict_is_within_ten_percent_on_both_in_every_case() -> None:
    rows = [
        _row("a", "guarded", 100, 0.020),
        _row("a", "eq14", 110, 0.022),  # exactly +10 % on both: allowed
        _row("b", "guarded", 100, 0.020),
        _row("b", "eq14", 50, 0.015),  # better on both
    ]
    v = verdict(rows)
    assert v["within_tolerance"] is True
    assert [c["messages_ratio"] for c in v["cases"]] == pytest.approx([1.1, 0.5])
    rows.append(_row("c", "guarded", 100, 0.020))
    rows.append(_row("c", "eq14", 70, 0.0221))  # fewer messages, RMSE +10.5 %
    v = verdict(rows)
    assert v["within_tolerance"] is False
    # trigger.json's verdict type holds it as it is, key for key
    assert msgspec.to_builtins(msgspec.convert(v, TriggerVerdict)) == v
    assert "no" in format_verdict(v).splitlines()[-1]
    assert verdict([_row("a", "guarded", 1, 0.1)])["within_tolerance"] is None


def test_bench_trigger_bad_case_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "trigger", "--cases", "circle"])
    assert exc.value.code == ExitCode.USAGE
    assert "SCENARIO:ROBOTS" in capsys.readouterr().err


def test_bench_trigger_runs_and_writes_its_table(tmp_path: Path) -> None:
    """A short memory-transport run of two configurations: one row each, and the file."""
    rows = compare_triggers([("circle", 4)], ["eq14", "paper-literal"], tmp_path, "memory", 3.0)
    assert [(r["case"], r["config"]) for r in rows] == [
        ("circle-4", "eq14"),
        ("circle-4", "paper-literal"),
    ]
    lit = read_summary(tmp_path / "circle-4-paper-literal" / "summary.json")
    assert lit.trigger_rule == "paper"
    path = tmp_path / "trigger.json"
    doc = json.loads(path.read_text())
    assert list(doc) == ["schema", "rows", "verdict"] and doc["schema"] == "swarm.trigger/1"
    assert doc["rows"] == rows and doc["verdict"]["within_tolerance"] is None
    report = msgspec.json.decode(path.read_bytes(), type=TriggerReport)
    assert [msgspec.to_builtins(r) for r in report.rows] == rows
    assert all(r["state_messages"] > 0 and r["transport"] == "memory" for r in rows)
