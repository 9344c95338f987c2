"""``swarm bench step``: the robots' controller, ``Brain.step``, timed on a run's recording.

A recording holds every sensor frame, state broadcast and command of a run, in the order
the tap consumed them. Fed in that order into fresh brains in one process, a frame held
back until its brain holds the broadcasts it names (as the agents' shell does), they
reproduce the run's every command and broadcast to the bit. So the replay checks itself
(``commands_differing``, ``broadcasts_differing``: 0 for a nominal lockstep run; a run
with faults or ``--loss`` does not reproduce, liveliness and the lost broadcasts are not
in the recording) and times each step, wall and CPU, with no other process taking turns
with it. A live run of one process per robot times the same steps with 30 other
processes on two cores between them (summary.json's ``step_cpu_ms``).

Each pass replays in a child process of its own (``python -m swarm.step_bench``), the
compiled core if ``make`` built it and pure Python (``SWARM_PURE=1``) alternating in the
order ABBA..., pass by pass: the machine's speed drifts within minutes, so the ratio
compares like with like only so.
"""

from __future__ import annotations

import argparse
import cProfile
import functools
import math
import os
import pstats
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Literal, NamedTuple

import msgspec
from msgspec import Meta

from protocol.messages import Command, SensorFrame, StateBroadcast
from protocol.runtime import settle_gc, single_thread_blas
from protocol.scenario import Scenario
from swarm.recording import RecordingError, read_recording
from swarm.table import Column, format_rows

__all__ = [
    "DEFAULT_DURATION_S",
    "DEFAULT_REPEATS",
    "DEFAULT_ROBOTS",
    "STEP_SYMBOL",
    "BuildSteps",
    "FunctionShare",
    "Inputs",
    "Replayed",
    "StepReport",
    "collected",
    "count_instructions",
    "format_table",
    "load_inputs",
    "main",
    "profile_steps",
    "replay",
    "replay_steps",
    "run_step_bench",
    "summarise",
]

#: what ``--repeat`` defaults to: timed passes per build, each after a checking one
DEFAULT_REPEATS = 3
#: what the bench records without ``--recording``: robots and run length [s]
DEFAULT_ROBOTS, DEFAULT_DURATION_S = 30, 10.0

Build = Literal["compiled", "pure"]


class FunctionShare(msgspec.Struct, frozen=True):
    """One function's share of the time of pure Python steps, under cProfile."""

    function: Annotated[str, Meta(description="file:line(name), or a built-in's name")]
    calls: Annotated[int, Meta(ge=0, description="calls within the profiled steps")]
    inclusive: Annotated[
        float, Meta(ge=0, description="share of Brain.step's time in it and what it calls")
    ]
    own: Annotated[float, Meta(ge=0, description="share of Brain.step's time in its own code")]


class BuildSteps(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.step/1"):
    """One build's replays of a recording: its steps' times and what they reproduced."""

    build: Annotated[
        Build, Meta(description="compiled: the core `make` builds (agents/accel.py); pure")
    ]
    steps: Annotated[int, Meta(ge=0, description="Brain.step calls timed (every pass)")]
    cpu_ms: Annotated[
        float, Meta(ge=0, description="[ms] their mean CPU time, as summary.json's step_cpu_ms")
    ]
    mean_ms: Annotated[float, Meta(ge=0, description="[ms] their mean wall time")]
    p50_ms: Annotated[float, Meta(ge=0, description="[ms] wall, median (nearest rank)")]
    p99_ms: Annotated[float, Meta(ge=0, description="[ms] wall, 99th percentile")]
    commands: Annotated[int, Meta(ge=0, description="commands in the recording")]
    commands_differing: Annotated[
        int,
        Meta(
            ge=0,
            description="replayed commands not byte-equal to the recorded one, and "
            "recorded ones never replayed",
        ),
    ]
    broadcasts: Annotated[int, Meta(ge=0, description="state broadcasts in the recording")]
    broadcasts_differing: Annotated[int, Meta(ge=0, description="the same for the broadcasts")]
    profile: Annotated[
        list[FunctionShare],
        Meta(description="pure Python with --profile: the functions with most of the time"),
    ] = []


class StepReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.step-report/1"):
    """step.json: every build's replays of one recording."""

    recording: Annotated[str, Meta(description="the run.mcap replayed")]
    robots: Annotated[int, Meta(ge=1, description="robots of its scenario")]
    frames: Annotated[int, Meta(ge=0, description="sensor frames in it")]
    repeats: Annotated[int, Meta(ge=1, description="timed passes per build")]
    rows: Annotated[list[BuildSteps], Meta(description="compiled (if built), then pure")]
    compiled_over_pure: Annotated[
        float | None,
        Meta(description="mean step CPU, compiled / pure; None unless both builds ran"),
    ] = None
    idle_ms: Annotated[
        float,
        Meta(ge=0, description="[ms] the sleep after each timed step (--idle); 0: back to back"),
    ] = 0.0
    compiled_instructions_per_step: (
        Annotated[
            int,
            Meta(
                ge=0,
                description="instructions the compiled Brain.step executes per step, "
                "counted by valgrind's callgrind (--instructions)",
            ),
        ]
        | None
    ) = None


class Replayed(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.step-pass/1"):
    """What one child's replay returns (:func:`replay`)."""

    build: Annotated[Build, Meta(description="the build that ran")]
    wall_ms: Annotated[list[float], Meta(description="[ms] each timed step's wall time")]
    cpu_ms: Annotated[list[float], Meta(description="[ms] and its thread's CPU time")]
    commands_differing: Annotated[int, Meta(ge=0, description="in the checking pass")]
    broadcasts_differing: Annotated[int, Meta(ge=0, description="in the checking pass")]
    profile: list[FunctionShare] = []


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
        Unreadable, holding no sensor frame (a run without recording, an external tap),
        or incomplete (the live tap overflowed and lost messages).
    """
    rec = read_recording(path)
    lost = int(rec.run.get("tap_overflowed", 0) or 0)
    if lost:
        raise RecordingError(f"{path} is incomplete: the tap lost {lost} messages")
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


class _Check:
    """What a replay gave against what was recorded, by key, compared as encoded bytes (so
    -0.0 is not 0.0)."""

    def __init__(self, recorded: Mapping[tuple[int, int], msgspec.Struct]) -> None:
        self.recorded = recorded
        self.seen: set[tuple[int, int]] = set()
        self.unlike = 0

    def see(self, key: tuple[int, int], msg: msgspec.Struct) -> None:
        """A replayed message: counted if the recording has another, or none, at ``key``."""
        self.seen.add(key)
        rec = self.recorded.get(key)
        if rec is None or msgspec.msgpack.encode(rec) != msgspec.msgpack.encode(msg):
            self.unlike += 1

    def differing(self) -> int:
        """Replayed messages unlike the recorded ones, and recorded ones never replayed."""
        return self.unlike + len(self.recorded.keys() - self.seen)


def _replay_once(
    inputs: Inputs,
    timed: Callable[[float, float], None] | None = None,
    profiler: cProfile.Profile | None = None,
    pause: Callable[[], None] | None = None,
) -> tuple[int, int]:
    """Feed every input into fresh brains once; give each step's wall and CPU time [s] to
    ``timed``; profile the steps (only) with ``profiler``; call ``pause`` after each
    timed step and its check (:func:`replay`'s ``idle_s``).

    Returns
    -------
    (int, int)
        The commands and the broadcasts that differ from the recorded ones
        (:meth:`_Check.differing`).

    Notes
    -----
    Frames step through the agents' own gate (:class:`agents.gate.FrameGate`): a frame
    waits until its brain holds the broadcasts it names, and a newer frame of the same
    robot steps it anyway. Each brain has references of its own, as a robot in a process
    of its own has.
    """
    from agents.brain import Brain
    from agents.gate import FrameGate, Release
    from agents.references import FrameReferences

    sc = inputs.scenario
    brains = [Brain(sc, r, FrameReferences(sc)) for r in range(sc.robots)]
    commands, broadcasts = _Check(inputs.commands), _Check(inputs.broadcasts)
    wall, cpu = time.perf_counter, time.thread_time

    def step_released(item: Release[None]) -> None:
        # The profile holds the step alone: reading the thread's CPU clock can wait for a
        # core on a busy machine, and inside the profile it once took 72 % of the time.
        start, start_cpu = wall(), cpu()
        if profiler is not None:
            profiler.enable()
        out = brains[item.robot].step(item.frame)
        if profiler is not None:
            profiler.disable()
        took, took_cpu = wall() - start, cpu() - start_cpu
        if out is None:
            return
        if timed is not None:
            timed(took, took_cpu)
        c, b = out.command, out.broadcast
        commands.see((c.robot, c.frame), c)
        if b is not None:
            broadcasts.see((b.robot, b.seq), b)
        if pause is not None:  # last: the check's encoding warms the caches too
            pause()

    # One gate a robot: each robot in a process of its own, as the recording does not say
    # which robots shared one.
    gates = [FrameGate({b.robot: b.holds}, step_released) for b in brains]
    for m in inputs.messages:
        if isinstance(m, StateBroadcast):
            for brain in brains:
                brain.receive(m)
            for gate in gates:
                if gate.waiting:
                    gate.ready()
        elif 0 <= m.robot < sc.robots:
            gates[m.robot].offer(m.robot, m, None)
    for gate in gates:
        gate.force()
    return commands.differing(), broadcasts.differing()


def profile_steps(inputs: Inputs, top: int) -> list[FunctionShare]:
    """The ``top`` functions with the largest share of the steps' time in one replay
    under cProfile, by inclusive share (Brain.step itself left out).

    Notes
    -----
    Only pure Python shows its functions to cProfile, and the profiler's cost per call
    inflates the share of functions called often: read the shares as an order.
    """
    prof = cProfile.Profile()
    _replay_once(inputs, profiler=prof)
    stats: dict[tuple[str, int, str], tuple[int, int, float, float, object]]
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]

    def is_step(func: tuple[str, int, str]) -> bool:
        return func[2] == "step" and func[0].endswith("brain.py")

    total = next((v[3] for k, v in stats.items() if is_step(k)), 0.0)
    if total <= 0.0:
        return []
    ranked = sorted(((k, v) for k, v in stats.items() if not is_step(k)), key=lambda kv: -kv[1][3])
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


def replay(
    inputs: Inputs,
    repeats: int,
    profile: int = 0,
    idle_s: float = 0.0,
    sleep: Callable[[float], None] | None = None,
) -> Replayed:
    """This process's build replaying ``inputs``: one checking pass, ``repeats`` timed,
    and with ``profile`` > 0 one more under cProfile (:func:`profile_steps`).

    Parameters
    ----------
    inputs : Inputs
        A recording's messages (:func:`load_inputs`).
    repeats : int
        Timed passes, >= 1.
    profile : int
        How many functions :func:`profile_steps` names; 0: no profiled pass.
    idle_s : float
        [s] slept after each timed step, >= 0; 0: back to back. The checking and the
        profiled pass never sleep.
    sleep : callable, optional
        How to sleep (default ``time.sleep``, looked up when called; a test's fake).

    Notes
    -----
    The checking pass counts what differs from the recording; the timed passes run with
    the collector as the agents run it (:func:`settle_gc`).

    A live agent sleeps between its frames (in realtime, most of a 100 ms frame), and its
    next step starts with caches that the sleep, the idle core and other processes have
    cooled; back to back, as replayed without ``idle_s``, each step finds the last one's
    code and data still cached. ``idle_s`` measures what that costs.
    """
    from agents.accel import running_compiled

    cmd_diff, st_diff = _replay_once(inputs)
    settle_gc()
    wall_ms: list[float] = []
    cpu_ms: list[float] = []

    def timed(took: float, took_cpu: float) -> None:
        wall_ms.append(took * 1e3)
        cpu_ms.append(took_cpu * 1e3)

    pause = functools.partial(sleep or time.sleep, idle_s) if idle_s > 0 else None
    for _ in range(repeats):
        _replay_once(inputs, timed, pause=pause)
    return Replayed(
        build="compiled" if running_compiled() else "pure",
        wall_ms=wall_ms,
        cpu_ms=cpu_ms,
        commands_differing=cmd_diff,
        broadcasts_differing=st_diff,
        profile=profile_steps(inputs, profile) if profile else [],
    )


def summarise(inputs: Inputs, replays: Sequence[Replayed]) -> BuildSteps:
    """One build's row from its replays (all of one build and of ``inputs``).

    Quantiles by nearest rank, as the agents' own (:class:`agents.steptimes.StepTimes`).
    """
    from agents.steptimes import StepTimes

    wall = [t for r in replays for t in r.wall_ms]
    times = StepTimes(size=max(1, len(wall)))
    for r in replays:
        for w, c in zip(r.wall_ms, r.cpu_ms, strict=True):
            times.add(w / 1e3, c / 1e3)
    p50, p99, _ = times.quantiles_ms() or (0.0, 0.0, 0.0)
    return BuildSteps(
        build=replays[0].build,
        steps=len(wall),
        cpu_ms=times.mean_cpu_ms() or 0.0,
        mean_ms=round(sum(wall) / len(wall), 3) if wall else 0.0,
        p50_ms=p50,
        p99_ms=p99,
        commands=len(inputs.commands),
        commands_differing=max(r.commands_differing for r in replays),
        broadcasts=len(inputs.broadcasts),
        broadcasts_differing=max(r.broadcasts_differing for r in replays),
        profile=next((r.profile for r in replays if r.profile), []),
    )


def replay_steps(
    inputs: Inputs,
    repeats: int,
    profile: int = 0,
    idle_s: float = 0.0,
    sleep: Callable[[float], None] | None = None,
) -> BuildSteps:
    """:func:`replay` in this process, as its row (the same parameters)."""
    return summarise(inputs, [replay(inputs, repeats, profile, idle_s, sleep)])


def _child_replay(recording: Path, pure: bool, profile: int = 0, idle_ms: float = 0.0) -> Replayed:
    """One timed pass (:func:`replay`) in a child process: pure Python, or the compiled
    core if built (else pure, which ``build`` says); ``profile`` and ``idle_ms`` [ms] as
    :func:`run_step_bench` takes them.

    Raises
    ------
    swarm.launcher.RunError
        The child failed, or said something other than a :class:`Replayed`.
    """
    from agents.accel import PURE_ENV
    from swarm.launcher import RunError

    env = {**os.environ, PURE_ENV: "1" if pure else "0"}
    args = _child_argv(recording)
    args += ["--profile", str(profile)] if profile else []
    args += ["--idle-ms", repr(idle_ms)] if idle_ms > 0 else []
    done = subprocess.run(args, env=env, capture_output=True, check=False)
    why = done.stderr.decode(errors="replace").strip().splitlines()
    if done.returncode != 0:
        last = why[-1] if why else "no message"
        raise RunError(f"the replay of {recording} failed (exit {done.returncode}): {last}")
    return _replayed(done.stdout, f"the replay of {recording}")


def _child_argv(recording: Path) -> list[str]:
    """The command of one child's pass over ``recording`` (:func:`main`)."""
    return [sys.executable, "-P", "-m", "swarm.step_bench", str(recording), "1"]


def _replayed(stdout: bytes, what: str) -> Replayed:
    """A child's result from its stdout; :class:`swarm.launcher.RunError` if it has none."""
    from swarm.launcher import RunError

    try:
        return msgspec.json.decode(stdout, type=Replayed)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise RunError(f"{what} said no result: {exc}") from exc


#: the C entry of the compiled ``Brain.step`` (mypyc's wrapper): callgrind counts inside it
STEP_SYMBOL = "CPyPy_brain___Brain___step"
_COLLECTED = re.compile(r"Collected\s*:\s*([0-9]+)")


def collected(valgrind_stderr: str) -> int | None:
    """The instruction count callgrind's summary on stderr gives (``Collected : N``), or None."""
    found = _COLLECTED.findall(valgrind_stderr)
    return int(found[-1]) if found else None


def _valgrind() -> str:
    """valgrind's path, if it and a compiled core are here.

    Raises
    ------
    swarm.launcher.RunError
        Either is missing.
    """
    from agents.accel import compiled_dir
    from swarm.launcher import RunError

    valgrind = shutil.which("valgrind")
    if valgrind is None:
        raise RunError("--instructions needs valgrind (Debian: apt install valgrind)")
    if compiled_dir() is None:
        raise RunError("--instructions counts the compiled core, and none is built (make)")
    return valgrind


def count_instructions(recording: Path) -> int:
    """The instructions the compiled ``Brain.step`` executes per step on ``recording``.

    One child replays it (a checking pass and a timed one) under valgrind's callgrind,
    counting only inside the compiled step (:data:`STEP_SYMBOL`, everything it calls
    included), with ``PYTHONHASHSEED=0``; the count is divided by the steps of both
    passes.

    Raises
    ------
    swarm.launcher.RunError
        valgrind is not installed, there is no compiled core, or the child failed.

    Notes
    -----
    An instruction count does not drift with the machine's speed, which wall and CPU
    times do by up to 2x within minutes here: two runs of the same command give the same
    count to the instruction (another command line or environment moves the addresses,
    and the count by up to 0.2 %). It does not see what a cold cache costs (``--idle``),
    only the work.
    """
    from agents.accel import PURE_ENV
    from swarm.launcher import RunError

    valgrind = _valgrind()
    env = {**os.environ, PURE_ENV: "0", "PYTHONHASHSEED": "0"}
    with tempfile.TemporaryDirectory() as tmp:
        args = [valgrind, "--tool=callgrind", f"--toggle-collect={STEP_SYMBOL}"]
        args += [f"--callgrind-out-file={tmp}/callgrind.out"]
        args += _child_argv(recording)
        done = subprocess.run(args, env=env, capture_output=True, check=False)
    err = done.stderr.decode(errors="replace")
    count = collected(err)
    if done.returncode != 0 or count is None:
        last = (err.strip().splitlines() or ["no message"])[-1]
        raise RunError(f"the callgrind replay of {recording} failed: {last}")
    steps = len(_replayed(done.stdout, f"the callgrind replay of {recording}").cpu_ms)
    return round(count / (2 * steps)) if steps else 0


def run_step_bench(
    recording: Path,
    repeats: int,
    out: Path,
    profile: int = 0,
    idle_ms: float = 0.0,
    instructions: bool = False,
) -> StepReport:
    """Replay ``recording`` ``repeats`` times with the compiled core (if built) and with
    pure Python, alternating ABBA..., each pass in a child process of its own; profile
    the last pure pass if ``profile`` > 0; with ``idle_ms`` > 0, sleep that long after
    every timed step (:func:`replay`).

    Parameters
    ----------
    recording : Path
        A run.mcap of a nominal run.
    repeats : int
        Timed passes per build, >= 1.
    out : Path
        Where step.json goes (created).
    profile : int
        How many functions :func:`profile_steps` names; 0: no profile.
    idle_ms : float
        [ms] the sleep after each timed step, >= 0; 0: back to back.
    instructions : bool
        Also count the compiled step's instructions (:func:`count_instructions`).

    Raises
    ------
    RecordingError
        ``recording`` cannot be replayed (:func:`load_inputs`).
    swarm.launcher.RunError
        A child failed.
    """
    if not (idle_ms >= 0 and math.isfinite(idle_ms)):
        raise ValueError(f"idle_ms must be a finite number >= 0, got {idle_ms}")
    if instructions:
        _valgrind()  # here: what is missing, before the passes
    inputs = load_inputs(recording)  # here: a clear error before any child starts
    out.mkdir(parents=True, exist_ok=True)
    frames = sum(isinstance(m, SensorFrame) for m in inputs.messages)
    print(
        f"bench: step, replaying {recording} ({inputs.scenario.robots} robots, {frames} "
        f"sensor frames), {repeats} pass{'es' if repeats > 1 else ''} per build"
        + (f", a {idle_ms:g} ms sleep after each timed step" if idle_ms > 0 else ""),
        file=sys.stderr,
        flush=True,
    )
    passes: dict[str, list[Replayed]] = {}
    order = [False, True]
    for k in range(repeats):
        for pure in order if k % 2 == 0 else order[::-1]:
            prof = profile if pure and k == repeats - 1 else 0
            r = _child_replay(recording, pure, prof, idle_ms)
            if not pure and r.build == "pure":
                print(
                    "bench: step: no compiled core for these sources (make builds it); "
                    "pure Python only",
                    file=sys.stderr,
                )
                order = [True]
                continue
            passes.setdefault(r.build, []).append(r)
        print(f"bench: step, pass {k + 1} of {repeats} done", file=sys.stderr, flush=True)
    rows = [summarise(inputs, passes[b]) for b in ("compiled", "pure") if b in passes]
    by = {r.build: r for r in rows}
    ratio = None
    if "compiled" in by and by["pure"].cpu_ms > 0:
        ratio = round(by["compiled"].cpu_ms / by["pure"].cpu_ms, 3)
    counted = None
    if instructions:
        print("bench: step, counting instructions under callgrind ...", file=sys.stderr)
        counted = count_instructions(recording)
    report = StepReport(
        str(recording), inputs.scenario.robots, frames, repeats, rows, ratio, idle_ms, counted
    )
    (out / "step.json").write_bytes(msgspec.json.format(msgspec.json.encode(report)) + b"\n")
    return report


COLUMNS = (
    Column("build", width=8, left=True),
    Column("steps", width=6),
    Column("cpu_ms", ".3f"),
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
    """The rows as a table, the ratio under it, and the profile if there is one."""
    table = format_rows(
        COLUMNS,
        [
            (
                r.build,
                r.steps,
                r.cpu_ms,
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
        table += f"\ncompiled / pure, mean step CPU: {report.compiled_over_pure:.2f}"
    if report.idle_ms > 0:
        table += f"\na {report.idle_ms:g} ms sleep after each timed step (--idle)"
    if report.compiled_instructions_per_step is not None:
        n = report.compiled_instructions_per_step
        table += f"\ncompiled step: {n:,} instructions (callgrind, PYTHONHASHSEED=0)"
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
    found (:class:`Replayed`) as JSON on stdout."""
    parser = argparse.ArgumentParser(prog="python -m swarm.step_bench")
    parser.add_argument("recording", type=Path)
    parser.add_argument("repeats", type=int)
    parser.add_argument("--profile", type=int, default=0)
    parser.add_argument("--idle-ms", type=float, default=0.0)
    args = parser.parse_args(argv)
    single_thread_blas()
    inputs = load_inputs(args.recording)
    done = replay(inputs, args.repeats, args.profile, args.idle_ms / 1e3)
    sys.stdout.buffer.write(msgspec.json.encode(done))


if __name__ == "__main__":
    main()
