"""deploy/: the compose file, the router configs and what they promise, checked without a
docker engine (`docker-compose config`, Debian's docker-compose 1.29, needs no daemon)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pytest
import yaml
from deployment import (  # tests/integration (pytest pythonpath)
    COMPOSE,
    DEPLOY,
    TLS_OVERLAY,
    load_compose,
)

from swarm.launcher import READY_FILE
from swarm.secure import roles, router_config

ROBOTS = 4
CLIENTS = {"tap": "tap", "sim": "sim", **{f"robot{i}": f"robot{i}" for i in range(ROBOTS)}}


def _json5(path: Path) -> dict[str, Any]:
    """Our json5 files: ``//`` comment lines, then JSON."""
    text = "\n".join(ln for ln in path.read_text().splitlines() if not ln.startswith("//"))
    conf: dict[str, Any] = json.loads(text)
    return conf


@pytest.mark.parametrize("name, tls", [("router.json5", False), ("router-tls.json5", True)])
def test_router_configs_are_the_generators_output(name: str, tls: bool) -> None:
    # Regenerate with `swarm secure config --robots 4 [--tls] --out deploy/NAME`.
    assert _json5(DEPLOY / name) == router_config(ROBOTS, tls=tls)


def test_the_router_config_denies_by_default() -> None:
    acl = _json5(DEPLOY / "router.json5")["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {r["permission"] for r in acl["rules"]} == {"allow"}
    by_id = {r["id"]: r for r in acl["rules"]}
    truth = "swarm/v1/*/sim/truth"
    readers = {r["id"].split("-")[0] for r in by_id.values() if truth in r["key_exprs"]}
    assert readers == {"sim"}  # the tap reads it through swarm/v1/*/**, no robot at all
    tap_rules = [by_id[i] for p in acl["policies"] if p["subjects"] == ["tap"] for i in p["rules"]]
    assert all("put" not in r["messages"] or r["flows"] == ["egress"] for r in tap_rules)


def test_compose_services_commands_and_pins() -> None:
    doc = load_compose()
    svc = doc["services"]
    assert set(svc) == {"router", *CLIENTS}
    router = svc["router"]
    assert router["image"] == f"eclipse/zenoh:{version('eclipse-zenoh')}"
    assert router["restart"] == "unless-stopped" and "healthcheck" in router
    # zenohd reads the same json5, its password file where the config's relative path lands.
    config_target = router["command"][router["command"].index("--config") + 1]
    dictionary = _json5(DEPLOY / "router.json5")["transport"]["auth"]["usrpwd"]
    targets = {v.split(":")[1]: v.split(":")[0] for v in router["volumes"]}
    assert targets[config_target] == "./router.json5"
    assert router["working_dir"] == str(Path(config_target).parent)
    assert targets[f"{router['working_dir']}/{dictionary['dictionary_file']}"] == (
        "./secrets/passwords.txt"
    )
    users = {r.user for r in roles(ROBOTS)}
    for name, user in CLIENTS.items():
        s = svc[name]
        cmd = [str(a) for a in s["command"]]
        assert s["restart"] == "no", name  # never restarts into a finished run
        assert s["depends_on"]["router"]["condition"] == "service_healthy"
        connect = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--connect"]
        assert connect == ["tcp/router:7447"], name  # explicit endpoint, no scouting
        assert cmd[cmd.index("--swarm-id") + 1] == "compose"
        assert s["secrets"] == [f"{user}.json5"] and user in users
        assert doc["secrets"][f"{user}.json5"] == {"file": f"./secrets/{user}.json5"}
    for i in range(ROBOTS):
        cmd = svc[f"robot{i}"]["command"]
        assert cmd[:5] == ["python", "-m", "agents", "--id", str(i)]
        assert svc[f"robot{i}"]["environment"] == {
            "SWARM_ZENOH_CONFIG": f"/run/secrets/robot{i}.json5"
        }
    assert svc["sim"]["command"][:3] == ["python", "-m", "sim"]
    assert svc["sim"]["depends_on"]["tap"]["condition"] == "service_healthy"
    tap = svc["tap"]
    assert tap["command"][:4] == ["swarm", "run", "circle", "--external"]
    out = tap["command"][tap["command"].index("--out") + 1]
    assert tap["volumes"] == ["./runs:/runs"] and out.startswith("/runs/")
    assert tap["healthcheck"]["test"] == ["CMD", "test", "-f", f"{out}/{READY_FILE}"]
    assert tap["environment"] == {"SWARM_CREDENTIALS": "/run/secrets"}


def test_tls_overlay_gives_each_service_only_its_own_certificate() -> None:
    doc = load_compose(TLS_OVERLAY)
    router = doc["services"]["router"]
    config_target = router["command"][router["command"].index("--config") + 1]
    targets = {v.split(":")[1]: v.split(":")[0] for v in router["volumes"]}
    assert targets[config_target] == "./router-tls.json5"
    tls = _json5(DEPLOY / "router-tls.json5")["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True
    for key in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
        assert targets[f"{router['working_dir']}/{tls[key]}"] == f"./{tls[key]}"
    for name, user in CLIENTS.items():
        s = doc["services"][name]
        cmd = s["command"]
        assert [cmd[i + 1] for i, a in enumerate(cmd) if a == "--connect"] == ["tls/router:7447"]
        own = {f"{user}.json5", "ca.pem", f"{user}.pem", f"{user}-key.pem"}
        assert set(s["secrets"]) == own, name
        for secret in own - {f"{user}.json5"}:
            assert doc["secrets"][secret] == {"file": f"./certs/{secret}"}
    # Apart from the endpoint, the same commands as the password-only file.
    base = load_compose()
    for name in CLIENTS:
        same = [a.replace("tls/", "tcp/") for a in doc["services"][name]["command"]]
        assert same == base["services"][name]["command"], name


#: set (as .ci/run does once docker-compose is there), a missing docker-compose fails the
#: tests that need it instead of skipping them
REQUIRE_COMPOSE_ENV = "SWARM_REQUIRE_COMPOSE"


@pytest.fixture
def docker_compose() -> None:
    """Skip without docker-compose, or fail if REQUIRE_COMPOSE_ENV says it must be there."""
    if shutil.which("docker-compose") is None:
        why = (
            "docker-compose is not installed (Debian: apt-get install docker-compose; "
            ".ci/run installs it), so `docker-compose config` cannot validate deploy/"
        )
        if os.environ.get(REQUIRE_COMPOSE_ENV):
            pytest.fail(f"{REQUIRE_COMPOSE_ENV} is set and {why}")
        pytest.skip(why)


def _compose_config(*files: Path) -> dict[str, Any]:
    args = [a for f in files for a in ("-f", str(f))]
    proc = subprocess.run(
        ["docker-compose", *args, "config"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    resolved: dict[str, Any] = yaml.safe_load(proc.stdout)
    return resolved


@pytest.mark.usefixtures("docker_compose")
def test_docker_compose_config_accepts_the_tls_overlay() -> None:
    resolved = _compose_config(COMPOSE, TLS_OVERLAY)
    ours = load_compose(TLS_OVERLAY)
    for name, svc in ours["services"].items():
        got = resolved["services"][name]
        assert got["command"] == [str(a) for a in svc["command"]], name
        assert {s["source"] for s in got.get("secrets", [])} == set(svc.get("secrets", []))
    assert set(resolved["secrets"]) == set(ours["secrets"])


@pytest.mark.usefixtures("docker_compose")
def test_docker_compose_config_accepts_the_file() -> None:
    resolved = _compose_config(COMPOSE)
    raw = load_compose()
    assert set(resolved["services"]) == set(raw["services"])
    router = resolved["services"]["router"]
    assert router["image"] == f"eclipse/zenoh:{version('eclipse-zenoh')}"
    # 1.29 prints short syntax: SOURCE:TARGET:MODE, sources made absolute
    assert router["volumes"] == [
        f"{DEPLOY}/router.json5:/etc/swarm/router.json5:ro",
        f"{DEPLOY}/secrets/passwords.txt:/etc/swarm/secrets/passwords.txt:ro",
    ]
    assert resolved["services"]["tap"]["volumes"] == [f"{DEPLOY}/runs:/runs:rw"]
    for name, svc in raw["services"].items():
        assert resolved["services"][name]["command"] == [str(a) for a in svc["command"]]
    assert set(resolved["secrets"]) == {f"{u}.json5" for u in CLIENTS.values()}


def test_no_secret_is_committed() -> None:
    if shutil.which("git") is None or not (DEPLOY.parent / ".git").exists():
        pytest.skip("not a git checkout")
    tracked = subprocess.run(
        ["git", "ls-files", "deploy"], cwd=DEPLOY.parent, capture_output=True, text=True
    ).stdout.split()
    assert tracked, "git ls-files found nothing"
    leaked = [p for p in tracked if p.endswith((".pem", ".key", "passwords.txt"))]
    leaked += [p for p in tracked if p.startswith(("deploy/secrets/", "deploy/certs/"))]
    assert leaked == []
    ignored = (DEPLOY / ".gitignore").read_text().split()
    assert {"secrets/", "certs/", "runs/"} <= set(ignored)
