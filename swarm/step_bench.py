"""``swarm bench step``: the robots' controller, ``Brain.step``, timed on a run's recording.

A recording holds every sensor frame and state broadcast of a run, in the order the tap
consumed them. Fed in that order into fresh brains in one process, they reproduce the
run's every command and broadcast to the bit: lockstep frames name the broadcasts they
wait for, and a brain holds what a frame names whatever order its messages came in. So
the replay checks itself (``commands_differing``, ``broadcasts_differing``: 0 for a
nominal run) and times each step hot, the same inputs again in the same process, which a
live run cannot: there, one process per robot shares two cores with thirty others, each
step finds its data gone from the caches, and summary.json's ``step_cpu_ms`` is that cold
cost (README, "What one process per robot costs").

Each pass replays in a child process of its own (``python -m swarm.step_bench``), the
compiled core if ``make`` built it and pure Python (``SWARM_PURE=1``) alternating, pass
by pass, in one run: the machine's speed drifts within minutes, so the ratio compares
like with like only so. A recording of a run with faults does not reproduce: liveliness
(a robot lost, back) is not in it.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal, NamedTuple

import msgspec
import numpy as np
from msgspec import Meta

from protocol.messages import Command, SensorFrame, StateBroadcast
from protocol.runtime import settle_gc, single_thread_blas
from protocol.scenario import Scenario
from swarm.recording import RecordingError, read_recording
from swarm.table import Column, format_rows

__all__ = [
    "DEFAULT_REPEATS",
    "FunctionShare",
    "Replayed",
    "StepReport",
    "StepTimes",
    "format_table",
    "load_inputs",
    "replay",
    "replay_steps",
    "run_step_bench",
    "summarise",
]

#: what ``--repeat`` defaults to: timed passes over the recording after the checking one
DEFAULT_REPEATS = 3


class FunctionShare(msgspec.Struct, frozen=True):
    """One function's share of the time of pure Python steps, under cProfile."""

    function: Annotated[str, Meta(description="file:line(name), or a built-in's name")]
    calls: Annotated[int, Meta(ge=0, description="calls within the profiled steps")]
    inclusive: Annotated[
        float, Meta(ge=0, description="share of Brain.step's time in it and what it calls")
    ]
    own: Annotated[float, Meta(ge=0, description="share of Brain.step's time in its own code")]


class StepTimes(msgspec.Struct, frozen=True, tag="swarm.step/1"):
    """One build's replay of a recording: its steps' times and what they reproduced."""

    build: Annotated[
        Literal["compiled", "pure"],
        Meta(description="compiled: the core `make` builds (agents/accel.py); pure: Python"),
    ]
    steps: Annotated[int, Meta(ge=0, description="Brain.step calls timed (every pass)")]
    mean_ms: Annotated[float, Meta(ge=0, description="[ms] their mean, wall time")]
    p50_ms: Annotated[float, Meta(ge=0, description="[ms] their median")]
    p99_ms: Annotated[float, Meta(ge=0, description="[ms] their 99th percentile")]
    commands: Annotated[int, Meta(ge=0, description="recorded commands replayed against")]
    commands_differing: Annotated[
        int, Meta(ge=0, description="steps whose command is not the recorded one (or none is)")
    ]
    broadcasts: Annotated[int, Meta(ge=0, description="recorded state broadcasts")]
    broadcasts_differing: Annotated[
        int, Meta(ge=0, description="steps whose broadcast is not the recorded one")
    ]
    profile: Annotated[
        list[FunctionShare],
        Meta(description="pure Python with --profile: the functions with most of the time"),
    ] = []


class StepReport(msgspec.Struct, frozen=True, tag="swarm.step-report/1"):
    """step.json: every build's replay of one recording."""

    recording: Annotated[str, Meta(description="the run.mcap replayed")]
    robots: Annotated[int, Meta(ge=1, description="robots of its scenario")]
    frames: Annotated[int, Meta(ge=0, description="sensor frames in it")]
    repeats: Annotated[int, Meta(ge=1, description="timed passes per build")]
    rows: list[StepTimes]
    compiled_over_pure: Annotated[
        float | None,
        Meta(description="mean step compiled / pure; None unless both builds ran"),
    ] = None


class Inputs(NamedTuple):
    """What a replay feeds and checks against, from one recording."""

    scenario: Scenario
    #: sensor frames and state broadcasts, in the order the tap consumed them
    messages: list[SensorFrame | StateBroadcast]
    #: the recorded command of each (robot, frame)
    commands: dict[tuple[int, int], Command]
    #: the recorded broadcast of each (robot, seq)
    broadcasts: dict[tuple[int, int], StateBroadcast]


def load_inputs(path: Path) -> Inputs:
    """The sensor frames, broadcasts and commands of the recording at ``path``.

    Raises
    ------
    RecordingError
        Unreadable, or holding no sensor frame (a run without recording, an external tap).
    """
    rec = read_recording(path)
    messages: list[SensorFrame | StateBroadcast] = []
    commands: dict[tuple[int, int], Command] = {}
    broadcasts: dict[tuple[int, int], StateBroadcast] = {}
    for m in rec.messages():
        match m.message:
            case SensorFrame() as frame:
                messages.append(frame)
            case StateBroadcast() as st:
                messages.append(st)
                broadcasts[st.robot, st.seq] = st
            case Command() as cmd:
                commands[cmd.robot, cmd.frame] = cmd
            case _:
                pass
    if not any(isinstance(m, SensorFrame) for m in messages):
        raise RecordingError(f"{path} holds no sensor frame to replay")
    return Inputs(rec.scenario, messages, commands, broadcasts)


def _replay_once(
    inputs: Inputs, times: list[float] | None, profiler: cProfile.Profile | None = None
) -> tuple[int, int]:
    """Feed every input into fresh brains once; append each step's time [s] to ``times``;
    profile the steps (only) with ``profiler``.

    Returns the commands and broadcasts that differ from the recorded ones.
    """
    from agents.brain import Brain
    from agents.references import FrameReferences

    sc = inputs.scenario
    refs = FrameReferences(sc)
    brains = [Brain(sc, r, refs) for r in range(sc.robots)]
    cmd_diff = st_diff = 0
    clock = time.perf_counter
    for m in inputs.messages:
        if isinstance(m, StateBroadcast):
            for brain in brains:
                brain.receive(m)
            continue
        if not 0 <= m.robot < sc.robots:
            continue
        if profiler is not None:
            profiler.enable()
        start = clock()
        step = brains[m.robot].step(m)
        took = clock() - start
        if profiler is not None:
            profiler.disable()
        if step is None:
            continue
        if times is not None:
            times.append(took)
        rec = inputs.commands.get((m.robot, m.frame))
        c = step.command
        if rec is None or rec.u != c.u or rec.state_seq != c.state_seq:
            cmd_diff += 1
        sent = step.broadcast
        if sent is not None and inputs.broadcasts.get((sent.robot, sent.seq)) != sent:
            st_diff += 1
    return cmd_diff, st_diff


def profile_steps(inputs: Inputs, top: int) -> list[FunctionShare]:
    """The ``top`` functions with the largest share of the steps' time in one replay
    under cProfile, by inclusive share (Brain.step itself left out).

    Notes
    -----
    Only pure Python shows its functions to cProfile, and the profiler's cost per call
    inflates the share of functions called often: read the shares as an order.
    """
    prof = cProfile.Profile()
    _replay_once(inputs, None, prof)
    stats: dict[tuple[str, int, str], tuple[int, int, float, float, object]]
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    step = [v for (f, _, name), v in stats.items() if name == "step" and f.endswith("brain.py")]
    total = step[0][3] if step else 0.0
    if total <= 0.0:
        return []
    ranked = sorted(
        ((k, v) for k, v in stats.items() if not (k[2] == "step" and k[0].endswith("brain.py"))),
        key=lambda kv: kv[1][3],
        reverse=True,
    )
    return [
        FunctionShare(_where(k), v[1], round(v[3] / total, 4), round(v[2] / total, 4))
        for k, v in ranked[:top]
    ]


def _where(func: tuple[str, int, str]) -> str:
    """``package/module.py:line(name)``, or a built-in's name as cProfile gives it."""
    file, line, name = func
    if file == "~":
        return name
    path = Path(file)
    return f"{path.parent.name}/{path.name}:{line}({name})"


class Replayed(msgspec.Struct, frozen=True):
    """What a child's replay returns: its build, every timed step, what differed."""

    build: Literal["compiled", "pure"]
    times_ms: list[float]
    commands_differing: int
    broadcasts_differing: int
    profile: list[FunctionShare] = []


def replay(inputs: Inputs, repeats: int, profile: int = 0) -> Replayed:
    """This process's build replaying ``inputs``: one checking pass, ``repeats`` timed,
    and with ``profile`` > 0 one more under cProfile (:func:`profile_steps`).

    The checking pass warms the caches and counts what differs from the recording; the
    timed passes, with the collector as the agents run it (:func:`settle_gc`), give the
    times.
    """
    from agents.accel import running_compiled

    cmd_diff, st_diff = _replay_once(inputs, None)
    settle_gc()
    times: list[float] = []
    for _ in range(repeats):
        _replay_once(inputs, times)
    return Replayed(
        build="compiled" if running_compiled() else "pure",
        times_ms=[t * 1e3 for t in times],
        commands_differing=cmd_diff,
        broadcasts_differing=st_diff,
        profile=profile_steps(inputs, profile) if profile else [],
    )


def summarise(inputs: Inputs, replays: Sequence[Replayed]) -> StepTimes:
    """One build's row from its replays (every one of the same build and inputs)."""
    ms = np.array([t for r in replays for t in r.times_ms])
    mean, p50, p99 = (
        (round(float(v), 4) for v in (ms.mean(), *np.percentile(ms, [50, 99])))
        if len(ms)
        else (0.0, 0.0, 0.0)
    )
    return StepTimes(
        build=replays[0].build,
        steps=len(ms),
        mean_ms=mean,
        p50_ms=p50,
        p99_ms=p99,
        commands=len(inputs.commands),
        commands_differing=max(r.commands_differing for r in replays),
        broadcasts=len(inputs.broadcasts),
        broadcasts_differing=max(r.broadcasts_differing for r in replays),
        profile=next((r.profile for r in replays if r.profile), []),
    )


def replay_steps(inputs: Inputs, repeats: int, profile: int = 0) -> StepTimes:
    """:func:`replay` in this process, as its row."""
    return summarise(inputs, [replay(inputs, repeats, profile)])


def _child_replay(recording: Path, pure: bool, profile: int = 0) -> Replayed:
    """One timed pass (:func:`replay`) in a child process: pure Python, or the compiled
    core if built (else pure, which ``build`` says)."""
    from agents.accel import PURE_ENV
    from swarm.launcher import RunError

    env = {**os.environ, PURE_ENV: "1" if pure else "0"}
    args = [sys.executable, "-P", "-m", "swarm.step_bench", str(recording), "1"]
    args += ["--profile", str(profile)] if profile else []
    done = subprocess.run(args, env=env, capture_output=True, check=False)
    if done.returncode != 0:
        why = done.stderr.decode(errors="replace").strip().splitlines()
        raise RunError(f"the replay of {recording} failed: {why[-1] if why else '?'}")
    return msgspec.json.decode(done.stdout, type=Replayed)


def run_step_bench(recording: Path, repeats: int, out: Path, profile: int = 0) -> StepReport:
    """Replay ``recording`` ``repeats`` times with the compiled core (if built) and with
    pure Python, alternating, each pass in a child process of its own (the machine's speed
    drifts); profile the last pure pass if ``profile`` > 0. Write ``out``/step.json."""
    inputs = load_inputs(recording)  # here: a clear error before any child starts
    frames = sum(isinstance(m, SensorFrame) for m in inputs.messages)
    print(
        f"bench: step, replaying {recording} ({inputs.scenario.robots} robots, {frames} "
        f"sensor frames), compiled and pure Python alternating, {repeats} passes each",
        file=sys.stderr,
        flush=True,
    )
    builds: dict[str, list[Replayed]] = {}
    compiled = True
    for k in range(repeats):
        for pure in (False, True) if compiled else (True,):
            last = pure and k == repeats - 1
            r = _child_replay(recording, pure, profile if last else 0)
            if not pure and r.build == "pure":
                print("bench: step: no compiled core is built (`make accel`)", file=sys.stderr)
                compiled = False
                continue
            builds.setdefault(r.build, []).append(r)
        print(f"bench: step, pass {k + 1} of {repeats} done", file=sys.stderr, flush=True)
    rows = [summarise(inputs, builds[b]) for b in ("compiled", "pure") if b in builds]
    by = {r.build: r for r in rows}
    ratio = None
    if "compiled" in by and by["pure"].mean_ms > 0:
        ratio = round(by["compiled"].mean_ms / by["pure"].mean_ms, 4)
    report = StepReport(str(recording), inputs.scenario.robots, frames, repeats, rows, ratio)
    out.mkdir(parents=True, exist_ok=True)
    (out / "step.json").write_bytes(msgspec.json.format(msgspec.json.encode(report)) + b"\n")
    return report


COLUMNS = (
    Column("build", width=8, left=True),
    Column("steps", width=6),
    Column("mean_ms", ".3f"),
    Column("p50_ms", ".3f"),
    Column("p99_ms", ".3f"),
    Column("commands_differing"),
    Column("broadcasts_differing"),
)


PROFILE_COLUMNS = (
    Column("function", width=48, left=True),
    Column("calls", width=8),
    Column("inclusive_%", ".1f"),
    Column("own_%", ".1f"),
)


def format_table(report: StepReport) -> str:
    """The rows as a table, the ratio under it."""
    table = format_rows(
        COLUMNS,
        [
            (
                r.build,
                r.steps,
                r.mean_ms,
                r.p50_ms,
                r.p99_ms,
                f"{r.commands_differing} of {r.commands}",
                f"{r.broadcasts_differing} of {r.broadcasts}",
            )
            for r in report.rows
        ],
    )
    if report.compiled_over_pure is not None:
        table += f"\ncompiled / pure, mean step: {report.compiled_over_pure:.2f}"
    for r in report.rows:
        if r.profile:
            table += (
                "\n\nwhere a pure Python step's time goes (cProfile of one pass, which "
                "inflates the share of small, frequent calls):\n"
            )
            table += format_rows(
                PROFILE_COLUMNS,
                [(f.function, f.calls, 100 * f.inclusive, 100 * f.own) for f in r.profile],
            )
    return table


def main(argv: Sequence[str] | None = None) -> None:
    """The child: replay a recording with this process's build; print what it timed and
    found (:class:`Replayed`) as JSON."""
    parser = argparse.ArgumentParser(prog="python -m swarm.step_bench")
    parser.add_argument("recording", type=Path)
    parser.add_argument("repeats", type=int)
    parser.add_argument("--profile", type=int, default=0)
    args = parser.parse_args(argv)
    single_thread_blas()
    done = replay(load_inputs(args.recording), args.repeats, args.profile)
    sys.stdout.buffer.write(msgspec.json.encode(done))


if __name__ == "__main__":
    main()
