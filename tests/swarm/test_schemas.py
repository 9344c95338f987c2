"""Every file swarm writes is written through its type, which must hold all of it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import msgspec
import pytest
from msgspec import Meta

from swarm.schemas import ReportError, checked_row, write_report


class Row(msgspec.Struct, frozen=True):
    n: Annotated[int, Meta(ge=0, description="a count")]


class Report(msgspec.Struct, frozen=True, tag_field="schema", tag="swarm.test/1"):
    rows: Annotated[list[Row], Meta(description="the rows")]
    note: Annotated[str | None, Meta(description="a note")] = None


def test_a_report_is_written_with_its_tag_first(tmp_path: Path) -> None:
    path = tmp_path / "r.json"
    report = write_report(path, {"rows": [{"n": 1}, {"n": 2}], "note": None}, Report)
    assert report == Report([Row(1), Row(2)])
    assert next(iter(json.loads(path.read_text()).items())) == ("schema", "swarm.test/1")
    assert msgspec.json.decode(path.read_bytes(), type=Report) == report


def test_a_key_the_type_lacks_at_any_depth_is_refused_and_the_result_kept(
    tmp_path: Path,
) -> None:
    path = tmp_path / "r.json"
    with pytest.raises(ReportError, match=r"r.json: Report does not hold \$.extra; the result"):
        write_report(path, {"rows": [], "extra": 1}, Report)
    with pytest.raises(ReportError, match=r"does not hold \$.rows\[1\].m;"):
        write_report(path, {"rows": [{"n": 1}, {"n": 1, "m": 2}]}, Report)
    assert not path.exists()
    kept = json.loads((tmp_path / "r.rejected.json").read_text())
    assert kept == {"rows": [{"n": 1}, {"n": 1, "m": 2}]}


def test_a_value_out_of_its_bounds_is_refused_and_the_result_kept(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match=r"Expected `int` >= 0 - at `\$.rows\[0\].n`"):
        write_report(tmp_path / "r.json", {"rows": [{"n": -1}]}, Report)
    assert not (tmp_path / "r.json").exists()
    assert json.loads((tmp_path / "r.rejected.json").read_text()) == {"rows": [{"n": -1}]}


def test_a_row_is_checked_as_its_run_ends_and_the_run_named() -> None:
    assert checked_row({"n": 3}, Row, "runs/x/4-guarded") == {"n": 3}
    with pytest.raises(ReportError, match=r"runs/x/4-guarded: its row does not fit Row: .* >= 0"):
        checked_row({"n": -3}, Row, "runs/x/4-guarded")
    with pytest.raises(ReportError, match=r"runs/x/4-guarded: Row does not hold \$.m"):
        checked_row({"n": 3, "m": 1}, Row, "runs/x/4-guarded")
