"""``swarm bench chaos``: one realtime run through a schedule of faults, and what each cost.

The run is a normal ``swarm run`` (sim and agents as processes) over a `swarm router`
that this bench owns, so that it can kill it. At the scheduled sim times it:

1. kills a follower (SIGKILL) and starts a new agent with the same id 3 s later;
2. freezes a follower (SIGSTOP) for 4 s, then lets it go on (SIGCONT);
3. kills the router and starts it again on the same endpoint 1 s later;
4. makes every agent lose 30 % of its state broadcasts for 10 s (``--loss-window``);
5. kills the leader, for good.

An observer (one more client of the router) timestamps what the neighbours see: the
robots' liveliness tokens going and coming back, and the sim's lost/rejoined events.
For each fault the report gives when it was injected, how long until it was detected
(a token gone: what every neighbour's watch sees) and until it was recovered from (the
robot taken back by the sim), and the followers' tracking RMSE in the 5 s before, during,
and in the 5 s after. Written to ``DIR/chaos.json`` with the run's summary in ``DIR``.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
from msgspec import Meta

from protocol.codec import decoder
from protocol.keys import Keys, robot_of
from protocol.messages import SimEvent, Truth
from protocol.scenario import Scenario
from protocol.zenoh_bus import ZenohBus, free_endpoint
from swarm.launcher import RunOptions, run_swarm_tap
from swarm.metrics import tracking_errors
from swarm.report import write_summary
from swarm.schemas import write_report
from swarm.summary import DeadlineMisses, LossDropped
from swarm.tap import Tap

__all__ = ["DURATION_S", "ChaosReport", "Fault", "FaultRow", "bench_chaos", "format_report"]

#: [s] the run's length: the schedule below leaves ~10 s between faults to settle
DURATION_S = 90.0
#: [s] the RMSE windows before and after a fault
WINDOW_S = 5.0


@dataclass
class Fault:
    """One fault of the schedule and what was measured about it."""

    name: str
    kind: str  #: "restart-agent", "freeze", "router", "loss", "kill-agent"
    at_s: float  #: [s, sim time] when it is injected
    robot: int | None = None
    length_s: float = 0.0  #: [s] how long it lasts (down time, freeze, loss window)
    injected_s: float | None = None  #: [s, sim time] when it was injected
    detected_after_s: float | None = None  #: [s, wall] injection to a token gone
    recovered_after_s: float | None = None  #: [s, sim time] injection to the robot back
    rmse_before_m: float | None = None
    rmse_during_m: float | None = None
    rmse_after_m: float | None = None
    note: str = ""
    _wall: float = field(default=0.0, repr=False)


class FaultRow(msgspec.Struct, frozen=True):
    """One fault of the schedule and what it cost (a :class:`Fault` as written)."""

    name: Annotated[str, Meta(description="what was done")]
    kind: Annotated[
        Literal["restart-agent", "freeze", "router", "loss", "kill-agent"],
        Meta(description="the kind of fault"),
    ]
    at_s: Annotated[float, Meta(ge=0, description="[s, sim time] when it was scheduled")]
    robot: Annotated[int, Meta(ge=0, description="the robot hit; null: all of them")] | None
    length_s: Annotated[
        float, Meta(ge=0, description="[s] how long it lasts (down time, freeze, loss window)")
    ]
    injected_s: (
        Annotated[float, Meta(ge=0, description="[s, sim time] when it was injected")] | None
    )
    detected_after_s: (
        Annotated[float, Meta(ge=0, description="[s, wall] injection to a hit robot's token gone")]
        | None
    )
    recovered_after_s: (
        Annotated[
            float,
            Meta(
                ge=0,
                description="[s, sim time] injection to the hit robots rejoined (loss: its length)",
            ),
        ]
        | None
    )
    rmse_before_m: (
        Annotated[float, Meta(ge=0, description="[m] followers' tracking RMSE, 5 s before")] | None
    )
    rmse_during_m: (
        Annotated[
            float, Meta(ge=0, description="[m] the same, from injection to recovery or its end")
        ]
        | None
    )
    rmse_after_m: Annotated[float, Meta(ge=0, description="[m] the same, the 5 s after")] | None
    note: Annotated[str, Meta(description="a remark: what was not measured and why; or empty")]


class ChaosReport(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.chaos/1"):
    """chaos.json: one realtime run through the schedule of faults."""

    scenario: Annotated[str, Meta(description="scenario name")]
    duration_s: Annotated[float, Meta(gt=0, description="[s] simulated run length")]
    faults: Annotated[list[FaultRow], Meta(description="in the order of the schedule")]
    loss_dropped: LossDropped
    frames_recorded: Annotated[int, Meta(ge=0, description="frames whose ground truth the tap saw")]
    frames: Annotated[int, Meta(ge=0, description="frames of the run")]
    deadline_misses: DeadlineMisses
    final_status: Annotated[
        list[bool], Meta(description="per robot, by id: its agent's final status arrived")
    ]
    modes: Annotated[
        list[Annotated[list[str], Meta(max_length=1)]],
        Meta(
            description='per robot, by id: its last supervisor switch, "t from->to: reason"; '
            "empty if it never switched"
        ),
    ]


def schedule() -> list[Fault]:
    """The faults of issue 11, item 9, at sim times of a 90 s circle run."""
    return [
        Fault("kill and restart follower 2", "restart-agent", 12.0, robot=2, length_s=3.0),
        Fault("freeze follower 3 (SIGSTOP)", "freeze", 27.0, robot=3, length_s=4.0),
        Fault("restart the router", "router", 42.0, length_s=1.0),
        Fault("30% loss of state broadcasts", "loss", 57.0, length_s=10.0),
        Fault("kill the leader", "kill-agent", 77.0, robot=0),
    ]


class _Observer:
    """Timestamps liveliness changes and the sim's events; knows the sim time."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.sim_t = -1.0
        self.tokens: list[tuple[float, int, bool]] = []  # (wall, robot, alive)
        self.events: list[tuple[float, str, int, float]] = []  # (wall, kind, robot, sim t)
        self._decode = decoder(Truth | SimEvent).decode

    async def run(self, bus: ZenohBus) -> None:
        watch = bus.watch_liveliness(self.keys.alive())
        sub = bus.subscribe(self.keys.truth, self.keys.clock)

        async def tokens() -> None:
            async for ev in watch:
                r = robot_of(ev.key)
                if r is not None:
                    self.tokens.append((time.monotonic(), r, ev.alive))

        task = asyncio.create_task(tokens())
        try:
            async for s in sub:
                with contextlib.suppress(msgspec.DecodeError):
                    msg = self._decode(s.payload)
                    if isinstance(msg, Truth):
                        self.sim_t = max(self.sim_t, msg.t)
                    elif msg.kind in ("lost", "rejoined") and msg.robot is not None:
                        self.events.append((time.monotonic(), msg.kind, msg.robot, msg.t))
        finally:
            task.cancel()

    def gone_after(self, robots: set[int], wall: float) -> float | None:
        """Wall seconds from ``wall`` to the first token of ``robots`` going."""
        times = [t for t, r, alive in self.tokens if r in robots and not alive and t >= wall]
        return min(times) - wall if times else None

    def back_at(self, robots: set[int], after_sim: float) -> float | None:
        """Sim time by which every one of ``robots`` was rejoined after ``after_sim``."""
        back: dict[int, float] = {}
        for _, kind, r, t in self.events:
            if kind == "rejoined" and t >= after_sim and r in robots:
                back.setdefault(r, t)  # the first return after the fault
        return max(back.values()) if back.keys() == robots else None


def _pids(marker: str, needle: str) -> list[int]:
    """Pids of the live processes whose command line holds ``marker`` and ``needle``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        with contextlib.suppress(OSError):
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
            stat = (entry / "stat").read_text()
            line = " ".join(argv) + " "
            if marker in argv and needle in line and not stat.split(") ", 1)[-1].startswith("Z"):
                found.append(int(entry.name))
    return found


def _signal(pids: list[int], sig: int) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)


class _Router:
    """A `swarm router` process this bench can kill and start again."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-P", "-m", "swarm", "router", "--listen", self.endpoint],
            stdin=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )

    def kill(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


async def _inject(
    faults: list[Fault],
    obs: _Observer,
    router: _Router,
    keys: Keys,
    opts: RunOptions,
    spawned: list[subprocess.Popen[bytes]],
) -> None:
    sid = keys.swarm_id
    for f in faults:
        while obs.sim_t < f.at_s:
            await asyncio.sleep(0.02)
        f.injected_s, f._wall = obs.sim_t, time.monotonic()
        agent = f" --id {f.robot} "
        if f.kind in ("restart-agent", "kill-agent"):
            _signal(_pids(sid, agent), signal.SIGKILL)
        if f.kind == "restart-agent":
            await asyncio.sleep(f.length_s)
            argv = [sys.executable, "-P", "-m", "agents", "--id", str(f.robot), "--scenario"]
            argv += [str(opts.out_dir / "scenario.json"), "--connect", router.endpoint]
            argv += ["--swarm-id", sid, "--loss", repr(opts.loss)]  # as its predecessor
            if opts.loss_window is not None:
                argv += ["--loss-window", "{!r}:{!r}".format(*opts.loss_window)]
            spawned.append(subprocess.Popen(argv, stdin=subprocess.DEVNULL))
        elif f.kind == "freeze":
            frozen = _pids(sid, agent)
            _signal(frozen, signal.SIGSTOP)
            await asyncio.sleep(f.length_s)
            _signal(frozen, signal.SIGCONT)
        elif f.kind == "router":
            router.kill()
            await asyncio.sleep(f.length_s)
            router.start()


def _rmse(err: np.ndarray, t: np.ndarray, lo: float, hi: float) -> float | None:
    """Followers' tracking RMSE [m] over the frames with lo <= t < hi."""
    e = err[(t >= lo) & (t < hi), 1:]
    e = e[np.isfinite(e)]
    return round(float(np.sqrt(np.mean(e * e))), 4) if e.size else None


def _measure(faults: list[Fault], obs: _Observer, tap: Tap, sc: Scenario) -> None:
    seen = np.isfinite(tap.truth_t)
    t = np.where(seen, tap.truth_t, np.arange(sc.frames) * sc.period_s)
    err = tracking_errors(sc, t, tap.truth_p).error
    all_robots = set(range(sc.robots))
    for f in faults:
        t0 = f.injected_s
        if t0 is None:
            f.note = "not injected (the run ended first)"
            continue
        hit = all_robots if f.kind == "router" else ({f.robot} if f.robot is not None else set())
        if hit:
            gone = obs.gone_after(hit, f._wall)
            f.detected_after_s = None if gone is None else round(gone, 3)
        if f.kind in ("restart-agent", "freeze", "router"):
            back = obs.back_at(hit, t0)
            f.recovered_after_s = None if back is None else round(back - t0, 2)
        elif f.kind == "loss":
            f.recovered_after_s = f.length_s  # the loss ends; nothing to detect
            f.note = "broadcasts lost: see the summary's loss_dropped"
        else:
            f.note = "not recovered: the leader is not restarted; followers fall back"
        end = t0 + (f.recovered_after_s if f.recovered_after_s is not None else f.length_s)
        end = max(end, t0 + sc.period_s)
        f.rmse_before_m = _rmse(err, t, t0 - WINDOW_S, t0)
        f.rmse_during_m = _rmse(err, t, t0, end)
        f.rmse_after_m = _rmse(err, t, end, end + WINDOW_S)
        if f.detected_after_s is None and hit:
            f.note = f.note or "its token never went: not detected"
        if f.recovered_after_s is None and f.kind in ("restart-agent", "freeze", "router"):
            f.note = "not recovered within the run"


async def _chaos(sc: Scenario, out: Path) -> tuple[list[Fault], dict[str, Any]]:
    faults = schedule()
    loss = next(f for f in faults if f.kind == "loss")
    router = _Router(free_endpoint())
    keys = Keys(f"chaos-{os.getpid()}")
    obs = _Observer(keys)
    spawned: list[subprocess.Popen[bytes]] = []
    router.start()
    try:
        await asyncio.sleep(1.0)
        bus = await ZenohBus.open("client", connect=[router.endpoint])
        watching = asyncio.create_task(obs.run(bus))
        opts = RunOptions(
            connect=[router.endpoint],
            out_dir=out,
            swarm_id=keys.swarm_id,
            progress=False,
            loss=30.0,
            loss_window=(loss.at_s, loss.at_s + loss.length_s),
        )
        running = asyncio.create_task(run_swarm_tap(sc, opts))
        injecting = asyncio.create_task(_inject(faults, obs, router, keys, opts, spawned))
        try:
            summary, tap = await running
        finally:
            for task in (injecting, watching):
                task.cancel()
            await asyncio.gather(injecting, watching, return_exceptions=True)
            await bus.close()
        write_summary(summary, out)
        _measure(faults, obs, tap, sc)
        facts = {
            "loss_dropped": summary.totals.loss_dropped,
            "frames_recorded": summary.totals.frames_recorded,
            "frames": summary.totals.frames,
            "deadline_misses": summary.totals.deadline_misses,
            "final_status": [r.final_status for r in summary.robots],
            "modes": [r.switch_log[-1:] for r in summary.robots],
        }
        return faults, facts
    finally:
        for p in spawned:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(15)
            if p.poll() is None:
                p.kill()
                p.wait()
        router.kill()


def bench_chaos(sc: Scenario, out: Path) -> list[Fault]:
    """Run the chaos schedule on ``sc`` (realtime, :data:`DURATION_S`); the faults as
    measured, also written to ``out/chaos.json``."""
    sc = sc.with_overrides(duration_s=DURATION_S, clock={"mode": "realtime"})
    out.mkdir(parents=True, exist_ok=True)
    faults, facts = asyncio.run(_chaos(sc, out))
    rows = [{k: v for k, v in asdict(f).items() if not k.startswith("_")} for f in faults]
    doc = {"scenario": sc.name, "duration_s": sc.duration_s, "faults": rows, **facts}
    write_report(out / "chaos.json", doc, ChaosReport)
    return faults


def format_report(faults: list[Fault]) -> str:
    """The fault report as a fixed-width table."""

    def num(x: float | None, spec: str) -> str:
        return "-" if x is None else format(x, spec)

    # The clocks differ: detection is timed on the wall, recovery in sim time.
    head = (
        f"{'fault':<30} {'at_s':>5} {'detected_wall_s':>15} {'recovered_sim_s':>15} "
        f"{'rmse_before':>11} {'rmse_during':>11} {'rmse_after':>10}"
    )
    lines = [head, "-" * len(head)]
    for f in faults:
        # A loss window is not recovered from: it ends (chaos.json keeps its length).
        back = None if f.kind == "loss" else f.recovered_after_s
        lines.append(
            f"{f.name:<30} {num(f.injected_s, '.1f'):>5} {num(f.detected_after_s, '.3f'):>15} "
            f"{num(back, '.2f'):>15} {num(f.rmse_before_m, '.3f'):>11} "
            f"{num(f.rmse_during_m, '.3f'):>11} {num(f.rmse_after_m, '.3f'):>10}"
            + (f"  {f.note}" if f.note else "")
        )
    return "\n".join(lines)
