"""agents/accel.py: which build the robots import, and what happens when there is none.

No compiler runs here (tests/integration/test_accel.py runs the real build's processes):
the store and the sources are temporary copies.
"""

from __future__ import annotations

import importlib.machinery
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


SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]


def _fake_modules(d: Path) -> Path:
    """What mypyc leaves in ``d``: an extension module per compiled module and its shared
    runtime (empty files: nothing imports them here)."""
    (d / "agents").mkdir(parents=True, exist_ok=True)
    for m in accel.COMPILED:
        (d / "agents" / f"{m}{SUFFIX}").touch()
    (d / f"0123456789abcdef__mypyc{SUFFIX}").touch()
    return d


def test_the_digest_follows_every_source_of_agents_and_protocol(tree: Path) -> None:
    before = accel._digest()
    for edited in ("agents/brain.py", "protocol/messages.py"):
        path = tree / edited
        path.write_text(path.read_text() + "\n# edited\n")
        assert accel._digest() != before, edited
        before = accel._digest()


def test_the_digest_follows_mypys_settings_and_no_other(tree: Path) -> None:
    before = accel._digest()
    settings = tree / "pyproject.toml"
    settings.write_text("[tool.mypy]\nstrict = true\n")
    strict = accel._digest()
    settings.write_text("[tool.mypy]\nstrict = false\n")
    lax = accel._digest()
    assert len({before, strict, lax}) == 3
    settings.write_text("[tool.ruff]\nline-length = 100\n\n[tool.mypy]\nstrict = false\n")
    assert accel._digest() == lax  # another tool's settings: no rebuild


def test_a_build_beside_the_sources_is_warned_of(tree: Path) -> None:
    (tree / "agents" / f"brain{SUFFIX}").touch()
    with pytest.warns(RuntimeWarning, match=f"brain{SUFFIX} in .* shadow the sources"):
        accel.activate([str(tree / "agents")])


def test_only_a_complete_build_of_the_sources_as_they_are_is_used(tree: Path) -> None:
    store = accel._store()
    _fake_modules(store / ("0" * 20))  # of other sources
    partial = store / accel._digest() / "agents"
    partial.mkdir(parents=True)
    (partial / f"brain{SUFFIX}").touch()  # an interrupted build's
    path = [str(tree / "agents")]
    assert accel.compiled_dir() is None
    assert not accel.activate(path) and path == [str(tree / "agents")]
    shutil.rmtree(partial.parent)
    fresh = _fake_modules(store / accel._digest())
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
    _fake_modules(accel._store() / accel._digest())
    monkeypatch.setenv(accel.PURE_ENV, "1")
    path = [str(tree / "agents")]
    assert not accel.activate(path) and len(path) == 1


def test_a_failed_build_says_why_in_one_line_and_leaves_python(
    tree: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def no_compiler(cmd: list[str], **kwargs: Any) -> subprocess.CompletedProcess[str]:
        assert kwargs["env"]["CFLAGS"] == "-ffp-contract=off"  # none of the user's: no FMA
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


def test_a_build_is_renamed_into_place_whole_and_clears_older_ones(
    tree: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    older = _fake_modules(accel._store() / ("0" * 20))
    monkeypatch.setattr(accel, "_compile", _fake_modules)
    accel.main()
    built = accel.compiled_dir()
    assert built is not None and not older.exists()
    said = capsys.readouterr()
    assert said.out.startswith("swarm: compiled core built in ")
    assert said.err.startswith("swarm: building the compiled core")  # what the wait is
    assert [p.name for p in accel._store().iterdir()] == [built.name]  # no staging left
    accel.main()
    assert capsys.readouterr().out == "swarm: compiled core up to date\n"


def test_a_store_that_cannot_be_written_is_one_line_too(
    tree: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tree / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(accel, "_store", lambda: blocker / "store")  # under a file
    accel.main()
    out = capsys.readouterr().out
    assert out.startswith("swarm: compiled core not built (") and out.count("\n") == 1
    assert out.endswith("; the robots run as pure Python\n")
