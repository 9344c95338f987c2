"""``swarm bench comm``: what event triggering saves against periodic broadcasting.

For each swarm size the same scenario and seed run twice, event-triggered and periodic,
as real processes over zenoh (or in-process with the memory transport), and the table
compares the state traffic the tap counted and the tracking error, in one run of the
command, so the ratios compare like with like.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import msgspec

from protocol.scenario import Scenario, resize
from swarm.launcher import RunOptions, run_swarm
from swarm.report import write_summary

__all__ = ["compare", "format_table"]


def _variant(scenario: Scenario, robots: int, duration_s: float, rule: str) -> Scenario:
    sc = resize(scenario, robots) if robots != scenario.robots else scenario
    rep = msgspec.structs.replace
    return rep(
        sc,
        duration_s=duration_s,
        warmup_s=min(sc.warmup_s, duration_s / 2),
        trigger=rep(sc.trigger, rule=rule),
    )


def compare(
    scenario: Scenario,
    sizes: list[int],
    duration_s: float,
    out_dir: Path,
    transport: str = "zenoh",
) -> list[dict[str, Any]]:
    """Run event-triggered and periodic for every size; return one row per size."""
    event_rule = scenario.trigger.rule if scenario.trigger.rule != "periodic" else "guarded"
    rows = []
    for n in sizes:
        runs = {}
        for rule in (event_rule, "periodic"):
            sc = _variant(scenario, n, duration_s, rule)
            opts = RunOptions(transport=transport, out_dir=out_dir / f"{n}-{rule}", progress=False)
            runs[rule] = asyncio.run(run_swarm(sc, opts))
            write_summary(runs[rule], opts.out_dir)
        ev, pe = runs[event_rule]["totals"], runs["periodic"]["totals"]
        rows.append(
            {
                "robots": n,
                "rule": event_rule,
                "event_messages": ev["state_messages"],
                "periodic_messages": pe["state_messages"],
                "message_ratio": ev["state_messages"] / max(pe["state_messages"], 1),
                "event_bytes": ev["state_bytes"],
                "periodic_bytes": pe["state_bytes"],
                "bytes_ratio": ev["state_bytes"] / max(pe["state_bytes"], 1),
                "event_rmse_m": ev["follower_rmse_m"],
                "periodic_rmse_m": pe["follower_rmse_m"],
            }
        )
        print(format_table(rows[-1:], header=len(rows) == 1), flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "comm.json").write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    return rows


def format_table(rows: list[dict[str, Any]], header: bool = True) -> str:
    """The comparison as fixed-width text."""
    lines = []
    if header:
        lines.append(
            f"{'robots':>6} {'event_msgs':>10} {'periodic':>9} {'msg_ratio':>9} "
            f"{'bytes_ratio':>11} {'event_rmse_m':>12} {'periodic_rmse_m':>15}"
        )
    for r in rows:
        lines.append(
            f"{r['robots']:>6} {r['event_messages']:>10} {r['periodic_messages']:>9} "
            f"{r['message_ratio']:>9.4f} {r['bytes_ratio']:>11.4f} "
            f"{r['event_rmse_m']:>12.3f} {r['periodic_rmse_m']:>15.3f}"
        )
    return "\n".join(lines)
