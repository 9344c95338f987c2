"""`swarm bench step`'s replay: it reproduces a recorded run's every command and broadcast,
and counts what does not (the timings are the benchmark's, not checked here)."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import msgspec
import pytest

from protocol.exitcode import ExitCode
from protocol.messages import SensorFrame, StateBroadcast
from protocol.scenario import load_scenario
from swarm import step_bench
from swarm.cli import main
from swarm.launcher import RunError
from swarm.recording import Recorder, RecordingError
from swarm.step_bench import (
    Inputs,
    Replayed,
    StepReport,
    _child_replay,
    collected,
    load_inputs,
    replay_steps,
)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    args = ["run", "circle", "--duration", "2", "--transport", "memory", "--quiet"]
    assert main([*args, "--out", str(out)]) == 0
    return out / "run.mcap"


def test_a_replay_reproduces_every_recorded_command_and_broadcast(recording: Path) -> None:
    inputs = load_inputs(recording)
    frames = [m for m in inputs.messages if isinstance(m, SensorFrame)]
    robots = inputs.scenario.robots
    assert len(frames) == len(inputs.commands) == robots * inputs.scenario.frames
    assert inputs.broadcasts  # every robot broadcasts at its first frame at least
    row = replay_steps(inputs, repeats=2)
    assert row.build == "pure"  # the test process runs pure Python (tests/conftest.py)
    assert row.commands_differing == 0 and row.broadcasts_differing == 0
    assert row.steps == 2 * len(frames)
    assert 0 < row.p50_ms <= row.p99_ms


def test_a_command_or_broadcast_unlike_the_recorded_one_is_counted(recording: Path) -> None:
    inputs = load_inputs(recording)
    (rkey, cmd), *_ = inputs.commands.items()
    (bkey, st), *_ = inputs.broadcasts.items()
    moved = (cmd.u[0] + 1e-12, cmd.u[1])
    changed = Inputs(
        inputs.scenario,
        inputs.messages,
        {**inputs.commands, rkey: msgspec.structs.replace(cmd, u=moved)},
        {**inputs.broadcasts, bkey: msgspec.structs.replace(st, sigma_x=st.sigma_x * 2)},
    )
    row = replay_steps(changed, repeats=1)
    assert (row.commands_differing, row.broadcasts_differing) == (1, 1)
    # and so does a replayed command or broadcast the recording lacks
    fewer = Inputs(inputs.scenario, inputs.messages, dict(list(inputs.commands.items())[1:]), {})
    row = replay_steps(fewer, repeats=1)
    assert row.commands_differing == 1
    assert row.broadcasts_differing == len(inputs.broadcasts)


def test_a_recording_without_sensor_frames_or_unreadable_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "bad.mcap").write_text("hello")
    with pytest.raises(RecordingError):
        load_inputs(tmp_path / "bad.mcap")
    Recorder(tmp_path / "empty.mcap", load_scenario("circle")).close()
    with pytest.raises(RecordingError, match="holds no sensor frame"):
        load_inputs(tmp_path / "empty.mcap")
    code = main(["bench", "step", "--recording", str(tmp_path / "none.mcap"),
                 "--out", str(tmp_path / "out")])  # fmt: skip
    assert code == ExitCode.USAGE
    err = capsys.readouterr().err
    assert err.startswith("error: cannot read") and err.count("\n") == 1


def test_a_profiled_replay_names_where_the_pure_step_spends_its_time(recording: Path) -> None:
    row = replay_steps(load_inputs(recording), repeats=1, profile=5)
    assert len(row.profile) == 5
    shares = [f.inclusive for f in row.profile]
    assert shares == sorted(shares, reverse=True)
    assert all(0 <= f.own <= f.inclusive <= 1 for f in row.profile)
    assert all(f.calls > 0 for f in row.profile)
    # the step's phases, not the step itself, lead (Brain.step is left out)
    assert row.profile[0].function.startswith("agents/brain.py:")
    assert not any(f.function.endswith("(step)") for f in row.profile)
    assert replay_steps(load_inputs(recording), repeats=1).profile == []


def test_recorded_commands_and_broadcasts_never_replayed_count_as_differing(
    recording: Path,
) -> None:
    inputs = load_inputs(recording)
    last = max(i for i, m in enumerate(inputs.messages) if isinstance(m, SensorFrame))
    extra = msgspec.structs.replace(next(iter(inputs.broadcasts.values())), seq=10_000)
    fewer = Inputs(
        inputs.scenario,
        inputs.messages[:last] + inputs.messages[last + 1 :],
        inputs.commands,
        {**inputs.broadcasts, (extra.robot, extra.seq): extra},
    )
    row = replay_steps(fewer, repeats=1)
    assert (row.commands_differing, row.broadcasts_differing) == (1, 1)


def test_a_frame_waits_for_the_broadcasts_it_names_as_in_the_shell(recording: Path) -> None:
    # Move a named broadcast behind the frame naming it: the replay must hold the frame
    # back (agents.shell's take_frame), not step it without the broadcast.
    # The last frame of a follower naming a broadcast the leader sent the frame before
    # (a follower's track of the leader predicts with the leader's held state).
    inputs = load_inputs(recording)
    msgs = list(inputs.messages)
    for i in reversed(range(len(msgs))):
        m = msgs[i]
        if not isinstance(m, SensorFrame):
            continue
        named = [
            k
            for k, b in enumerate(msgs[:i])
            if isinstance(b, StateBroadcast) and (b.robot, b.seq) in set(m.state_seqs)
            and b.robot == 0 != m.robot and b.frame == m.frame - 1
        ]  # fmt: skip
        if named:
            msgs.insert(i, msgs.pop(named[-1]))  # now right after the frame
            break
    else:
        pytest.fail("no follower's frame names a broadcast the leader sent the frame before")
    moved = Inputs(inputs.scenario, msgs, inputs.commands, inputs.broadcasts)
    row = replay_steps(moved, repeats=1)
    assert (row.commands_differing, row.broadcasts_differing) == (0, 0)


def test_idle_sleeps_after_every_timed_step_outside_its_timing(
    recording: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A fake sleep that moves the wall clock: a sleep inside the timing would show in it.
    real, slept = time.perf_counter, [0.0]
    monkeypatch.setattr(time, "perf_counter", lambda: real() + slept[0])
    naps: list[float] = []

    def nap(s: float) -> None:
        naps.append(s)
        slept[0] += s

    inputs = load_inputs(recording)
    row = replay_steps(inputs, repeats=2, profile=1, idle_s=0.25, sleep=nap)
    frames = sum(isinstance(m, SensorFrame) for m in inputs.messages)
    # after each step of the two timed passes; none in the checking or the profiled pass
    assert naps == [0.25] * (2 * frames) and row.steps == 2 * frames
    assert row.p99_ms < 250.0  # the quarter second of each sleep is not in a step's time
    assert replay_steps(inputs, repeats=1, sleep=nap).steps == frames
    assert len(naps) == 2 * frames  # no idle, no sleep


def test_bench_step_idle_reaches_the_children_and_step_json(
    recording: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    children: list[list[str]] = []
    run = subprocess.run

    def spy(args: list[str], **kwargs: Any) -> Any:
        children.append(args)
        return run(args, **kwargs)

    monkeypatch.setattr(subprocess, "run", spy)
    args = ["bench", "step", "--recording", str(recording), "--repeat", "1", "--idle", "0.5"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    assert children and all(a[-2:] == ["--idle-ms", "0.5"] for a in children)
    report = msgspec.json.decode((tmp_path / "step.json").read_bytes(), type=StepReport)
    assert report.idle_ms == 0.5
    assert "a 0.5 ms sleep after each timed step (--idle)" in capsys.readouterr().out
    assert all(r.steps > 0 and r.commands_differing == 0 for r in report.rows)
    with pytest.raises(SystemExit) as refused:
        main(["bench", "step", "--idle", "-1"])
    assert refused.value.code == ExitCode.USAGE


def test_the_child_sleeps_the_idle_it_is_given(
    recording: Path, monkeypatch: pytest.MonkeyPatch, capsysbinary: pytest.CaptureFixture[bytes]
) -> None:
    naps: list[float] = []
    monkeypatch.setattr(time, "sleep", naps.append)
    monkeypatch.setattr(step_bench, "single_thread_blas", lambda: None)  # not this process's
    step_bench.main([str(recording), "1", "--idle-ms", "0.5"])
    done = msgspec.json.decode(capsysbinary.readouterr().out, type=Replayed)
    assert naps == [0.0005] * len(done.cpu_ms) and done.cpu_ms


def test_callgrind_s_summary_is_read_and_its_absence_is_none() -> None:
    err = "==1== Events    : Ir\n==1== Collected : 3246445182\n==1==\n==1== I   refs: 3,246\n"
    assert collected(err) == 3246445182
    assert collected("valgrind: command not found") is None


def test_instructions_without_valgrind_is_one_line_before_any_replay(
    recording: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(shutil, "which", lambda _name: None)
    args = ["bench", "step", "--recording", str(recording), "--instructions"]
    assert main([*args, "--out", str(tmp_path)]) == ExitCode.FAILED
    err = capsys.readouterr().err
    assert "--instructions needs valgrind" in err and "pass 1" not in err
    assert not (tmp_path / "step.json").exists()


def test_a_child_that_fails_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(RunError, match=r"failed \(exit 1\): .*cannot read"):
        _child_replay(tmp_path / "none.mcap", pure=True)


def test_recording_and_a_scenario_to_record_are_refused_together(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["bench", "step", "--recording", str(tmp_path / "x.mcap"), "--robots", "4"])
    assert code == ExitCode.USAGE
    assert capsys.readouterr().err == "error: --recording replays a run; drop --robots\n"
