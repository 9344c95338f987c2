"""deploy/docker-compose.yml as processes: a service's command and environment, run on the
host with its volumes and secrets mapped to host directories, as compose would mount them."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
COMPOSE = DEPLOY / "docker-compose.yml"
#: what the image's PATH resolves the commands' first word to
PROGRAMS = {"swarm": [sys.executable, "-m", "swarm"], "python": [sys.executable]}


TLS_OVERLAY = DEPLOY / "docker-compose.tls.yml"


def load_compose(*overlays: Path) -> dict[str, Any]:
    """The compose file, anchors and merge keys resolved, with ``overlays`` merged over it
    as ``docker compose -f BASE -f OVERLAY`` does for the keys used here: a command
    replaces, secrets add up, volumes merge by target, environments by name."""
    doc: dict[str, Any] = yaml.safe_load(COMPOSE.read_text())
    for path in overlays:
        over: dict[str, Any] = yaml.safe_load(path.read_text())
        doc.setdefault("secrets", {}).update(over.get("secrets", {}))
        for name, changes in over["services"].items():
            svc = doc["services"][name]
            for key, value in changes.items():
                if key == "secrets":
                    svc[key] = list(dict.fromkeys([*svc.get(key, []), *value]))
                elif key == "volumes":
                    by_target = {v.split(":")[1]: v for v in [*svc.get(key, []), *value]}
                    svc[key] = list(by_target.values())
                elif key == "environment":
                    svc[key] = {**svc.get(key, {}), **value}
                else:
                    svc[key] = value
    return doc


@dataclass(frozen=True)
class Service:
    argv: list[str]
    env: dict[str, str]


def _host_path(source: str, root: Path) -> str:
    """A compose source path (relative to deploy/) under the test's ``root`` instead."""
    assert source.startswith("./"), f"compose sources are relative to deploy/: {source}"
    return str(root / source[2:])


def service(doc: dict[str, Any], name: str, root: Path) -> Service:
    """Service ``name`` as a host process: its exact command and environment, with every
    container path of its volumes and secrets replaced by the host path under ``root``."""
    svc = doc["services"][name]
    mounts: dict[str, str] = {}
    for volume in svc.get("volumes", []):
        source, target = volume.split(":")[:2]
        mounts[target] = _host_path(source, root)
    for secret in svc.get("secrets", []):
        mounts[f"/run/secrets/{secret}"] = _host_path(doc["secrets"][secret]["file"], root)
    if svc.get("secrets"):
        mounts["/run/secrets"] = str(root / "secrets")

    def mapped(arg: str) -> str:
        for target in sorted(mounts, key=len, reverse=True):
            if arg == target or arg.startswith(target + "/"):
                return mounts[target] + arg[len(target) :]
        return arg

    command = [mapped(str(a)) for a in svc["command"]]
    argv = PROGRAMS[command[0]] + command[1:]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SWARM_")}
    env.update({k: mapped(str(v)) for k, v in svc.get("environment", {}).items()})
    return Service(argv, env)
