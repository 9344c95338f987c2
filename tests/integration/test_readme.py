"""The README's `make run` example and summary.json excerpt are what a real run prints.

A golden test: `swarm run circle` over real zenoh (lockstep, the defaults) must give the
per-robot numbers the README shows, so a change in behaviour is a visible choice (update
the README from a real run) and the examples cannot drift.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import msgspec
from harness import run_swarm

README = Path(__file__).resolve().parents[2] / "README.md"

#: README table column -> summary.json robot field
COLUMNS = {
    "rmse_m": "rmse_m",
    "max_m": "max_error_m",
    "form_m": "formation_rmse_m",
    "state_msgs": "state_messages",
    "bytes": "state_bytes",
    "triggers": "triggers",
    "heartb": "heartbeats",
    "switches": "mode_switches",
    "dropped": "dropped_messages",
    "misses": "deadline_misses",
}
#: totals that depend on the wall clock, never pinned
WALL = {"wall_s", "sim_wall_s", "sim_behind_max_s", "command_delay_max_s"}


def _section(title: str) -> str:
    text = README.read_text()
    start = text.index(title)
    return text[start : text.index("\n## ", start + 1)]


def _blocks(section: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", section, flags=re.S)


def _table(block: str) -> tuple[list[dict[str, str]], str, str]:
    """The robots' rows, the totals line and the CPU line (the machine's: not compared)."""
    lines = [ln for ln in block.splitlines() if ln.strip() and not set(ln) <= {"-"}]
    header = lines[0].split()
    rows = [dict(zip(header, ln.split(), strict=True)) for ln in lines[1:-2]]
    return rows, lines[-2], lines[-1]


def _same(shown: str, value: Any) -> bool:
    if shown == "-":
        return value is None
    if "." in shown:
        return value is not None and abs(float(shown) - value) <= 0.5 * 10 ** -len(
            shown.split(".")[1]
        )
    return int(shown) == value


def _subset(shown: Any, actual: Any, path: str = "") -> list[str]:
    """Where the README's JSON excerpt differs from the run (keys it omits are fine)."""
    if isinstance(shown, dict):
        out = []
        for k, v in shown.items():
            if k in WALL:
                continue
            if k not in actual:
                out.append(f"{path}.{k} missing")
            else:
                out += _subset(v, actual[k], f"{path}.{k}")
        return out
    if isinstance(shown, list) and shown and isinstance(shown[0], dict):
        return [e for i, s in enumerate(shown) for e in _subset(s, actual[i], f"{path}[{i}]")]
    if isinstance(shown, float):
        ok = actual is not None and abs(shown - actual) <= 1e-6 + 1e-3 * abs(shown)
        return [] if ok else [f"{path}: README {shown}, run {actual}"]
    return [] if shown == actual else [f"{path}: README {shown!r}, run {actual!r}"]


def test_readme_examples_match_a_real_run(tmp_path: Path) -> None:
    summary = run_swarm(tmp_path, "circle")
    section = _section("## What `make run` shows")
    rows, totals, cpu = _table(_blocks(section, "")[0])
    assert [int(r["robot"]) for r in rows] == [r.id for r in summary.robots]
    wrong = [
        f"robot {row['robot']} {col}: README {row[col]}, run {getattr(actual, field)}"
        for row, actual in zip(rows, summary.robots, strict=True)
        for col, field in COLUMNS.items()
        if col in row and not _same(row[col], getattr(actual, field))
    ]
    assert not wrong, wrong
    tot = summary.totals
    assert f"state messages {tot.state_messages} of {tot.periodic_messages}" in totals
    assert f"(ratio {tot.message_ratio:.4f})" in totals
    assert cpu.startswith("CPU per frame") and tot.cpu_ms_per_frame is not None
    assert f"{summary.robots_count} agents" in cpu

    excerpt = json.loads(_blocks(_section("## summary.json"), "json")[0])
    wrong = _subset(excerpt, msgspec.to_builtins(summary))
    assert not wrong, wrong
