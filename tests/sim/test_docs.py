"""Every scenario parameter is documented: in `python -m sim --help` and docs/scenario.md."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from sim.params import render_doc, scenario_params

DOC = Path(__file__).resolve().parents[2] / "docs" / "scenario.md"


def _doc_tables() -> dict[str, set[str]]:
    """{section: fields in its table}: section "" for the top level."""
    out: dict[str, set[str]] = {}
    section: str | None = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        m = re.match(r"## `\[\[?(\w+)\]\]?`", line)
        if m:
            section = m.group(1)
        elif line.startswith("## Top level"):
            section = ""
        elif line.startswith("## "):
            section = None
        elif section is not None and (f := re.match(r"\| `(\w+)` \|", line)):
            out.setdefault(section, set()).add(f.group(1))
    return out


def test_docs_list_every_field_with_unit_and_default() -> None:
    tables = _doc_tables()
    params = scenario_params()
    missing = [p.key for p in params if p.name not in tables.get(p.section, set())]
    assert not missing, f"docs/scenario.md lacks {missing}"
    known = {(p.section, p.name) for p in params}
    stale = [(s, f) for s, fs in tables.items() for f in fs if (s, f) not in known]
    assert not stale, f"docs/scenario.md documents fields that do not exist: {stale}"
    # Every row has 5 cells: field, type, default, unit, meaning (a non-empty meaning).
    text = DOC.read_text(encoding="utf-8")
    for line in text[text.index("## Top level") :].splitlines():
        if re.match(r"\| `\w+` \|", line):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
            assert len(cells) == 5 and cells[4], line


def test_doc_settings_tables_are_generated_from_the_schema() -> None:
    text = DOC.read_text(encoding="utf-8")
    assert text.count("<!-- settings: ") == len({p.section for p in scenario_params()})
    assert render_doc(text) == text, "docs/scenario.md is stale: run `make docs`"


def test_sim_help_lists_every_field() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "sim", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for p in scenario_params():
        assert f"  {p.name} = {p.default}" in out, p.key
        assert p.help, f"{p.key} has no description in the schema"
