"""One source of truth for every setting: the scenario schema (protocol/scenario.py).

Walks the schema's sections and fails if a setting's default appears a second time in
the runtime: as a keyword default, a dataclass field default or a constant whose name is
the field's (or the field's without its unit suffix: ``safety_distance`` for
``safety_distance_m``) and whose value is the schema's default. The core classes take the
spec, or its fields explicitly, and hold no defaults of their own.
"""

from __future__ import annotations

import ast
import inspect
import re
from pathlib import Path
from typing import Any

import msgspec
import pytest

from agents.algorithms import Context, Gains
from agents.estimation import RangeEkf
from agents.trigger import DynamicTrigger, Eq14Trigger, GuardedTrigger, PaperTrigger, make_trigger
from protocol import scenario
from protocol.scenario import AvoidanceSpec, ControlSpec
from sim.kinematics import wheel_matrix

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agents", "sim", "swarm", "protocol")
SCHEMA = ROOT / "protocol" / "scenario.py"

#: modules allowed to keep a default the schema holds (none)
PENDING: dict[str, str] = {}


def _sections() -> list[type[msgspec.Struct]]:
    return [
        t
        for t in vars(scenario).values()
        if isinstance(t, type)
        and issubclass(t, msgspec.Struct)
        and t.__module__ == scenario.__name__
    ]


def _schema_defaults() -> dict[str, list[tuple[str, Any]]]:
    """{name: [(section, default)]} for every field of every section, by name and by stem."""
    out: dict[str, list[tuple[str, Any]]] = {}
    for spec in _sections():
        for f in msgspec.structs.fields(spec):
            if f.default is not msgspec.NODEFAULT:
                value = f.default
            elif f.default_factory is not msgspec.NODEFAULT:
                value = f.default_factory()
            else:
                continue
            if isinstance(value, bool | msgspec.Struct):
                continue  # a True/False flag of the same name proves nothing
            where = (f"{spec.__name__}.{f.name}", value)
            stem = re.sub(r"_(m|s|rad|m_s|rad_s|rad_s2)$", "", f.name)
            for key in {f.name, stem}:
                out.setdefault(key, []).append(where)
    return out


def _defaults_in(tree: ast.AST) -> list[tuple[str, ast.expr]]:
    """(name, default expression) of every keyword default, class field and constant."""
    out: list[tuple[str, ast.expr]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            a = node.args
            pos = [*a.posonlyargs, *a.args]
            out += [
                (p.arg, d)
                for p, d in zip(pos[len(pos) - len(a.defaults) :], a.defaults, strict=True)
            ]
            out += [
                (p.arg, d)
                for p, d in zip(a.kwonlyargs, a.kw_defaults, strict=True)
                if d is not None
            ]
        elif isinstance(node, ast.ClassDef | ast.Module):
            for stmt in node.body:
                if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
                    if stmt.value is not None:
                        out.append((stmt.target.id, stmt.value))
                elif isinstance(stmt, ast.Assign):
                    names = [t.id for t in stmt.targets if isinstance(t, ast.Name)]
                    out += [(n.lower(), stmt.value) for n in names]
    return out


def _duplicates(path: Path, root: Path = ROOT) -> list[str]:
    schema = _schema_defaults()
    found = []
    for name, expr in _defaults_in(ast.parse(path.read_text(encoding="utf-8"))):
        if name not in schema:
            continue
        try:
            value = ast.literal_eval(expr)
        except ValueError:
            continue
        if isinstance(value, bool):
            continue
        for where, default in schema[name]:
            if value == default and type(value) is type(default):
                rel = path.relative_to(root)
                found.append(f"{rel}:{expr.lineno}: {name} = {value!r} repeats {where}")
    return found


def _modules() -> list[Any]:
    files = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py") if p != SCHEMA)
    params = []
    for p in files:
        rel = str(p.relative_to(ROOT))
        marks = [pytest.mark.xfail(reason=PENDING[rel], strict=True)] if rel in PENDING else []
        params.append(pytest.param(p, id=rel, marks=marks))
    return params


@pytest.mark.parametrize("path", _modules())
def test_no_setting_default_appears_twice(path: Path) -> None:
    dups = _duplicates(path)
    assert not dups, "a setting's default belongs to protocol/scenario.py only:\n" + "\n".join(dups)


def test_the_scan_finds_a_duplicated_default(tmp_path: Path) -> None:
    """The check can fail: a keyword default, a field and a constant are each caught."""
    src = tmp_path / "m.py"
    src.write_text(
        "def f(heartbeat_s: float = 10.0, wheel_angle=0.0): ...\n"
        "class C:\n    k2: float = 1.8\n"
        "SAFETY_DISTANCE = 1.5\n"
        "def g(heartbeat_s: float = 3.0, enabled: bool = True): ...\n",
        encoding="utf-8",
    )
    dups = _duplicates(src, tmp_path)
    assert sorted(d.split(": ", 1)[1] for d in dups) == [
        "heartbeat_s = 10.0 repeats TriggerSpec.heartbeat_s",
        "k2 = 1.8 repeats ControlSpec.k2",
        "safety_distance = 1.5 repeats AvoidanceSpec.safety_distance_m",
        "wheel_angle = 0.0 repeats DynamicsSpec.wheel_angle_rad",
    ]


@pytest.mark.parametrize(
    ("build", "allowed"),
    [
        (make_trigger, set()),
        (PaperTrigger, set()),
        (Eq14Trigger, set()),
        (GuardedTrigger, set()),
        (DynamicTrigger, {"eta0"}),  # a state's start value, not a setting
        (RangeEkf, set()),
        (wheel_matrix, set()),
    ],
)
def test_core_constructors_take_settings_without_defaults(build: Any, allowed: set[str]) -> None:
    params = inspect.signature(build).parameters.values()
    with_default = {p.name for p in params if p.default is not inspect.Parameter.empty}
    assert with_default <= allowed, f"{build.__qualname__} defaults {with_default - allowed}"


def test_the_algorithm_gains_take_every_setting() -> None:
    """eq. (11) and §4: gains, avoidance parameters and weights come from the scenario."""
    settings = {"pinning", "k1", "k2", "safety_distance", "avoid_gain", "tangential_gain"}
    settings |= {"robot_safety", "robot_gain", "weights"}
    params = inspect.signature(Gains).parameters
    assert set(params) == settings
    assert all(p.default is inspect.Parameter.empty for p in params.values())
    ctx = inspect.signature(Context).parameters
    assert all(p.default is inspect.Parameter.empty for p in ctx.values())
    gains = Gains.from_spec(ControlSpec(k1=2.0), AvoidanceSpec(robot_gain=3.0))
    assert (gains.k1, gains.robot_gain) == (2.0, 3.0)


def _replaced_scenarios(path: Path) -> list[str]:
    """``msgspec.structs.replace(x, ...)`` calls whose ``x`` looks like a scenario or section."""
    names = {f.name for f in msgspec.structs.fields(scenario.Scenario)}
    names |= {"sc", "scenario", "base"}
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Assign) and ast.unparse(node.value).endswith("structs.replace"):
            found.append(f"{path.name}:{node.lineno}: an alias of msgspec.structs.replace")
        if not (isinstance(node, ast.Call) and ast.unparse(node.func).endswith("structs.replace")):
            continue
        target = node.args[0] if node.args else None
        text = ast.unparse(target) if target is not None else ""
        last = text.rsplit(".", 1)[-1]
        if last in names or re.search(r"Spec\(", text):
            found.append(f"{path.name}:{node.lineno}: structs.replace({text}, ...)")
    return found


@pytest.mark.parametrize("folder", [*PACKAGES, "tests"], ids=lambda f: f"{f}/")
def test_scenarios_change_only_through_with_overrides(folder: str) -> None:
    """``msgspec.structs.replace`` skips every check; ``Scenario.with_overrides`` runs them."""
    files = [p for p in (ROOT / folder).rglob("*.py") if p != Path(__file__).resolve()]
    found = [hit for p in files for hit in _replaced_scenarios(p)]
    assert not found, "use Scenario.with_overrides:\n" + "\n".join(found)
