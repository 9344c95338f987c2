"""Issue 11, item 6: the mistakes a new user makes are refused in one line.

A second agent with an id already alive, an agent or a tap whose scenario is not the
sim's, Ctrl-C: each ends with one clear line, no traceback, no noise about lost robots.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest
from faults_harness import Observer, agent, end, popen, router, sim
from harness import SWARM, new_swarm_id, processes_with, wait_until

from swarm import INTERRUPTED_LINE

NOISE = ("Traceback", "CancelledError", "exited with code", "lost at")


def test_a_second_agent_with_a_live_id_refuses_and_ctrl_c_ends_in_one_line(
    tmp_path: Path,
) -> None:
    sid = new_swarm_id()
    with router() as ep:
        # Its own session, as a terminal's process group: Ctrl-C reaches every process.
        run = popen(
            *SWARM, "run", "circle", "--duration", "3000", "--quiet", "--connect", ep,
            "--swarm-id", sid, "--out", str(tmp_path), new_session=True,
        )  # fmt: skip
        try:
            with Observer(ep, sid) as seen:
                wait_until(lambda: all(seen.alive(i) for i in range(4)), 60, "4 agents up")
            second = popen(*agent(ep, sid, 2))
            _, err = second.communicate(timeout=60)
            assert second.returncode == 2, err
            lines = err.strip().splitlines()
            assert len(lines) == 1 and "robot 2 is already running" in lines[0], err
            assert run.poll() is None  # the run goes on

            os.killpg(run.pid, signal.SIGINT)
            _, err = run.communicate(timeout=60)
            assert run.returncode == 130, err
            said = [line for line in err.splitlines() if line.strip()]
            assert said[-1] == INTERRUPTED_LINE, err
            assert len(said) == 2, err  # the banner and that line
            assert not any(n in err for n in NOISE), err
            wait_until(lambda: processes_with(sid) == [], 15, "every process to end")
        finally:
            end(run, signal.SIGKILL)


def test_agents_and_tap_refuse_a_sim_running_another_scenario(tmp_path: Path) -> None:
    sid = new_swarm_id()
    with router() as ep:
        tap = popen(
            *SWARM, "run", "circle", "--external", "--connect", ep, "--swarm-id", sid,
            "--quiet", "--out", str(tmp_path),
        )  # fmt: skip
        agents = [popen(*agent(ep, sid, i, "circle")) for i in range(4)]
        the_sim = None
        try:
            # As compose's healthcheck does: the sim starts once the tap listens.
            wait_until((tmp_path / "tap.ready").exists, 60, "the tap to listen")
            the_sim = popen(*sim(ep, sid, "sine"))
            for a in agents:
                _, err = a.communicate(timeout=90)
                assert a.returncode == 2, err
                lines = err.strip().splitlines()
                assert len(lines) == 1, err
                assert "scenario 'circle'" in lines[0] and "the sim's 'sine'" in lines[0], err
            _, err = tap.communicate(timeout=90)
            assert tap.returncode == 1, err
            assert "is not the sim's 'sine'" in err, err
            assert "Traceback" not in err
        finally:
            for p in (tap, *agents, the_sim):
                if p is not None:
                    end(p, signal.SIGKILL)


#: a module every process imports after its Ctrl-C guard and long before it serves
_GUARDED = "protocol.bus"


@pytest.mark.parametrize("program", ["sim", "agents", "swarm"])
def test_ctrl_c_while_a_process_still_imports_ends_it_without_a_traceback(
    program: str, tmp_path: Path
) -> None:
    # `-X importtime` names each module as its import ends: the signal comes while the
    # process is still importing (numpy, scipy and zenoh follow), where it once printed a
    # KeyboardInterrupt traceback (the sim's, in the test above, on a loaded machine).
    args = {
        "sim": sim("tcp/127.0.0.1:9", "unused"),
        "agents": agent("tcp/127.0.0.1:9", "unused", 1),
        "swarm": [
            *SWARM,
            "run",
            "--transport",
            "memory",
            "--duration",
            "30",
            "--quiet",
            "--no-record",
            "--out",
            str(tmp_path),
        ],
    }[program]
    proc = popen(sys.executable, "-X", "importtime", *args[1:])
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if line.startswith("import time:") and line.split("|")[-1].strip() == _GUARDED:
                proc.send_signal(signal.SIGINT)
                break
        else:
            pytest.fail(f"{program} never imported {_GUARDED}")
        _, err = proc.communicate(timeout=60)
    finally:
        end(proc, signal.SIGKILL)
    assert proc.returncode == 130, err
    said = [line for line in err.splitlines() if line.strip() and "import time:" not in line]
    assert not any(n in err for n in NOISE), err
    assert said == ([INTERRUPTED_LINE] if program == "swarm" else [])
