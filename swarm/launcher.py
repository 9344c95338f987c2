"""Launching a whole swarm: router, sim process, one agent process per robot, and the tap.

``zenoh`` transport: an embedded router (a Python zenoh session in router mode, loopback,
a free port, multicast scouting off) unless ``connect`` names an existing one; the sim
and the agents are separate processes started with ``asyncio.create_subprocess_exec``
(fork + exec at once: nothing forks with zenoh open, docs/design.md, "Zenoh facts").
``memory`` transport: the same shells as tasks of this process on a MemoryHub.
``external``: only the tap, on an existing router; the sim and the agents were started
elsewhere (docker compose, other hosts) with the same swarm id and scenario.
``secure``: the embedded router runs with access control and user/password
authentication (:mod:`swarm.secure`), fresh credentials per run; ``credentials``: a
directory of ``<user>.json5`` files (tap, sim, robot<i>) for a secured router elsewhere.
Each child gets its own credentials file through its environment, never its command line.

Every exit path ends every child: success, Ctrl-C, and a child that dies.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import secrets
import signal
import sys
import time
from collections.abc import AsyncIterator, Awaitable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from agents.shell import run_agent
from protocol.bus import Bus
from protocol.handshake import digest_mismatch
from protocol.keys import Keys
from protocol.memory_bus import MemoryHub
from protocol.runtime import CONFIG_ENV, NICE_ENV, PARENT_ENV
from protocol.scenario import Scenario, encode_scenario, limit_neighbourhood
from protocol.zenoh_bus import ZenohBus, free_endpoint
from sim.shell import run_sim
from swarm.recording import Recorder
from swarm.report import SUMMARY_FILE, build_summary
from swarm.secure import render_json5, router_config, write_credentials
from swarm.summary import Summary
from swarm.tap import REALTIME_DEFER_PERIODS, Tap

__all__ = [
    "RECORDING",
    "REPLAY_DIR",
    "Progress",
    "RunError",
    "RunOptions",
    "agent_groups",
    "fit_to_size",
    "hosts_per_process",
    "run_swarm",
    "run_swarm_tap",
]

#: the recording's file name in the run's output directory
RECORDING = "run.mcap"
#: where `swarm replay` writes the summary it recomputes, beside the recording
REPLAY_DIR = "replay"

#: wall seconds to wait for every agent's final status once the sim has ended the run
FINALS_WAIT_S = 15.0
#: wall seconds to wait for the children to finish after the sim's end of run
EXIT_GRACE_S = 15.0
#: written to the output directory once an external tap listens (compose healthcheck)
READY_FILE = "tap.ready"
#: how far the sim and agent processes lower their CPU priority (nice) below this one's,
#: which hosts the router and the tap. With the cores saturated (1,000 robots on 2 cores)
#: the router's receiving threads, at the priority of 17 busy processes, went unscheduled
#: past the 1.5 s transport lease and zenoh dropped links whose data sat unread.
CHILD_NICE = 5


class RunError(RuntimeError):
    """The run failed: a process died, or the swarm never started or finished."""


@dataclass
class RunOptions:
    transport: str = "zenoh"  #: "zenoh" or "memory"
    connect: list[str] = field(default_factory=list)  #: existing router endpoints
    out_dir: Path = Path("runs/latest")
    swarm_id: str | None = None  #: default: a fresh random id, so runs never mix
    progress: bool = True
    #: start no processes: the sim and agents run elsewhere (compose, other hosts)
    external: bool = False
    #: record every message the tap sees into out_dir/run.mcap (swarm.recording)
    record: bool = True
    #: embedded router with access control and fresh per-run credentials
    secure: bool = False
    #: directory of <user>.json5 credential files for a secured router (with connect)
    credentials: Path | None = None
    #: robots per agent process (``python -m agents --ids``); None: :func:`hosts_per_process`
    hosts_per_process: int | None = None
    #: [%] state broadcasts each agent loses before the bus (``--loss``, fault injection)
    loss: float = 0.0
    #: [s, sim time] (from, until): lose them only then (``swarm bench chaos``)
    loss_window: tuple[float, float] | None = None


#: up to this many robots, one agent process per robot by default
ONE_PROCESS_EACH_MAX = 32
#: beyond it, the robots are spread over about this many agent processes
HOSTING_PROCESSES = 16


#: beyond this many robots, a neighbour-limited topology by default (:func:`fit_to_size`) ...
LARGE_SWARM = 30
#: ... of the k nearest robots ...
LARGE_NEIGHBOURS = 6
#: ... within this many formation spacings (UWB and comm range) ...
LARGE_RANGE = 4.0
#: ... with anchors added on a grid of this many spacings (>= 3 anchors within range)
LARGE_ANCHOR_PITCH = 3.0


def fit_to_size(scenario: Scenario, *, announce: bool = False) -> Scenario:
    """A resized scenario of more than :data:`LARGE_SWARM` robots that sets no neighbour
    limit gets one (:func:`protocol.scenario.limit_neighbourhood`): every robot ranging
    every other within 30 m is O(N²) per frame. Smaller ones are returned as they are."""
    if scenario.robots <= LARGE_SWARM or scenario.control.max_neighbours:
        return scenario
    pitch = scenario.formation.spacing_m
    before = len(scenario.arena.anchors)
    sc = limit_neighbourhood(
        scenario, LARGE_NEIGHBOURS, LARGE_RANGE * pitch, LARGE_ANCHOR_PITCH * pitch
    )
    if announce:
        print(
            f"swarm: {sc.robots} robots: N_i(t) limited to the {LARGE_NEIGHBOURS} nearest "
            f"(control.max_neighbours), UWB and comm range to {sc.uwb.max_range_m:g} m, "
            f"{len(sc.arena.anchors) - before} anchors added on a "
            f"{LARGE_ANCHOR_PITCH * pitch:g} m grid; set control.max_neighbours in a "
            "scenario file to choose",
            file=sys.stderr,
        )
    return sc


def _remove_stale_replay(out_dir: Path) -> None:
    """Remove the summary ``swarm replay`` made of an earlier run's recording here (and its
    directory, if nothing else is in it): it would stand beside this run's summary."""
    replay = out_dir / REPLAY_DIR
    with contextlib.suppress(FileNotFoundError, NotADirectoryError):
        (replay / SUMMARY_FILE).unlink()
    with contextlib.suppress(OSError):  # not there, not empty, or not a directory
        replay.rmdir()


def hosts_per_process(robots: int, requested: int | None = None) -> int:
    """Robots per agent process: ``requested``, else 1 up to :data:`ONE_PROCESS_EACH_MAX`
    robots and then enough to keep about :data:`HOSTING_PROCESSES` processes (an agent
    process costs ~40 MB and a zenoh session; a hosted robot, well under 1 MB)."""
    if requested is not None:
        return requested
    if robots <= ONE_PROCESS_EACH_MAX:
        return 1
    return -(-robots // HOSTING_PROCESSES)


def agent_groups(robots: int, per_process: int) -> list[list[int]]:
    """Robot ids 0..robots-1 in consecutive groups of ``per_process``."""
    ids = list(range(robots))
    return [ids[k : k + per_process] for k in range(0, robots, per_process)]


class Progress:
    """A one-line progress display on stderr (a bar on a terminal, 10% steps otherwise)."""

    def __init__(self, total: int, period_s: float, enabled: bool = True) -> None:
        self.total, self.period_s, self.enabled = total, period_s, enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self._last_draw = 0.0
        self._last_decile = -1

    def update(self, frame: int) -> None:
        if not self.enabled:
            return
        done = frame + 1
        now = time.monotonic()
        elapsed = max(now - self.t0, 1e-9)
        speed = done * self.period_s / elapsed
        if self.tty:
            if now - self._last_draw < 0.1 and done < self.total:
                return
            self._last_draw = now
            width = 30
            fill = int(width * done / self.total)
            sys.stderr.write(
                f"\r[{'#' * fill}{'.' * (width - fill)}] {100 * done / self.total:5.1f}% "
                f"frame {done}/{self.total}  t={done * self.period_s:6.1f} s  "
                f"{speed:5.1f}x real time"
            )
            if done >= self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        else:
            decile = 10 * done // self.total
            if decile != self._last_decile:
                self._last_decile = decile
                print(
                    f"progress: {10 * decile:3d}% frame {done}/{self.total} "
                    f"({speed:.1f}x real time)",
                    file=sys.stderr,
                    flush=True,
                )


async def run_swarm(scenario: Scenario, opts: RunOptions) -> Summary:
    """Run the scenario to the end and return its summary (see :mod:`swarm.report`)."""
    summary, _ = await run_swarm_tap(scenario, opts)
    return summary


async def run_swarm_tap(scenario: Scenario, opts: RunOptions) -> tuple[Summary, Tap]:
    """:func:`run_swarm`, also returning the tap (its time series feed the pictures)."""
    keys = Keys(opts.swarm_id or f"run-{secrets.token_hex(4)}")
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    # Every process of the run reads this one resolved scenario.
    (opts.out_dir / "scenario.json").write_bytes(encode_scenario(scenario))
    # The swarm process's CPU over the run (on the memory transport, the whole run's).
    tap = Tap(keys, scenario.robots, scenario.frames, cpu=time.process_time)
    if scenario.clock.mode == "realtime":
        tap.defer_s = REALTIME_DEFER_PERIODS * scenario.period_s
    progress = Progress(scenario.frames, scenario.period_s, opts.progress)
    tap.on_truth = progress.update
    recorder = Recorder(opts.out_dir / RECORDING, scenario) if opts.record else None
    if recorder is not None:
        tap.on_sample = recorder.record
    elif (opts.out_dir / RECORDING).exists():
        # An earlier run's, beside this run's summary: `swarm replay` would reproduce that
        # one. The directory holds one run's files, as summary.json is overwritten too.
        (opts.out_dir / RECORDING).unlink()
        print(
            f"swarm: removed {opts.out_dir / RECORDING}, an earlier run's recording "
            "(this run is not recorded)",
            file=sys.stderr,
        )
    _remove_stale_replay(opts.out_dir)
    facts: dict[str, Any] | None = None  # written only for a run that finished
    try:
        summary = await _run(scenario, opts, keys, tap)
        facts = {
            "swarm_id": keys.swarm_id,
            "transport": opts.transport,
            "wall_s": summary.totals.wall_s,
            "swarm_cpu_s": summary.totals.swarm_cpu_s,
            "process_exit_codes": summary.process_exit_codes,
            "tap_overflowed": summary.totals.tap_overflowed,
        }
    finally:
        if recorder is not None:
            recorder.close(facts)
            if recorder.error is not None:
                print(
                    f"swarm: the recording {recorder.path} is incomplete: {recorder.error}",
                    file=sys.stderr,
                )
    return summary, tap


async def _run(scenario: Scenario, opts: RunOptions, keys: Keys, tap: Tap) -> Summary:
    started = time.monotonic()
    exit_codes: dict[str, int | None] = {}
    peak_rss: dict[str, float] = {}
    if opts.transport == "memory":
        await _run_memory(scenario, keys, tap, opts)
    elif opts.transport == "zenoh" and opts.external:
        await _run_external(scenario, keys, tap, opts)
    elif opts.transport == "zenoh":
        await _run_zenoh(scenario, keys, tap, opts, exit_codes, peak_rss)
    else:
        raise RunError(f"unknown transport {opts.transport!r} (zenoh or memory)")
    summary = build_summary(
        scenario, tap, transport=opts.transport, wall_s=time.monotonic() - started
    )
    return msgspec.structs.replace(
        summary, swarm_id=keys.swarm_id, process_exit_codes=exit_codes, process_peak_rss_mb=peak_rss
    )


async def _await_finals(tap: Tap, timeout: float) -> None:
    try:  # asyncio.timeout: wait_for can swallow a cancel (sim.clock.WallTime)
        async with asyncio.timeout(timeout):
            await tap.finals.wait()
    except TimeoutError:
        missing = [i for i in range(tap.n) if not (i in tap.status and tap.status[i].final)]
        last = {i: tap.status[i].frame for i in missing if i in tap.status}
        raise RunError(
            f"the run ended but robots {missing} sent no final status within {timeout:.0f} s "
            f"(sim report {'received' if tap.report else 'missing'}; "
            f"last status frame per robot {last})"
        ) from None


async def _run_memory(scenario: Scenario, keys: Keys, tap: Tap, opts: RunOptions) -> None:
    hub = MemoryHub()
    buses: list[Bus] = [hub.bus() for _ in range(scenario.robots + 2)]
    tap_task = tap.subscribe(buses[0])
    agents = [
        asyncio.create_task(
            run_agent(
                buses[i + 2], scenario, keys, i, loss=opts.loss / 100, loss_window=opts.loss_window
            )
        )
        for i in range(scenario.robots)
    ]
    sim = asyncio.create_task(run_sim(buses[1], scenario, keys))
    try:
        await sim
        await asyncio.gather(*agents)
        await _await_finals(tap, FINALS_WAIT_S)
    finally:
        await _cancel(sim, *agents, tap_task)
        for bus in buses:
            await bus.close()


@dataclass
class _Child:
    name: str
    proc: asyncio.subprocess.Process


async def _spawn(name: str, *args: str, config: Path | None = None) -> _Child:
    # The child ends with this process (and only a child of a launcher does so).
    env = {**os.environ, PARENT_ENV: str(os.getpid()), NICE_ENV: str(CHILD_NICE)}
    env.pop(CONFIG_ENV, None)
    if config is not None:
        env[CONFIG_ENV] = str(config)
    # -P: the children import the installed packages, never a sim/ or agents/ folder that
    # happens to be in the user's working directory (python -m puts it first otherwise).
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-P", *args, stdin=asyncio.subprocess.DEVNULL, env=env
    )
    return _Child(name, proc)


def _credential(creds: Path | None, user: str) -> Path | None:
    if creds is None:
        return None
    path = creds / f"{user}.json5"
    if not path.is_file():
        raise RunError(f"no credentials for {user}: {path} is missing")
    return path


async def _end_children(children: list[_Child], grace: float = 5.0) -> None:
    """SIGTERM every child still running, then SIGKILL what is left after ``grace``."""
    running = [c for c in children if c.proc.returncode is None]
    for c in running:
        with contextlib.suppress(ProcessLookupError):
            c.proc.send_signal(signal.SIGTERM)
    if not running:
        return
    _, pending = await asyncio.wait(
        [asyncio.create_task(c.proc.wait()) for c in running], timeout=grace
    )
    for c in running:
        if c.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                c.proc.kill()
    for task in pending:
        with contextlib.suppress(Exception):
            await task


#: exit codes of a process stopped by Ctrl-C (our handler's, or the signal's own)
INTERRUPTED_CODES = (130, -signal.SIGINT)


async def _report_exit(child: _Child) -> int:
    """Wait for an agent; say so if it dies early (the sim counts the robot as lost).

    Not for Ctrl-C: the terminal interrupts every process of the group at once, and one
    line from the launcher says so."""
    code = await child.proc.wait()
    if code != 0 and code not in INTERRUPTED_CODES:
        lost = "its robots are" if child.name.startswith("agents ") else "its robot is"
        print(f"\nswarm: {child.name} exited with code {code}; {lost} lost", file=sys.stderr)
    return code


@contextlib.asynccontextmanager
async def _tapped(tap: Tap, open_bus: Awaitable[ZenohBus]) -> AsyncIterator[ZenohBus]:
    """A zenoh bus with the tap consuming from it; both released on every exit path."""
    bus = await open_bus
    tap_task: asyncio.Task[None] | None = None
    try:
        tap_task = tap.subscribe(bus)
        yield bus
    finally:
        if tap_task is not None:
            await _cancel(tap_task)
        await bus.close()


async def _cancel(*tasks: asyncio.Future[Any]) -> None:
    """Cancel tasks and wait for them to finish (so none is left pending)."""
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


async def _open_router(
    scenario: Scenario, opts: RunOptions, stack: contextlib.AsyncExitStack
) -> tuple[list[str], Path | None]:
    """Start the embedded router (secured if asked); return its endpoints and the
    credentials directory its clients use (None when unsecured)."""
    endpoints = [free_endpoint()]
    if not opts.secure:
        return endpoints, None
    secure_dir = opts.out_dir / "secure"
    creds = secure_dir / "secrets"
    write_credentials(creds, scenario.robots)
    config = secure_dir / "router.json5"
    conf = router_config(scenario.robots)
    conf["listen"]["endpoints"] = endpoints
    config.write_text(render_json5(conf, "swarm run --secure: this run only"))
    router = await ZenohBus.open("router", listen=endpoints, config_file=config)
    stack.push_async_callback(router.close)
    return endpoints, creds


def _peak_rss_mb(pid: int) -> float | None:
    """The process's peak resident set (VmHWM) [MB], or None off Linux or once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def _read_rss(children: list[_Child], peaks: dict[str, float]) -> None:
    for c in children:
        mb = _peak_rss_mb(c.proc.pid)
        if mb is not None:
            peaks[c.name] = round(max(mb, peaks.get(c.name, 0.0)), 1)


async def _sample_rss(children: list[_Child], peaks: dict[str, float], every_s: float) -> None:
    """Keep every child's peak RSS up to date (read again once the finals are in)."""
    while True:
        _read_rss(children, peaks)
        await asyncio.sleep(every_s)


async def _run_zenoh(
    scenario: Scenario,
    keys: Keys,
    tap: Tap,
    opts: RunOptions,
    exit_codes: dict[str, int | None],
    peak_rss: dict[str, float],
) -> None:
    children: list[_Child] = []
    waits: list[asyncio.Future[Any]] = []
    async with contextlib.AsyncExitStack() as stack:
        creds = opts.credentials
        if opts.connect:
            endpoints = list(opts.connect)
            opening = ZenohBus.open(
                "client", connect=endpoints, config_file=_credential(creds, "tap")
            )
        else:
            endpoints, creds = await _open_router(scenario, opts, stack)
            # Secured: the tap is a client with the tap's rights, like any other service.
            opening = (
                ZenohBus.open("client", connect=endpoints, config_file=_credential(creds, "tap"))
                if creds is not None
                else ZenohBus.open("router", listen=endpoints)
            )
        common = ["--scenario", str(opts.out_dir / "scenario.json"), "--swarm-id", keys.swarm_id]
        for ep in endpoints:
            common += ["--connect", ep]
        await stack.enter_async_context(_tapped(tap, opening))
        try:
            children.append(
                await _spawn("sim", "-m", "sim", *common, config=_credential(creds, "sim"))
            )
            # Secured: one process per robot, each with its own credentials.
            per = (
                1
                if creds is not None
                else hosts_per_process(scenario.robots, opts.hosts_per_process)
            )
            for group in agent_groups(scenario.robots, per):
                if len(group) == 1:
                    name, who = f"agent {group[0]}", ["--id", str(group[0])]
                else:
                    name, who = (
                        f"agents {group[0]}-{group[-1]}",
                        ["--ids", f"{group[0]}-{group[-1]}"],
                    )
                if opts.loss:
                    who += ["--loss", repr(opts.loss)]
                if opts.loss and opts.loss_window:
                    who += ["--loss-window", "{!r}:{!r}".format(*opts.loss_window)]
                children.append(
                    await _spawn(
                        name,
                        "-m",
                        "agents",
                        *who,
                        *common,
                        config=_credential(creds, f"robot{group[0]}") if len(group) == 1 else None,
                    )
                )
            sim, agents = children[0], children[1:]
            watchers = [asyncio.create_task(_report_exit(c)) for c in agents]
            sim_exit = asyncio.create_task(sim.proc.wait())
            finals = asyncio.create_task(tap.finals.wait())
            rss = asyncio.create_task(_sample_rss(children, peak_rss, 0.5))
            waits = [*watchers, sim_exit, finals, rss]
            await asyncio.wait({sim_exit, finals}, return_when=asyncio.FIRST_COMPLETED)
            if sim_exit.done() and sim_exit.result() in INTERRUPTED_CODES:
                # Ctrl-C reached the whole group and the sim ended before this process
                # noticed its own: the run was interrupted, not failed.
                raise KeyboardInterrupt
            if sim_exit.done() and sim_exit.result() != 0:
                raise RunError(f"the sim exited with code {sim_exit.result()}")
            if not finals.done():
                # Hosting processes of a large swarm may still be draining frames.
                await _await_finals(tap, FINALS_WAIT_S + 0.05 * scenario.robots)
            rss.cancel()
            _read_rss(children, peak_rss)
            # The run is over: every child should now exit by itself.
            await asyncio.wait([sim_exit, *watchers], timeout=EXIT_GRACE_S)
            exit_codes.update({c.name: c.proc.returncode for c in children})
        finally:
            await _cancel(*waits)  # first: children we end here are not "lost robots"
            await _end_children(children)


async def _run_external(scenario: Scenario, keys: Keys, tap: Tap, opts: RunOptions) -> None:
    """Observe a swarm whose processes run elsewhere; fail if it never starts or stalls."""
    if not opts.connect:
        raise RunError("--external needs --connect ENDPOINT of the swarm's router")
    tap_config = _credential(opts.credentials, "tap")
    ready = opts.out_dir / READY_FILE
    ready.unlink(missing_ok=True)
    try:
        async with _tapped(
            tap, ZenohBus.open("client", connect=opts.connect, config_file=tap_config)
        ):
            ready.touch()  # the compose healthcheck: subscribed, the sim may start
            print(
                f"swarm: waiting for swarm id {keys.swarm_id!r} on {', '.join(opts.connect)}",
                file=sys.stderr,
                flush=True,
            )
            start_wait = scenario.clock.start_timeout_s + 30.0
            try:
                async with asyncio.timeout(start_wait):
                    await tap.started.wait()
            except TimeoutError:
                raise RunError(
                    f"no sim started swarm {keys.swarm_id!r} within {start_wait:.0f} s"
                ) from None
            why = digest_mismatch(scenario, *tap.started_scenario)
            if why is not None:
                raise RunError(why)
            if tap.started_frames != scenario.frames:
                raise RunError(
                    f"the sim runs {tap.started_frames} frames but this scenario has "
                    f"{scenario.frames}: give `swarm run` the sim's scenario"
                )
            stall = scenario.clock.deadline_s * 2 + 10.0
            while not tap.ended.is_set():
                seen = tap.frames_seen
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(stall):
                        await tap.ended.wait()
                if not tap.ended.is_set() and tap.frames_seen == seen:
                    raise RunError(f"the swarm went silent for {stall:.0f} s")
            await _await_finals(tap, 10.0)
    finally:
        ready.unlink(missing_ok=True)  # a later run's healthcheck must not see this one's
