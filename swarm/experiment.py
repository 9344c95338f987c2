"""``swarm experiment``: the paper's three experiments (§5), side by side with its tables.

Each experiment runs twice with the same seed, event-triggered (the scenario's rule) and
periodic (the baseline), as real processes over zenoh on the lockstep clock, recorded.
Per experiment, in ``DIR/<name>/``: the event-triggered run's ``summary.json``,
``run.mcap``, ``trajectories.png`` (the paper's Figs. 6-8), ``error.png`` and
``events.png``, and the same for the periodic run in ``DIR/<name>/periodic/``;
``DIR/report.md`` holds the tables (markdown, ready to paste) and links the pictures.

The paper's "state switching times" (Tables 1-3) are not defined in it. We compare them
with our mode switches, the supervisor's changes of formation algorithm (§3: "the state
switching mechanism ... selects and triggers the corresponding formation control
algorithm"), and show the event-trigger broadcasts (eq. (14)) beside them, the other
reading.
"""

from __future__ import annotations

import asyncio
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.scenario import Scenario, load_scenario
from swarm.launcher import RECORDING, RunOptions, run_swarm_tap
from swarm.plots import plot_run
from swarm.replay import replay
from swarm.report import write_summary
from swarm.summary import Summary
from swarm.table import Column, cell, format_markdown

__all__ = [
    "EXPERIMENTS",
    "ExperimentResult",
    "PaperTable",
    "format_table",
    "run_experiment",
    "run_experiments",
    "variants",
    "write_report",
]


@dataclass(frozen=True)
class PaperTable:
    """What the paper reports for one experiment (§5), per robot 1, 2, 3."""

    table: int
    figure: int
    title: str
    switches: tuple[int, ...]  #: "state switching times (times)"
    rmse_m: tuple[float, ...] | None  #: "root mean square error (m)"; Table 3 has none


#: the paper's experiments by our scenario name
EXPERIMENTS: dict[str, PaperTable] = {
    "circle": PaperTable(
        1, 6, "formation tracking circular trajectory", (6, 8, 9), (0.124, 0.119, 0.131)
    ),
    "sine": PaperTable(
        2, 7, "formation tracking sin x trajectory", (12, 14, 16), (0.132, 0.137, 0.134)
    ),
    "obstacle": PaperTable(3, 8, "formation obstacle avoidance", (4, 4, 5), None),
}

COMPARED = (
    'The paper\'s "state switching times" are compared with our **mode switches**: the '
    'supervisor\'s changes of formation algorithm (§3, the "state switching mechanism"). '
    "The paper does not define its count, so the event-trigger **state broadcasts** "
    "(eq. 14, counted on the bus) are shown beside them: the other reading. Each cell is "
    "event-triggered / periodic, same seed; the paper's robots 1-3 are our followers 1-3."
)


@dataclass
class ExperimentResult:
    """One experiment: both runs' summaries and where their files are."""

    name: str
    paper: PaperTable
    out_dir: Path
    event: Summary
    periodic: Summary
    wall_s: float
    files: list[Path] = field(default_factory=list)
    #: per run ("event", "periodic"): did `swarm replay` of its run.mcap give the same robots
    replay_identical: dict[str, bool] = field(default_factory=dict)


def variants(scenario: Scenario, seed: int | None, duration_s: float | None) -> dict[str, Scenario]:
    """The event-triggered and the periodic run of ``scenario``: lockstep, same seed."""
    changes: dict[str, object] = {"clock": {"mode": "lockstep"}}
    if seed is not None:
        changes["seed"] = seed
    if duration_s is not None:
        changes.update(duration_s=duration_s, warmup_s=min(scenario.warmup_s, duration_s / 2))
    rule = scenario.trigger.rule if scenario.trigger.rule != "periodic" else "guarded"
    return {
        "event": scenario.with_overrides(**changes, trigger={"rule": rule}),
        "periodic": scenario.with_overrides(**changes, trigger={"rule": "periodic"}),
    }


def run_experiment(
    name: str,
    out_dir: Path,
    *,
    seed: int | None = None,
    duration_s: float | None = None,
    transport: str = "zenoh",
    log: Callable[[str], None] = print,
    step: tuple[int, int] = (1, 2),
) -> ExperimentResult:
    """Run experiment ``name`` event-triggered and periodic; write its files under out_dir.

    ``step`` = (number of this experiment's first run, total runs), for the progress lines.
    """
    paper = EXPERIMENTS[name]
    started = time.monotonic()
    summaries: dict[str, Summary] = {}
    identical: dict[str, bool] = {}
    files: list[Path] = []
    for k, (kind, sc) in enumerate(variants(load_scenario(name), seed, duration_s).items()):
        run_dir = out_dir if kind == "event" else out_dir / "periodic"
        log(
            f"[{step[0] + k}/{step[1]}] {name} (Table {paper.table}), {kind} "
            f"({sc.trigger.rule}): {sc.robots} robots, {sc.duration_s:g} s, {transport}, "
            f"lockstep, seed {sc.seed}"
        )
        t0 = time.monotonic()
        opts = RunOptions(transport=transport, out_dir=run_dir, progress=True)
        summary, tap = asyncio.run(run_swarm_tap(sc, opts))
        summaries[kind] = summary
        files.append(write_summary(summary, run_dir))
        files.append(run_dir / RECORDING)
        files += plot_run(sc, tap, summary, run_dir, f"Fig. {paper.figure}")
        identical[kind] = replay(run_dir / RECORDING)[0].robots == summary.robots
        tot = summary.totals
        log(
            f"[{step[0] + k}/{step[1]}] done in {time.monotonic() - t0:.1f} s: "
            f"{tot.state_messages} state messages, follower RMSE "
            f"{cell(tot.follower_rmse_m, '.3f')} m, formation "
            f"{cell(tot.follower_formation_rmse_m, '.3f')} m; "
            + ("replay of run.mcap identical" if identical[kind] else "REPLAY OF run.mcap DIFFERS")
        )
    return ExperimentResult(
        name,
        paper,
        out_dir,
        summaries["event"],
        summaries["periodic"],
        time.monotonic() - started,
        files,
        identical,
    )


def _pair(a: Any, b: Any, spec: str = "") -> str:
    """``"event / periodic"``."""
    return f"{cell(a, spec)} / {cell(b, spec)}"


#: the experiment's table beside the paper's (markdown)
COLUMNS = (
    Column("follower", left=True),
    Column("paper: state switching times"),
    Column("mode switches"),
    Column("state broadcasts"),
    Column("paper: RMSE [m]", ".3f"),
    Column("RMSE [m]"),
    Column("formation RMSE [m]"),
)


def format_table(result: ExperimentResult) -> str:
    """The experiment's table beside the paper's, as markdown (pasteable into the README)."""
    p, ev, pe = result.paper, result.event, result.periodic
    rows = [
        (
            f"robot {re.id}",
            p.switches[k] if k < len(p.switches) else None,
            _pair(re.mode_switches, rp.mode_switches),
            _pair(re.state_messages, rp.state_messages),
            p.rmse_m[k] if p.rmse_m and k < len(p.rmse_m) else None,
            _pair(re.rmse_m, rp.rmse_m, ".3f"),
            _pair(re.formation_rmse_m, rp.formation_rmse_m, ".3f"),
        )
        for k, (re, rp) in enumerate(zip(ev.robots[1:], pe.robots[1:], strict=True))
    ]
    te, tp = ev.totals, pe.totals
    leader = ev.robots[0]
    ratio = te.state_messages / max(tp.state_messages, 1)
    lines = [
        f"**Table {p.table}, {p.title}** (`{result.name}`, seed {ev.seed}, "
        f"{ev.duration_s:g} s, {ev.trigger_rule} trigger vs periodic, {ev.transport})",
        "",
        format_markdown(COLUMNS, rows),
        "",
        f"All {ev.robots_count} robots: {te.state_messages} state broadcasts "
        f"event-triggered against {tp.state_messages} periodic ({ratio:.1%}), "
        f"{te.state_bytes} against {tp.state_bytes} bytes; the leader (not in the "
        f"paper's table) sent {leader.state_messages} and switched mode "
        f"{leader.mode_switches} times.",
    ]
    return "\n".join(lines)


def machine() -> str:
    """A one-line description of this machine (for the report's numbers)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs ({cpu})"


def _load() -> str:
    try:
        one, five, _ = os.getloadavg()
    except OSError:
        return "load average unknown"
    return f"load average {one:.1f} (1 min), {five:.1f} (5 min)"


def write_report(
    results: list[ExperimentResult], out_dir: Path, command: str, wall_s: float
) -> Path:
    """DIR/report.md: the tables and links to every picture, summary and recording."""
    lines = [
        "# The paper's experiments (§5), reproduced",
        "",
        f"Command: `{command}`  ",
        f"Machine: {machine()}; {_load()} at the end  ",
        f"Wall time: {wall_s:.1f} s for {2 * len(results)} runs  ",
        "Replay: `swarm replay` of every run.mcap gives the live per-robot results: "
        + ("yes" if all(all(r.replay_identical.values()) for r in results) else "**NO**"),
        "",
        COMPARED,
    ]
    for r in results:
        rel = r.out_dir.relative_to(out_dir) if r.out_dir.is_relative_to(out_dir) else r.out_dir
        lines += [
            "",
            f"## {r.name}: Table {r.paper.table} and Fig. {r.paper.figure}",
            "",
            format_table(r),
            "",
            f"![{r.name} trajectories]({rel}/trajectories.png)",
            "",
            f"![{r.name} errors]({rel}/error.png)",
            "",
            f"![{r.name} events]({rel}/events.png)",
            "",
            f"Files: [summary.json]({rel}/summary.json), [run.mcap]({rel}/{RECORDING}) "
            f"(open in Foxglove, or `swarm replay {r.out_dir / RECORDING}` from where the "
            "experiment ran); periodic baseline: "
            f"[summary.json]({rel}/periodic/summary.json), "
            f"[trajectories]({rel}/periodic/trajectories.png), "
            f"[errors]({rel}/periodic/error.png), [events]({rel}/periodic/events.png), "
            f"[run.mcap]({rel}/periodic/{RECORDING}).",
        ]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_experiments(
    names: list[str],
    out_dir: Path,
    *,
    seed: int | None = None,
    duration_s: float | None = None,
    transport: str = "zenoh",
    command: str = "swarm experiment",
) -> list[ExperimentResult]:
    """Run the named experiments in order, print each table, write DIR/report.md."""
    started = time.monotonic()

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    log(f"swarm experiment: {', '.join(names)}; {machine()}; {_load()}")
    results = []
    for k, name in enumerate(names):
        res = run_experiment(
            name,
            out_dir / name,
            seed=seed,
            duration_s=duration_s,
            transport=transport,
            log=log,
            step=(2 * k + 1, 2 * len(names)),
        )
        results.append(res)
        print(f"\n{format_table(res)}\n", flush=True)
    wall = time.monotonic() - started
    report = write_report(results, out_dir, command, wall)
    print(COMPARED)
    print(f"\nreport: {report}")
    print(f"wall time: {wall:.1f} s for {2 * len(names)} runs ({_load()}, {os.cpu_count()} CPUs)")
    return results
