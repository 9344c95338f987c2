"""The compiled core: the robot's per-frame modules built with mypyc, used when fresh.

The brain and what it calls per neighbour (the fixes of eqs. (1)-(7), the tracks, the
supervisor's windows, the EKF, the laws) are typed Python; mypyc compiles them to C
extension modules that do the same IEEE double arithmetic in the same order and call
the same ``math`` and numpy functions (built with ``-ffp-contract=off``: no fused
multiply-add), so every result is the same to the bit
(tests/integration/test_accel.py runs lockstep scenarios both ways and compares them)
while a step takes 15-31 % less CPU (docs/performance.md, "The compiled core").

The sources stay the truth. The build (:func:`main`, run by ``make``)
writes the extension modules into ``<venv>/swarm-accel/<digest>/``, the digest taken
over every source of ``agents`` and ``protocol`` (what mypyc type-checks them against),
the Python version and mypyc's. :func:`activate`, called when ``agents`` is imported,
puts that directory first on the package's path only if the digest still matches: an
edited source runs as Python until the next build, never as a stale build of it.
``SWARM_PURE=1`` runs pure Python regardless. No compiler, or no mypyc (installed with
the ``test`` extra): the build says so in one line and everything runs as Python.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import MutableSequence
from pathlib import Path

__all__ = ["COMPILED", "PURE_ENV", "activate", "build", "compiled_dir", "deactivate", "main"]

#: the modules compiled, in the package ``agents`` (``trigger`` is not: mypyc refuses its
#: rules' class-level ``_reasons`` overrides, and a trigger decides once per frame)
COMPILED = (
    "algorithms",
    "brain",
    "estimation",
    "references",
    "relative",
    "supervisor",
    "uwb",
)
#: the environment variable that runs pure Python even with a fresh build
PURE_ENV = "SWARM_PURE"

_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = ("agents", "protocol")


def _digest() -> str:
    """What a build is of: the packages' sources, Python's version and mypyc's."""
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        for src in sorted((_ROOT / pkg).glob("*.py")):
            h.update(f"{pkg}/{src.name}\0".encode())
            h.update(src.read_bytes())
    h.update(sys.version.encode())
    with contextlib.suppress(importlib.metadata.PackageNotFoundError):  # no mypyc: no build
        h.update(importlib.metadata.version("mypy").encode())
    return h.hexdigest()[:20]


def _store() -> Path:
    """Where builds are kept: in the environment they were built for."""
    return Path(sys.prefix) / "swarm-accel"


def compiled_dir() -> Path | None:
    """The build of the sources as they are now, or None (none built, or sources edited)."""
    d = _store() / _digest()
    return d if (d / "agents").is_dir() else None


def activate(path: MutableSequence[str]) -> bool:
    """Put the fresh build, if any, first on ``agents.__path__`` (``path``).

    Returns True if the compiled modules will be imported. mypyc's shared runtime module
    sits at the build's top level, so that directory goes on ``sys.path`` too (last: it
    holds nothing else).
    """
    if os.environ.get(PURE_ENV, "") not in ("", "0"):
        return False
    d = compiled_dir()
    if d is None:
        return False
    path.insert(0, str(d / "agents"))
    sys.path.append(str(d))
    return True


def deactivate(path: MutableSequence[str]) -> None:
    """Undo :func:`activate` on ``agents.__path__`` (``path``) before any compiled module
    is imported: this process runs pure Python; the processes it starts do not inherit it.
    """
    store = str(_store())
    path[:] = [p for p in path if not p.startswith(store)]
    sys.path[:] = [p for p in sys.path if not p.startswith(store)]


def build() -> Path:
    """Compile :data:`COMPILED` into the store; returns the build's directory.

    Raises
    ------
    RuntimeError
        mypyc or the C compiler failed (the message's last line says why).
    OSError
        The sources or the store could not be read or written.
    """
    dest = _store() / _digest()
    with tempfile.TemporaryDirectory(prefix="swarm-accel-") as tmp:
        work = Path(tmp)
        for pkg in _PACKAGES:
            (work / pkg).mkdir()
            for src in (_ROOT / pkg).glob("*.py"):
                shutil.copy2(src, work / pkg / src.name)
        settings = _ROOT / "pyproject.toml"  # mypy's (a source tree has it, a wheel not)
        if settings.is_file():
            shutil.copy2(settings, work / "pyproject.toml")
        files = [f"agents/{m}.py" for m in COMPILED]
        # No fused multiply-add: x86-64's baseline has none, but -march=native or an ARM
        # target would let the compiler fuse a*b + c and round once where Python rounds
        # twice (test_accel caught it with -march=native: the truth moved at frame 2).
        cflags = f"{os.environ.get('CFLAGS', '')} -ffp-contract=off".strip()
        try:
            done = subprocess.run(
                [sys.executable, "-m", "mypyc", *files],
                cwd=work,
                env={**os.environ, "CFLAGS": cflags},
                capture_output=True,
                text=True,
                check=False,
            )
        except OSError as exc:
            raise RuntimeError(f"mypyc did not start: {exc}") from exc
        if done.returncode != 0:
            lines = (done.stderr or done.stdout).strip().splitlines() or ["no output"]
            raise RuntimeError(f"mypyc failed: {lines[-1]}")
        staged = dest.with_name(dest.name + ".tmp")
        shutil.rmtree(staged, ignore_errors=True)
        (staged / "agents").mkdir(parents=True)
        for so in (work / "agents").glob("*.so"):
            shutil.move(so, staged / "agents" / so.name)
        for so in work.glob("*.so"):  # mypyc's shared runtime of the group
            shutil.move(so, staged / so.name)
    for old in _store().iterdir():  # builds of earlier sources
        if old != staged:
            shutil.rmtree(old, ignore_errors=True)
    staged.rename(dest)
    return dest


def main() -> None:
    """Build the compiled core unless it is fresh (``make`` runs this after installing).

    Never fails: without a compiler or mypyc the robots run as pure Python, and the one
    line printed says so.
    """
    if compiled_dir() is not None:
        print("swarm: compiled core up to date")
        return
    start = time.monotonic()
    try:
        d = build()
    except (RuntimeError, OSError) as exc:
        print(f"swarm: compiled core not built ({exc}); the robots run as pure Python")
        return
    print(f"swarm: compiled core built in {time.monotonic() - start:.0f} s: {d}")
