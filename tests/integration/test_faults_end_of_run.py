"""Issue 11, item 7: the end of the run is acknowledged, so every final status and the
sim's report reach the tap, every time, also on a loaded machine.

Root cause of the old, rare "robots [...] sent no final status": the end of the run was a
``put`` followed by ``close`` and a hope (a linger of 0.1 s, or 20 ms per hosted robot);
no process knew whether its last messages had been counted. Now the agents' final
statuses and the sim's report are requests the tap answers once it has counted them
(``protocol.handshake.deliver``, retried), and a process closes only after the answer.

6 short runs in a row, with two busy-looping processes loading both cores, must all
complete with every robot's final status and the sim's report (``SWARM_END_OF_RUN_RUNS``
asks for more: the suite keeps 6 to stay within its time budget; 10 took 29-34 s, 20 took
79 s).
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
from pathlib import Path

from protocol.scenario import load_scenario
from swarm.launcher import RunOptions, run_swarm

#: runs in a row (each 3-6 s on a loaded 2-core machine: tiny, but every process is real)
RUNS = int(os.environ.get("SWARM_END_OF_RUN_RUNS", "6"))


def _busy_loops(n: int) -> list[subprocess.Popen[bytes]]:
    return [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
        for _ in range(n)
    ]


def test_short_runs_under_cpu_load_all_deliver_their_finals(tmp_path: Path) -> None:
    sc = load_scenario("circle")
    sc = sc.with_overrides(duration_s=0.5, warmup_s=0.2)
    load = _busy_loops(2)
    failures: list[str] = []
    try:
        for k in range(RUNS):
            # Most runs host the 4 robots in one agent process (a burst of finals at once,
            # and two process starts a run instead of five); every fifth, one per robot
            # (the first and the last of 6).
            opts = RunOptions(
                out_dir=tmp_path / f"run{k}",
                progress=False,
                record=False,
                hosts_per_process=1 if k % 5 == 0 else 4,
            )
            try:
                s = asyncio.run(run_swarm(sc, opts))
            except Exception as exc:
                failures.append(f"run {k}: {type(exc).__name__}: {exc}")
                continue
            missing = [r.id for r in s.robots if not r.final_status]
            if missing or s.totals.sim_wall_s is None:  # no sim report
                failures.append(f"run {k}: no final status from {missing} / {s.totals}")
            codes = s.process_exit_codes or {}
            if any(code != 0 for code in codes.values()):
                failures.append(f"run {k}: exit codes {codes}")
    finally:
        for p in load:
            p.send_signal(signal.SIGKILL)
            p.wait()
    assert failures == [], "\n".join(failures)
