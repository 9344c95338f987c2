"""``swarm bench loss``: how the formation degrades when state broadcasts are lost.

Each loss rate P (default 0, 10, 30, 50 %) runs with the guarded event trigger and with
periodic broadcasting, same scenario, same seed, lockstep: every agent loses P % of its
state broadcasts before the bus (``swarm run --loss P``, :class:`agents.lossy.LossyLink`),
seeded and counted. Prints follower tracking RMSE, formation RMSE, the state messages that
went out and those lost, per run; writes ``DIR/loss.json`` and every run's summary under
``DIR/<trigger>-<P>/``.

What bounds a neighbour's staleness under loss: with periodic broadcasting the next frame's
message (h later); with the event trigger the heartbeat (a quiet robot still sends after
``trigger.heartbeat_s``) and the trigger itself, which fires again as soon as the hold
error its neighbours would see exceeds the threshold.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

from protocol.scenario import Scenario
from swarm.launcher import RunOptions, run_swarm
from swarm.report import write_summary
from swarm.schemas import checked_row, write_report
from swarm.summary import (
    FollowerRmse,
    FormationRmse,
    LossDropped,
    MessageRatio,
    PeriodicMessages,
    StateMessages,
    Summary,
)

__all__ = ["DEFAULT_LEVELS", "TRIGGERS", "LossReport", "LossRow", "bench_loss", "format_rows"]

#: [%] the loss rates of issue 11
DEFAULT_LEVELS: tuple[float, ...] = (0.0, 10.0, 30.0, 50.0)
#: trigger rules compared: the default event trigger and the periodic baseline
TRIGGERS: tuple[str, ...] = ("guarded", "periodic")


class LossRow(msgspec.Struct, frozen=True):
    """One (trigger, loss rate) run: the followers' errors and the broadcasts."""

    trigger: Annotated[str, Meta(description="the trigger.rule of the run")]
    loss_percent: Annotated[
        float, Meta(ge=0, le=100, description="[%] state broadcasts each agent lost (--loss)")
    ]
    follower_rmse_m: FollowerRmse
    follower_formation_rmse_m: FormationRmse
    state_messages: StateMessages
    loss_dropped: LossDropped
    periodic_messages: PeriodicMessages
    message_ratio: MessageRatio


class LossReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.loss/1"):
    """loss.json: one scenario and seed at each loss rate, per trigger rule."""

    scenario: Annotated[str, Meta(description="scenario name")]
    robots: Annotated[int, Meta(ge=1, description="number of robots")]
    duration_s: Annotated[float, Meta(gt=0, description="[s] simulated length of each run")]
    seed: Annotated[int, Meta(ge=0, description="random seed of every run")]
    transport: Annotated[str, Meta(description="zenoh or memory")]
    clock: Annotated[Literal["lockstep", "realtime"], Meta(description="the sim's clock mode")]
    rows: Annotated[list[LossRow], Meta(description="by trigger, then by loss rate")]


def _row(trigger: str, loss: float, s: Summary) -> dict[str, Any]:
    tot = s.totals
    return {
        "trigger": trigger,
        "loss_percent": loss,
        "follower_rmse_m": tot.follower_rmse_m,
        "follower_formation_rmse_m": tot.follower_formation_rmse_m,
        "state_messages": tot.state_messages,
        "loss_dropped": tot.loss_dropped,
        "periodic_messages": tot.periodic_messages,
        "message_ratio": tot.message_ratio,
    }


def bench_loss(
    scenario: Scenario,
    out: Path,
    *,
    levels: Sequence[float] = DEFAULT_LEVELS,
    triggers: Sequence[str] = TRIGGERS,
    transport: str = "memory",
    echo: bool = True,
) -> list[dict[str, Any]]:
    """Run every (trigger, loss) pair; the rows, also written to ``out/loss.json``."""
    rows: list[dict[str, Any]] = []
    if echo:
        print(format_rows([]))
    for trigger in triggers:
        sc = scenario.with_overrides(trigger={"rule": trigger})
        for loss in levels:
            run_dir = out / f"{trigger}-{loss:g}"
            opts = RunOptions(
                transport=transport, out_dir=run_dir, progress=False, record=False, loss=loss
            )
            summary = asyncio.run(run_swarm(sc, opts))
            write_summary(summary, run_dir)
            rows.append(checked_row(_row(trigger, loss, summary), LossRow, str(run_dir)))
            if echo:
                print(format_rows(rows[-1:], header=False), flush=True)
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "scenario": scenario.name,
        "robots": scenario.robots,
        "duration_s": scenario.duration_s,
        "seed": scenario.seed,
        "transport": transport,
        "clock": scenario.clock.mode,
        "rows": rows,
    }
    write_report(out / "loss.json", doc, LossReport)
    return rows


def format_rows(rows: list[dict[str, Any]], header: bool = True) -> str:
    """Fixed-width lines, one per run (and the header)."""
    lines = []
    if header:
        lines.append(
            f"{'trigger':<9} {'loss_%':>6} {'rmse_m':>7} {'form_m':>7} "
            f"{'sent':>6} {'lost':>6} {'periodic':>8}"
        )
    for r in rows:
        lines.append(
            f"{r['trigger']:<9} {r['loss_percent']:>6g} {r['follower_rmse_m']:>7.3f} "
            f"{r['follower_formation_rmse_m']:>7.3f} {r['state_messages']:>6} "
            f"{r['loss_dropped']:>6} {r['periodic_messages']:>8}"
        )
    return "\n".join(lines)
