"""The compiled core (agents/accel.py) against the Python it is built from.

The agent processes a run starts import the build ``make`` made; with ``SWARM_PURE=1``
they run the sources; the same goes for the ``swarm`` process, where ``--transport
memory`` runs the robots. Lockstep runs of both must agree to the bit: every command and
state broadcast the robots sent (recorded in run.mcap, whose JSON keeps a float's every
bit), and so every sensor frame and truth frame the sim made of them, and the summary's
results. The summary alone would not show it: its errors are rounded.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import msgspec
import pytest
from harness import REQUIRE_ENV, run_swarm

from agents.accel import COMPILED, PURE_ENV, compiled_dir
from swarm.recording import read_recording
from swarm.step_bench import count_instructions

pytestmark = pytest.mark.integration


@pytest.fixture(autouse=True)
def _built() -> None:
    if compiled_dir() is None:
        why = "no compiled core for these sources (make builds it; it needs a C compiler)"
        if os.environ.get(REQUIRE_ENV):
            pytest.fail(f"{REQUIRE_ENV} is set and there is {why}")
        pytest.skip(why)


def _env(pure: bool) -> dict[str, str]:
    return {**os.environ, PURE_ENV: "1" if pure else ""}


#: summary fields that time the run rather than say what it did
_TIMING = re.compile(r"(_ms|_cpu_s|_wall_s|^wall_s|^rtf|_ms_per_frame|_max_s|_rss_mb)$")
_RUN_ID = re.compile(r"run-[0-9a-f]+")
#: the keys of what the robots computed, and of what the sim made of it
_OUTPUTS = ("/cmd", "/state", "/sensors", "/sim/truth")


def _results(x: Any) -> Any:
    """A summary without its timing fields, run id and which core ran."""
    if isinstance(x, dict):
        return {
            _RUN_ID.sub("run-X", k): _results(v)
            for k, v in x.items()
            if not _TIMING.search(k) and k not in ("swarm_id", "compiled_core")
        }
    if isinstance(x, list):
        return [_results(v) for v in x]
    return _RUN_ID.sub("run-X", x) if isinstance(x, str) else x


_WHERE = "import importlib, sys\nfor m in sys.argv[1:]: print(importlib.import_module(m).__file__)"


def _outputs(out: Path) -> dict[str, list[bytes]]:
    """Every recorded command, broadcast, sensor and truth frame, per key in order, as
    JSON bytes (equal bytes: equal bits; ``==`` on floats takes -0.0 for 0.0)."""
    by_key: dict[str, list[bytes]] = {}
    for m in read_recording(out / "run.mcap").messages():
        if m.key.endswith(_OUTPUTS):
            key = _RUN_ID.sub("run-X", m.key)
            by_key.setdefault(key, []).append(msgspec.json.encode(m.message))
    return by_key


def _imported_from(pure: bool) -> list[str]:
    """Where a new process imports each compiled module from."""
    out = subprocess.run(
        [sys.executable, "-c", _WHERE, *(f"agents.{m}" for m in COMPILED)],
        env=_env(pure),
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.split()


def test_a_new_process_imports_the_build_unless_told_to_run_pure() -> None:
    compiled = _imported_from(pure=False)
    assert len(compiled) == len(COMPILED)
    assert all(f.endswith(".so") and "swarm-accel" in f for f in compiled)
    assert all(f.endswith(".py") for f in _imported_from(pure=True))


@pytest.mark.parametrize(
    "args",
    [
        ("circle", "--duration", "20"),
        ("obstacle", "--duration", "20", "--seed", "3"),
        # Robots in the swarm process, which imports the build too: as exact, and faster.
        (
            "circle",
            "--robots",
            "12",
            "--duration",
            "10",
            "--localisation",
            "anchors",
            "--transport",
            "memory",
        ),
        ("circle", "--robots", "10", "--duration", "10", "--rule", "eq14", "--transport", "memory"),
        # Every other rule of the compiled trigger, and the periodic baseline.
        ("circle", "--duration", "20", "--rule", "paper", "--transport", "memory"),
        ("circle", "--duration", "20", "--rule", "dynamic", "--transport", "memory"),
        ("circle", "--duration", "20", "--trigger", "periodic", "--transport", "memory"),
    ],
    ids=["circle", "obstacle", "anchors-12", "eq14-10", "paper", "dynamic", "periodic"],
)
def test_compiled_and_pure_runs_agree_to_the_bit(tmp_path: Path, args: tuple[str, ...]) -> None:
    runs, outputs = {}, {}
    for pure in (False, True):
        s = run_swarm(tmp_path / str(pure), *args, env=_env(pure))
        # Each robot says which it ran: both sides running Python would agree too.
        assert [r.compiled_core for r in s.robots] == [not pure] * len(s.robots)
        runs[pure] = _results(msgspec.to_builtins(s))
        outputs[pure] = _outputs(tmp_path / str(pure))
    assert outputs[False].keys() == outputs[True].keys()
    for key, sent in outputs[False].items():
        assert sent == outputs[True][key], key
    assert runs[False] == runs[True]
    assert sum(r["triggers"] for r in runs[False]["robots"]) > 0  # the runs did something


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_the_compiled_step_s_instruction_count_repeats_to_the_instruction(
    tmp_path: Path,
) -> None:
    # `swarm bench step --instructions`: the figure that does not drift with the machine.
    out = tmp_path / "run"
    run = [sys.executable, "-m", "swarm", "run", "circle", "--duration", "1", "--quiet"]
    subprocess.run([*run, "--transport", "memory", "--out", str(out)], check=True)
    with ThreadPoolExecutor(2) as pool:  # two children side by side: one per core
        first, second = pool.map(count_instructions, [out / "run.mcap"] * 2)
    # a step is hundreds of thousands of instructions (4 robots: about 1.35 million)
    assert first == second and 10**5 < first < 10**8
