"""Running one bus participant as a process: signals, parent watch, clean exit.

Shared by ``python -m sim`` and ``python -m agents`` (which may not import each other).
Every exit path closes the bus: a zenoh session left open hangs the process at exit
(docs/design.md, "Zenoh facts").

A child of ``swarm run`` ends itself when its launcher dies (its parent pid changes), so no
orphan survives ``kill -9`` of ``swarm run``. Only such children watch their parent: the
launcher sets ``SWARM_PARENT_PID`` to its own pid in their environment. A process started
any other way (nohup, ssh, systemd, compose, a script that exits) lives on its own.

:func:`single_thread_blas` runs first in every entry point we start, before numpy loads:
one robot's linear algebra is a few 6x6 matrices, and a BLAS pool per process spins on
every core (at 30 robots it cost 7x the CPU of the control itself).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import os
import re
import signal
import sys
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any

from protocol.bus import Bus, BusError
from protocol.exitcode import ExitCode
from protocol.keys import validate_swarm_id

__all__ = [
    "BLAS_THREAD_VARIABLES",
    "CONFIG_ENV",
    "GC_YOUNG_THRESHOLD",
    "NICE_ENV",
    "PARENT_ENV",
    "add_bus_arguments",
    "config_file",
    "endpoint",
    "loss_percent",
    "run_participant",
    "settle_gc",
    "single_thread_blas",
    "swarm_id",
    "watched_parent",
    "yield_cpu",
]

#: environment variable: the pid of the launcher a process must not outlive
PARENT_ENV = "SWARM_PARENT_PID"
#: environment variable: default of --zenoh-config (credentials, TLS)
CONFIG_ENV = "SWARM_ZENOH_CONFIG"
#: environment variable: how much a launcher's child lowers its CPU priority (``nice``)
NICE_ENV = "SWARM_NICE"

#: environment variables read by the BLAS / OpenMP libraries numpy and scipy may load
BLAS_THREAD_VARIABLES = (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


def single_thread_blas() -> None:
    """One BLAS thread in this process (and the children it starts).

    Sets :data:`BLAS_THREAD_VARIABLES` to 1, which the libraries read when they load; if
    numpy is already loaded, also limits its pools now with threadpoolctl.
    """
    for name in BLAS_THREAD_VARIABLES:
        os.environ[name] = "1"
    if "numpy" in sys.modules:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)


#: allocations between two collections of the youngest generation (CPython's default: 700)
GC_YOUNG_THRESHOLD = 10_000


def settle_gc() -> None:
    """Once start-up is done: freeze what it built and collect young objects less often.

    Notes
    -----
    Reference counting frees nearly everything a frame allocates; the cyclic collector
    only adds pauses, which grew with what a process holds: in an agent process of 63
    robots (``swarm run --robots 1000``) a full collection took 80 ms of CPU and the
    collector 7 % of the process's CPU. :func:`gc.freeze` takes the modules, scenario and
    other start-up objects out of every later collection, and a young generation of
    :data:`GC_YOUNG_THRESHOLD` allocations lets a frame's short-lived containers die
    before the collector ever looks at them. Cycles are still collected.
    """
    gc.collect()
    gc.freeze()
    _, older, oldest = gc.get_threshold()
    gc.set_threshold(GC_YOUNG_THRESHOLD, older, oldest)


def yield_cpu() -> None:
    """Lower this process's CPU priority by ``$SWARM_NICE`` (set by the launcher), once,
    before any thread starts: on Linux the nice value is per thread and threads inherit
    it, so zenoh's threads, started later, run at the same priority.
    """
    value = os.environ.get(NICE_ENV, "")
    if value.isdigit() and int(value) > 0:
        with contextlib.suppress(OSError):
            os.nice(int(value))


#: zenoh's link protocols (an endpoint is ``<protocol>/<address>[?<metadata>][#<config>]``)
ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|serial|vsock)/[^/\s].*")


def endpoint(text: str) -> str:
    """An argparse type: a zenoh endpoint such as ``tcp/127.0.0.1:7447``, or a one-line
    usage error (exit 2) naming the expected form."""
    if not ENDPOINT.fullmatch(text):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a zenoh endpoint: expected <protocol>/<address>, "
            "e.g. tcp/127.0.0.1:7447 or tls/router:7447"
        )
    return text


def loss_percent(text: str) -> float:
    """An argparse type: a loss rate in percent, 0 to 100 (``--loss 30``)."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 100.0:
        raise argparse.ArgumentTypeError(f"expected a percentage from 0 to 100, got {text!r}")
    return value


def swarm_id(text: str) -> str:
    """An argparse type: a swarm id, one safe key chunk (`protocol.keys.validate_swarm_id`)."""
    try:
        return validate_swarm_id(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def config_file(text: str) -> str:
    """An argparse type: a zenoh config file that exists (else a usage error, not a bus one)."""
    if not os.path.isfile(text):
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return text


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The transport options every participant process takes."""
    parser.add_argument(
        "--connect",
        metavar="ENDPOINT",
        type=endpoint,
        action="append",
        required=True,
        help="zenoh endpoint of the router to join, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--mode",
        choices=["client", "peer"],
        default="client",
        help="zenoh session mode (default: client of the router)",
    )
    parser.add_argument(
        "--swarm-id",
        type=swarm_id,
        default="default",
        help="swarm id: the <swarm-id> chunk of every key",
    )
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        type=config_file,
        default=os.environ.get(CONFIG_ENV),
        help="zenoh config file (json5) with this process's credentials and TLS files, "
        f"e.g. one written by `swarm secure credentials` (default: ${CONFIG_ENV}); a file, "
        "so that no password shows on a command line",
    )


def watched_parent() -> int | None:
    """The launcher's pid if this process is its child (``SWARM_PARENT_PID``), else None.

    Also when no process of that pid is left: the launcher died while this process was
    still starting (importing, or waiting for the router the launcher ran), and watching
    it ends at once. Before, such a child waited out its router's connect timeout (10 s).
    """
    value = os.environ.get(PARENT_ENV, "")
    if not value.isdigit():
        return None
    pid = int(value)
    return pid if pid == os.getppid() or _gone(pid) else None


def _gone(pid: int) -> bool:
    """Whether no live process has this pid: none, or a zombie (killed, not yet reaped by
    its own parent; ``kill(pid, 0)`` still finds it)."""
    if os.path.exists("/proc/self/stat"):
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(") ", 1)[-1].startswith(("Z", "X"))
        except FileNotFoundError:
            return True
    try:  # no /proc: ask the kernel (a zombie counts as alive there)
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # another user's
        return False
    return False


async def _watch_parent(parent: int | None) -> None:
    if parent is None:
        await asyncio.Event().wait()  # nobody to watch: live until the work ends
    while os.getppid() == parent:
        await asyncio.sleep(0.5)


async def _cancel_surely(work: asyncio.Future[Any]) -> None:
    """Cancel ``work`` and wait for it, cancelling again while it runs: on Python 3.11 an
    ``asyncio.wait_for`` whose inner wait completes in the same loop turn as the cancel
    swallows it (measured: a lockstep sim ignored SIGINT until it was SIGKILLed). The sim
    and agents now wait with ``asyncio.timeout``; this stays the net for any await that
    swallows a cancel."""
    while not work.done():
        work.cancel()
        await asyncio.wait({work}, timeout=0.1)
    with contextlib.suppress(asyncio.CancelledError, Exception):
        work.result()


async def _serve(
    open_bus: Callable[[], Awaitable[Bus]], main: Callable[[Bus], Coroutine[Any, Any, int]]
) -> int:
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None
    stop: dict[str, str] = {}

    def on_signal(name: str) -> None:
        # Ctrl-C reaches every process of the group, and the launcher then sends SIGTERM:
        # a second cancel would interrupt the bus's close and print a traceback.
        if stop:
            return
        stop["why"] = name
        task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal, sig.name)
    parent = asyncio.create_task(_watch_parent(watched_parent()))
    bus: Bus | None = None
    work: asyncio.Task[int] | None = None
    opening: asyncio.Future[Any] | None = None
    try:
        # The parent may go while the session still waits for its router (which the
        # parent ran): the open is raced against it too.
        opening = asyncio.ensure_future(open_bus())
        await asyncio.wait({opening, parent}, return_when=asyncio.FIRST_COMPLETED)
        if opening.done():
            bus = opening.result()
            work = asyncio.create_task(main(bus))
            await asyncio.wait({work, parent}, return_when=asyncio.FIRST_COMPLETED)
            if work.done():
                return work.result()
        else:
            await _cancel_surely(opening)
        print("parent process is gone; exiting", file=sys.stderr)
        return ExitCode.FAILED
    except asyncio.CancelledError:
        return ExitCode.INTERRUPTED if stop else ExitCode.FAILED
    finally:
        parent.cancel()
        if bus is None and opening is not None:
            # A signal between the open's end and this task's turn: its session is ours.
            await _cancel_surely(opening)
            if not opening.cancelled() and opening.exception() is None:
                bus = opening.result()
        if work is not None:
            await _cancel_surely(work)
        if bus is not None:
            await bus.close()


def run_participant(
    open_bus: Callable[[], Awaitable[Bus]], main: Callable[[Bus], Coroutine[Any, Any, int]]
) -> int:
    """Run ``main(bus)`` to completion, Ctrl-C or SIGTERM; return the exit code."""
    try:
        return asyncio.run(_serve(open_bus, main))
    except BusError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BUS
