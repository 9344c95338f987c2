"""``swarm bench bandwidth``: what event triggering saves against periodic broadcasting.

For each swarm size, seed and trigger rule the same scenario runs as real processes over
zenoh (or in-process with the memory transport, for quick looks), and the table compares
what the tap counted on the bus (state messages and bytes per robot, and bytes per
second) and the tracking error (follower RMSE against the reference, and the formation
RMSE relative to the leader), each as a ratio to the periodic run of the same size and
seed, all in one run of the command so that the ratios compare like with like.

One seed's RMSE ratio compares two realisations of the noise, and moves by up to 0.4 from
seed to seed at one size (0.88x to 1.26x at 20 robots, seeds 1-3); with several seeds
(``seeds``) each size and trigger also gets a row of means, whose ratios are those of the
means (the goal is judged on them), with the worst seed's ratios beside them.

Writes ``DIR/bandwidth.json`` (:class:`BandwidthReport`, schema ``swarm.bandwidth/1``:
``{"schema": ..., "rows": [...], "means": [...], ...}``, one row per size, seed and
trigger, one mean per size and trigger, then the settings and the goals),
``DIR/bandwidth.png`` (messages and RMSE against N, one line per trigger) and every run's
``summary.json`` under ``DIR/<N>-<trigger>/`` (``DIR/<N>-<trigger>-seed<S>/`` with
several seeds).
"""

from __future__ import annotations

import asyncio
import itertools
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import msgspec
from msgspec import Meta

from protocol.scenario import Scenario, resize
from swarm.launcher import RunOptions, fit_to_size, hosts_per_process, run_swarm
from swarm.report import write_summary
from swarm.schemas import checked_row, write_report
from swarm.summary import CpuPerFrame, FollowerRmse, FormationRmse, Rtf, Summary
from swarm.table import Column, format_records

__all__ = [
    "DEFAULT_SIZES",
    "DEFAULT_TRIGGERS",
    "GOAL_MESSAGE_RATIO",
    "GOAL_RMSE_RATIO",
    "BandwidthGoals",
    "BandwidthMean",
    "BandwidthReport",
    "BandwidthRow",
    "check_goals",
    "format_means",
    "format_table",
    "mean_rows",
    "plot",
    "run_bandwidth",
    "run_once",
    "variant",
]

DEFAULT_SIZES = (4, 10, 30, 100)
DEFAULT_TRIGGERS = ("guarded", "dynamic", "paper", "periodic")
#: issue 9's goal: event / periodic messages at most this ...
GOAL_MESSAGE_RATIO = 0.02
#: ... at a follower RMSE at most this many times the periodic one, at every N
GOAL_RMSE_RATIO = 1.10


class BandwidthRow(msgspec.Struct, frozen=True):
    """One run: what the tap counted and the errors, with their ratios to the periodic
    run of the same size and seed (:func:`_row`)."""

    robots: Annotated[int, Meta(ge=1, description="robots of the run")]
    trigger: Annotated[str, Meta(description="the trigger rule")]
    messages_per_robot: Annotated[
        float, Meta(ge=0, description="state broadcasts the tap counted, per robot")
    ]
    bytes_per_robot: Annotated[float, Meta(ge=0, description="[B] their payload bytes, per robot")]
    bytes_per_s_per_robot: Annotated[
        float, Meta(ge=0, description="[B/s] the same per simulated second")
    ]
    rmse_m: FollowerRmse
    formation_rmse_m: FormationRmse
    message_ratio: (
        Annotated[float, Meta(ge=0, description="state messages / the periodic run's")] | None
    )
    rmse_ratio: Annotated[float, Meta(ge=0, description="rmse_m / the periodic run's")] | None
    formation_rmse_ratio: (
        Annotated[float, Meta(ge=0, description="formation_rmse_m / the periodic run's")] | None
    )
    wall_s: Annotated[float, Meta(ge=0, description="[s] wall-clock duration of the run")]
    rtf: Rtf
    cpu_ms_per_frame: CpuPerFrame
    agent_processes: Annotated[
        int, Meta(ge=0, description="agent processes (with a measured peak RSS)")
    ]
    agent_peak_rss_mb: (
        Annotated[float, Meta(ge=0, description="[MB] the largest agent process's peak RSS")] | None
    )
    seed: Annotated[int, Meta(description="random seed of the run")]


class BandwidthMean(msgspec.Struct, frozen=True):
    """One size and trigger over its seeds (:func:`mean_rows`): the rows' means (None if
    a row lacks the value), ratios of the means (None unless every seed's periodic run is
    there) and the worst seed's ratios."""

    robots: Annotated[int, Meta(ge=1, description="robots of the runs")]
    trigger: Annotated[str, Meta(description="the trigger rule")]
    seeds: Annotated[list[int], Meta(description="the seeds averaged, in run order")]
    messages_per_robot: Annotated[float, Meta(ge=0, description="mean of the rows'")]
    bytes_per_robot: Annotated[float, Meta(ge=0, description="[B] mean of the rows'")]
    bytes_per_s_per_robot: Annotated[float, Meta(ge=0, description="[B/s] mean of the rows'")]
    rmse_m: Annotated[float, Meta(ge=0, description="[m] mean of the rows'")] | None
    formation_rmse_m: Annotated[float, Meta(ge=0, description="[m] mean of the rows'")] | None
    wall_s: Annotated[float, Meta(ge=0, description="[s] mean of the rows'")]
    rtf: Annotated[float, Meta(ge=0, description="mean of the rows'")] | None
    cpu_ms_per_frame: Annotated[float, Meta(ge=0, description="[ms, CPU] mean of the rows'")] | None
    message_ratio: (
        Annotated[float, Meta(ge=0, description="mean messages / the periodic runs' mean")] | None
    )
    rmse_ratio: (
        Annotated[float, Meta(ge=0, description="mean rmse_m / the periodic runs' mean")] | None
    )
    formation_rmse_ratio: (
        Annotated[float, Meta(ge=0, description="mean formation_rmse_m / the periodic runs' mean")]
        | None
    )
    message_ratio_max: (
        Annotated[float, Meta(ge=0, description="the worst seed's message_ratio")] | None
    )
    rmse_ratio_max: Annotated[float, Meta(ge=0, description="the worst seed's rmse_ratio")] | None


class BandwidthGoals(msgspec.Struct, frozen=True):
    """Issue 9's goal, on which check_goals judges each event-triggered row."""

    message_ratio_max: Annotated[float, Meta(ge=0, description="message_ratio at most this")]
    rmse_ratio_max: Annotated[float, Meta(ge=0, description="with rmse_ratio at most this")]


class BandwidthReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.bandwidth/1"):
    """bandwidth.json: every run of ``swarm bench bandwidth``, the means over the seeds."""

    rows: Annotated[
        list[BandwidthRow], Meta(description="one per size, seed and trigger asked for")
    ]
    means: Annotated[list[BandwidthMean], Meta(description="one per size and trigger asked for")]
    scenario: Annotated[str, Meta(description="name of the scenario resized to each size")]
    seed: Annotated[int | None, Meta(description="the one seed; None with several")]
    seeds: Annotated[list[int], Meta(description="the seeds each size ran with")]
    duration_s: Annotated[float, Meta(ge=0, description="[s] simulated length of each run")]
    transport: Annotated[str, Meta(description="zenoh or memory")]
    goals: Annotated[BandwidthGoals, Meta(description="the goals the rows are judged on")]
    created: Annotated[str, Meta(description="[UTC] when the file was written, ISO 8601")]


def variant(scenario: Scenario, robots: int, duration_s: float, trigger: str) -> Scenario:
    """``scenario`` resized to ``robots`` (neighbour-limited beyond
    :data:`swarm.launcher.LARGE_SWARM`), run for ``duration_s`` with rule ``trigger``."""
    sc = fit_to_size(resize(scenario, robots)) if robots != scenario.robots else scenario
    return sc.with_overrides(
        duration_s=duration_s,
        warmup_s=min(sc.warmup_s, duration_s / 2),
        trigger={"rule": trigger},
    )


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 4) if a is not None and b else None


def _row(n: int, trigger: str, seed: int, s: Summary, base: Summary | None) -> dict[str, Any]:
    t = s.totals
    msgs = t.state_messages / n
    rmse, form = t.follower_rmse_m, t.follower_formation_rmse_m
    bt = base.totals if base else None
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
        "message_ratio": _ratio(t.state_messages, bt.state_messages if bt else None),
        "rmse_ratio": _ratio(rmse, bt.follower_rmse_m if bt else None),
        "formation_rmse_ratio": _ratio(form, bt.follower_formation_rmse_m if bt else None),
        "wall_s": t.wall_s,
        "rtf": t.rtf,
        "cpu_ms_per_frame": t.cpu_ms_per_frame,
        "agent_processes": len(agents),
        "agent_peak_rss_mb": max(agents) if agents else None,
        "seed": seed,
    }


#: the means' numeric fields and their decimals
_MEANS = {
    "messages_per_robot": 2,
    "bytes_per_robot": 1,
    "bytes_per_s_per_robot": 2,
    "rmse_m": 4,
    "formation_rmse_m": 4,
    "wall_s": 2,
    "rtf": 3,
    "cpu_ms_per_frame": 1,
}


def mean_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per size and trigger, the means over its seeds' rows, with ratios of the means.

    Parameters
    ----------
    rows : the per-run rows (:func:`run_bandwidth`), the periodic ones among them.

    Returns
    -------
    list of dict
        One per (robots, trigger) in the rows' order: ``seeds``, the mean of each of
        ``_MEANS``' fields (None if any run lacks it), ``message_ratio``, ``rmse_ratio``
        and ``formation_rmse_ratio`` as the mean's ratio to the mean of the periodic runs
        of the same size and seeds, and ``message_ratio_max``, ``rmse_ratio_max``: the
        worst seed's own ratios.
    """
    groups: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["robots"], r["trigger"]), []).append(r)

    def mean(rs: list[dict[str, Any]], key: str) -> float | None:
        vals = [r[key] for r in rs]
        return None if not vals or None in vals else sum(vals) / len(vals)

    out = []
    for (n, trig), rs in groups.items():
        seeds = [r["seed"] for r in rs]
        base = [b for b in groups.get((n, "periodic"), []) if b["seed"] in seeds]
        row: dict[str, Any] = {"robots": n, "trigger": trig, "seeds": seeds}
        for key, digits in _MEANS.items():
            m = mean(rs, key)
            row[key] = None if m is None else round(m, digits)
        whole = len(base) == len(rs)  # a ratio of means needs every seed's periodic run
        for key, of in (
            ("message_ratio", "messages_per_robot"),
            ("rmse_ratio", "rmse_m"),
            ("formation_rmse_ratio", "formation_rmse_m"),
        ):
            row[key] = _ratio(mean(rs, of), mean(base, of)) if whole else None
        for key in ("message_ratio", "rmse_ratio"):
            worst = [r[key] for r in rs]
            row[f"{key}_max"] = None if None in worst else max(worst)
        out.append(row)
    return out


def run_once(sc: Scenario, run_dir: Path, transport: str, hosts: int | None = None) -> Summary:
    """One run of a benchmark, recorded, its summary.json written to ``run_dir``."""
    opts = RunOptions(transport=transport, out_dir=run_dir, progress=False, hosts_per_process=hosts)
    summary = asyncio.run(run_swarm(sc, opts))
    write_summary(summary, run_dir)
    return summary


def run_bandwidth(
    scenario: Scenario,
    sizes: Sequence[int],
    triggers: Sequence[str],
    duration_s: float,
    out_dir: Path,
    *,
    transport: str = "zenoh",
    hosts: int | None = None,
    seeds: Sequence[int] = (),
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run every size and seed with every trigger (periodic first: the ratios' base).

    Parameters
    ----------
    seeds : the seeds each size runs with (default: the scenario's alone)

    Returns
    -------
    rows, means
        One row per size, seed and trigger asked for; :func:`mean_rows` of them, with
        the periodic runs as their base whether asked for or not.

    Prints a progress line before each run and the table row after it.
    """
    seeds = list(dict.fromkeys(seeds)) or [scenario.seed]
    order = ["periodic", *[t for t in triggers if t != "periodic"]]
    total = len(sizes) * len(seeds) * len(order)
    every: list[dict[str, Any]] = []
    header = True  # before the first row asked for
    for n, seed in itertools.product(sizes, seeds):
        base: Summary | None = None
        per = hosts_per_process(n, hosts)
        where = f"{-(-n // per)} agent processes" if transport == "zenoh" else "memory"
        for trig in order:
            print(
                f"bench: run {len(every) + 1}/{total}: {n} robots, {trig}, seed {seed}, "
                f"{duration_s:g} s ({where})",
                file=sys.stderr,
                flush=True,
            )
            sc = variant(scenario.with_overrides(seed=seed), n, duration_s, trig)
            name = f"{n}-{trig}" if len(seeds) == 1 else f"{n}-{trig}-seed{seed}"
            summary = run_once(sc, out_dir / name, transport, hosts)
            base = summary if trig == "periodic" else base
            row = _row(n, trig, seed, summary, base)
            every.append(checked_row(row, BandwidthRow, str(out_dir / name)))
            if trig in triggers:
                print(format_table(every[-1:], header=header), flush=True)
                header = False
    rows = [r for r in every if r["trigger"] in triggers]
    means = [m for m in mean_rows(every) if m["trigger"] in triggers]
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "rows": rows,
        "means": means,
        "scenario": scenario.name,
        "seed": seeds[0] if len(seeds) == 1 else None,
        "seeds": seeds,
        "duration_s": duration_s,
        "transport": transport,
        "goals": {"message_ratio_max": GOAL_MESSAGE_RATIO, "rmse_ratio_max": GOAL_RMSE_RATIO},
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_report(out_dir / "bandwidth.json", doc, BandwidthReport)
    return rows, means


def check_goals(rows: list[dict[str, Any]]) -> list[str]:
    """One line per event-triggered row: the issue's goal met or missed, and by how much.

    ``rows`` are per-run rows or :func:`mean_rows`; a mean over several seeds is judged
    on its ratios of the means, and its line names the worst seed's ratios too.
    """
    out = []
    for r in rows:
        if r["trigger"] == "periodic" or r["message_ratio"] is None or r["rmse_ratio"] is None:
            continue
        ok = r["message_ratio"] <= GOAL_MESSAGE_RATIO and r["rmse_ratio"] <= GOAL_RMSE_RATIO
        seeds = r.get("seeds", [])
        over = f" (mean of {len(seeds)} seeds)" if len(seeds) > 1 else ""
        worst = (
            f"; worst seeds: messages {r['message_ratio_max']:.4f}x, "
            f"RMSE {r['rmse_ratio_max']:.2f}x"
            if len(seeds) > 1 and r["message_ratio_max"] is not None
            else ""
        )
        out.append(
            f"goal {r['robots']:>4} robots {r['trigger']:<8} messages <= {GOAL_MESSAGE_RATIO:g}x "
            f"at RMSE <= {GOAL_RMSE_RATIO:g}x periodic{over}: {r['message_ratio']:.4f}x at "
            f"{r['rmse_ratio']:.2f}x, {'met' if ok else 'MISSED'}{worst}"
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


_COLUMN = {key: (col, key) for col, key in COLUMNS}
#: the means' table (several seeds): the per-run columns of the means, the worst seed's
MEAN_COLUMNS = (
    *(_COLUMN[k] for k in ("robots", "trigger")),
    (Column("seeds"), "runs"),
    *(_COLUMN[k] for k in ("messages_per_robot", "message_ratio")),
    (Column("msg_worst", ".4f"), "message_ratio_max"),
    *(_COLUMN[k] for k in ("rmse_m", "rmse_ratio")),
    (Column("rmse_worst", ".2f"), "rmse_ratio_max"),
    *(_COLUMN[k] for k in ("formation_rmse_m", "formation_rmse_ratio")),
)


def format_table(rows: list[dict[str, Any]], header: bool = True) -> str:
    """The per-run rows as fixed-width text (the seed after the trigger)."""
    cols = (*COLUMNS[:2], (Column("seed", width=4), "seed"), *COLUMNS[2:])
    return format_records(cols, rows, header=header)


def format_means(means: list[dict[str, Any]]) -> str:
    """:func:`mean_rows` as fixed-width text: means over the seeds, their worst seed's ratios."""
    return format_records(MEAN_COLUMNS, [{**m, "runs": len(m["seeds"])} for m in means])


def plot(rows: list[dict[str, Any]], path: Path, means: list[dict[str, Any]] | None = None) -> Path:
    """Messages per robot and follower RMSE against N, one line per trigger (PNG).

    With ``means`` over several seeds the lines go through the means and each seed's run
    is a small dot of the line's colour; with periodic runs, the goal's share of their
    messages is a dotted line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, (ax_m, ax_r, ax_f) = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
    lines = means if means is not None else rows
    several = any(len(m.get("seeds", [])) > 1 for m in lines)
    keys = ((ax_m, "messages_per_robot"), (ax_r, "rmse_m"), (ax_f, "formation_rmse_m"))
    for trig in dict.fromkeys(r["trigger"] for r in lines):
        rs = sorted((r for r in lines if r["trigger"] == trig), key=lambda r: r["robots"])
        n = [r["robots"] for r in rs]
        style = {"marker": "o", "linestyle": "--" if trig == "periodic" else "-", "label": trig}
        runs = [r for r in rows if r["trigger"] == trig]
        for ax, key in keys:
            (line,) = ax.plot(n, [r[key] for r in rs], **style)
            if several:
                ax.plot(
                    [r["robots"] for r in runs],
                    [r[key] for r in runs],
                    ".",
                    color=line.get_color(),
                    alpha=0.5,
                )
    periodic = [r["messages_per_robot"] for r in lines if r["trigger"] == "periodic"]
    if periodic:  # the goal's share of periodic broadcasting (the same at every size)
        goal = GOAL_MESSAGE_RATIO * max(periodic)
        ax_m.axhline(goal, color="grey", linestyle=":", label=f"goal: {GOAL_MESSAGE_RATIO:g}x")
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
    ax_m.legend(title="lines: means over the seeds; dots: each seed" if several else None)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
