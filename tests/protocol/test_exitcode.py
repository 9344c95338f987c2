"""One set of exit codes for swarm, sim and agents; the README's table is the enum."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from protocol.exitcode import ExitCode, exit_code_table

README = Path(__file__).resolve().parents[2] / "README.md"


def test_codes_are_distinct_and_follow_conventions() -> None:
    assert len({int(c) for c in ExitCode}) == len(ExitCode)
    assert (ExitCode.OK, ExitCode.USAGE, ExitCode.INTERRUPTED) == (0, 2, 130)  # argparse, shell
    assert all(c.meaning for c in ExitCode)


def test_the_readme_table_is_the_enum() -> None:
    block = README.read_text().split("| code | meaning |\n")[1].split("\n\n")[0]
    rows = re.findall(r"^\| (\d+) \| (.+) \|$", block, re.MULTILINE)
    assert [(int(code), meaning) for code, meaning in rows] == [
        (int(c), c.meaning) for c in ExitCode
    ]


def test_help_epilog_lists_every_code() -> None:
    table = exit_code_table()
    assert [int(line.split()[0]) for line in table.splitlines()] == [int(c) for c in ExitCode]


@pytest.mark.parametrize("module", ["sim", "agents"])
def test_sim_and_agents_exit_with_the_scenario_code(
    module: str, capsys: pytest.CaptureFixture[str]
) -> None:
    main = __import__(f"{module}.__main__", fromlist=["main"]).main
    argv = ["--scenario", "no-such-scenario", "--connect", "tcp/127.0.0.1:1"]
    argv += ["--id", "0"] if module == "agents" else []
    assert main(argv) == ExitCode.SCENARIO
    assert capsys.readouterr().err.startswith("error: unknown scenario")
