"""``swarm bench bandwidth``: what event triggering saves against periodic broadcasting.

For each swarm size and each trigger rule the same scenario and seed run as real
processes over zenoh (or in-process with the memory transport, for quick looks), and the
table compares what the tap counted on the bus (state messages and bytes per robot, and
bytes per second) and the tracking error (follower RMSE against the reference, and the
formation RMSE relative to the leader), each as a ratio to the periodic run of the same
size, all in one run of the command so that the ratios compare like with like.

Writes ``DIR/bandwidth.json`` (``{"rows": [...]}``, one row per size and trigger),
``DIR/bandwidth.png`` (messages and RMSE against N, one line per trigger) and every
run's ``summary.json`` under ``DIR/<N>-<trigger>/``.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from protocol.scenario import Scenario, resize
from swarm.launcher import RunOptions, fit_to_size, hosts_per_process, run_swarm
from swarm.report import write_summary
from swarm.summary import Summary
from swarm.table import Column, format_records

__all__ = [
    "DEFAULT_SIZES",
    "DEFAULT_TRIGGERS",
    "GOAL_MESSAGE_RATIO",
    "GOAL_RMSE_RATIO",
    "check_goals",
    "format_table",
    "plot",
    "run_bandwidth",
    "variant",
]

DEFAULT_SIZES = (4, 10, 30, 100)
DEFAULT_TRIGGERS = ("guarded", "dynamic", "paper", "periodic")
#: issue 9's goal: event / periodic messages at most this ...
GOAL_MESSAGE_RATIO = 0.02
#: ... at a follower RMSE at most this many times the periodic one, at every N
GOAL_RMSE_RATIO = 1.10


def variant(scenario: Scenario, robots: int, duration_s: float, trigger: str) -> Scenario:
    """``scenario`` resized to ``robots`` (neighbour-limited beyond
    :data:`swarm.launcher.LARGE_SWARM`), run for ``duration_s`` with rule ``trigger``."""
    sc = fit_to_size(resize(scenario, robots)) if robots != scenario.robots else scenario
    return sc.with_overrides(
        duration_s=duration_s,
        warmup_s=min(sc.warmup_s, duration_s / 2),
        trigger={"rule": trigger},
    )


def _row(n: int, trigger: str, s: Summary, base: Summary | None) -> dict[str, Any]:
    t = s.totals
    msgs = t.state_messages / n
    rmse, form = t.follower_rmse_m, t.follower_formation_rmse_m
    bt = base.totals if base else None

    def ratio(a: float | None, b: float | None) -> float | None:
        return round(a / b, 4) if a is not None and b else None

    rss = s.process_peak_rss_mb or {}
    agents = [v for k, v in rss.items() if k.startswith("agent")]
    return {
        "robots": n,
        "trigger": trigger,
        "messages_per_robot": round(msgs, 2),
        "bytes_per_robot": round(t.state_bytes / n, 1),
        "bytes_per_s_per_robot": round(t.state_bytes / n / s.duration_s, 2),
        "rmse_m": rmse,
        "formation_rmse_m": form,
        "message_ratio": ratio(t.state_messages, bt.state_messages if bt else None),
        "rmse_ratio": ratio(rmse, bt.follower_rmse_m if bt else None),
        "formation_rmse_ratio": ratio(form, bt.follower_formation_rmse_m if bt else None),
        "wall_s": t.wall_s,
        "rtf": t.rtf,
        "cpu_ms_per_frame": t.cpu_ms_per_frame,
        "agent_processes": len(agents),
        "agent_peak_rss_mb": max(agents) if agents else None,
    }


def run_bandwidth(
    scenario: Scenario,
    sizes: Sequence[int],
    triggers: Sequence[str],
    duration_s: float,
    out_dir: Path,
    *,
    transport: str = "zenoh",
    hosts: int | None = None,
) -> list[dict[str, Any]]:
    """Run every size with every trigger (periodic first: the ratios' base); return the rows.

    Prints a progress line before each run and the table row after it, then the goals.
    """
    order = ["periodic", *[t for t in triggers if t != "periodic"]]
    total = len(sizes) * len(order)
    rows: list[dict[str, Any]] = []
    done = 0
    for n in sizes:
        base: Summary | None = None
        for trig in order:
            done += 1
            per = hosts_per_process(n, hosts)
            where = f"{-(-n // per)} agent processes" if transport == "zenoh" else "memory"
            print(
                f"bench: run {done}/{total}: {n} robots, {trig}, {duration_s:g} s ({where})",
                file=sys.stderr,
                flush=True,
            )
            sc = variant(scenario, n, duration_s, trig)
            opts = RunOptions(
                transport=transport,
                out_dir=out_dir / f"{n}-{trig}",
                progress=False,
                hosts_per_process=hosts,
            )
            summary = asyncio.run(run_swarm(sc, opts))
            write_summary(summary, opts.out_dir)
            if trig == "periodic":
                base = summary
            if trig in triggers:
                rows.append(_row(n, trig, summary, base))
                print(format_table(rows[-1:], header=len(rows) == 1), flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "rows": rows,
        "scenario": scenario.name,
        "seed": scenario.seed,
        "duration_s": duration_s,
        "transport": transport,
        "goals": {"message_ratio_max": GOAL_MESSAGE_RATIO, "rmse_ratio_max": GOAL_RMSE_RATIO},
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    (out_dir / "bandwidth.json").write_text(json.dumps(doc, indent=2) + "\n")
    return rows


def check_goals(rows: list[dict[str, Any]]) -> list[str]:
    """One line per event-triggered row: the issue's goal met or missed, and by how much."""
    out = []
    for r in rows:
        if r["trigger"] == "periodic" or r["message_ratio"] is None or r["rmse_ratio"] is None:
            continue
        ok = r["message_ratio"] <= GOAL_MESSAGE_RATIO and r["rmse_ratio"] <= GOAL_RMSE_RATIO
        out.append(
            f"goal {r['robots']:>4} robots {r['trigger']:<8} messages <= {GOAL_MESSAGE_RATIO:g}x "
            f"at RMSE <= {GOAL_RMSE_RATIO:g}x periodic: {r['message_ratio']:.4f}x at "
            f"{r['rmse_ratio']:.2f}x, {'met' if ok else 'MISSED'}"
        )
    return out


#: (column, the row's key)
COLUMNS = (
    (Column("robots", width=6), "robots"),
    (Column("trigger", width=8, left=True), "trigger"),
    (Column("msgs/robot", ".1f"), "messages_per_robot"),
    (Column("bytes/robot", ".0f"), "bytes_per_robot"),
    (Column("B/s/robot", ".1f"), "bytes_per_s_per_robot"),
    (Column("msg_ratio", ".4f"), "message_ratio"),
    (Column("rmse_m", ".4f", 7), "rmse_m"),
    (Column("rmse_ratio", ".2f"), "rmse_ratio"),
    (Column("form_m", ".4f", 7), "formation_rmse_m"),
    (Column("form_ratio", ".2f"), "formation_rmse_ratio"),
    (Column("wall_s", ".1f", 7), "wall_s"),
    (Column("rtf", ".2f", 6), "rtf"),
    (Column("cpu_ms/frame", ".1f"), "cpu_ms_per_frame"),
)


def format_table(rows: list[dict[str, Any]], header: bool = True) -> str:
    """The rows as fixed-width text."""
    return format_records(COLUMNS, rows, header=header)


def plot(rows: list[dict[str, Any]], path: Path) -> Path:
    """Messages per robot and follower RMSE against N, one line per trigger (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, (ax_m, ax_r, ax_f) = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
    triggers = list(dict.fromkeys(r["trigger"] for r in rows))
    for trig in triggers:
        rs = sorted((r for r in rows if r["trigger"] == trig), key=lambda r: r["robots"])
        n = [r["robots"] for r in rs]
        style = {"marker": "o", "linestyle": "--" if trig == "periodic" else "-", "label": trig}
        ax_m.plot(n, [r["messages_per_robot"] for r in rs], **style)
        ax_r.plot(n, [r["rmse_m"] for r in rs], **style)
        ax_f.plot(n, [r["formation_rmse_m"] for r in rs], **style)
    ax_m.set(
        xscale="log",
        yscale="log",
        xlabel="robots N",
        ylabel="state messages per robot",
        title="traffic (tap count)",
    )
    ax_r.set(xscale="log", xlabel="robots N", ylabel="follower RMSE [m]", title="tracking error")
    ax_f.set(xscale="log", xlabel="robots N", ylabel="formation RMSE [m]", title="formation error")
    sizes = sorted({r["robots"] for r in rows})
    for ax in (ax_m, ax_r, ax_f):
        ax.set_xticks(sizes, [str(s) for s in sizes])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
    ax_r.set_ylim(bottom=0)
    ax_f.set_ylim(bottom=0)
    ax_m.legend()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
