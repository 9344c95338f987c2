"""The catalogue of every scenario parameter, for ``python -m sim --help`` and the docs.

Read from the scenario schema itself (:mod:`protocol.scenario`): the field names, types,
bounds and defaults from ``msgspec.inspect``, the one-line meanings from the ``#:``
comments next to the fields. So the help can never list a field that does not exist or
miss one that does; ``docs/scenario.md`` has the long form (a test checks it lists every
field this returns).
"""

from __future__ import annotations

import ast
import inspect
import io
import tokenize
from dataclasses import dataclass
from typing import Any

import msgspec

from protocol import scenario as schema

__all__ = ["Param", "format_params", "scenario_params"]


@dataclass(frozen=True)
class Param:
    """One scenario field: ``section.name`` (section "" for top-level fields)."""

    section: str
    name: str
    type: str
    default: str
    help: str

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}" if self.section else self.name


def _type_name(t: msgspec.inspect.Type) -> str:
    it = msgspec.inspect
    if isinstance(t, it.FloatType | it.IntType):
        base = "float" if isinstance(t, it.FloatType) else "int"
        bounds = [
            f"{op} {v:g}"
            for op, v in ((">", t.gt), (">=", t.ge), ("<", t.lt), ("<=", t.le))
            if v is not None
        ]
        return f"{base} ({', '.join(bounds)})" if bounds else base
    if isinstance(t, it.LiteralType):
        return " | ".join(f'"{v}"' for v in t.values)
    if isinstance(t, it.BoolType):
        return "bool"
    if isinstance(t, it.StrType):
        return "str"
    if isinstance(t, it.TupleType):
        return f"[{', '.join(_type_name(x) for x in t.item_types)}]"
    if isinstance(t, it.ListType):
        return f"list of {_type_name(t.item_type)}"
    if isinstance(t, it.StructType):
        return "table"
    return type(t).__name__


def _default(f: msgspec.inspect.Field) -> str:
    if f.default is not msgspec.NODEFAULT:
        value: Any = f.default
    elif f.default_factory is not msgspec.NODEFAULT:
        value = f.default_factory()
    else:
        return "(required)"
    if isinstance(value, msgspec.Struct):
        return "(table)"
    return msgspec.json.encode(value).decode().replace(",", ", ")


def _comments() -> dict[tuple[str, str], str]:
    """``#:`` comments of the schema's fields: {(class name, field): text}."""
    src = inspect.getsource(schema)
    by_line: dict[int, str] = {}
    alone: set[int] = set()  # lines holding nothing but the comment
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT and tok.string.startswith("#:"):
            by_line[tok.start[0]] = tok.string[2:].strip()
            if tok.line.strip().startswith("#:"):
                alone.add(tok.start[0])
    out: dict[tuple[str, str], str] = {}
    for node in ast.parse(src).body:
        if not isinstance(node, ast.ClassDef):
            continue
        for stmt in node.body:
            if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
                lines = range(stmt.lineno, (stmt.end_lineno or stmt.lineno) + 1)
                text = next((by_line[n] for n in lines if n in by_line), None)
                if text is None and stmt.lineno - 1 in alone:
                    text = by_line[stmt.lineno - 1]  # a "#:" line just above
                if text is not None:
                    out[(node.name, stmt.target.id)] = text
    return out


#: meanings of the fields the schema has no ``#:`` comment for
_FALLBACK: dict[str, str] = {
    "name": "scenario name, shown in reports and the default output directory",
    "description": "one line for `swarm scenarios`",
    "robots": "number of robots N (robot 0 is the leader)",
    "duration_s": "length of the run [s]",
    "seed": "seed of the one random generator of the run (same seed, same run)",
    "trigger.rule": "which event trigger decides when a robot broadcasts (eqs. (12)-(14))",
}


def scenario_params() -> list[Param]:
    """Every field of :class:`protocol.scenario.Scenario` and of each of its sections."""
    notes = _comments()
    out: list[Param] = []
    top = msgspec.inspect.type_info(schema.Scenario)
    assert isinstance(top, msgspec.inspect.StructType)
    sections: list[tuple[str, msgspec.inspect.StructType]] = []
    for f in top.fields:
        t = f.type
        if isinstance(t, msgspec.inspect.ListType) and isinstance(
            t.item_type, msgspec.inspect.StructType
        ):
            sections.append((f.name, t.item_type))
            continue
        if isinstance(t, msgspec.inspect.StructType):
            sections.append((f.name, t))
            continue
        text = notes.get(("Scenario", f.name)) or _FALLBACK.get(f.name, "")
        out.append(Param("", f.name, _type_name(t), _default(f), text))
    for name, st in sections:
        for f in st.fields:
            out.append(
                Param(
                    name,
                    f.name,
                    _type_name(f.type),
                    _default(f),
                    notes.get((st.cls.__name__, f.name)) or _FALLBACK.get(f"{name}.{f.name}", ""),
                )
            )
    return out


def format_params(width: int = 100) -> str:
    """The catalogue as plain text, one line per field, grouped by section."""
    lines: list[str] = []
    section = None
    for p in scenario_params():
        if p.section != section:
            section = p.section
            head = f"[{section}]" if section else "top level"
            if section == "obstacles":
                head = "[[obstacles]] (a list: one table per obstacle)"
            lines.append("")
            lines.append(head)
        line = f"  {p.name} = {p.default}  ({p.type})"
        if p.help:
            line += f": {p.help}"
        lines.append(line if len(line) <= width else line[: width - 1] + "…")
    return "\n".join(lines).lstrip("\n")
