"""The one table printer: widths, alignment, missing values, markdown."""

from __future__ import annotations

import pytest

from swarm.table import Column, cell, format_markdown, format_records, format_rows

COLUMNS = (Column("name", width=6, left=True), Column("rmse_m", ".3f", 7), Column("n"))


def test_values_are_formatted_aligned_and_dashed_when_missing() -> None:
    text = format_rows(COLUMNS, [("a", 0.12345, 3), ("longer", None, None)], rule=True)
    assert text.splitlines() == [
        "name    rmse_m n",
        "----------------",
        "a        0.123 3",
        "longer       - -",
    ]


def test_no_header_and_no_trailing_spaces() -> None:
    columns = (Column("x"), Column("note", left=True))
    assert format_rows(columns, [(1, "")], header=False) == "1"


def test_a_row_of_the_wrong_length_is_refused() -> None:
    with pytest.raises(ValueError):
        format_rows(COLUMNS, [("a", 1.0)])


def test_markdown_aligns_numbers_right() -> None:
    assert format_markdown(COLUMNS, [("a", None, 2)]).splitlines() == [
        "| name | rmse_m | n |",
        "|---|---:|---:|",
        "| a | - | 2 |",
    ]


def test_cell() -> None:
    assert (cell(None), cell(1.5, ".2f"), cell(7)) == ("-", "1.50", "7")


def test_records_show_each_column_s_key() -> None:
    columns = ((Column("robots"), "n"), (Column("rtf", ".1f"), "rtf"))
    assert format_records(columns, [{"n": 4, "rtf": 2.04, "other": 1}]) == "robots rtf\n     4 2.0"
