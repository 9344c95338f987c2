"""Every process we start runs numpy with one BLAS thread (issue 9), a launcher's
children run below the launcher's CPU priority (the router and the tap live there), and
the agents and the sim freeze their start-up objects out of the cyclic collector.

The check runs inside real child processes started through their entry points: the child
runs ``python -m agents`` / ``python -m sim`` (a missing scenario file makes it exit after
numpy has loaded) and reports ``threadpoolctl.threadpool_info()`` and its nice value at
exit.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from protocol.runtime import BLAS_THREAD_VARIABLES, GC_YOUNG_THRESHOLD, NICE_ENV

REPORT = """
import atexit, json, runpy, sys
def report():
    import gc, os, threadpoolctl
    print("POOLS=" + json.dumps(threadpoolctl.threadpool_info()), file=sys.stderr)
    print(f"NICE={os.nice(0)}", file=sys.stderr)
    print(f"GC={json.dumps([gc.get_threshold()[0], gc.get_freeze_count()])}", file=sys.stderr)
atexit.register(report)
module = sys.argv[1]
sys.argv = [module, *sys.argv[2:]]
runpy.run_module(module, run_name="__main__", alter_sys=True)
"""


def _report(*args: str, nice: int | None = None) -> tuple[list[dict], int, list[int]]:  # type: ignore[type-arg]
    """The child's BLAS pools, nice value and [young threshold, frozen objects] at exit."""
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    env.pop(NICE_ENV, None)
    if nice is not None:
        env[NICE_ENV] = str(nice)
    proc = subprocess.run(
        [sys.executable, "-c", REPORT, *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("POOLS=")]
    assert lines, proc.stderr
    pools: list[dict] = json.loads(lines[-1][len("POOLS=") :])  # type: ignore[type-arg]
    niced = [ln for ln in proc.stderr.splitlines() if ln.startswith("NICE=")]
    gc = [ln for ln in proc.stderr.splitlines() if ln.startswith("GC=")]
    return pools, int(niced[-1][len("NICE=") :]), json.loads(gc[-1][len("GC=") :])


BUS = ["--scenario", "/nonexistent/scenario.toml", "--connect", "tcp/127.0.0.1:9"]


@pytest.mark.parametrize(
    "entry",
    [["agents", "--id", "0", *BUS], ["agents", "--ids", "0-3", *BUS], ["sim", *BUS]],
    ids=["agent", "hosting agent", "sim"],
)
def test_child_processes_have_one_blas_thread(entry: list[str]) -> None:
    pools, _, _ = _report(*entry)
    blas = [p for p in pools if p["user_api"] == "blas"]
    assert blas, f"numpy's BLAS was not loaded in the child: {pools}"
    assert all(p["num_threads"] == 1 for p in pools), pools


def test_the_check_can_fail_a_plain_numpy_child_has_a_pool_per_core() -> None:
    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: every BLAS pool has one thread anyway")
    code = "import numpy, threadpoolctl, json; print(json.dumps(threadpoolctl.threadpool_info()))"
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert max(p["num_threads"] for p in json.loads(out.stdout)) > 1


@pytest.mark.parametrize(
    "entry", [["agents", "--ids", "0-3", *BUS], ["sim", *BUS]], ids=["agents", "sim"]
)
def test_a_launchers_child_lowers_its_priority_by_swarm_nice(entry: list[str]) -> None:
    ours = os.nice(0)
    _, plain, _ = _report(*entry)
    _, niced, _ = _report(*entry, nice=3)
    assert plain == ours
    assert niced == min(ours + 3, 19)


@pytest.mark.parametrize(
    "entry",
    [["agents", "--ids", "0-3"], ["sim"]],
    ids=["agents", "sim"],
)
def test_child_processes_settle_the_collector_after_start_up(
    entry: list[str], tmp_path: Path
) -> None:
    """With a scenario loaded (the built-in circle) the child freezes its start-up objects
    and raises the young generation's threshold before it opens the bus (which fails here
    at once: the zenoh config does not parse); without one it exits before and keeps
    CPython's defaults, so the check can fail."""
    bad = tmp_path / "bad.json5"
    bad.write_text("{")
    bus = ["--connect", "tcp/127.0.0.1:9", "--zenoh-config", str(bad)]
    _, _, (threshold, frozen) = _report(*entry, "--scenario", "circle", *bus)
    assert threshold == GC_YOUNG_THRESHOLD
    assert frozen > 10_000  # the modules, numpy, msgspec and zenoh's bindings
    _, _, (threshold, frozen) = _report(*entry, *BUS)
    assert (threshold, frozen) == (700, 0)
