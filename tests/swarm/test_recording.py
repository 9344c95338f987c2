"""run.mcap: written by the tap's recorder, read back by the mcap library, replayed exactly."""

from __future__ import annotations

import asyncio
import collections
import json
from pathlib import Path
from typing import Any

import msgspec
import pytest
from mcap.reader import make_reader

from protocol.bus import Sample
from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import LidarScan, RobotRange, SensorFrame, StateBroadcast
from protocol.scenario import load_scenario
from swarm.launcher import RECORDING, RunOptions, run_swarm_tap
from swarm.recording import Recorder, RecordingError, _to_object, _to_wire, read_recording
from swarm.replay import replay
from swarm.summary import Summary
from swarm.tap import Tap


def _short(name: str, duration_s: float) -> Any:
    sc = load_scenario(name)
    return sc.with_overrides(duration_s=duration_s, warmup_s=duration_s / 2)


@pytest.fixture(scope="module")
def memory_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Summary, Tap, Path]:
    out = tmp_path_factory.mktemp("rec")
    opts = RunOptions(transport="memory", out_dir=out, progress=False)
    summary, tap = asyncio.run(run_swarm_tap(_short("circle", 5.0), opts))
    return summary, tap, out / RECORDING


def test_every_channel_has_a_json_schema_and_counts_match_the_tap(
    memory_run: tuple[Summary, Tap, Path],
) -> None:
    summary, tap, path = memory_run
    counts: collections.Counter[str] = collections.Counter()
    with path.open("rb") as f:
        reader = make_reader(f)
        summ = reader.get_summary()
        assert summ is not None
        for ch in summ.channels.values():
            schema = summ.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema" and ch.message_encoding == "json", ch
            json.loads(schema.data)  # a parseable schema document
        for schema, channel, msg in reader.iter_messages():
            assert schema is not None
            counts[channel.topic] += 1
            body = json.loads(schema.data)
            obj = json.loads(msg.data)
            assert "$ref" not in schema.data.decode()  # inlined: viewers need not resolve
            assert body["type"] == "object", channel.topic
            assert set(body["required"]) <= set(obj) <= set(body["properties"]), channel.topic
    assert counts == tap.messages_by_key == collections.Counter(summary.messages_by_key)
    assert sum(counts.values()) == tap.samples
    state = [k for k in counts if k.endswith("/state")]
    assert sum(counts[k] for k in state) == summary.totals.state_messages > 0


def test_replay_reproduces_the_summary(memory_run: tuple[Summary, Tap, Path]) -> None:
    summary, _, path = memory_run
    again, _, _ = replay(path)
    assert again.robots == summary.robots
    assert again.totals == summary.totals
    assert again.messages_by_key == summary.messages_by_key


def test_publish_time_is_sim_time_and_log_time_receive_order(
    memory_run: tuple[Summary, Tap, Path],
) -> None:
    _, _, path = memory_run
    rec = read_recording(path)
    last_log = 0
    for m in rec.messages():
        assert m.log_time_ns >= last_log
        last_log = m.log_time_ns
        t = getattr(m.message, "t", None)
        if t is not None:
            assert m.publish_time_ns == round(t * 1e9)
    assert rec.run["transport"] == "memory" and rec.scenario.duration_s == 5.0


def test_json_form_round_trips_nested_messages() -> None:
    frame = SensorFrame(
        robot=2,
        frame=7,
        t=0.7,
        robot_ranges=[RobotRange(module=0, peer=1, peer_module=1, range_m=1.5)],
        anchor_ranges=[],
        odom_v=(0.1, -0.2),
        heading=0.3,
        lidar=LidarScan(angle_min=-3.14, angle_step=0.1, max_range=8.0, ranges=[1.0, 2.0]),
    )
    obj = _to_object(frame)
    assert obj["type"] == "sensors" and obj["lidar"]["ranges"] == [1.0, 2.0]
    assert msgspec.convert(_to_wire(json.loads(json.dumps(obj))), SensorFrame) == frame


def test_undecodable_payloads_are_recorded_and_counted_on_replay(tmp_path: Path) -> None:
    sc = _short("circle", 1.0)
    keys = Keys("t1")
    tap = Tap(keys, sc.robots, sc.frames)
    rec = Recorder(tmp_path / RECORDING, sc)
    tap.on_sample = rec.record
    good = StateBroadcast(
        robot=1,
        seq=1,
        frame=0,
        t=0.0,
        x_bar=(0, 0),
        v_bar=(0, 0),
        sigma_x=0.1,
        mode="m",
        reason="first",
    )
    tap.consume(Sample(keys.state(1), encode(good)))
    tap.consume(Sample(keys.state(1), b"\xc1garbage"))
    tap.consume(Sample(keys.sensors(0), b"\xc1not a frame"))
    rec.close({"swarm_id": "t1", "transport": "memory", "wall_s": 0.0})
    again, replayed, _ = replay(tmp_path / RECORDING)
    assert replayed.invalid == tap.invalid == 1
    assert replayed.sensor_messages == 1 and replayed.sensor_bytes == tap.sensor_bytes
    assert int(replayed.state_messages[1]) == 1
    assert int(replayed.state_bytes[1]) == len(encode(good))
    assert again.totals.invalid_messages_at_tap == 1


def test_no_record_writes_no_mcap(tmp_path: Path) -> None:
    opts = RunOptions(transport="memory", out_dir=tmp_path, progress=False, record=False)
    asyncio.run(run_swarm_tap(_short("circle", 1.0), opts))
    assert (tmp_path / "scenario.json").exists() and not (tmp_path / RECORDING).exists()


def test_a_file_that_is_not_a_recording_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(RecordingError, match="not a readable MCAP"):
        read_recording(bad)
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "missing.mcap")


def test_a_failing_write_stops_the_recording_not_the_tap(tmp_path: Path) -> None:
    sc = _short("circle", 1.0)
    keys = Keys("t2")
    tap = Tap(keys, sc.robots, sc.frames)
    rec = Recorder(tmp_path / RECORDING, sc)
    tap.on_sample = rec.record

    def full_disk(*_: Any, **__: Any) -> None:
        raise OSError(28, "No space left on device")

    rec._writer.add_message = full_disk  # type: ignore[method-assign]
    tap.consume(Sample(keys.sensors(0), b"\x00"))
    tap.consume(Sample(keys.sensors(1), b"\x00"))
    rec.close({"swarm_id": "t2"})
    assert tap.sensor_messages == 2
    assert isinstance(rec.error, OSError) and rec.messages == 0


def test_a_truncated_recording_is_a_clear_error(
    memory_run: tuple[Summary, Tap, Path], tmp_path: Path
) -> None:
    _, _, path = memory_run
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(RecordingError):
        replay(cut)


def test_log_time_is_the_samples_arrival_not_when_the_tap_got_to_it(tmp_path: Path) -> None:
    """A sample that waited 2 s in the tap's queue (a deferring tap) is logged when it came;
    one without an arrival stamp (an acknowledged request) when it is recorded."""
    import time

    sc = _short("circle", 1.0)
    keys = Keys("t2")
    now_ns = 10**18
    rec = Recorder(tmp_path / RECORDING, sc, clock=lambda: now_ns)
    state = encode(StateBroadcast(1, 1, 0, 0.0, (0.0, 0.0), (0.0, 0.0), 0.1, "m", "first"))
    rec.record(Sample(keys.state(1), state, time.monotonic() - 2.0))
    rec.record(Sample(keys.state(1), state))
    rec.close({"swarm_id": "t2", "transport": "memory", "wall_s": 0.0})
    with (tmp_path / RECORDING).open("rb") as f:
        logged = [m.log_time for _, _, m in make_reader(f).iter_messages()]
    assert now_ns - 2.1e9 < logged[0] <= now_ns - 2e9
    assert logged[1] == now_ns
