"""agents/accel.py: which build the robots import, and what happens when there is none.

No compiler runs here (tests/integration/test_accel.py runs the real build's processes):
the store and the sources are temporary copies.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

import agents.accel as accel


@pytest.fixture
def tree(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A copy of the sources accel digests, and an empty store beside it."""
    src = tmp_path / "src"
    for pkg in ("agents", "protocol"):
        shutil.copytree(accel._ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(accel, "_ROOT", src)
    monkeypatch.setattr(accel, "_store", lambda: tmp_path / "store")
    monkeypatch.delenv(accel.PURE_ENV, raising=False)
    return src


def _fake_build(digest: str, store: Path) -> Path:
    d = store / digest
    (d / "agents").mkdir(parents=True)
    return d


def test_the_digest_follows_every_source_of_agents_and_protocol(tree: Path) -> None:
    before = accel._digest()
    for edited in ("agents/brain.py", "protocol/messages.py"):
        path = tree / edited
        path.write_text(path.read_text() + "\n# edited\n")
        assert accel._digest() != before, edited
        before = accel._digest()


def test_only_the_build_of_the_sources_as_they_are_is_used(tree: Path) -> None:
    store = accel._store()
    _fake_build("0" * 20, store)  # of other sources
    path = [str(tree / "agents")]
    assert accel.compiled_dir() is None
    assert not accel.activate(path) and path == [str(tree / "agents")]
    fresh = _fake_build(accel._digest(), store)
    assert accel.compiled_dir() == fresh
    assert accel.activate(path) and path[0] == str(fresh / "agents")
    accel.deactivate(path)
    assert path == [str(tree / "agents")]
    brain = tree / "agents" / "brain.py"
    brain.write_text(brain.read_text() + "\n# edited\n")
    assert accel.compiled_dir() is None  # an edited source runs as Python


def test_swarm_pure_runs_python_even_with_a_fresh_build(
    tree: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _fake_build(accel._digest(), accel._store())
    monkeypatch.setenv(accel.PURE_ENV, "1")
    path = [str(tree / "agents")]
    assert not accel.activate(path) and len(path) == 1


def test_a_failed_build_says_why_in_one_line_and_leaves_python(
    tree: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def no_compiler(cmd: list[str], **kwargs: Any) -> subprocess.CompletedProcess[str]:
        assert "-ffp-contract=off" in kwargs["env"]["CFLAGS"]  # no fused multiply-add
        return subprocess.CompletedProcess(
            cmd, 1, "", "building 'agents.brain' extension\nerror: command 'gcc' failed"
        )

    monkeypatch.setattr(accel.subprocess, "run", no_compiler)
    accel.main()
    out = capsys.readouterr().out
    assert out == (
        "swarm: compiled core not built (mypyc failed: error: command 'gcc' failed); "
        "the robots run as pure Python\n"
    )
    assert accel.compiled_dir() is None
