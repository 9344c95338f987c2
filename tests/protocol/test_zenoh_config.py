"""Config files for secured sessions, and who watches its parent."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import pytest

from protocol.bus import BusError
from protocol.runtime import PARENT_ENV, watched_parent
from protocol.zenoh_bus import make_config


def _get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def test_relative_paths_resolve_against_the_file_or_the_root(tmp_path: Path) -> None:
    path = tmp_path / "conf" / "router.json5"
    path.parent.mkdir()
    path.write_text(
        "// a comment, as in deploy/router.json5\n"
        '{transport: {auth: {usrpwd: {dictionary_file: "secrets/passwords.txt"}},'
        ' link: {tls: {root_ca_certificate: "/abs/ca.pem"}}}}'
    )
    conf = make_config("router", listen=["tcp/127.0.0.1:0"], config_file=path)
    dictionary = "transport/auth/usrpwd/dictionary_file"
    assert _get(conf, dictionary) == str(path.parent / "secrets" / "passwords.txt")
    assert _get(conf, "transport/link/tls/root_ca_certificate") == "/abs/ca.pem"
    assert _get(conf, "mode") == "router"  # the caller's mode and endpoints win
    assert _get(conf, "scouting/multicast/enabled") is False
    elsewhere = make_config("router", config_file=path, root=tmp_path)
    assert _get(elsewhere, dictionary) == str(tmp_path / "secrets" / "passwords.txt")


def test_a_missing_or_broken_config_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(BusError, match="cannot read zenoh config"):
        make_config("client", config_file=tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{transport: {auth: ")
    with pytest.raises(BusError, match="cannot read zenoh config"):
        make_config("client", config_file=bad)


def test_only_a_launchers_child_watches_its_parent(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PARENT_ENV, raising=False)
    assert watched_parent() is None
    monkeypatch.setenv(PARENT_ENV, str(os.getppid()))
    assert watched_parent() == os.getppid()
    # Inherited by a grandchild, or stale: not this process's parent, so not watched.
    monkeypatch.setenv(PARENT_ENV, str(os.getpid()))
    assert watched_parent() is None
    monkeypatch.setenv(PARENT_ENV, "not a pid")
    assert watched_parent() is None
    # A launcher gone before its child got here, reaped or a zombie still: watched, so
    # that the child ends at once.
    zombie = subprocess.Popen(["true"])
    stat = Path(f"/proc/{zombie.pid}/stat")
    for _ in range(1000):  # a hang guard of 10 s, not a timing check
        if stat.read_text().split(") ")[1].startswith("Z"):
            break
        time.sleep(0.01)
    monkeypatch.setenv(PARENT_ENV, str(zombie.pid))
    assert watched_parent() == zombie.pid
    zombie.wait()
    assert watched_parent() == zombie.pid


def test_a_setting_zenoh_refuses_is_a_bus_error() -> None:
    """Translated at the boundary: the caller sees BusError, never zenoh's own error."""
    with pytest.raises(BusError, match="connect/endpoints"):
        make_config("client", connect=["tcp-but-not-really"])


def test_implicit_shared_memory_is_off_unless_a_config_file_sets_it(tmp_path: Path) -> None:
    # Its 16 MiB pool showed in the RSS of every process that received a large frame.
    key = "transport/shared_memory/transport_optimization/enabled"
    assert _get(make_config("client"), key) is False
    path = tmp_path / "shm.json5"
    path.write_text(
        "{transport: {shared_memory: {transport_optimization: {enabled: true, "
        "pool_size: 33554432}}}}"
    )
    assert _get(make_config("client", config_file=path), key) is True
