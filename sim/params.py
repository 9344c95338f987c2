"""The catalogue of every scenario setting, for ``python -m sim --help`` and the docs.

Generated from the scenario schema itself, ``msgspec.json.schema(Scenario)``
(:mod:`protocol.scenario`): field names, types, bounds, meanings and units come from the
``Annotated`` ``Meta`` of each field, the defaults from a default scenario. So the help
and the settings tables of ``docs/scenario.md`` can never list a field that does not
exist, miss one that does, or disagree with the loader. ``make docs`` (``python -m
sim.params --write docs/scenario.md``) rewrites the tables between the
``<!-- settings: ... -->`` markers; ``tests/sim/test_docs.py`` fails when they are stale.
"""

from __future__ import annotations

import argparse
import re
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from protocol.scenario import ObstacleSpec, Scenario

__all__ = ["Param", "format_params", "markdown_table", "render_doc", "scenario_params"]

#: the marker name of the top-level fields' table (sections use their own name)
TOP = "scenario"
_BLOCK = re.compile(r"(<!-- settings: (\w+) [^>]*-->\n)(.*?)(<!-- /settings -->)", re.S)


@dataclass(frozen=True)
class Param:
    """One scenario field: ``section.name`` (section "" for top-level fields)."""

    section: str
    name: str
    type: str
    default: str
    unit: str
    help: str

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}" if self.section else self.name


def _type_name(t: dict[str, Any]) -> str:
    """A JSON-schema type as the docs write it: ``float (> 0, <= 1)``, ``[float, float]``."""
    if "enum" in t:
        return " | ".join(f'"{v}"' for v in t["enum"])
    if "$ref" in t:
        return "table"
    kind = t.get("type")
    if kind in ("number", "integer"):
        ops = (
            (">", "exclusiveMinimum"),
            (">=", "minimum"),
            ("<", "exclusiveMaximum"),
            ("<=", "maximum"),
        )
        bounds = [f"{op} {t[key]:g}" for op, key in ops if key in t]
        base = "float" if kind == "number" else "int"
        return f"{base} ({', '.join(bounds)})" if bounds else base
    if kind == "array":
        if "prefixItems" in t:
            return f"[{', '.join(_type_name(x) for x in t['prefixItems'])}]"
        return f"list of {_type_name(t['items'])}"
    return {"boolean": "bool", "string": "str"}.get(str(kind), str(kind))


def _default(value: Any, required: bool) -> str:
    if required:
        return "(required)"
    return msgspec.json.encode(value).decode().replace(",", ", ")


def scenario_params() -> list[Param]:
    """Every field of :class:`protocol.scenario.Scenario` and of each of its sections."""
    schema = msgspec.json.schema(Scenario)
    defs: dict[str, Any] = schema["$defs"]
    top = defs["Scenario"]
    defaults = msgspec.to_builtins(Scenario(name=""))
    defaults["obstacles"] = msgspec.to_builtins(ObstacleSpec())
    out: list[Param] = []
    sections: list[tuple[str, dict[str, Any]]] = []
    for name, t in top["properties"].items():
        ref = t.get("$ref") or t.get("items", {}).get("$ref")
        if ref:
            sections.append((name, defs[ref.rsplit("/", 1)[1]]))
            continue
        required = name in top.get("required", [])
        out.append(_param("", name, t, defaults[name], required))
    for section, spec in sections:
        for name, t in spec["properties"].items():
            out.append(_param(section, name, t, defaults[section][name], False))
    return out


def _param(section: str, name: str, t: dict[str, Any], value: Any, req: bool) -> Param:
    key = f"{section}.{name}" if section else name
    if "description" not in t:
        raise ValueError(f"scenario field {key} has no description in protocol/scenario.py")
    return Param(
        section,
        name,
        _type_name(t),
        _default(value, req),
        t.get("unit", "-"),
        t["description"],
    )


def format_params(width: int = 100) -> str:
    """The catalogue as plain text, one entry per field (wrapped at ``width``), by section."""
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
        text = f"{p.name} = {p.default}  ({p.type}): {p.help}"
        lines += textwrap.wrap(text, width, initial_indent="  ", subsequent_indent="      ")
    return "\n".join(lines).lstrip("\n")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def markdown_table(section: str) -> str:
    """The settings table of one section (``TOP`` for the top-level fields), in Markdown."""
    want = "" if section == TOP else section
    rows = [p for p in scenario_params() if p.section == want]
    if not rows:
        raise ValueError(f"no scenario section {section!r}")
    lines = ["| field | type | default | unit | meaning |", "|---|---|---|---|---|"]
    lines += [
        f"| `{p.name}` | {_cell(p.type)} | `{p.default}` | {_cell(p.unit)} | {_cell(p.help)} |"
        for p in rows
    ]
    return "\n".join(lines) + "\n"


def render_doc(text: str) -> str:
    """``text`` with every ``<!-- settings: S -->`` ... ``<!-- /settings -->`` block regenerated."""
    return _BLOCK.sub(lambda m: m.group(1) + markdown_table(m.group(2)) + m.group(4), text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sim.params",
        description="Print the scenario settings catalogue, or regenerate the settings "
        "tables of a Markdown file (between <!-- settings: SECTION --> markers).",
    )
    p.add_argument("--write", metavar="FILE", type=Path, help="rewrite FILE's settings tables")
    args = p.parse_args(argv)
    if args.write is None:
        print(format_params())
        return 0
    text = args.write.read_text(encoding="utf-8")
    args.write.write_text(render_doc(text), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
