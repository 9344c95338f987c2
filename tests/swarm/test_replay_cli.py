"""`swarm replay` and `swarm run --no-record` on the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.bus import Sample
from protocol.codec import encode
from protocol.messages import Truth
from swarm.cli import build_parser, main
from swarm.recording import Recorder, read_recording
from swarm.summary import read_summary


def test_run_records_by_default_and_no_record_skips_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "circle", "--duration", "1", "--transport", "memory", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert "recording:" in capsys.readouterr().out
    assert (tmp_path / "a" / "run.mcap").is_file()
    assert main([*args, "--no-record", "--out", str(tmp_path / "b")]) == 0
    assert "recording:" not in capsys.readouterr().out
    assert not (tmp_path / "b" / "run.mcap").exists()
    # Over an earlier run's directory: its recording does not stay beside this summary.
    assert main([*args, "--no-record", "--seed", "5", "--out", str(tmp_path / "a2")]) == 0
    assert main([*args, "--out", str(tmp_path / "a2")]) == 0
    assert (tmp_path / "a2" / "run.mcap").is_file()
    capsys.readouterr()
    assert main([*args, "--no-record", "--seed", "5", "--out", str(tmp_path / "a2")]) == 0
    assert "removed" in capsys.readouterr().err
    assert not (tmp_path / "a2" / "run.mcap").exists()
    assert main(["replay", str(tmp_path / "a" / "run.mcap")]) == 0
    out = capsys.readouterr().out
    assert "state messages" in out and "summary:" in out
    assert "\nrecorded run: CPU per frame" in out  # the live run's figures, not the replay's
    live = read_summary(tmp_path / "a" / "summary.json")
    again = read_summary(str(tmp_path / "a" / "replay" / "summary.json"))  # a str path too
    assert again.robots == live.robots


def test_replay_of_a_bad_file_is_one_clear_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["replay", str(tmp_path / "none.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: cannot read") and err.count("\n") == 1
    (tmp_path / "bad.mcap").write_text("hello")
    assert main(["replay", str(tmp_path / "bad.mcap")]) == 2
    assert "not a readable MCAP recording" in capsys.readouterr().err
    (tmp_path / "empty.mcap").write_bytes(b"")  # the reader's error says nothing
    assert main(["replay", str(tmp_path / "empty.mcap")]) == 2
    assert capsys.readouterr().err.strip().endswith("not a readable MCAP recording: empty file")


def test_experiment_refuses_an_unknown_name() -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["experiment", "square"])


def test_replay_of_an_interrupted_run_says_where_its_recording_ends(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "circle", "--duration", "3", "--transport", "memory", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    whole = read_recording(tmp_path / "a" / "run.mcap")
    # The run's first 10 frames, as a recording Ctrl-C ends: no run facts.
    cut = Recorder(tmp_path / "cut.mcap", whole.scenario)
    for m in whole.messages():
        if isinstance(m.message, Truth) and m.message.frame >= 10:
            break
        if m.message is not None:
            cut.record(Sample(m.key, encode(m.message)))
    cut.close(None)
    capsys.readouterr()
    assert main(["replay", str(tmp_path / "cut.mcap")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "swarm: the run did not finish; its recording holds 10 of its 30 frames, and its "
        "robots count as lost where it ends"
    ], err
    assert main(["replay", str(tmp_path / "a" / "run.mcap")]) == 0
    assert capsys.readouterr().err == ""  # the whole run's: nothing to say
