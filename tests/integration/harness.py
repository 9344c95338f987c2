"""Helpers for tests that run the real thing: `swarm run` as a process over zenoh."""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from swarm.summary import Summary, read_summary

SWARM = [sys.executable, "-m", "swarm"]  # as the console script
#: set (as .ci/run does), a missing compiled core fails the tests that need it, not skips
REQUIRE_ENV = "SWARM_REQUIRE_COMPILED"


def new_swarm_id() -> str:
    """A key-space id that also marks every process of the run in its command line."""
    return f"it-{secrets.token_hex(4)}"


def processes_with(marker: str) -> list[tuple[int, str]]:
    """(pid, command line) of every live process whose argv contains ``marker``."""
    found = []
    me = os.getpid()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            raw = (entry / "cmdline").read_bytes()
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if stat.split(") ", 1)[-1].startswith("Z"):
            continue  # a zombie has exited; its parent just has not reaped it yet
        argv = raw.decode(errors="replace").split("\0")
        if marker in argv:
            found.append((int(entry.name), " ".join(argv).strip()))
    return found


def running(pid: int) -> bool:
    """Whether process ``pid`` exists and has not exited (a zombie has)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return not stat.split(") ", 1)[-1].startswith("Z")


def wait_until(pred: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def run_swarm(
    out: Path, *args: str, timeout: float = 180, env: dict[str, str] | None = None
) -> Summary:
    """Run ``swarm run ... --out out`` to completion (in ``env`` if given); return
    summary.json (checked against its schema on the way in)."""
    proc = subprocess.run(
        [*SWARM, "run", *args, "--quiet", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
        env=env,
    )
    assert proc.returncode == 0, f"swarm run failed ({proc.returncode}):\n{proc.stderr}"
    assert "state messages" in proc.stdout  # the table was printed
    return read_summary(out / "summary.json")


def start_run(out: Path, swarm_id: str, *args: str) -> subprocess.Popen[str]:
    """Start ``swarm run ARGS`` in the background, with its output captured."""
    return subprocess.Popen(
        [*SWARM, "run", *args, "--swarm-id", swarm_id, "--out", str(out)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_progress(proc: subprocess.Popen[str], percent: int) -> None:
    """Read the run's stderr until its progress line for ``percent`` (not a terminal:
    one line per 10% of the frames)."""
    assert proc.stderr is not None
    for line in proc.stderr:
        if line.startswith(f"progress: {percent:3d}%"):
            return
    raise AssertionError(f"the run ended before {percent}% (exit code {proc.wait()})")


def kill_agent(swarm_id: str, robot: int) -> None:
    """SIGKILL robot ``robot``'s agent process."""
    pids = [pid for pid, cmd in processes_with(swarm_id) if f" --id {robot} " in cmd + " "]
    assert len(pids) == 1, pids
    os.kill(pids[0], signal.SIGKILL)


def stop(proc: subprocess.Popen[str]) -> None:
    """Kill a process if it still runs and reap it (closing its pipes)."""
    proc.kill()
    proc.communicate()


def kill_robot_mid_run(out: Path, robot: int, duration_s: float) -> tuple[Summary, str]:
    """A realtime `swarm run circle` whose robot ``robot`` is SIGKILLed at 20% of the run.

    Returns the summary and the run's stderr; asserts the run itself still succeeded and
    left no process behind.
    """
    sid = new_swarm_id()
    proc = start_run(out, sid, "circle", "--duration", str(duration_s), "--clock", "realtime")
    try:
        wait_progress(proc, 20)
        kill_agent(sid, robot)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert processes_with(sid) == []
        return read_summary(out / "summary.json"), err
    finally:
        stop(proc)
