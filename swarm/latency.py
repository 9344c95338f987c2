"""``swarm bench latency``: sensor frame to command, on the realtime clock.

For each swarm size the scenario runs on the realtime clock as real processes over zenoh,
joined to a router in this process, whose observing client records every sensor frame
and every command (:class:`protocol.transport_bench.ArrivalLog`) with the router's own
timestamp of its arrival (zenoh's router stamps every sample it takes in, in its Rust
threads). The latency of robot i at frame k is the time from its sensor frame's arrival
at the router to its command's arrival there for frame k: the hop router → agent, the
agent's receive, estimation, control and send, and the hop agent → router. The sim →
router hop of the frame and the router → sim hop of the command (one loopback hop each,
~0.1 ms) are outside it; the sim's own measure,
from just before it publishes the frames of all robots to each command's arrival
(``command_delay_max_s`` in summary.json), is reported beside it, and so are the robots'
own steps (``step_p50_ms``: the median robot's median ``Brain.step``; ``step_p99_ms``: the
slowest robot's 99th percentile; wall time by the agents' clocks, from summary.json) and
their turnarounds alike (``turnaround_p50_ms``, ``turnaround_p99_ms``: a frame's arrival in
its agent's process to its command's publication, the step included). What the latency
has beyond the turnaround is the network's: the hops router → agent and agent → router,
with the waits for a core of the threads that carry them.

The same pairs timed by the observer's Python callback are reported as
``observer_p50_ms`` and ``observer_p99_ms``: what this bench measured before it read the
router's stamps. The callback needs this process's GIL, which the tap holds while it
decodes a frame's messages, so it can run late; measured, its 99th percentile was within
0.3 ms of the router's in most runs (docs/performance.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import secrets
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
from msgspec import Meta

from protocol.keys import Keys, robot_of
from protocol.messages import Command, SensorFrame
from protocol.scenario import Scenario
from protocol.transport_bench import Arrival, ArrivalLog
from protocol.zenoh_bus import free_endpoint
from swarm.bandwidth import variant
from swarm.launcher import RunError, RunOptions, run_swarm
from swarm.report import write_summary
from swarm.sched_trace import (
    SchedSummary,
    SchedTrace,
    Window,
    check_perf,
    describe,
    monotonic_offset_ns,
    summarise,
)
from swarm.schemas import checked_row, write_report
from swarm.summary import DeadlineMisses, RobotResult, Totals
from swarm.table import Column, format_records

__all__ = [
    "GOAL_P99_MS",
    "LatencyReport",
    "LatencyRow",
    "format_table",
    "frame_windows",
    "latencies_ms",
    "run_latency",
    "stamped_pairs",
]

#: issue 9's goal: sensor-to-command p99 at 4 robots [ms]
GOAL_P99_MS = 2.0
#: wall seconds a ``--sched`` trace may outlast the run's duration (start-up, the end of
#: run) before perf stops by itself
SCHED_MARGIN_S = 300.0

Clock = Literal["router", "observer"]
"""Whose times a latency is taken from (:func:`latencies_ms`)."""


class LatencyRow(msgspec.Struct, frozen=True):
    """One swarm size's realtime run: sensor frame to command, as the router's observer saw
    them, beside the sim's and the robots' own measures."""

    robots: Annotated[int, Meta(ge=1, description="robots of the run")]
    p50_ms: Annotated[float, Meta(ge=0, description="[ms] median sensor frame → command latency")]
    p99_ms: Annotated[float, Meta(ge=0, description="[ms] its 99th percentile")]
    max_ms: Annotated[float, Meta(ge=0, description="[ms] its largest")]
    samples: Annotated[
        int, Meta(ge=1, description="(robot, frame) pairs seen both as frame and command")
    ]
    deadline_misses: DeadlineMisses
    sim_command_delay_max_ms: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[ms] the sim's largest command delay, from publishing the frames "
                "to a command's arrival (summary's command_delay_max_s)",
            ),
        ]
        | None
    )
    sim_behind_max_ms: (
        Annotated[float, Meta(ge=0, description="[ms] furthest the sim fell behind the wall clock")]
        | None
    )
    step_p50_ms: (
        Annotated[float, Meta(ge=0, description="[ms, wall] the median robot's median Brain.step")]
        | None
    )
    step_p99_ms: (
        Annotated[
            float,
            Meta(ge=0, description="[ms, wall] the slowest robot's 99th percentile step"),
        ]
        | None
    )
    turnaround_p50_ms: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[ms, wall] the median robot's median frame arrival → command "
                "publication, in its agent's process",
            ),
        ]
        | None
    )
    turnaround_p99_ms: (
        Annotated[
            float,
            Meta(ge=0, description="[ms, wall] the slowest robot's 99th percentile of it"),
        ]
        | None
    )
    run_error: (
        Annotated[
            str,
            Meta(description="why the run's accounting is missing (the None fields); null if not"),
        ]
        | None
    )
    clock: Annotated[
        Clock,
        Meta(
            description="whose times p50/p99/max are: the router's stamps of each frame's and "
            "command's arrival, or the observing client's callback (files before the "
            "router's stamps were read: observer)"
        ),
    ] = "observer"
    observer_p50_ms: (
        Annotated[float, Meta(ge=0, description="[ms] the median by the observer's callback")]
        | None
    ) = None
    observer_p99_ms: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[ms] the 99th percentile by the observer's callback, which waits "
                "for the GIL the tap beside it holds",
            ),
        ]
        | None
    ) = None
    sched: (
        Annotated[
            SchedSummary,
            Meta(description="--sched: what ran on the cores in the frames' latency windows"),
        ]
        | None
    ) = None


class LatencyReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.latency/1"):
    """latency.json: sensor frame to command on the realtime clock, one row per swarm size."""

    rows: Annotated[list[LatencyRow], Meta(description="one per swarm size, in run order")]
    scenario: Annotated[str, Meta(description="the scenario's name")]
    duration_s: Annotated[float, Meta(gt=0, description="[s] each run's length")]
    clock: Annotated[Literal["realtime"], Meta(description="the sim's clock mode")]


Pairs = dict[tuple[int, int], tuple[float, float]]
"""(robot, frame) → (its sensor frame's arrival, its command's), by one clock."""


def stamped_pairs(records: Sequence[Arrival], clock: Clock = "router") -> Pairs:
    """Each (robot, frame) seen both as a sensor frame and as a command: the first arrival
    of each, by ``clock`` ("router": its stamps [ns], pairs either of which it did not
    stamp left out; "observer": the callback's times [s]). A command before its frame is
    left out."""
    frames, cmds = msgspec.msgpack.Decoder(SensorFrame), msgspec.msgpack.Decoder(Command)
    sent: dict[tuple[int, int], float] = {}
    back: dict[tuple[int, int], float] = {}
    # The router's stamps stay integers [ns], so that a difference of two is exact.
    by_router = clock == "router"
    for rec in records:
        robot = robot_of(rec.key)
        t = rec.routed_ns if by_router else rec.observed
        if robot is None or t is None:
            continue
        try:
            if rec.key.endswith("/sensors"):
                sent.setdefault((robot, frames.decode(rec.payload).frame), t)
            elif rec.key.endswith("/cmd"):
                back.setdefault((robot, cmds.decode(rec.payload).frame), t)
        except (msgspec.DecodeError, msgspec.ValidationError):
            continue
    return {k: (t0, back[k]) for k, t0 in sent.items() if k in back and back[k] >= t0}


def latencies_ms(records: Sequence[Arrival], clock: Clock = "router") -> list[float]:
    """Sensor frame → command latency of every (robot, frame) seen both ways [ms]
    (:func:`stamped_pairs`)."""
    return _pair_latencies_ms(stamped_pairs(records, clock), clock)


def _pair_latencies_ms(pairs: Pairs, clock: Clock) -> list[float]:
    to_ms = 1e-6 if clock == "router" else 1e3
    return [to_ms * (t1 - t0) for t0, t1 in pairs.values()]


def frame_windows(pairs: Pairs, offset_ns: int) -> list[Window]:
    """Each frame's window by the router's stamps (``pairs``, :func:`stamped_pairs` by the
    router's clock), on CLOCK_MONOTONIC (the stamps minus ``offset_ns``,
    :func:`swarm.sched_trace.monotonic_offset_ns`): its first sensor frame's arrival to its
    last command's, over the robots paired for it."""
    by_frame: dict[int, list[tuple[float, float]]] = {}
    for (_, frame), (t0, t1) in pairs.items():
        by_frame.setdefault(frame, []).append(((t0 - offset_ns) * 1e-9, (t1 - offset_ns) * 1e-9))
    return [
        Window(f, min(p[0] for p in pairs), max(p[1] for p in pairs), tuple(p[1] for p in pairs))
        for f, pairs in sorted(by_frame.items())
    ]


def run_latency(
    scenario: Scenario,
    sizes: Sequence[int],
    duration_s: float,
    out_dir: Path,
    *,
    hosts: int | None = None,
    sched: bool = False,
) -> list[dict[str, Any]]:
    """Run every size on the realtime clock; return one row per size.

    ``sched``: trace the scheduler during each run (:mod:`swarm.sched_trace`; raises
    :class:`RunError` before any run if perf cannot).
    """
    try:
        perf = check_perf() if sched else None
    except RuntimeError as exc:
        raise RunError(str(exc)) from exc
    rows = []
    # The tap's loop shares this process with the observer's callbacks: hand the GIL
    # over every 0.2 ms rather than 5 ms, so that the callbacks' times (observer_p*_ms)
    # are taken near the arrivals (the router's stamps need no GIL).
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0002)
    try:
        for k, n in enumerate(sizes, 1):
            print(
                f"bench: run {k}/{len(sizes)}: {n} robots, realtime, {duration_s:g} s",
                file=sys.stderr,
                flush=True,
            )
            row = _measure(scenario, n, duration_s, out_dir, hosts, perf)
            rows.append(checked_row(row, LatencyRow, f"{out_dir}, {n} robots"))
            print(format_table(rows[-1:], header=k == 1), flush=True)
            if row["sched"] is not None:
                summary = msgspec.convert(row["sched"], SchedSummary)
                print(describe(n, summary), flush=True)
    finally:
        sys.setswitchinterval(switch)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"rows": rows, "scenario": scenario.name, "duration_s": duration_s, "clock": "realtime"}
    write_report(out_dir / "latency.json", doc, LatencyReport)
    return rows


def _measure(
    scenario: Scenario,
    n: int,
    duration_s: float,
    out_dir: Path,
    hosts: int | None,
    perf: str | None = None,
) -> dict[str, Any]:
    """One realtime run of ``n`` robots; its latency row (traced by ``perf`` if given)."""
    sc = variant(scenario, n, duration_s, scenario.trigger.rule).with_overrides(
        clock={"mode": "realtime"}
    )
    keys = Keys(f"latency-{secrets.token_hex(4)}")
    endpoint = free_endpoint()
    log = ArrivalLog(endpoint, [keys.sensors(), keys.cmd()])
    opts = RunOptions(
        connect=[endpoint],
        swarm_id=keys.swarm_id,
        out_dir=out_dir / f"{n}-realtime",
        progress=False,
        hosts_per_process=hosts,
    )
    error: str | None = None
    t: Totals | None = None
    robots: list[RobotResult] = []
    limit = duration_s + SCHED_MARGIN_S
    trace = SchedTrace(opts.out_dir / "sched.data", perf, limit) if perf else None
    offset_ns = monotonic_offset_ns()
    try:
        with trace or contextlib.nullcontext():
            summary = asyncio.run(run_swarm(sc, opts))
        write_summary(summary, opts.out_dir)
        t, robots = summary.totals, summary.robots
    except RunError as exc:
        # Seen at 30 robots on the realtime clock through an external router: every final
        # status arrives but the sim's report, its last message before it closes, does not.
        # The latencies are the observer's own and stand; the run's accounting is missing.
        error = str(exc)
        print(f"bench: {n} robots: {error}; latencies from the observer only", file=sys.stderr)
    finally:
        log.close()
    routed_pairs = stamped_pairs(log.records, "router")
    observed = np.array(latencies_ms(log.records, "observer"))
    routed = np.array(_pair_latencies_ms(routed_pairs, "router"))
    clock: Clock = "router" if routed.size else "observer"  # a router stamping nothing
    lat = routed if routed.size else observed
    if not lat.size:
        raise RunError(f"{n} robots: no sensor frame was seen with its command")

    def ms(x: float | None) -> float | None:
        return None if x is None else round(1e3 * x, 3)

    return {
        "robots": n,
        "p50_ms": round(float(np.percentile(lat, 50)), 3),
        "p99_ms": round(float(np.percentile(lat, 99)), 3),
        "max_ms": round(float(lat.max()), 3),
        "samples": int(lat.size),
        "deadline_misses": t.deadline_misses if t else None,
        "sim_command_delay_max_ms": ms(t.command_delay_max_s if t else None),
        "sim_behind_max_ms": ms(t.sim_behind_max_s if t else None),
        **_agent_quantiles(robots, "step"),
        **_agent_quantiles(robots, "turnaround"),
        "run_error": error,
        "clock": clock,
        "observer_p50_ms": round(float(np.percentile(observed, 50)), 3),
        "observer_p99_ms": round(float(np.percentile(observed, 99)), 3),
        "sched": _scheduled(trace, routed_pairs, offset_ns, opts.out_dir),
    }


def _scheduled(
    trace: SchedTrace | None, routed: Pairs, offset_ns: int, out_dir: Path
) -> dict[str, Any] | None:
    """The trace's summary of the run's frame windows (None if not traced, or no window
    lies inside the trace)."""
    if trace is None:
        return None
    try:
        runs = trace.runs()
    except RuntimeError as exc:
        raise RunError(str(exc)) from exc
    windows = frame_windows(routed, offset_ns)
    summary = summarise(runs, windows, trace.roles, os.getpid(), out_dir, trace.data)
    return None if summary is None else msgspec.to_builtins(summary)


def _agent_quantiles(robots: list[RobotResult], what: str) -> dict[str, float | None]:
    """``{what}_p50_ms``: the median robot's median; ``{what}_p99_ms``: the slowest robot's
    99th percentile (``what``: "step" or "turnaround", from the final statuses)."""
    p50s = [v for r in robots if (v := getattr(r, f"{what}_p50_ms")) is not None]
    p99s = [v for r in robots if (v := getattr(r, f"{what}_p99_ms")) is not None]
    return {
        f"{what}_p50_ms": round(float(np.median(p50s)), 3) if p50s else None,
        f"{what}_p99_ms": max(p99s) if p99s else None,
    }


#: (column, the row's key)
COLUMNS = (
    (Column("robots"), "robots"),
    (Column("p50_ms", ".3f", 7), "p50_ms"),
    (Column("p99_ms", ".3f", 7), "p99_ms"),
    (Column("max_ms", ".3f", 7), "max_ms"),
    (Column("samples"), "samples"),
    (Column("misses"), "deadline_misses"),
    (Column("sim_delay_max_ms", ".3f"), "sim_command_delay_max_ms"),
    (Column("step_p50_ms", ".3f"), "step_p50_ms"),
    (Column("step_p99_ms", ".3f"), "step_p99_ms"),
    (Column("turn_p50_ms", ".3f"), "turnaround_p50_ms"),
    (Column("turn_p99_ms", ".3f"), "turnaround_p99_ms"),
    (Column("observer_p99_ms", ".3f"), "observer_p99_ms"),
)


def format_table(rows: list[dict[str, Any]], header: bool = True) -> str:
    """The rows as fixed-width text."""
    return format_records(COLUMNS, rows, header=header)
