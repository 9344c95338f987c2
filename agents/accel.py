"""The compiled core: the robot's per-frame modules built with mypyc, used when fresh.

The brain and every ``agents`` module it calls each frame (the fixes of eqs. (1)-(7), the
tracks, the supervisor's windows, the EKF, the laws, the neighbour weights, the trigger)
are typed Python; mypyc compiles them to C extension modules that do the same IEEE
double arithmetic in the same order and call the same ``math`` and numpy functions. The
build sets its own ``CFLAGS`` (``-ffp-contract=off``, no ``-march``: no fused
multiply-add), so that every result is the same to the bit, as
tests/integration/test_accel.py checks on lockstep runs; what it saves is in
docs/performance.md, "The compiled core" and "Every per-frame module compiled, sensor
frames and commands batched".

The sources stay the truth. The build (:func:`main`, run by ``make``) writes the
extension modules into ``<venv>/swarm-accel/<digest>/``, the digest taken over every
source of ``agents`` and ``protocol`` (what mypyc type-checks them against), mypy's
settings, the Python version, mypyc's and the compiler flags. :func:`activate`, called
when ``agents`` is imported, puts that directory first on the package's path only if the
digest still matches: an edited source runs as Python until the next build, never as a
stale build of it. ``SWARM_PURE=1`` runs pure Python regardless. No compiler, or no mypyc
(installed with the ``test`` extra): the build says so in one line and everything runs as
Python.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.metadata
import json
import os
import subprocess
import sys
import time
import tomllib
import warnings
from collections.abc import MutableSequence
from pathlib import Path

__all__ = [
    "COMPILED",
    "PURE_ENV",
    "activate",
    "build",
    "compiled_dir",
    "deactivate",
    "main",
    "running_compiled",
]

#: the modules compiled, in the package ``agents``: the brain and every module of the
#: package it calls each frame
COMPILED = (
    "algorithms",
    "avoidance",
    "brain",
    "estimation",
    "formation",
    "linalg",
    "references",
    "relative",
    "supervisor",
    "topology",
    "trigger",
    "uwb",
)
#: the environment variable that runs pure Python even with a fresh build
PURE_ENV = "SWARM_PURE"

_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = ("agents", "protocol")
#: the compiler flags of every build, whatever the environment's ``CFLAGS``: no fused
#: multiply-add (x86-64's baseline has none, but -march=native or an ARM target would let
#: the compiler fuse a*b + c and round once where Python rounds twice; test_accel caught
#: it with -march=native: the truth moved at frame 2)
CFLAGS = "-ffp-contract=off"
#: how this Python names an extension module's file (``.cpython-311-x86_64-linux-gnu.so``)
_SUFFIXES = tuple(importlib.machinery.EXTENSION_SUFFIXES)


def _digest(root: Path | None = None) -> str:
    """What a build is of: the packages' sources (under ``root``, default the installed
    ones), mypy's settings (``[tool.mypy]`` of pyproject.toml, where there is one),
    Python's version, mypyc's and the compiler flags.

    numpy and msgspec are not in it: compiled code calls them as any Python object, as
    the sources do.
    """
    h = hashlib.sha256()
    base = root or _ROOT
    for pkg in _PACKAGES:
        for src in sorted((base / pkg).glob("*.py")):
            h.update(f"{pkg}/{src.name}\0".encode())
            h.update(src.read_bytes())
    settings = base / "pyproject.toml"
    if settings.is_file():
        mypy = tomllib.loads(settings.read_text()).get("tool", {}).get("mypy")
        h.update(b"[tool.mypy]\0" + json.dumps(mypy, sort_keys=True).encode())
    h.update(sys.version.encode())
    h.update(CFLAGS.encode())
    with contextlib.suppress(importlib.metadata.PackageNotFoundError):  # no mypyc: no build
        h.update(importlib.metadata.version("mypy").encode())
    return h.hexdigest()[:20]


def _store() -> Path:
    """Where builds are kept: in the environment they were built for."""
    return Path(sys.prefix) / "swarm-accel"


def _complete(d: Path) -> bool:
    """``d`` holds an extension module of every :data:`COMPILED` module and mypyc's
    shared runtime beside them."""

    def has(folder: Path, stem: str) -> bool:
        return any((folder / f"{stem}{sfx}").is_file() for sfx in _SUFFIXES)

    shared = any(p.name.endswith(_SUFFIXES) for p in d.glob("*__mypyc.*"))
    return shared and all(has(d / "agents", m) for m in COMPILED)


def compiled_dir() -> Path | None:
    """The build of the sources as they are now, or None (none built, sources edited)."""
    d = _store() / _digest()
    return d if _complete(d) else None


def running_compiled() -> bool:
    """Whether this process's ``agents.brain`` is the compiled one (False: not imported)."""
    brain = sys.modules.get("agents.brain")
    file = getattr(brain, "__file__", None) or ""
    return file.endswith(_SUFFIXES)


def activate(path: MutableSequence[str]) -> bool:
    """Put the fresh build, if any, first on ``agents.__path__`` (``path``).

    Returns True if the compiled modules will be imported. mypyc's shared runtime module
    sits at the build's top level, so that directory goes on ``sys.path`` too (last: it
    holds nothing else).
    """
    _warn_in_place()
    if os.environ.get(PURE_ENV, "") not in ("", "0"):
        return False
    d = compiled_dir()
    if d is None:
        return False
    path.insert(0, str(d / "agents"))
    sys.path.append(str(d))
    return True


def _warn_in_place() -> None:
    """Warn of extension modules beside the sources (``mypyc agents/brain.py`` run in the
    tree): Python imports them before the ``.py`` files, whatever the store or
    :data:`PURE_ENV` say."""
    try:  # sources that cannot be listed (a zip) cannot hold a stray build either
        names = [p.name for p in (_ROOT / "agents").iterdir()]
    except OSError:
        return
    stray = sorted(n for n in names if n.endswith(_SUFFIXES))
    if stray:
        warnings.warn(
            f"{', '.join(stray)} in {_ROOT / 'agents'} shadow the sources: remove them "
            f"(make builds the compiled core in {_store()})",
            RuntimeWarning,
            stacklevel=3,  # at the import of agents
        )


def deactivate(path: MutableSequence[str]) -> None:
    """Undo :func:`activate` on ``agents.__path__`` (``path``) before any compiled module
    is imported: this process runs pure Python; the processes it starts do not inherit it.
    """
    store = _store()
    path[:] = [p for p in path if not Path(p).is_relative_to(store)]
    sys.path[:] = [p for p in sys.path if not Path(p).is_relative_to(store)]


def build() -> Path:
    """Compile :data:`COMPILED` into the store; returns the build's directory.

    The sources are copied first and the build is filed under the copy's digest; it is
    staged in a directory of its own and renamed into place only when complete, so a
    concurrent build or an interrupted one never leaves a partial build to be imported.

    Raises
    ------
    RuntimeError
        mypyc or the C compiler failed (the message's last line says why).
    OSError
        The sources or the store could not be read or written.
    """
    # Imported here, not at the top: every agent process imports this module first (its
    # package's __init__), before its Ctrl-C guard; only `make` builds.
    import shutil
    import tempfile

    store = _store()
    store.mkdir(parents=True, exist_ok=True)
    staged = Path(tempfile.mkdtemp(prefix=".staging-", dir=store))  # unwritable: fails now
    try:
        with tempfile.TemporaryDirectory(prefix="swarm-accel-") as tmp:
            work = Path(tmp)
            for pkg in _PACKAGES:
                (work / pkg).mkdir()
                for src in (_ROOT / pkg).glob("*.py"):
                    shutil.copy2(src, work / pkg / src.name)
            settings = _ROOT / "pyproject.toml"  # mypy's (a source tree has it, a wheel not)
            if settings.is_file():
                shutil.copy2(settings, work / "pyproject.toml")
            dest = store / _digest(work)
            _compile(work)
            (staged / "agents").mkdir()
            for so in (work / "agents").iterdir():
                if so.name.endswith(_SUFFIXES):
                    shutil.move(so, staged / "agents" / so.name)
            for so in work.glob("*__mypyc.*"):  # mypyc's shared runtime of the group
                shutil.move(so, staged / so.name)
        if not _complete(staged):
            raise RuntimeError("mypyc built no extension module of some of the sources")
        try:
            staged.rename(dest)
        except OSError:
            if not _complete(dest):  # another build got there first: theirs is the same
                raise
    finally:
        shutil.rmtree(staged, ignore_errors=True)
    for old in store.iterdir():  # builds of earlier sources (a process running one keeps
        if old != dest and not old.name.startswith(".staging-"):  # its mapped modules)
            shutil.rmtree(old, ignore_errors=True)
    return dest


def _compile(work: Path) -> None:
    """Run mypyc on :data:`COMPILED` in ``work``, a copy of the packages' sources."""
    files = [f"agents/{m}.py" for m in COMPILED]
    try:
        done = subprocess.run(
            [sys.executable, "-m", "mypyc", *files],
            cwd=work,
            env={**os.environ, "CFLAGS": CFLAGS},
            capture_output=True,
            text=True,
            errors="replace",
            check=False,
        )
    except OSError as exc:
        raise RuntimeError(f"mypyc did not start: {exc}") from exc
    if done.returncode != 0:
        lines = (done.stderr or done.stdout).strip().splitlines() or ["no output"]
        raise RuntimeError(f"mypyc failed: {lines[-1]}")


def main() -> None:
    """Build the compiled core unless it is fresh (``make`` runs this after installing).

    Never fails: without a compiler or mypyc, or with anything else in the way, the
    robots run as pure Python, and the one line printed says so.
    """
    start = time.monotonic()
    try:
        if compiled_dir() is not None:
            print("swarm: compiled core up to date")
            return
        # Silent for a minute otherwise: say what the wait is (on stderr: the one line of
        # stdout is the outcome).
        print(
            "swarm: building the compiled core (mypyc, about a minute; again only when "
            "agents/ or protocol/ change) ...",
            file=sys.stderr,
            flush=True,
        )
        d = build()
    except Exception as exc:  # whatever it is, make goes on with pure Python
        print(f"swarm: compiled core not built ({exc}); the robots run as pure Python")
        return
    print(f"swarm: compiled core built in {time.monotonic() - start:.0f} s: {d}")
