"""``swarm bench ablation``: does switching beat each formation algorithm alone?

The paper's central claim (§3): "flexibly utilizes the advantages of each algorithm in
different environments". The same scenario and seed run once with the supervisor
switching and once with the followers pinned to each single algorithm
(``supervisor.fixed_mode``: l-φ, l-l, behaviour-based, virtual structure, and eq. (11)'s
consensus law), as real processes over zenoh in lockstep by default (or in-process with
the memory transport: identical per-robot results). One table: formation RMSE, tracking
RMSE, state messages and switches per configuration. The leader keeps its own rules in
every configuration (its task, and its §4 obstacle avoidance where there is an obstacle).
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

from protocol.scenario import Scenario
from swarm.launcher import RunOptions, run_swarm
from swarm.report import write_summary
from swarm.schemas import checked_row, write_report
from swarm.summary import FollowerRmse, FormationRmse, MessageRatio, Summary
from swarm.table import Column, format_rows

__all__ = [
    "CONFIGS",
    "AblationReport",
    "AblationRow",
    "BestSingle",
    "ablation",
    "best_single",
    "format_table",
    "variant",
]

#: (label, supervisor.fixed_mode): "" is the switching supervisor
CONFIGS: tuple[tuple[str, str], ...] = (
    ("switching", ""),
    ("l-phi", "l-phi"),
    ("l-l", "l-l"),
    ("behaviour", "behaviour"),
    ("virtual_structure", "virtual_structure"),
    ("eq11_consensus", "leader_follower"),
)


class AblationRow(msgspec.Struct, frozen=True):
    """One configuration's run: its errors, messages and switches."""

    config: Annotated[
        str, Meta(description='"switching", or the algorithm the followers were pinned to')
    ]
    formation_rmse_m: FormationRmse
    tracking_rmse_m: FollowerRmse
    state_messages: Annotated[
        int, Meta(ge=0, description="state broadcasts of all robots, counted by the tap")
    ]
    message_ratio: MessageRatio
    switches: Annotated[int, Meta(ge=0, description="supervisor switches, all followers")]
    switches_per_follower: Annotated[
        list[Annotated[int, Meta(ge=0)]],
        Meta(description="supervisor switches of each follower, by id"),
    ]


class BestSingle(msgspec.Struct, frozen=True, omit_defaults=True):
    """The best pinned algorithm, and whether switching beat it; empty (``{}``) unless
    the run had both switching and a pinned configuration."""

    formation: (
        Annotated[str, Meta(description="the pinned config of lowest formation RMSE")] | None
    ) = None
    messages: (
        Annotated[str, Meta(description="the pinned config of fewest state messages")] | None
    ) = None
    switching_beats_formation: (
        Annotated[bool, Meta(description="switching's formation RMSE is strictly lower")] | None
    ) = None
    switching_beats_messages: (
        Annotated[bool, Meta(description="switching sent strictly fewer state messages")] | None
    ) = None


class AblationReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.ablation/1"):
    """ablation.json: one scenario and seed, switching and each algorithm pinned."""

    scenario: Annotated[str, Meta(description="scenario name")]
    seed: Annotated[int, Meta(ge=0, description="random seed of every run")]
    transport: Annotated[str, Meta(description="zenoh or memory")]
    clock: Annotated[Literal["lockstep", "realtime"], Meta(description="the sim's clock mode")]
    rows: Annotated[list[AblationRow], Meta(description="one per configuration, in run order")]
    best_single: Annotated[BestSingle, Meta(description="switching against the best pinned one")]


def variant(scenario: Scenario, fixed_mode: str) -> Scenario:
    """The scenario with the followers pinned to ``fixed_mode`` ("" = switching)."""
    sup = {"fixed_mode": fixed_mode}
    if fixed_mode == "leader_follower":
        return scenario.with_overrides(supervisor=sup, control={"follower_law": "consensus"})
    return scenario.with_overrides(supervisor=sup)


def _row(label: str, summary: Summary) -> dict[str, Any]:
    tot = summary.totals
    switches = [r.mode_switches or 0 for r in summary.robots if r.role == "follower"]
    return {
        "config": label,
        "formation_rmse_m": tot.follower_formation_rmse_m,
        "tracking_rmse_m": tot.follower_rmse_m,
        "state_messages": tot.state_messages,
        "message_ratio": tot.message_ratio,
        "switches": sum(switches),
        "switches_per_follower": switches,
    }


def ablation(
    scenario: Scenario,
    out_dir: Path,
    transport: str = "zenoh",
    configs: tuple[tuple[str, str], ...] = CONFIGS,
) -> list[dict[str, Any]]:
    """Run every configuration with the same seed; return one row each.

    Each run's summary.json goes to ``out_dir/LABEL/``; the table to
    ``out_dir/ablation.json``.
    """
    rows: list[dict[str, Any]] = []
    for label, mode in configs:
        opts = RunOptions(transport=transport, out_dir=out_dir / label, progress=False)
        summary = asyncio.run(run_swarm(variant(scenario, mode), opts))
        write_summary(summary, opts.out_dir)
        rows.append(checked_row(_row(label, summary), AblationRow, str(opts.out_dir)))
        print(format_table(rows[-1:], header=len(rows) == 1), flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "transport": transport,
        "clock": scenario.clock.mode,
        "rows": rows,
        "best_single": best_single(rows),
    }
    write_report(out_dir / "ablation.json", doc, AblationReport)
    return rows


def _num(x: Any) -> float:
    return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else math.inf


def _picks(rows: list[dict[str, Any]]) -> tuple[dict[str, Any], ...] | None:
    """(switching's row, the pinned row of least formation RMSE, the pinned row of fewest
    messages), or None without switching or a pinned run."""
    singles = [r for r in rows if r["config"] != "switching"]
    sw = next((r for r in rows if r["config"] == "switching"), None)
    if not singles or sw is None:
        return None
    bf = min(singles, key=lambda r: _num(r["formation_rmse_m"]))
    bm = min(singles, key=lambda r: r["state_messages"])
    return sw, bf, bm


def best_single(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The best single algorithm on formation RMSE and on messages, and switching beside.

    Returns
    -------
    dict
        ``formation``: the label with the lowest formation RMSE among the pinned runs;
        ``messages``: the one with the fewest state messages;
        ``switching_beats_formation`` / ``switching_beats_messages``: whether the
        switching run is strictly better than that best single algorithm.
    """
    return _best(_picks(rows))


def _best(picks: tuple[dict[str, Any], ...] | None) -> dict[str, Any]:
    if picks is None:
        return {}
    sw, bf, bm = picks
    return {
        "formation": bf["config"],
        "messages": bm["config"],
        "switching_beats_formation": _num(sw["formation_rmse_m"]) < _num(bf["formation_rmse_m"]),
        "switching_beats_messages": sw["state_messages"] < bm["state_messages"],
    }


COLUMNS = (
    Column("config", width=18, left=True),
    Column("formation_m", ".3f"),
    Column("tracking_m", ".3f"),
    Column("state_msgs"),
    Column("switches"),
    Column("per follower", left=True),
)


def format_table(rows: list[dict[str, Any]], header: bool = True) -> str:
    """The ablation as fixed-width text."""
    return format_rows(
        COLUMNS,
        [
            (
                r["config"],
                r["formation_rmse_m"],
                r["tracking_rmse_m"],
                r["state_messages"],
                r["switches"],
                "/".join(str(s) for s in r["switches_per_follower"]),
            )
            for r in rows
        ],
        header=header,
    )


def verdict(rows: list[dict[str, Any]]) -> str:
    """One line: does switching beat the best single algorithm, on what."""
    picks = _picks(rows)
    if picks is None:
        return ""
    b, (sw, bf, bm) = _best(picks), picks
    f = "beats" if b["switching_beats_formation"] else "does not beat"
    m = "beats" if b["switching_beats_messages"] else "does not beat"
    # To 0.1 mm: the table's 1 mm shows two RMSEs a hair apart as equal.
    return (
        f"switching {f} the best single algorithm on formation RMSE ({b['formation']}: "
        f"{_num(sw['formation_rmse_m']):.4f} against {_num(bf['formation_rmse_m']):.4f} m) "
        f"and {m} it on state messages ({b['messages']}: {sw['state_messages']} against "
        f"{bm['state_messages']})"
    )
