"""`swarm run` over real zenoh records run.mcap; `swarm replay` recomputes its summary."""

from __future__ import annotations

import collections
import json
import subprocess
from pathlib import Path

import pytest
from harness import SWARM, run_swarm
from mcap.reader import make_reader

from swarm.summary import Summary, read_summary


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Summary, Path]:
    out = tmp_path_factory.mktemp("zrec")
    return run_swarm(out, "circle", "--duration", "10"), out


def test_replay_of_the_recording_reproduces_the_robots_exactly(
    recorded: tuple[Summary, Path],
) -> None:
    summary, out = recorded
    proc = subprocess.run(
        [*SWARM, "replay", str(out / "run.mcap"), "--out", str(out / "replay")],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stderr
    again = read_summary(out / "replay" / "summary.json")
    assert summary.transport == again.transport == "zenoh"
    assert again.robots == summary.robots
    assert again.messages_by_key == summary.messages_by_key


def test_the_recording_reads_back_complete(recorded: tuple[Summary, Path]) -> None:
    summary, out = recorded
    counts: collections.Counter[str] = collections.Counter()
    seqs: dict[str, list[int]] = collections.defaultdict(list)
    truth_frames = []
    with (out / "run.mcap").open("rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "jsonschema", channel.topic
            assert schema.name != "swarm.Undecodable", channel.topic
            counts[channel.topic] += 1
            obj = json.loads(msg.data)
            if schema.name == "swarm.StateBroadcast":
                seqs[channel.topic].append(obj["seq"])
            if schema.name == "swarm.Truth":
                truth_frames.append(obj["frame"])
    assert counts == collections.Counter(summary.messages_by_key)
    assert summary.totals.tap_overflowed == 0
    frames, robots = summary.totals.frames, summary.robots_count
    # No message lost: every truth frame, every sensor frame, every broadcast in sequence.
    assert sorted(truth_frames) == list(range(frames))
    assert sum(n for k, n in counts.items() if k.endswith("/sensors")) == frames * robots
    assert len(seqs) == robots
    for topic, seq in seqs.items():
        assert seq == list(range(1, len(seq) + 1)), topic
    for r in summary.robots:
        assert r.state_messages == len(seqs[f"swarm/v1/{summary.swarm_id}/robot/{r.id}/state"])


def test_a_realtime_run_counts_and_records_every_message(tmp_path: Path) -> None:
    """On the realtime clock the tap defers its work half a period from each frame's start
    (swarm.tap.Tap.defer_s): deferred, nothing may go uncounted or unrecorded, up to the
    run's last messages."""
    summary = run_swarm(tmp_path, "circle", "--duration", "6", "--clock", "realtime")
    assert summary.clock == "realtime" and summary.totals.tap_overflowed == 0
    counts: collections.Counter[str] = collections.Counter()
    truth_frames = []
    with (tmp_path / "run.mcap").open("rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            counts[channel.topic] += 1
            if schema is not None and schema.name == "swarm.Truth":
                truth_frames.append(json.loads(msg.data)["frame"])
    assert counts == collections.Counter(summary.messages_by_key)
    frames, robots = summary.totals.frames, summary.robots_count
    assert sorted(truth_frames) == list(range(frames))
    assert sum(n for k, n in counts.items() if k.endswith("/sensors")) == frames * robots
    for r in summary.robots:
        # what the tap saw is what each agent says it sent
        assert r.final_status and r.state_messages == r.triggers > 0, r
