"""Helpers for tests that run the real thing: `swarm run` as a process over zenoh."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SWARM = [sys.executable, "-m", "swarm.cli"]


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


def wait_until(pred: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def run_swarm(out: Path, *args: str, timeout: float = 180) -> dict[str, Any]:
    """Run ``swarm run ... --out out`` to completion; return summary.json."""
    proc = subprocess.run(
        [*SWARM, "run", *args, "--quiet", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, f"swarm run failed ({proc.returncode}):\n{proc.stderr}"
    assert "state messages" in proc.stdout  # the table was printed
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return summary
