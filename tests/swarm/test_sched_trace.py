"""``swarm bench latency --sched``: perf's scheduler trace read, each frame's latency window
accounted core by core, and drawn (swarm/sched_trace.py, swarm/latency.py)."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest

from protocol.codec import encode
from protocol.keys import Keys
from protocol.messages import Command, SensorFrame
from protocol.transport_bench import Arrival
from swarm.cli import main
from swarm.latency import frame_windows, stamped_pairs
from swarm.sched_trace import (
    AGENTS,
    OTHER,
    PYTHON,
    SIM,
    ZENOH,
    CpuRun,
    SchedTrace,
    Trace,
    Window,
    check_perf,
    group_of,
    parse_timehist,
    role_of,
    summarise,
    usage,
)

SWARM = 100  # the bench's own pid in these traces
ROLES = {200: "sim", 301: "agent 0", 302: "agent 1"}

# What `perf sched timehist` prints (perf 6.1): three header lines, idle, a process's main
# thread (tid only), its other threads (tid/pid), names with spaces.
TIMEHIST = """\
           time    cpu  task name                       wait time  sch delay   run time
                        [tid/pid]                          (msec)     (msec)     (msec)
--------------- ------  ------------------------------  ---------  ---------  ---------
   24378.577603 [0000]  <idle>                              0.000      0.000      0.058
   24378.578000 [0001]  python3[301]                        1.000      0.250      0.500
   24378.578100 [0000]  rx-0[105/100]                       0.000      0.010      0.100
   24378.579000 [0001]  Web Content[7/7]                    0.000      0.000      0.200
"""


def _run(
    start: float, end: float, cpu: int, pid: int, comm: str = "python3", delay: float = 0.0
) -> CpuRun:
    return CpuRun(start, end, cpu, pid, pid, comm, delay)


def test_timehist_lines_become_runs_that_end_at_their_time() -> None:
    runs = parse_timehist(TIMEHIST)
    assert [(r.comm, r.tid, r.pid, r.cpu) for r in runs] == [
        ("python3", 301, 301, 1),
        ("rx-0", 105, 100, 0),
        ("Web Content", 7, 7, 1),
    ]
    main_thread = runs[0]
    assert main_thread.end == pytest.approx(24378.578)
    assert main_thread.start == pytest.approx(24378.578 - 0.0005)
    assert main_thread.delay == pytest.approx(0.00025)


def test_children_are_named_by_their_command_lines() -> None:
    py = ["/venv/bin/python3", "-P", "-m"]
    assert role_of([*py, "sim", "--scenario", "s.json"]) == "sim"
    assert role_of([*py, "agents", "--id", "3", "--scenario", "s.json"]) == "agent 3"
    assert role_of([*py, "agents", "--ids", "0-6"]) == "agents 0-6"
    assert role_of([*py, "protocol.transport_bench"]) is None
    assert role_of(["perf", "sched", "record"]) is None


def test_runs_count_to_the_agents_the_sim_or_this_process_by_thread() -> None:
    def group(pid: int, comm: str) -> str:
        return group_of(CpuRun(0.0, 1.0, 0, pid, pid, comm, 0.0), ROLES, SWARM)

    assert group(301, "python3") == group(302, "rx-1") == AGENTS
    assert group(200, "tx-0") == SIM
    assert group(SWARM, "rx-0") == group(SWARM, "acc-1") == ZENOH
    assert group(SWARM, "swarm") == group(SWARM, "python3") == PYTHON
    assert group(999, "kworker/0:1") == OTHER


def test_a_window_counts_what_ran_in_it_and_what_the_agents_waited() -> None:
    """Runs are clipped to the window; an agent's scheduling delay counts where it falls in
    the window; busy = CPU / (cores × window)."""
    w = Window(7, 10.000, 10.004, (10.003, 10.004))
    runs = sorted(
        [
            _run(9.999, 10.002, 0, 301),  # 2 of its 3 ms in the window
            _run(10.001, 10.004, 1, 302, delay=0.002),  # waited 10.000-10.001 in it: 1 ms
            _run(10.002, 10.003, 0, SWARM, "rx-0"),
            _run(10.003, 10.005, 0, 200),  # the sim, 1 ms in
            _run(10.010, 10.020, 1, 301),  # after the window
        ],
        key=lambda r: r.end,
    )
    u = usage(Trace.of(runs), w, ROLES, SWARM)  # two cores ran something
    assert u.frame == 7 and u.window_ms == pytest.approx(4.0)
    assert u.cpu_ms == pytest.approx({AGENTS: 5.0, SIM: 1.0, ZENOH: 1.0, PYTHON: 0.0, OTHER: 0.0})
    assert u.agents_wait_ms == pytest.approx(1.0)
    assert u.busy == pytest.approx(7.0 / 8.0)


def test_the_summary_keeps_windows_inside_the_trace_and_draws_two(tmp_path: Path) -> None:
    runs = sorted(
        [_run(1.0 + 0.1 * k, 1.0 + 0.1 * k + 0.001 * (k + 1), k % 2, 301) for k in range(10)],
        key=lambda r: r.end,
    )
    windows = [Window(k, 1.0 + 0.1 * k, 1.0 + 0.1 * k + 0.001 * (k + 1), ()) for k in range(10)]
    before = Window(99, 0.5, 0.6, ())  # the trace had not started
    s = summarise(runs, [before, *windows], ROLES, SWARM, tmp_path, tmp_path / "sched.data")
    assert s is not None
    assert s.frames == 10 and s.cores == 2
    # by window length: the median (nearest rank) and the 99th percentile, the longest
    assert (s.median.frame, s.p99.frame) == (4, 9)
    assert s.median.cpu_ms[AGENTS] == pytest.approx(5.0)
    assert s.mean_cpu_ms[AGENTS] == pytest.approx(5.5)
    assert Path(s.timeline).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summarise(runs, [before], ROLES, SWARM, tmp_path, tmp_path / "x") is None


def test_frame_windows_span_a_frames_first_sensor_frame_to_its_last_command() -> None:
    keys, offset = Keys("sched-test"), 1_000_000_000_000

    def at(key: str, payload: bytes, ms: float) -> Arrival:
        return Arrival(key, 0.0, payload, offset + round(ms * 1e6))

    def frame(i: int, k: int) -> bytes:
        return encode(SensorFrame(i, k, 0.1 * k, [], [], (0.0, 0.0), 0.0))

    records = [
        at(keys.sensors(0), frame(0, 5), 0.0),
        at(keys.sensors(1), frame(1, 5), 0.2),
        at(keys.cmd(1), encode(Command(1, 5, (0.0, 0.0))), 1.5),
        at(keys.cmd(0), encode(Command(0, 5, (0.0, 0.0))), 3.0),
        at(keys.sensors(0), frame(0, 6), 100.0),  # no command: no window
    ]
    (w,) = frame_windows(stamped_pairs(records), offset)
    assert w.frame == 5
    assert (w.start, w.end) == pytest.approx((0.0, 0.003))
    assert sorted(w.commands) == pytest.approx([0.0015, 0.003])


def test_without_perf_the_check_says_so_in_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("shutil.which", lambda _: None)
    with pytest.raises(RuntimeError, match="needs perf") as info:
        check_perf()
    assert "\n" not in str(info.value)


def test_a_perf_that_may_not_trace_gives_its_last_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("shutil.which", lambda _: "/usr/bin/perf")

    def refused(args: list[str], **kw: Any) -> subprocess.CompletedProcess[bytes]:
        err = b"Error:\nAccess to performance monitoring is restricted (perf_event_paranoid)\n"
        return subprocess.CompletedProcess(args, 255, b"", err)

    monkeypatch.setattr("subprocess.run", refused)
    with pytest.raises(RuntimeError, match="restricted") as info:
        check_perf()
    assert "\n" not in str(info.value)


def test_bench_latency_sched_without_perf_stops_before_any_run(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setattr("shutil.which", lambda _: None)
    assert main(["bench", "latency", "--robots", "2", "--sched", "--out", str(tmp_path)]) != 0
    err = capsys.readouterr().err
    assert "needs perf" in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())  # nothing was run


def test_the_tracer_stops_by_itself_if_the_bench_is_gone(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """perf traces the whole machine: it is started for a bounded time (`-- sleep S`), so
    a bench killed outright leaves no tracer running; the block's end stops it sooner."""
    started: list[Any] = []

    class Perf:
        def __init__(self, args: list[str], **kw: Any) -> None:
            self.args, self.signals = args, list[int]()
            started.append(self)

        def poll(self) -> int | None:
            return None

        def send_signal(self, sig: int) -> None:
            self.signals.append(sig)

        def wait(self, timeout: float | None = None) -> int:
            return 0

    monkeypatch.setattr("subprocess.Popen", Perf)
    with SchedTrace(tmp_path / "sched.data", "/usr/bin/perf", limit_s=320.0):
        pass
    (perf,) = started
    assert perf.args[:3] == ["/usr/bin/perf", "sched", "record"]
    assert perf.args[-3:] == ["--", "sleep", "320"]
    assert perf.signals == [signal.SIGINT]
