"""``swarm bench latency --sched``: who ran on which core while a frame waited for its commands.

The latency of a frame's last command is bounded below by the work that has to run
between the frame's publication and that command, divided by the cores it can run on.
This module measures both sides with Linux's scheduler tracer: ``perf sched record``
(every context switch of the machine, on ``CLOCK_MONOTONIC``) runs beside the bench's
realtime run, and ``perf sched timehist`` gives every thread's runs on every core. The
router's stamps of each frame's sensor frames and commands (``swarm.latency``) give each
frame's *window*: from its first sensor frame's arrival at the router to its last
command's. In each window this module adds up the CPU of every process of the swarm (the
agents, the sim, and this process's zenoh threads, which carry the router, apart from its
Python threads: the tap and the observer), the time the agents' threads were runnable but
waited for a core, and how busy the cores were; and it draws the windows of the median
and the 99th-percentile frame, core by core (``timeline.png``).

Needs ``perf`` and the right to trace the scheduler (root, or
``kernel.perf_event_paranoid`` <= -1); without either the bench stops with one line
before it runs anything. The tracer costs a few microseconds a context switch: read a
traced run's latencies beside an untraced one's (docs/performance.md).
"""

from __future__ import annotations

import bisect
import contextlib
import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import msgspec
import numpy as np
from msgspec import Meta

__all__ = [
    "AGENTS",
    "GROUPS",
    "CpuRun",
    "FrameUsage",
    "SchedSummary",
    "SchedTrace",
    "Trace",
    "Window",
    "check_perf",
    "describe",
    "group_of",
    "monotonic_offset_ns",
    "parse_timehist",
    "plot_timeline",
    "role_of",
    "summarise",
    "traced",
    "usage",
]

#: the CPU groups of a window, in the order they are reported
AGENTS, SIM, ZENOH, PYTHON, OTHER = "agents", "sim", "swarm_zenoh", "swarm_python", "other"
GROUPS = (AGENTS, SIM, ZENOH, PYTHON, OTHER)
#: zenoh's runtime threads (Rust): rx, tx, net, acc, app pools
_ZENOH_THREAD = re.compile(r"(rx|tx|net|acc|app)-\d+")
#: one run of a thread in ``perf sched timehist``: time (its end), [cpu], task[tid/pid],
#: wait time, scheduling delay, run time [ms]; ``<idle>`` lines name no tid
_LINE = re.compile(
    r"^\s*(\d+\.\d+)\s+\[(\d+)\]\s+(.+?)\[(\d+)(?:/(\d+))?\]\s+"
    r"(\d+\.\d+)\s+(\d+\.\d+)\s+(\d+\.\d+)\s*$"
)
#: wall seconds between two looks at which processes this one has started
_ROLE_POLL_S = 0.5
#: wall seconds perf may take to write its file once told to stop
_PERF_STOP_S = 60.0


class CpuRun(NamedTuple):
    """One stretch of a thread on a core."""

    start: float  #: [s, CLOCK_MONOTONIC]
    end: float  #: [s, CLOCK_MONOTONIC]
    cpu: int
    tid: int
    pid: int
    comm: str  #: the thread's name
    delay: float  #: [s] runnable before this run, waiting for a core


def parse_timehist(text: str) -> list[CpuRun]:
    """The threads' runs in ``perf sched timehist`` output, idle and headers left out."""
    runs = []
    for line in text.splitlines():
        m = _LINE.match(line)
        if m is None:
            continue
        end, cpu, comm, tid, pid = float(m[1]), int(m[2]), m[3].strip(), int(m[4]), m[5]
        run_s, delay_s = float(m[8]) * 1e-3, float(m[7]) * 1e-3
        runs.append(CpuRun(end - run_s, end, cpu, tid, int(pid) if pid else tid, comm, delay_s))
    return runs


def _after(argv: Sequence[str], flag: str) -> str | None:
    """The argument after ``flag`` in ``argv``, if both are there."""
    k = next((i for i, a in enumerate(argv) if a == flag), None)
    return argv[k + 1] if k is not None and k + 1 < len(argv) else None


def role_of(argv: Sequence[str]) -> str | None:
    """A swarm child's role from its command line: "sim", "agent 3" or "agents 0-6"."""
    module = _after(argv, "-m")
    if module == "sim":
        return "sim"
    if module != "agents":
        return None
    one, many = _after(argv, "--id"), _after(argv, "--ids")
    return f"agent {one}" if one else f"agents {many}" if many else "agents"


def group_of(run: CpuRun, roles: Mapping[int, str], swarm_pid: int) -> str:
    """Which of :data:`GROUPS` a run's CPU counts to."""
    if run.pid == swarm_pid:
        return ZENOH if _ZENOH_THREAD.fullmatch(run.comm) else PYTHON
    role = roles.get(run.pid, "")
    if role.startswith("agent"):
        return AGENTS
    return SIM if role == "sim" else OTHER


def _children(parent: int) -> dict[int, str]:
    """The roles of ``parent``'s child processes alive now (Linux's /proc)."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        with contextlib.suppress(OSError, ValueError, IndexError):
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
            if int(stat[stat.rindex(")") + 2 :].split()[1]) != parent:
                continue
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                argv = f.read().decode(errors="replace").split("\0")
            role = role_of(argv)
            if role is not None:
                out[int(entry)] = role
    return out


def check_perf() -> str:
    """The path of ``perf`` once a probe trace has worked here, else a one-line error.

    Raises
    ------
    RuntimeError
        No ``perf``, or it may not trace the scheduler here (its last line of stderr).
    """
    perf = shutil.which("perf")
    if perf is None:
        raise RuntimeError("--sched needs perf (Linux's linux-tools / linux-perf package)")
    with tempfile.TemporaryDirectory() as tmp:
        args = [perf, "sched", "record", "-k", "mono", "-o", f"{tmp}/probe.data", "--", "true"]
        try:
            done = subprocess.run(args, capture_output=True, timeout=30, check=False)
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError("--sched: perf sched record did not finish a probe") from exc
    if done.returncode != 0:
        lines = done.stderr.decode(errors="replace").strip().splitlines() or ["no message"]
        raise RuntimeError(f"--sched: perf sched record failed: {lines[-1]}")
    return perf


class SchedTrace:
    """``perf sched record`` of the whole machine while the block runs, and the roles of
    this process's children seen meanwhile.

    Use as a context manager; then :meth:`runs` reads the trace. ``data`` is perf's file
    (kept: ``perf sched timehist -i data`` or ``perf sched map -i data`` read it too);
    perf stops at the block's end, or after ``limit_s`` if this process is gone.
    """

    def __init__(self, data: Path, perf: str, limit_s: float) -> None:
        self.data = data
        self._perf = perf
        #: perf stops by itself after this [s, wall]: a bench killed outright must not leave
        #: a tracer of the whole machine running
        self.limit_s = limit_s
        self._proc: subprocess.Popen[bytes] | None = None
        #: pid → role of every child seen while tracing (:func:`role_of`)
        self.roles: dict[int, str] = {}
        self._stop = threading.Event()
        self._poller = threading.Thread(target=self._poll_roles, daemon=True)

    def _poll_roles(self) -> None:
        while not self._stop.is_set():
            self.roles.update(_children(os.getpid()))
            self._stop.wait(_ROLE_POLL_S)

    def __enter__(self) -> SchedTrace:
        self.data.parent.mkdir(parents=True, exist_ok=True)
        args = [self._perf, "sched", "record", "-k", "mono", "-o", str(self.data)]
        args += ["--", "sleep", f"{self.limit_s:.0f}"]  # system-wide (-a) for that long
        self._proc = subprocess.Popen(
            args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        self._poller.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._poller.join()
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)  # perf record's own way to finish its file
            try:
                self._proc.wait(_PERF_STOP_S)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def runs(self) -> list[CpuRun]:
        """Every thread's runs in the trace (``perf sched timehist``)."""
        args = [self._perf, "sched", "timehist", "-i", str(self.data)]
        done = subprocess.run(args, capture_output=True, check=False)
        if done.returncode != 0:
            lines = done.stderr.decode(errors="replace").strip().splitlines() or ["no message"]
            raise RuntimeError(f"perf sched timehist -i {self.data} failed: {lines[-1]}")
        return parse_timehist(done.stdout.decode(errors="replace"))


class Window(NamedTuple):
    """One frame's latency window [s, CLOCK_MONOTONIC]: its first sensor frame's arrival at
    the router to its last command's."""

    frame: int
    start: float
    end: float
    commands: tuple[float, ...]  #: every command's arrival at the router


class FrameUsage(msgspec.Struct, frozen=True):
    """What ran in one frame's window."""

    frame: Annotated[int, Meta(ge=0, description="the frame's number")]
    start_s: Annotated[
        float,
        Meta(
            description="[s, CLOCK_MONOTONIC: perf's clock] the window's start, to find it "
            "in the trace (perf sched timehist --time)"
        ),
    ]
    window_ms: Annotated[
        float, Meta(ge=0, description="[ms] first sensor frame → last command, at the router")
    ]
    cpu_ms: Annotated[
        dict[str, float],
        Meta(
            description="[ms] CPU in the window by group: agents, sim, swarm_zenoh (this "
            "process's zenoh threads: the router, the tap's and the observer's sessions), "
            "swarm_python (its Python threads: the tap, the observer), other"
        ),
    ]
    agents_wait_ms: Annotated[
        float,
        Meta(
            ge=0,
            description="[ms] the agents' threads runnable but waiting for a core in the "
            "window, summed over the threads (so it may exceed the window)",
        ),
    ]
    busy: Annotated[float, Meta(ge=0, description="the window's CPU / (cores × window)")]


class SchedSummary(msgspec.Struct, frozen=True):
    """``--sched``: the frames' latency windows, from the scheduler's trace."""

    frames: Annotated[int, Meta(ge=1, description="frame windows inside the trace")]
    cores: Annotated[int, Meta(ge=1, description="the cores the trace saw")]
    median: Annotated[FrameUsage, Meta(description="the frame of the median window")]
    p99: Annotated[FrameUsage, Meta(description="the frame of the 99th-percentile window")]
    mean_cpu_ms: Annotated[
        dict[str, float], Meta(description="[ms] CPU in a window by group, mean over frames")
    ]
    mean_agents_wait_ms: Annotated[
        float, Meta(ge=0, description="[ms] the agents' wait for a core, mean over frames")
    ]
    trace: Annotated[str, Meta(description="perf's file (perf sched timehist -i reads it)")]
    timeline: Annotated[str, Meta(description="the picture of both frames, core by core")]


def _overlap(a0: float, a1: float, b0: float, b1: float) -> float:
    return max(0.0, min(a1, b1) - max(a0, b0))


#: [s] no run of a swarm thread is longer than this where it matters: a thread that runs
#: longer without a switch covers a whole window, and is counted when it ends within reach
_LONGEST_RUN_S = 1.0


class Trace(NamedTuple):
    """The threads' runs sorted by their end, with what every window's accounting reads."""

    runs: list[CpuRun]
    ends: list[float]  #: each run's end, for bisection
    cores: int  #: the cores the trace saw
    first: float  #: [s, CLOCK_MONOTONIC] when the trace's first run started

    @classmethod
    def of(cls, runs: Sequence[CpuRun]) -> Trace:
        ordered = sorted(runs, key=lambda r: r.end)
        cores = max((r.cpu for r in ordered), default=0) + 1
        first = min((r.start for r in ordered), default=0.0)
        return cls(ordered, [r.end for r in ordered], cores, first)

    def near(self, t0: float, t1: float) -> Iterator[CpuRun]:
        """The runs that may overlap [t0, t1]: every run that ends after t0, up to the
        first that ends a long run's length after t1."""
        reach = t1 + _LONGEST_RUN_S
        for k in range(bisect.bisect_right(self.ends, t0), len(self.runs)):
            if self.ends[k] > reach:
                return
            yield self.runs[k]


def usage(trace: Trace, window: Window, roles: Mapping[int, str], swarm_pid: int) -> FrameUsage:
    """The CPU of each group in ``window``, the agents' wait for a core, and how busy the
    trace's cores were."""
    cpu = dict.fromkeys(GROUPS, 0.0)
    wait = 0.0
    for r in trace.near(window.start, window.end):
        group = group_of(r, roles, swarm_pid)
        cpu[group] += _overlap(r.start, r.end, window.start, window.end)
        if group == AGENTS:
            wait += _overlap(r.start - r.delay, r.start, window.start, window.end)
    length = window.end - window.start
    total = sum(cpu.values())
    return FrameUsage(
        frame=window.frame,
        start_s=round(window.start, 6),
        window_ms=round(1e3 * length, 3),
        cpu_ms={g: round(1e3 * v, 3) for g, v in cpu.items()},
        agents_wait_ms=round(1e3 * wait, 3),
        busy=round(total / (trace.cores * length), 3) if length > 0 else 0.0,
    )


def traced(windows: Sequence[Window], trace: Trace) -> list[Window]:
    """The windows that lie inside the trace."""
    if not trace.runs:
        return []
    return [w for w in windows if trace.first <= w.start and w.end <= trace.ends[-1]]


def summarise(
    runs: Sequence[CpuRun],
    windows: Sequence[Window],
    roles: Mapping[int, str],
    swarm_pid: int,
    out_dir: Path,
    trace: Path,
) -> SchedSummary | None:
    """Every window's usage (``runs`` in any order); the median and the 99th-percentile
    frame drawn to ``out_dir/timeline.png``. None if no window lies inside the trace."""
    timeline = Trace.of(runs)
    inside = sorted(traced(windows, timeline), key=lambda w: w.end - w.start)
    if not inside:
        return None
    used = [usage(timeline, w, roles, swarm_pid) for w in inside]
    pick = [int(np.percentile(np.arange(len(inside)), q, method="nearest")) for q in (50, 99)]
    names = ("median", "99th-percentile")
    panels = [(name, inside[k], used[k]) for name, k in zip(names, pick, strict=True)]
    path = plot_timeline(timeline, panels, roles, swarm_pid, out_dir / "timeline.png")
    return SchedSummary(
        frames=len(inside),
        cores=timeline.cores,
        median=used[pick[0]],
        p99=used[pick[1]],
        mean_cpu_ms={g: round(float(np.mean([u.cpu_ms[g] for u in used])), 3) for g in GROUPS},
        mean_agents_wait_ms=round(float(np.mean([u.agents_wait_ms for u in used])), 3),
        trace=str(trace),
        timeline=str(path),
    )


def _label(run: CpuRun, roles: Mapping[int, str], swarm_pid: int) -> str:
    group = group_of(run, roles, swarm_pid)
    if group == AGENTS:
        return roles[run.pid]
    return {SIM: "sim", ZENOH: "swarm: zenoh threads", PYTHON: "swarm: Python"}.get(group, "other")


#: the agents' colours: matplotlib's cycle without its brown and grey (the swarm's Python
#: threads and the sim), repeated beyond eight agents
_AGENT_COLOURS = ("C0", "C1", "C2", "C3", "C4", "C6", "C8", "C9")
_FIXED_COLOURS = {"sim": "tab:gray", "swarm: zenoh threads": "black", "swarm: Python": "tab:brown"}
#: the most agents the legend names one by one; beyond, one entry stands for them all
_LEGEND_AGENTS = len(_AGENT_COLOURS)


def _colour(label: str, agents: Sequence[str]) -> str:
    if label in _FIXED_COLOURS:
        return _FIXED_COLOURS[label]
    if label in agents:
        return _AGENT_COLOURS[agents.index(label) % len(_AGENT_COLOURS)]
    return "lightgray"


def _legend(seen: Mapping[str, str], agents: Sequence[str]) -> tuple[list[Any], list[str]]:
    """The legend's patches and names: each agent while few, else one entry for all."""
    from matplotlib.patches import Rectangle

    shown = [a for a in agents if a in seen]
    entries = [(a, seen[a]) for a in shown]
    if len(shown) > _LEGEND_AGENTS:
        entries = [(f"agents ({len(shown)}, colours repeating)", seen[shown[0]])]
    entries += [(k, seen[k]) for k in (*_FIXED_COLOURS, "other") if k in seen]
    return [Rectangle((0, 0), 1, 1, color=c) for _, c in entries], [n for n, _ in entries]


def plot_timeline(
    trace: Trace,
    panels: Sequence[tuple[str, Window, FrameUsage]],
    roles: Mapping[int, str],
    swarm_pid: int,
    path: Path,
) -> Path:
    """Each (name, window, its usage), core by core: every thread's runs coloured by
    process, the frames' arrival at the router (0) and each command's (dotted)."""
    import matplotlib.pyplot as plt

    from swarm.plots import DPI, _save  # and matplotlib's file-only backend

    agents = sorted({r for r in roles.values() if r.startswith("agent")}, key=_agent_order)
    cores = trace.cores
    size = (10, 1.2 + 1.1 * cores * len(panels))
    fig, axes = plt.subplots(len(panels), 1, figsize=size, dpi=DPI)
    axes = np.atleast_1d(axes)
    seen: dict[str, str] = {}
    for ax, (name, w, u) in zip(axes, panels, strict=True):
        margin = 0.1 * (w.end - w.start) + 2e-4
        for r in trace.near(w.start - margin, w.end + margin):
            a, b = max(r.start, w.start - margin), min(r.end, w.end + margin)
            if b <= a:
                continue
            label = _label(r, roles, swarm_pid)
            seen[label] = _colour(label, agents)
            ax.broken_barh([(1e3 * (a - w.start), 1e3 * (b - a))], (r.cpu - 0.4, 0.8),
                           color=seen[label])  # fmt: skip
        ax.axvline(0.0, color="tab:red", lw=1.2)
        for t in w.commands:
            ax.axvline(1e3 * (t - w.start), color="tab:red", lw=0.8, ls=":")
        total = sum(u.cpu_ms.values())
        ax.set_title(
            f"{name} frame ({w.frame}): window {u.window_ms:.2f} ms, {total:.2f} ms of CPU in "
            f"it on {cores} cores (busy {100 * u.busy:.0f} %); agents' threads waited "
            f"{u.agents_wait_ms:.2f} ms (sum)",
            fontsize=9,
        )
        ax.set_yticks(range(cores), [f"core {c}" for c in range(cores)])
        ax.set_xlim(-1e3 * margin, 1e3 * (w.end - w.start + margin))
        ax.set_ylim(-0.6, cores - 0.4)
    axes[-1].set_xlabel("ms since the frame's first sensor frame reached the router "
                        "(red; dotted: each command's arrival)")  # fmt: skip
    handles, names = _legend(seen, agents)
    rows = -(-len(handles) // 6)
    fig.legend(handles, names, loc="lower center", ncol=min(6, len(handles)), fontsize=8,
               frameon=False)  # fmt: skip
    fig.tight_layout(rect=(0, 0.04 + 0.035 * rows, 1, 1))
    return _save(fig, path)


def _agent_order(role: str) -> int:
    head = role.split()[-1].split("-")[0]
    return int(head) if head.isdigit() else 0


def monotonic_offset_ns() -> int:
    """The system clock minus CLOCK_MONOTONIC [ns], now: the router stamps on the first,
    perf on the second."""
    return time.time_ns() - time.monotonic_ns()


def describe(robots: int, s: SchedSummary) -> str:
    """The bench's lines: the median and the 99th-percentile frame, and the picture's path."""
    lines = []
    for name, u in (("median", s.median), ("p99", s.p99)):
        total = sum(u.cpu_ms.values())
        parts = ", ".join(f"{g} {u.cpu_ms[g]:.2f}" for g in GROUPS if u.cpu_ms[g] > 0)
        lines.append(
            f"sched: {robots} robots, {name} frame of {s.frames}: window {u.window_ms:.3f} ms, "
            f"{total:.2f} ms of CPU in it on {s.cores} cores (busy {100 * u.busy:.0f} %: "
            f"{parts}); the agents' threads waited {u.agents_wait_ms:.2f} ms for a core, summed"
        )
    return "\n".join([*lines, f"sched: {s.timeline}"])
