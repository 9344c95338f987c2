"""Helpers of the fault tests: a `swarm router` process, participants started by hand,
a liveliness observer that timestamps what the neighbours see."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from harness import SWARM, running, wait_until

from protocol.keys import Keys
from protocol.zenoh_bus import ZenohBus, free_endpoint

PY = sys.executable


def popen(*argv: str, new_session: bool = False) -> subprocess.Popen[str]:
    """A process with its output captured and no stdin."""
    return subprocess.Popen(
        list(argv),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=new_session,
    )


def end(proc: subprocess.Popen[str], sig: int = signal.SIGINT, grace: float = 15.0) -> str:
    """Signal ``proc``, SIGKILL it if it is still there after ``grace``; its stderr."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err or ""


@contextlib.contextmanager
def router(endpoint: str | None = None) -> Iterator[str]:
    """A `swarm router` on a free loopback port for the duration; its endpoint."""
    ep = endpoint or free_endpoint()
    proc = popen(*SWARM, "router", "--listen", ep)
    try:
        wait_until(lambda: listening(ep), 30, f"the router on {ep}")
        yield ep
    finally:
        # A router starting up may ignore SIGINT for a while: SIGKILL after the grace.
        end(proc, grace=10.0)
        wait_until(lambda: not running(proc.pid), 10, "the router to stop")


def listening(ep: str) -> bool:
    """Whether something accepts TCP connections on endpoint ``tcp/host:port``."""
    import socket

    host, port = ep.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex((host, int(port))) == 0


def agent(ep: str, sid: str, robot: int, scenario: str | Path = "circle") -> list[str]:
    """The command line of one agent process."""
    return [
        PY, "-m", "agents", "--id", str(robot), "--scenario", str(scenario),
        "--connect", ep, "--swarm-id", sid,
    ]  # fmt: skip


def realtime_run(ep: str, sid: str, out: Path, duration_s: float) -> list[str]:
    """The command line of `swarm run circle` on the realtime clock through router ``ep``."""
    return [
        *SWARM, "run", "circle", "--clock", "realtime", "--duration", f"{duration_s:g}",
        "--connect", ep, "--swarm-id", sid, "--out", str(out),
    ]  # fmt: skip


def sim(ep: str, sid: str, scenario: str | Path = "circle", *extra: str) -> list[str]:
    """The command line of the sim process."""
    return [
        PY, "-m", "sim", "--scenario", str(scenario), "--connect", ep, "--swarm-id", sid,
        *extra,
    ]  # fmt: skip


class Observer:
    """A zenoh client in a thread of the test that timestamps liveliness changes of the
    robots' tokens (what every neighbour's watch sees, through the same router)."""

    def __init__(self, ep: str, sid: str) -> None:
        self.keys = Keys(sid)
        self.events: list[tuple[float, str, bool]] = []  # (monotonic, key, alive)
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run(ep)), daemon=True)

    def __enter__(self) -> Observer:
        self._thread.start()
        assert self._ready.wait(30), "the observer did not connect"
        return self

    def __exit__(self, *exc: object) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(15)

    async def _run(self, ep: str) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        bus = await ZenohBus.open("client", connect=[ep])
        try:
            watch = bus.watch_liveliness(self.keys.alive())
            self._ready.set()

            async def record() -> None:
                async for ev in watch:
                    self.events.append((time.monotonic(), ev.key, ev.alive))

            task = asyncio.create_task(record())
            await self._stop.wait()
            task.cancel()
        finally:
            await bus.close()

    def alive(self, robot: int) -> bool:
        """Whether robot ``robot``'s token is up, by the latest event."""
        key = self.keys.alive(robot)
        state = [a for _, k, a in self.events if k == key]
        return bool(state) and state[-1]

    def lost_after(self, robot: int, t0: float) -> float | None:
        """Seconds from ``t0`` to the first disappearance of ``robot``'s token after it."""
        key = self.keys.alive(robot)
        for t, k, a in list(self.events):
            if k == key and not a and t >= t0:
                return t - t0
        return None


def pid_of(marker: str, needle: str) -> int:
    """The pid of the one process whose command line holds ``marker`` and ``needle``."""
    from harness import processes_with

    pids = [pid for pid, cmd in processes_with(marker) if needle in cmd + " "]
    assert len(pids) == 1, pids
    return pids[0]


def signal_pid(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, sig)
