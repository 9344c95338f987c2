"""``swarm bench trigger``: the trigger rules side by side, same scenarios, same seed.

For each case (scenario and swarm size) the same scenario runs once per configuration:

``guarded``
    the hold error of the broadcast state with a 3σ dead-band and a heartbeat
    (:class:`agents.trigger.GuardedTrigger`);
``eq14``
    eqs. (12)-(14) on the paper's ``e_ix`` plus the labelled noise term ε and a heartbeat
    (:class:`agents.trigger.Eq14Trigger`);
``paper-literal``
    the paper's trigger as written (:func:`paper_literal`): eqs. (12)-(14) with no noise
    term and no heartbeat, every state held zero-order, u held from the trigger instant,
    τ = h/2; the supervisor and the laws it selects are the scenario's.

Lockstep runs are deterministic, so messages and errors compare like with like; the
table is printed as rows finish and written to ``DIR/trigger.json`` with every run's
summary under ``DIR/<case>-<config>/``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any

import msgspec
from msgspec import Meta

from protocol.scenario import Scenario, load_scenario, resize
from swarm.launcher import RunOptions, run_swarm
from swarm.report import write_summary
from swarm.schemas import checked_row, write_report
from swarm.summary import FollowerRmse, FormationRmse, MessageRatio, StateMessages, Summary
from swarm.table import Column, format_records

__all__ = [
    "CONFIGS",
    "DEFAULT_CASES",
    "TOLERANCE",
    "CaseRatios",
    "TriggerReport",
    "TriggerRow",
    "TriggerVerdict",
    "compare_triggers",
    "format_table",
    "format_verdict",
    "paper_literal",
    "verdict",
]

DEFAULT_CASES: tuple[tuple[str, int], ...] = (
    ("circle", 4),
    ("sine", 4),
    ("obstacle", 4),
    ("circle", 10),
    ("circle", 20),
)
"""(scenario, robots) of the comparison issue 7 asks for."""

TOLERANCE = 0.10
"""eq14 may replace guarded as the default if, in every case, its messages and follower
RMSE exceed guarded's by at most this fraction."""


def paper_literal(sc: Scenario) -> Scenario:
    """The scenario with the paper's trigger, hold, sampling and delay (``--paper-literal``).

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    Scenario
        ``trigger.rule = "paper"`` (eqs. (12)-(14) as written), ``trigger.hold =
        "zero"`` (every state held zero-order, after eq. (14)), ``control.sample =
        "trigger"`` (u_i from δ held since the last trigger instant t_k) and
        ``control.delay_s = period_s / 2`` (τ of eq. (11), within 0 <= τ <= h); nothing
        else changed.

    Notes
    -----
    Eqs. (12)-(14) of the paper literally, and the sampling and delay of eq. (11). The
    law is whatever the supervisor selects: with ``supervisor.composite = true`` (the
    default) followers run l-φ or l-l, and the rule watches that law's δ (in l-φ, c_i0
    times the error against the leader alone), not the sum over N_i(t) of eq. (11). Eq.
    (11) is the followers' nominal law with ``supervisor.composite = false``.
    """
    return sc.with_overrides(
        control={"sample": "trigger", "delay_s": sc.period_s / 2},
        trigger={"rule": "paper", "hold": "zero"},
    )


def _rule(rule: str) -> Callable[[Scenario], Scenario]:
    def apply(sc: Scenario) -> Scenario:
        return sc.with_overrides(trigger={"rule": rule})

    return apply


CONFIGS: dict[str, Callable[[Scenario], Scenario]] = {
    "guarded": _rule("guarded"),
    "eq14": _rule("eq14"),
    "paper-literal": paper_literal,
}
"""Each configuration as a change to the scenario."""


class TriggerRow(msgspec.Struct, frozen=True):
    """One run: a case under one configuration, from its summary.json."""

    case: Annotated[str, Meta(description="<scenario>-<robots>")]
    config: Annotated[str, Meta(description="guarded, eq14 or paper-literal")]
    robots: Annotated[int, Meta(ge=1, description="robots of the run")]
    state_messages: StateMessages
    message_ratio: MessageRatio
    heartbeats: Annotated[
        int, Meta(ge=0, description="heartbeats the robots fired, summed (unreported as 0)")
    ]
    follower_rmse_m: FollowerRmse
    follower_max_m: (
        Annotated[
            float,
            Meta(ge=0, description="[m] largest follower tracking error; null without followers"),
        ]
        | None
    )
    formation_rmse_m: FormationRmse
    transport: Annotated[str, Meta(description="zenoh or memory")]


class CaseRatios(msgspec.Struct, frozen=True):
    """One case's eq14 against guarded."""

    case: Annotated[str, Meta(description="<scenario>-<robots>")]
    messages_ratio: Annotated[float, Meta(ge=0, description="state_messages, eq14 / guarded")]
    rmse_ratio: Annotated[float, Meta(ge=0, description="follower_rmse_m, eq14 / guarded")]


class TriggerVerdict(msgspec.Struct, frozen=True):
    """Whether eq14 may replace guarded as the default (:func:`verdict`)."""

    cases: Annotated[
        list[CaseRatios], Meta(description="every case run under both guarded and eq14")
    ]
    within_tolerance: (
        Annotated[
            bool, Meta(description="every ratio <= 1 + tolerance; null if no case has both rules")
        ]
        | None
    )
    tolerance: Annotated[float, Meta(ge=0, description="the fraction eq14 may exceed by")]


class TriggerReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.trigger/1"):
    """trigger.json: the trigger rules side by side, one row per run, and the verdict."""

    rows: Annotated[list[TriggerRow], Meta(description="case by case, config by config")]
    verdict: Annotated[TriggerVerdict, Meta(description="eq14 against guarded")]


def _row(case: str, config: str, summary: Summary) -> dict[str, Any]:
    tot = summary.totals
    followers = [r for r in summary.robots if r.role == "follower"]
    return {
        "case": case,
        "config": config,
        "robots": summary.robots_count,
        "state_messages": tot.state_messages,
        "message_ratio": tot.message_ratio,
        "heartbeats": sum(r.heartbeats or 0 for r in summary.robots),
        "follower_rmse_m": tot.follower_rmse_m,
        "follower_max_m": max((r.max_error_m or 0.0 for r in followers), default=None),
        "formation_rmse_m": tot.follower_formation_rmse_m,
        "transport": summary.transport,
    }


def compare_triggers(
    cases: Sequence[tuple[str, int]],
    configs: Sequence[str],
    out_dir: Path,
    transport: str = "zenoh",
    duration_s: float | None = None,
    noise_sigmas: float | None = None,
) -> list[dict[str, Any]]:
    """Run every case under every configuration; return one row per run.

    Parameters
    ----------
    cases : sequence of (scenario name or path, robots)
    configs : sequence of str
        Keys of :data:`CONFIGS`.
    out_dir : Path
        Summaries go to ``out_dir/<scenario>-<robots>-<config>/``, the table to
        ``out_dir/trigger.json``.
    transport : {"zenoh", "memory"}
    duration_s : float [s] or None
        Run length (default: each scenario's).
    noise_sigmas : float or None
        ``trigger.noise_sigmas`` (the factor of eq14's ε; default: each scenario's).

    Returns
    -------
    list of dict
        case, config, robots, state_messages, message_ratio, heartbeats,
        follower_rmse_m, follower_max_m, formation_rmse_m, transport.
    """
    rows: list[dict[str, Any]] = []
    for name, robots in cases:
        base = load_scenario(name)
        if robots != base.robots:
            base = resize(base, robots)
        if duration_s is not None:
            base = base.with_overrides(
                duration_s=duration_s, warmup_s=min(base.warmup_s, duration_s / 2)
            )
        if noise_sigmas is not None:
            base = base.with_overrides(trigger={"noise_sigmas": noise_sigmas})
        case = f"{base.name}-{robots}"
        for config in configs:
            sc = CONFIGS[config](base)
            opts = RunOptions(
                transport=transport, out_dir=out_dir / f"{case}-{config}", progress=False
            )
            summary = asyncio.run(run_swarm(sc, opts))
            write_summary(summary, opts.out_dir)
            rows.append(checked_row(_row(case, config, summary), TriggerRow, str(opts.out_dir)))
            print(format_table(rows[-1:], header=len(rows) == 1), flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"rows": rows, "verdict": verdict(rows)}
    write_report(out_dir / "trigger.json", doc, TriggerReport)
    return rows


def verdict(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """eq14 against guarded, case by case: the ratios and whether eq14 may be the default.

    Returns
    -------
    dict
        ``cases``: per case ``{"case", "messages_ratio", "rmse_ratio"}`` (eq14 / guarded);
        ``within_tolerance``: True iff every ratio is <= 1 + :data:`TOLERANCE` (None if
        no case has both rules).
    """
    by = {(r["case"], r["config"]): r for r in rows}
    out = []
    for case in dict.fromkeys(r["case"] for r in rows):
        g, e = by.get((case, "guarded")), by.get((case, "eq14"))
        if g is None or e is None:
            continue
        out.append(
            {
                "case": case,
                "messages_ratio": e["state_messages"] / max(g["state_messages"], 1),
                "rmse_ratio": (e["follower_rmse_m"] or 0.0)
                / max(g["follower_rmse_m"] or 0.0, 1e-12),
            }
        )
    limit = 1.0 + TOLERANCE
    ok = all(c["messages_ratio"] <= limit and c["rmse_ratio"] <= limit for c in out)
    return {"cases": out, "within_tolerance": ok if out else None, "tolerance": TOLERANCE}


#: (column, the row's key)
COLUMNS = (
    (Column("case", width=12, left=True), "case"),
    (Column("config", width=13, left=True), "config"),
    (Column("state_msgs"), "state_messages"),
    (Column("ratio", ".4f", 7), "message_ratio"),
    (Column("heartb"), "heartbeats"),
    (Column("rmse_m", ".3f", 7), "follower_rmse_m"),
    (Column("max_m", ".3f", 7), "follower_max_m"),
    (Column("form_m", ".3f", 7), "formation_rmse_m"),
)


def format_table(rows: Sequence[dict[str, Any]], header: bool = True) -> str:
    """The rows as fixed-width text."""
    return format_records(COLUMNS, rows, header=header)


def format_verdict(v: dict[str, Any]) -> str:
    """One line per case plus the decision, as text."""
    lines = [
        f"{c['case']:<12} eq14/guarded: messages {c['messages_ratio']:.3f}, "
        f"follower RMSE {c['rmse_ratio']:.3f}"
        for c in v["cases"]
    ]
    ok = v["within_tolerance"]
    if ok is not None:
        lines.append(
            f"eq14 within {v['tolerance']:.0%} of guarded on messages and RMSE in every case: "
            f"{'yes' if ok else 'no'}"
        )
    return "\n".join(lines)
