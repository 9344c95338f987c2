"""Processes live on their own unless a launcher asks them to end with it.

A script that starts a router (or a sim, an agent) in the background and exits, as nohup,
ssh or systemd do, leaves it running. Only a process whose ``SWARM_PARENT_PID`` names its
parent, as `swarm run` sets it for its children, ends when that parent goes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from harness import SWARM, running, wait_until

from protocol.exitcode import ExitCode
from protocol.runtime import PARENT_ENV
from protocol.zenoh_bus import free_endpoint


def test_only_a_watched_child_ends_with_its_parent(tmp_path: Path) -> None:
    router = " ".join([*SWARM, "router", "--listen"])
    free, watched = tmp_path / "free.log", tmp_path / "watched.log"
    script = (
        f"{router} {free_endpoint()} >{free} 2>&1 </dev/null & echo $!; "
        f"{PARENT_ENV}=$$ {router} {free_endpoint()} >{watched} 2>&1 </dev/null & echo $!; "
        "read _"
    )
    env = {k: v for k, v in os.environ.items() if k != PARENT_ENV}
    shell = subprocess.Popen(
        ["sh", "-c", script], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert shell.stdout is not None
    pids = [int(shell.stdout.readline()), int(shell.stdout.readline())]
    try:
        for log in (free, watched):
            # the shell makes the log files when it gets to them, not at once
            wait_until(
                lambda log=log: log.exists() and "listening" in log.read_text(), 20, log.name
            )
        shell.communicate("", timeout=10)  # the script ends
        wait_until(lambda: not running(pids[1]), 10, "the watched router to end")
        assert "parent process is gone" in watched.read_text()
        assert running(pids[0]), free.read_text()
    finally:
        _stop(pids)
        if shell.poll() is None:
            shell.kill()
            shell.communicate()


def _stop(pids: list[int]) -> None:
    """SIGINT, then SIGKILL what is still running after 10 s: never leave a router behind."""
    for pid in pids:
        if running(pid):
            os.kill(pid, signal.SIGINT)
    try:
        wait_until(lambda: not any(running(p) for p in pids), 10, "the routers to stop")
    finally:
        for pid in pids:
            if running(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_child_whose_launcher_died_while_it_started_ends_at_once() -> None:
    # The launcher killed while its children still imported or waited for its router:
    # they used to wait out the connect timeout (10 s) and fail on the bus (exit 4).
    gone = subprocess.Popen(["true"])
    gone.wait()  # reaped: no process has this pid now
    argv = ["-m", "agents", "--id", "1", "--scenario", "circle", "--connect", free_endpoint()]
    agent = subprocess.run(
        [sys.executable, *argv],
        env={**os.environ, PARENT_ENV: str(gone.pid)},
        capture_output=True,
        text=True,
        timeout=60,  # a hang guard
    )
    assert agent.returncode == ExitCode.FAILED, agent.stderr
    assert agent.stderr.strip().endswith("parent process is gone; exiting"), agent.stderr
