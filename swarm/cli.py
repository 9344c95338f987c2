"""The ``swarm`` command line."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import re
import sys
import textwrap
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TypeAlias, get_args, get_type_hints

import msgspec

from agents.accel import PURE_ENV
from protocol.bus import Bus, BusError
from protocol.exitcode import ExitCode, exit_code_table
from protocol.runtime import (
    config_file,
    endpoint,
    loss_percent,
    run_participant,
    single_thread_blas,
    swarm_id,
)
from protocol.scenario import (
    ControlSpec,
    Scenario,
    ScenarioError,
    TriggerSpec,
    builtin_names,
    load_scenario,
    resize,
)
from protocol.zenoh_bus import ZenohBus
from swarm import INTERRUPTED_LINE
from swarm.launcher import (
    RECORDING,
    REPLAY_DIR,
    RunError,
    RunOptions,
    fit_to_size,
    run_swarm,
)
from swarm.recording import RecordingError
from swarm.report import SUMMARY_FILE, format_table, write_summary
from swarm.step_bench import DEFAULT_DURATION_S, DEFAULT_REPEATS, DEFAULT_ROBOTS
from swarm.table import Column, format_rows
from swarm.trigger_bench import (
    CONFIGS,
    DEFAULT_CASES,
    compare_triggers,
    format_verdict,
    paper_literal,
    verdict,
)

__all__ = ["build_parser", "main", "run_command"]

#: what ``add_subparsers`` returns: add commands to it
_Commands: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


def _finite_float(text: str, zero: bool) -> float:
    """An argparse type: a finite number > 0, or >= 0 with ``zero``."""
    v = float(text)
    if not (math.isfinite(v) and (v > 0 or (zero and v == 0))):
        raise argparse.ArgumentTypeError(
            f"must be a finite number {'>=' if zero else '>'} 0, got {text}"
        )
    return v


def _positive_float(text: str) -> float:
    return _finite_float(text, zero=False)


def _non_negative_float(text: str) -> float:
    return _finite_float(text, zero=True)


#: the default of `swarm run --connect ... --credentials DIR`
CREDENTIALS_ENV = "SWARM_CREDENTIALS"
#: --hosts-per-process, wherever a command runs swarms of processes
HOSTS_HELP = (
    "robots per agent process (`python -m agents --ids`; default: 1 up to 32 robots, then as "
    "many as keep about 16 agent processes)"
)
#: --hosts-per-process with --transport memory, refused: it would be ignored
HOSTS_WITH_MEMORY = (
    "--hosts-per-process groups robots into agent processes; --transport memory runs them "
    "all in this one"
)
#: --duration of the commands that run a scenario otherwise as it is
SCENARIO_DURATION_HELP = "run length [s] (default: the scenario's, 60 s for circle)"


def _int_at_least(text: str, least: int) -> int:
    v = int(text)
    if v < least:
        raise argparse.ArgumentTypeError(f"must be >= {least}, got {text}")
    return v


def _positive_int(text: str) -> int:
    return _int_at_least(text, 1)


def _pings(text: str) -> int:
    """``--pings``: two round trips at least (their percentiles need two)."""
    return _int_at_least(text, 2)


def _add_out(p: argparse.ArgumentParser, default: str) -> None:
    """``--out DIR`` with a fixed default directory."""
    p.add_argument(
        "--out",
        type=Path,
        default=Path(default),
        metavar="DIR",
        help=f"output directory (default: {default})",
    )


def _add_transport(p: argparse.ArgumentParser) -> None:
    """``--transport zenoh|memory`` for the commands that run whole swarms."""
    p.add_argument(
        "--transport",
        choices=["zenoh", "memory"],
        default="zenoh",
        help="zenoh (default): real processes; memory: in this process (the same per-robot "
        "results in lockstep, quicker)",
    )


def _case(text: str) -> tuple[str, int]:
    name, sep, n = text.rpartition(":")
    if not sep or not name or not n.isdigit() or int(n) < 1:
        raise argparse.ArgumentTypeError(f"case {text!r} is not SCENARIO:ROBOTS (e.g. circle:10)")
    return name, int(n)


def _runs_dir(name: str, prefix: str = "") -> Path:
    """The default output directory ``runs/<prefix><name>`` of a scenario, its name made
    one safe path chunk (a name "../../etc/x" wrote outside runs/; "" into runs/ itself)."""
    chunk = re.sub(r"[^A-Za-z0-9_-]+", "_", name) or "scenario"
    return Path("runs") / f"{prefix}{chunk}"


def _int_list(text: str, least: int = 1, like: str = "4,10,30") -> list[int]:
    try:
        out = [int(x) for x in text.replace(" ", ",").split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like {like}, got {text!r}") from None
    if not out or min(out) < least:
        raise argparse.ArgumentTypeError(f"expected numbers >= {least} like {like}, got {text!r}")
    return list(dict.fromkeys(out))  # once each: a size given twice wrote its runs twice


def _seed_list(text: str) -> list[int]:
    """``--seeds``: random seeds, 0 included (a scenario's seed is any integer >= 0)."""
    return _int_list(text, least=0, like="1,2,3")


TRIGGER_RULES = ("guarded", "dynamic", "paper", "periodic")


def _trigger_list(text: str) -> list[str]:
    out = [x for x in text.replace(" ", ",").split(",") if x]
    bad = [x for x in out if x not in TRIGGER_RULES]
    if bad or not out:
        raise argparse.ArgumentTypeError(
            f"unknown trigger rule(s) {bad or text!r}; choose from {', '.join(TRIGGER_RULES)}"
        )
    return list(dict.fromkeys(out))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description=textwrap.fill(
            "Event-triggered multi-robot formation control over Zenoh: run a simulated "
            "swarm (one process per robot) and measure what it sends.",
            88,
        ),
        epilog="exit codes (also of python -m sim and python -m agents):\n"
        + exit_code_table()
        + f"\n\nenvironment:\n  {PURE_ENV}=1  run the robots' per-frame code as pure Python, not"
        " the\n                compiled core `make` builds (the same results to the bit;"
        '\n                README, "How it is built")',
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_run(sub)
    _add_scenarios(sub)
    _add_experiment(sub)
    _add_replay(sub)
    _add_bench(sub)
    _add_router(sub)
    _add_secure(sub)
    _add_schema(sub)
    return parser


def _add_run(sub: _Commands) -> None:
    run = sub.add_parser(
        "run",
        help="run a scenario: sim + one agent per robot, print a per-robot table",
        description="Run a scenario end to end: an embedded zenoh router (unless --connect), "
        "the simulator process and one agent process per robot, and a tap that counts every "
        "state message and byte per robot from the bus. Prints a per-robot table, the totals "
        "and what a frame cost in CPU by process, and writes DIR/summary.json (and "
        "DIR/scenario.json, the resolved scenario).",
    )
    _add_run_scenario(run)
    _add_run_bus(run)
    _add_run_output(run)
    run.set_defaults(func=cmd_run)


def _add_setting_flag(
    parser: argparse.ArgumentParser, flag: str, spec: type, field: str, section: str
) -> None:
    """A flag that overrides the scenario's choice ``section.field``: its choices and help
    from the schema itself (protocol/scenario.py), so the two never say different things."""
    hint = get_type_hints(spec, include_extras=True)[field]
    literal, meta = hint.__origin__, hint.__metadata__[0]
    text = meta.description.replace("%", "%%")  # argparse %-formats help strings
    parser.add_argument(
        flag,
        choices=list(get_args(literal)),
        help=f"overrides the scenario's {section}.{field}: {text}",
    )


def _add_run_scenario(run: argparse.ArgumentParser) -> None:
    """The scenario and the overrides of its settings."""
    run.add_argument(
        "scenario",
        nargs="?",
        default="circle",
        metavar="SCENARIO",
        help=f"built-in scenario ({', '.join(builtin_names())}; default: circle) or path to "
        "a .toml file",
    )
    run.add_argument("--robots", type=_positive_int, help="number of robots (default: scenario's)")
    run.add_argument(
        "--duration",
        type=_positive_float,
        metavar="S",
        help=f"{SCENARIO_DURATION_HELP}; the RMSE leaves out the scenario's warm-up, at "
        "most half the run (10 s of 60; 2.5 s of --duration 5), which the run's header line "
        "says",
    )
    run.add_argument(
        "--trigger",
        choices=["event", "periodic"],
        default="event",
        help="event (default): broadcast state only when the trigger fires (the scenario's "
        "rule); periodic: broadcast every frame (the baseline)",
    )
    run.add_argument(
        "--rule",
        choices=["guarded", "eq14", "paper", "dynamic"],
        help="which event-trigger rule (default: the scenario's trigger.rule): eq14 = "
        "eqs. 12-14 on the paper's e_ix plus a noise term and a heartbeat; paper = "
        "eqs. 12-14 exactly as written; guarded = hold error of the broadcast state with a "
        "dead-band; dynamic = Girard's dynamic rule on the guarded quantities",
    )
    run.add_argument(
        "--paper-literal",
        action="store_true",
        help="the paper's trigger, hold, sampling and delay as written: trigger.rule = "
        "paper (eqs. 12-14, no noise term, no heartbeat), trigger.hold = zero (every state "
        "held zero-order), control.sample = trigger (eq. 11: u from δ held at the last "
        "trigger instant) and control.delay_s = h/2 (eq. 11's τ, 0 <= τ <= h); nothing "
        "else: the supervisor still switches the followers' law (l-φ, l-l), whose δ the "
        "rule watches. Not with --rule or --trigger periodic",
    )
    run.add_argument("--seed", type=int, help="random seed (default: scenario's)")
    run.add_argument(
        "--localisation",
        choices=["relative", "anchors"],
        help="overrides the scenario's localisation.followers: relative (the paper's loop: "
        "each follower fixes its neighbours from its own two UWB modules, no anchor range) "
        "or anchors (followers localise from the arena's anchors); the leader keeps the "
        "scenario's localisation.leader",
    )
    run.add_argument(
        "--hold",
        choices=["manoeuvre", "decay", "zero"],
        help="overrides the scenario's trigger.hold: decay (default) = manoeuvre, and every "
        "other broadcast of a follower held as its return to its slot (its velocity decaying "
        "with trigger.hold_decay_s, 1 s); manoeuvre = while the leader avoids an obstacle, it "
        "and the followers going with it also broadcast their acceleration, neighbours hold "
        "their state to second order and followers feed the leader's forward, every other "
        "broadcast held zero-order; zero = every broadcast held zero-order, as the paper does",
    )
    _add_setting_flag(run, "--deadband", TriggerSpec, "deadband_sigma", "trigger")
    _add_setting_flag(run, "--neighbour-velocity", ControlSpec, "neighbour_velocity", "control")
    _add_setting_flag(run, "--switch-broadcast", TriggerSpec, "switch_broadcast", "trigger")
    run.add_argument(
        "--clock",
        choices=["lockstep", "realtime"],
        help="lockstep: deterministic, faster than real time; realtime: wall clock "
        "(default: scenario's clock.mode)",
    )


def _add_run_bus(run: argparse.ArgumentParser) -> None:
    """Which bus the run uses and how it joins it."""
    run.add_argument(
        "--transport",
        choices=["zenoh", "memory"],
        default="zenoh",
        help="zenoh (default): real processes over a zenoh router; memory: everything in "
        "this process",
    )
    run.add_argument(
        "--connect",
        metavar="ENDPOINT",
        type=endpoint,
        action="append",
        default=[],
        help="use an existing zenoh router at ENDPOINT (e.g. tcp/10.0.0.2:7447) instead of "
        "starting one (repeatable)",
    )
    run.add_argument(
        "--external",
        action="store_true",
        help="start no processes: observe a swarm whose sim and agents run elsewhere (docker "
        "compose, other hosts) with the same --swarm-id and scenario; needs --connect. Start "
        "it before the sim so that no frame is missed",
    )
    run.add_argument(
        "--secure",
        action="store_true",
        help="secured bus: the embedded router runs with user/password authentication and "
        "deny-by-default access control (each robot publishes only its own keys, only the "
        "sim publishes sensors, clock and truth); fresh credentials per run in DIR/secure, "
        "handed to each process through its environment",
    )
    run.add_argument(
        "--credentials",
        type=Path,
        metavar="DIR",
        help="with --connect to a secured router: directory of the services' credential "
        "files (tap.json5, sim.json5, robot<i>.json5, from `swarm secure credentials`; "
        "default with --connect: $SWARM_CREDENTIALS)",
    )
    run.add_argument(
        "--swarm-id", type=swarm_id, help="key-space id of this swarm (default: random per run)"
    )
    run.add_argument(
        "--loss",
        type=loss_percent,
        default=0.0,
        metavar="P",
        help="fault injection: each agent loses P%% of its state broadcasts before the bus, "
        "at random (seeded from the scenario's seed, counted per robot as loss_dropped); "
        "see `swarm bench loss`",
    )


def _add_run_output(run: argparse.ArgumentParser) -> None:
    """What the run writes and shows, and how its robots are hosted."""
    run.add_argument(
        "--out", type=Path, metavar="DIR", help="output directory (default: runs/SCENARIO)"
    )
    run.add_argument("--quiet", action="store_true", help="no progress display")
    run.add_argument(
        "--no-record",
        action="store_true",
        help="do not write DIR/run.mcap (by default every message the tap sees is recorded; "
        "open it in Foxglove or recompute the summary with `swarm replay`)",
    )
    run.add_argument(
        "--hosts-per-process",
        type=_positive_int,
        metavar="K",
        help=f"{HOSTS_HELP}. On a machine with fewer cores than robots, fewer and larger "
        "processes run faster (each robot stays its own zenoh participant); the results are "
        "the same",
    )


def _add_scenarios(sub: _Commands) -> None:
    sub.add_parser("scenarios", help="list the built-in scenarios").set_defaults(func=cmd_scenarios)


def _add_experiment(sub: _Commands) -> None:
    experiment = sub.add_parser(
        "experiment",
        help="the paper's experiments (circle, sine, obstacle): tables beside Tables 1-3, "
        "pictures like Figs. 6-8, recordings",
        description="Run the paper's experiments (§5) as real processes over zenoh on the "
        "lockstep clock, each event-triggered and periodic with the same seed. Prints one "
        "table per experiment beside the paper's Table 1 (circle), 2 (sine) or 3 (obstacle): "
        "per follower the mode switches and state broadcasts (the paper's \"state switching "
        'times" is compared with the mode switches; both are shown), RMSE and formation '
        "RMSE. Writes DIR/<name>/{summary.json,run.mcap,trajectories.png,error.png,"
        "events.png} (event-triggered), the same under DIR/<name>/periodic/, and "
        "DIR/report.md with the tables as markdown and links to the pictures.",
    )
    experiment.add_argument(
        "name",
        choices=["circle", "sine", "obstacle", "all"],
        metavar="EXPERIMENT",
        help="which experiment: circle, sine, obstacle, or all three",
    )
    _add_out(experiment, "runs/experiment")
    experiment.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    experiment.add_argument(
        "--duration",
        type=_positive_float,
        metavar="S",
        help="run length [s] (default: the scenario's, 60 s)",
    )
    _add_transport(experiment)
    experiment.set_defaults(func=cmd_experiment)


def _add_replay(sub: _Commands) -> None:
    replay = sub.add_parser(
        "replay",
        help="recompute a run's summary from its run.mcap recording alone",
        description="Read RUN.mcap (written by `swarm run` and `swarm experiment`), feed "
        "every recorded message through the same tap accounting as a live run, and print "
        "the per-robot table and write DIR/summary.json. Per-robot results equal the live "
        "run's; wall time and exit codes come from the recording's metadata.",
    )
    replay.add_argument("recording", type=Path, metavar="RUN.mcap", help="the recording")
    replay.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="where to write summary.json (default: RUN.mcap's directory + /replay)",
    )
    replay.set_defaults(func=cmd_replay)


def _add_bench(sub: _Commands) -> None:
    bench = sub.add_parser(
        "bench",
        help="benchmarks: `sim` (world step time), `bandwidth` (event-triggered against "
        "periodic traffic and error), `transport` (protocol against raw zenoh), `latency` "
        "(sensor frame to command), `step` (the controller on a recording), `trigger` (the "
        "trigger rules side by side), `ablation` "
        "(switching against each formation algorithm alone), `loss` (lost state broadcasts), "
        "`chaos` (a schedule of faults)",
        description="Benchmarks, measured in one run so that the ratios compare like with like.",
    )
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    for add in (
        _add_bench_sim,
        _add_bench_bandwidth,
        _add_bench_transport,
        _add_bench_latency,
        _add_bench_step,
        _add_bench_trigger,
        _add_bench_ablation,
        _add_bench_loss,
        _add_bench_chaos,
    ):
        add(bench_sub)


def _add_bench_sim(bench_sub: _Commands) -> None:
    bench_sim = bench_sub.add_parser(
        "sim",
        help="world step time (physics and all sensors) against the number of robots",
        description="Time one simulator frame, World.sense() + World.step(): omni wheel "
        "dynamics, UWB ranges between the modules of every robot pair within 6 m and to the "
        "anchors in range with the NLOS line-of-sight test against obstacles, odometry, and a "
        "180-ray lidar on every 10th robot; robots on a 1.5 m grid. Prints the median step "
        "time per size with the ratio to the previous size, and writes DIR/sim.json "
        '({"schema": "swarm.sim/1", "rows": [{"robots": N, "step_ms": t, ...}, ...], '
        "...}: `swarm schema sim`).",
    )
    _add_out(bench_sim, "runs/bench")
    bench_sim.add_argument(
        "--sizes",
        type=_positive_int,
        nargs="+",
        default=[10, 100, 1_000, 10_000],
        metavar="N",
        help="robot counts to time (default: 10 100 1000 10000)",
    )
    bench_sim.add_argument(
        "--min-time",
        type=_positive_float,
        default=1.0,
        metavar="S",
        help="time each size for at least this long [s] (and at least 10 steps; default: 1)",
    )
    bench_sim.set_defaults(func=cmd_bench_sim)


def _add_bench_bandwidth(bench_sub: _Commands) -> None:
    bench_bw = bench_sub.add_parser(
        "bandwidth",
        aliases=["comm"],
        help="state traffic and tracking error per swarm size and trigger rule, against "
        "periodic (alias: comm)",
        description="For each swarm size, seed and trigger rule, run the same scenario as "
        "real processes over zenoh (robots hosted several per process beyond 32; see "
        "--hosts-per-process) and print what the tap counted (state messages, bytes and "
        "bytes/s per robot), the follower RMSE and formation RMSE, and their ratios to the "
        "periodic run of the same size and seed (always run, first), with issue 9's goals. "
        "With several --seeds it then prints each size's and trigger's means over the seeds "
        "(ratios of the means, and the worst seed's), and judges the goals on those: one "
        "seed's RMSE ratio moves by up to 0.4 from seed to seed (0.88x-1.26x at 20 robots). "
        'Writes DIR/bandwidth.json ({"schema": "swarm.bandwidth/1", "rows": [...], "means": '
        "[...], ...}: `swarm schema bandwidth`), DIR/bandwidth.png "
        "and every run's summary.json under DIR/<N>-<trigger>/ (DIR/<N>-<trigger>-seed<S>/ "
        "with several seeds).",
    )
    bench_bw.add_argument(
        "scenario_arg", nargs="?", metavar="SCENARIO", help="same as --scenario (old form)"
    )
    bench_bw.add_argument("--scenario", help="scenario (default: circle)")
    bench_bw.add_argument(
        "--robots",
        type=_int_list,
        default=[4, 10, 30, 100],
        metavar="N,N,...",
        help="swarm sizes (default: 4,10,30,100)",
    )
    bench_bw.add_argument(
        "--triggers",
        type=_trigger_list,
        default=["guarded", "dynamic", "paper", "periodic"],
        metavar="RULE,...",
        help="trigger rules: guarded, dynamic, paper, periodic (default: all four)",
    )
    bench_bw.add_argument(
        "--seeds",
        type=_seed_list,
        default=[],
        metavar="S,S,...",
        help="random seeds, each run at every size and trigger (default: the scenario's "
        "seed; e.g. 1,2,3 for means over three)",
    )
    bench_bw.add_argument(
        "--duration",
        type=_positive_float,
        metavar="S",
        help=f"{SCENARIO_DURATION_HELP}: a shorter run counts mostly the first broadcasts "
        "and the warm-up, and flatters the event trigger's accuracy; --duration 20 for a "
        "quick look",
    )
    _add_setting_flag(
        bench_bw, "--neighbour-velocity", ControlSpec, "neighbour_velocity", "control"
    )
    _add_setting_flag(bench_bw, "--hold", TriggerSpec, "hold", "trigger")
    _add_setting_flag(bench_bw, "--deadband", TriggerSpec, "deadband_sigma", "trigger")
    _add_setting_flag(bench_bw, "--switch-broadcast", TriggerSpec, "switch_broadcast", "trigger")
    _add_transport(bench_bw)
    bench_bw.add_argument("--hosts-per-process", type=_positive_int, metavar="K", help=HOSTS_HELP)
    _add_out(bench_bw, "runs/bench-bandwidth")
    bench_bw.set_defaults(func=cmd_bench_bandwidth)


def _add_bench_transport(bench_sub: _Commands) -> None:
    bench_tr = bench_sub.add_parser(
        "transport",
        help="protocol layer (encode, bus, decode, asyncio) against raw zenoh, one run",
        description="In one run: raw zenoh publisher-to-subscriber throughput and ping-pong "
        "round trip at the size of an encoded state broadcast, and the same through the "
        "protocol layer (encode, ZenohBus, TypedSubscription decode, asyncio), between this "
        "process (the router) and a child process. Raw throughput is measured with the "
        "protocol's QoS (BLOCK, express) and batched (zenoh's default). Writes "
        "DIR/transport.json.",
    )
    bench_tr.add_argument(
        "--messages",
        type=_positive_int,
        default=50_000,
        help="messages per throughput phase (default: 50000)",
    )
    bench_tr.add_argument(
        "--pings",
        type=_pings,
        default=2_000,
        help="round trips per latency phase (>= 2; default: 2000)",
    )
    bench_tr.add_argument(
        "--repeats",
        type=_positive_int,
        default=3,
        help="alternate raw and protocol this often (default: 3)",
    )
    _add_out(bench_tr, "runs/bench-transport")
    bench_tr.set_defaults(func=cmd_bench_transport)


def _add_bench_latency(bench_sub: _Commands) -> None:
    bench_lat = bench_sub.add_parser(
        "latency",
        help="sensor frame to command on the realtime clock, 4 and 30 robots",
        description="Run the scenario on the realtime clock for each size, as real processes "
        "joined to a router in this process that timestamps every sensor frame and command "
        "passing it; prints p50/p99/max of sensor frame -> its command per robot and frame "
        "(and the sim's own maximum), the robots' Brain.step times and their turnarounds "
        "(a frame's arrival in the agent's process to its command's publication: the rest of "
        "the latency is the network's; median robot's median, slowest robot's p99) and "
        "writes DIR/latency.json. The times are the router's own stamps of each arrival; "
        "observer_p99_ms is the same tail by the observing client's Python callback, which "
        "waits for the GIL the tap in this process holds.",
    )
    bench_lat.add_argument("--scenario", default="circle", help="scenario (default: circle)")
    bench_lat.add_argument(
        "--robots", type=_int_list, default=[4, 30], metavar="N,N,...", help="default: 4,30"
    )
    bench_lat.add_argument(
        "--duration",
        type=_positive_float,
        default=20.0,
        metavar="S",
        help="run length [s] (default: 20)",
    )
    bench_lat.add_argument("--hosts-per-process", type=_positive_int, metavar="K", help=HOSTS_HELP)
    bench_lat.add_argument(
        "--sched",
        action="store_true",
        help="also trace the scheduler with `perf sched record` (Linux; needs perf, and root "
        "or kernel.perf_event_paranoid <= -1) and report, for each frame's latency window "
        "(its first sensor frame to its last command at the router), the CPU each process "
        "spent in it, how long the agents waited for a core and how busy the cores were; "
        "draws the median and the 99th-percentile frame core by core to "
        "DIR/<N>-realtime/timeline.png (perf's file beside it: sched.data)",
    )
    _add_out(bench_lat, "runs/bench-latency")
    bench_lat.set_defaults(func=cmd_bench_latency)


def _add_bench_step(bench_sub: _Commands) -> None:
    bench_step = bench_sub.add_parser(
        "step",
        help="the robots' controller (Brain.step) timed on a run's recording, compiled "
        "against pure Python",
        description="Replay a recording's sensor frames and state broadcasts, in the order "
        "the tap consumed them, into fresh brains in one process: first once to check that "
        "every step gives the recorded command and broadcast (a nominal lockstep run "
        "reproduces to the bit; a run with faults or --loss does not: liveliness and the "
        "lost broadcasts are not recorded), then once timed, wall and CPU. That is done "
        "--repeat times for the compiled core (if `make` built it) and for pure Python, "
        "alternating, each pass in a child process. Without --recording, first runs the "
        "scenario on the memory transport, recording into DIR/run. Prints each build's "
        "mean CPU time and wall p50 and p99 of a step and the ratio, writes DIR/step.json, "
        "and exits 1 if the replay differs from the recording.",
    )
    bench_step.add_argument(
        "--recording",
        type=Path,
        metavar="MCAP",
        help="a run.mcap of `swarm run` to replay (instead of --scenario, --robots, --duration)",
    )
    bench_step.add_argument("--scenario", help="scenario to record (default: circle)")
    bench_step.add_argument(
        "--robots",
        type=_positive_int,
        metavar="N",
        help=f"robots to record (default: {DEFAULT_ROBOTS})",
    )
    bench_step.add_argument(
        "--duration",
        type=_positive_float,
        metavar="S",
        help=f"run length to record [s] (default: {DEFAULT_DURATION_S:g})",
    )
    bench_step.add_argument(
        "--repeat",
        type=_positive_int,
        default=DEFAULT_REPEATS,
        metavar="K",
        help=f"timed passes per build (default: {DEFAULT_REPEATS})",
    )
    bench_step.add_argument(
        "--profile",
        type=_positive_int,
        default=0,
        metavar="N",
        help="also replay once in pure Python under cProfile and print the N functions with "
        "the largest share of the step's time",
    )
    bench_step.add_argument(
        "--idle",
        type=_non_negative_float,
        default=0.0,
        metavar="MS",
        help="sleep MS ms after each timed step, as a live agent waits for its next frame, "
        "so that each step starts with cooled caches (default: 0, back to back)",
    )
    bench_step.add_argument(
        "--instructions",
        action="store_true",
        help="also count the instructions of a compiled step under valgrind's callgrind "
        "(one more replay, about 50x slower): a figure the machine's speed does not move",
    )
    _add_out(bench_step, "runs/bench-step")
    bench_step.set_defaults(func=cmd_bench_step)


def _add_bench_trigger(bench_sub: _Commands) -> None:
    bench_trig = bench_sub.add_parser(
        "trigger",
        help="trigger rules side by side: guarded, eq14, paper-literal (messages, RMSE)",
        description="Run each case (default: circle, sine, obstacle with 4 robots; circle "
        "with 10 and 20) under each trigger configuration, same seed, lockstep: guarded "
        "(hold error of x̄ with a dead-band of 3σ of the hold error), eq14 (eqs. 12-14 on "
        "the paper's e_ix plus a noise term ε = noise_sigmas x σ of δ, and a heartbeat) "
        "and paper-literal (what `swarm run --paper-literal` sets). Prints state messages, "
        "the ratio to periodic, heartbeats, follower RMSE and max error, formation RMSE, "
        "then eq14 / guarded per case and whether eq14 is within 10%. Writes "
        "DIR/trigger.json and each run's summary under DIR.",
    )
    bench_trig.add_argument(
        "--cases",
        nargs="+",
        type=_case,
        metavar="SCENARIO:N",
        help="cases as scenario:robots (default: "
        + " ".join(f"{s}:{n}" for s, n in DEFAULT_CASES)
        + ")",
    )
    bench_trig.add_argument(
        "--configs",
        nargs="+",
        choices=list(CONFIGS),
        default=list(CONFIGS),
        help="configurations to run (default: all)",
    )
    bench_trig.add_argument(
        "--duration", type=_positive_float, metavar="S", help="run length [s] (default: scenario's)"
    )
    bench_trig.add_argument(
        "--noise-sigmas",
        type=float,
        metavar="D",
        help="trigger.noise_sigmas, the factor d of eq14's noise term (default: scenario's, 3)",
    )
    _add_transport(bench_trig)
    _add_out(bench_trig, "runs/bench-trigger")
    bench_trig.set_defaults(func=cmd_bench_trigger)


def _add_bench_loss(bench_sub: _Commands) -> None:
    bench_loss = bench_sub.add_parser(
        "loss",
        help="message loss: RMSE and messages at 0/10/30/50%% lost broadcasts, event vs periodic",
        description="Run the scenario (same seed, lockstep) with each loss rate (every agent "
        "loses that share of its state broadcasts before the bus, seeded and counted: "
        "`swarm run --loss P`), with the guarded event trigger and with periodic "
        "broadcasting. Prints follower RMSE, formation RMSE, state messages sent and lost; "
        "writes DIR/loss.json and each run's summary under DIR.",
    )
    bench_loss.add_argument(
        "scenario", nargs="?", default="circle", metavar="SCENARIO", help="default: circle"
    )
    bench_loss.add_argument(
        "--levels",
        nargs="+",
        type=loss_percent,
        metavar="P",
        help="loss rates [%%] (default: 0 10 30 50)",
    )
    bench_loss.add_argument(
        "--duration", type=_positive_float, metavar="S", help=SCENARIO_DURATION_HELP
    )
    bench_loss.add_argument("--seed", type=int, help="random seed (default: scenario's)")
    _add_transport(bench_loss)
    _add_out(bench_loss, "runs/bench-loss")
    bench_loss.set_defaults(func=cmd_bench_loss)


def _add_bench_chaos(bench_sub: _Commands) -> None:
    chaos = bench_sub.add_parser(
        "chaos",
        help="one realtime run through a schedule of faults, and a fault report",
        description="A 90 s realtime run over a router this bench owns, through a schedule "
        "of faults: kill and restart a follower, freeze a follower for 4 s, restart the "
        "router, 30% loss of state broadcasts for 10 s, kill the leader. Prints a fault "
        "report (when each was injected, detected and recovered from, the followers' RMSE "
        "before, during and after) and writes DIR/chaos.json and the run's summary.",
    )
    chaos.add_argument(
        "scenario", nargs="?", default="circle", metavar="SCENARIO", help="default: circle"
    )
    _add_out(chaos, "runs/bench-chaos")
    chaos.set_defaults(func=cmd_bench_chaos)


def _add_bench_ablation(bench_sub: _Commands) -> None:
    bench_abl = bench_sub.add_parser(
        "ablation",
        help="the supervisor switching against each formation algorithm pinned alone",
        description="Run the scenario (same seed) with the state-switching supervisor and "
        "with the followers pinned to each single algorithm (supervisor.fixed_mode: l-phi, "
        "l-l, behaviour, virtual_structure, and eq. (11)'s consensus law), as real processes "
        "over zenoh in lockstep by default. Prints formation RMSE, tracking RMSE, state "
        "messages and switches per configuration, and whether switching beats the best "
        "single algorithm; writes DIR/ablation.json and each run's summary under DIR.",
    )
    bench_abl.add_argument(
        "scenario", nargs="?", default="circle", metavar="SCENARIO", help="default: circle"
    )
    bench_abl.add_argument(
        "--duration", type=_positive_float, metavar="S", help=SCENARIO_DURATION_HELP
    )
    bench_abl.add_argument("--seed", type=int, help="random seed (default: scenario's)")
    _add_transport(bench_abl)
    bench_abl.add_argument(
        "--out", type=Path, metavar="DIR", help="output directory (default: runs/ablation-SCENARIO)"
    )
    bench_abl.set_defaults(func=cmd_bench_ablation)


def _add_router(sub: _Commands) -> None:
    router = sub.add_parser(
        "router",
        help="run a zenoh router that swarms on several hosts join with --connect",
        description="A zenoh router in this Python process (the same one `swarm run` embeds): "
        "multicast scouting off, listening on the given endpoints until Ctrl-C or SIGTERM, "
        "which stop it with exit code 0: that is how a router ends.",
    )
    router.add_argument(
        "--listen",
        metavar="ENDPOINT",
        type=endpoint,
        action="append",
        help="endpoint to listen on (repeatable; default: the config's, else tcp/0.0.0.0:7447)",
    )
    router.add_argument(
        "--config",
        type=config_file,
        metavar="FILE",
        help="zenoh router config (json5), e.g. deploy/router.json5: authentication, access "
        "control, TLS; the same file the compose router (zenohd) reads",
    )
    router.add_argument(
        "--root",
        type=Path,
        metavar="DIR",
        help="resolve the config's relative paths (secrets/, certs/) against DIR (default: "
        "the config file's directory)",
    )
    router.set_defaults(func=cmd_router)


def _add_secure(sub: _Commands) -> None:
    secure = sub.add_parser(
        "secure",
        help="make a secured swarm's router config and credentials",
        description="Access control and credentials for a secured swarm (deploy/, README "
        "'Run a swarm on several machines'). Certificates for the TLS variant come from "
        "deploy/certs.sh.",
    )
    secure_sub = secure.add_subparsers(dest="secure", required=True, metavar="WHAT")
    _add_secure_config(secure_sub)
    _add_secure_credentials(secure_sub)


def _add_secure_config(secure_sub: _Commands) -> None:
    sec_config = secure_sub.add_parser(
        "config",
        help="write the router config (json5) for N robots",
        description="Write the router configuration: user/password authentication, access "
        "control deny by default, one zenoh user per service (tap, sim, robot0..robotN-1). "
        "deploy/router.json5 is this command's output for 4 robots.",
    )
    sec_config.add_argument("--robots", type=_positive_int, default=4, help="default: 4")
    sec_config.add_argument("--tls", action="store_true", help="TLS with mutual authentication")
    sec_config.add_argument("--out", type=Path, metavar="FILE", required=True)
    sec_config.set_defaults(func=cmd_secure_config)


def _add_secure_credentials(secure_sub: _Commands) -> None:
    sec_creds = secure_sub.add_parser(
        "credentials",
        help="write fresh random passwords for N robots",
        description="Write DIR/passwords.txt (the router's user:password dictionary) and one "
        "DIR/<user>.json5 per service (its zenoh credentials; give it to the service with "
        "--zenoh-config or $SWARM_ZENOH_CONFIG). Files are mode 0600. Never commit them.",
    )
    sec_creds.add_argument("--robots", type=_positive_int, default=4, help="default: 4")
    sec_creds.add_argument("--out", type=Path, metavar="DIR", required=True)
    sec_creds.add_argument(
        "--tls-dir",
        metavar="PATH",
        help="also name the TLS files (PATH/ca.pem, PATH/<user>.pem, PATH/<user>-key.pem "
        "from deploy/certs.sh) as the service will see them",
    )
    sec_creds.set_defaults(func=cmd_secure_credentials)


def _add_schema(sub: _Commands) -> None:
    from swarm.schemas import FILES

    schema = sub.add_parser(
        "schema",
        help="print the JSON schema of a file swarm writes (summary.json, the benches' files)",
        description="Print the JSON schema of a file swarm writes, generated from the msgspec "
        "types it is written with: every field's type, bounds, unit and meaning. Each file "
        "names its schema and version in its `schema` field (swarm.summary/1, ...).",
        epilog="files:\n" + "\n".join(f"  {name:<10} {f.written_by}" for name, f in FILES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    schema.add_argument("what", choices=list(FILES), metavar="FILE", help="which file's schema")
    schema.set_defaults(func=cmd_schema)


def resolve_scenario(args: argparse.Namespace, base: Scenario | None = None) -> Scenario:
    """The scenario with the command line's overrides applied (to ``base``, the scenario
    ``args`` names, if it is loaded already)."""
    sc = base if base is not None else load_scenario(args.scenario)
    if args.robots is not None and args.robots != sc.robots:
        sc = resize(sc, args.robots)
        sc = fit_to_size(sc, announce=True)
    if args.paper_literal:
        sc = paper_literal(sc)
    changes: dict[str, object] = {}
    if args.duration is not None:
        changes.update(duration_s=args.duration, warmup_s=min(sc.warmup_s, args.duration / 2))
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.clock is not None:
        changes["clock"] = {"mode": args.clock}
    if args.localisation is not None:
        changes["localisation"] = {"followers": args.localisation}
    control, trigger = _setting_overrides(args)
    if control:
        changes["control"] = control
    rule = sc.trigger.rule
    if args.trigger == "periodic":
        rule = "periodic"
    elif args.rule is not None:
        rule = args.rule
    elif rule == "periodic":
        rule = "guarded"
    return sc.with_overrides(**changes, trigger={"rule": rule, **trigger})


#: settings the run's header names already, or that a new size changes wholesale
_SHOWN = {"name", "robots", "duration_s", "warmup_s", "seed", "clock.mode", "trigger.rule"}


def changed_settings(base: Scenario, scenario: Scenario) -> list[str]:
    """``section.field=value`` for every scalar setting the command line changed from the
    scenario's file, beyond those the run's header names (so that two runs' headers tell
    them apart: `--localisation anchors`, `--hold zero`, `--paper-literal` ...)."""

    def leaves(obj: object, prefix: str = "") -> dict[str, object]:
        if isinstance(obj, dict):
            out: dict[str, object] = {}
            for key, value in obj.items():
                out.update(leaves(value, f"{prefix}{key}."))
            return out
        return {} if isinstance(obj, list) else {prefix[:-1]: obj}

    before, after = leaves(msgspec.to_builtins(base)), leaves(msgspec.to_builtins(scenario))
    return [
        f"{key}={after[key]:g}" if isinstance(after[key], float) else f"{key}={after[key]}"
        for key in after
        if key not in _SHOWN and before.get(key) != after[key]
    ]


def _setting_overrides(args: argparse.Namespace) -> tuple[dict[str, object], dict[str, object]]:
    """The ``control`` and ``trigger`` overrides of the setting flags given (`swarm run`,
    `swarm bench bandwidth`): --neighbour-velocity, --hold, --deadband, --switch-broadcast."""
    flags = (
        ("control", "neighbour_velocity", "neighbour_velocity"),
        ("trigger", "hold", "hold"),
        ("trigger", "deadband", "deadband_sigma"),
        ("trigger", "switch_broadcast", "switch_broadcast"),
    )
    out: dict[str, dict[str, object]] = {"control": {}, "trigger": {}}
    for section, flag, field in flags:
        value = getattr(args, flag, None)
        if value is not None:
            out[section][field] = value
    return out["control"], out["trigger"]


def _run_conflict(args: argparse.Namespace) -> str | None:
    """The first `swarm run` options given together that do not go together, as a message."""
    creds = args.secure or args.credentials
    conflicts = (
        (
            args.secure and args.connect,
            "--secure starts its own router; for a secured router elsewhere give "
            "--connect ENDPOINT --credentials DIR",
        ),
        (
            creds and (args.hosts_per_process or 1) > 1,
            "--secure and --credentials run one agent process per robot, each with "
            "its own credentials: leave out --hosts-per-process",
        ),
        (
            args.credentials and not Path(args.credentials).is_dir(),
            f"--credentials (or ${CREDENTIALS_ENV}) {args.credentials}: no such directory",
        ),
        (creds and args.transport == "memory", "--secure and --credentials need --transport zenoh"),
        (
            args.credentials and not args.connect,
            "--credentials is for --connect; use --secure locally",
        ),
        (args.connect and args.transport == "memory", "--connect needs --transport zenoh"),
        (args.hosts_per_process and args.transport == "memory", HOSTS_WITH_MEMORY),
        (
            args.paper_literal and (args.rule or args.trigger == "periodic"),
            "--paper-literal sets the rule itself; drop --rule / --trigger periodic",
        ),
        (
            args.rule and args.trigger == "periodic",
            "--rule chooses an event-trigger rule; drop it or --trigger periodic",
        ),
        (
            args.external and not (args.connect and args.swarm_id),
            "--external needs --connect ENDPOINT and --swarm-id ID",
        ),
    )
    return next((message for given, message in conflicts if given), None)


def cmd_run(args: argparse.Namespace) -> int:
    if args.credentials is None and args.connect and os.environ.get(CREDENTIALS_ENV):
        # Only for a router elsewhere: exported for a deployment, it refused local runs.
        args.credentials = Path(os.environ[CREDENTIALS_ENV])
    conflict = _run_conflict(args)
    if conflict:
        print(f"error: {conflict}", file=sys.stderr)
        return ExitCode.USAGE
    base = load_scenario(args.scenario)
    scenario = resolve_scenario(args, base)
    out = args.out or _runs_dir(scenario.name)
    opts = RunOptions(
        transport=args.transport,
        connect=args.connect,
        out_dir=out,
        swarm_id=args.swarm_id,
        progress=not args.quiet,
        external=args.external,
        record=not args.no_record,
        secure=args.secure,
        credentials=args.credentials,
        hosts_per_process=args.hosts_per_process,
        loss=args.loss,
    )
    changed = changed_settings(base, scenario)
    print(
        f"swarm: {scenario.name}, {scenario.robots} robots, {scenario.duration_s:g} s "
        f"(RMSE after {scenario.warmup_s:g} s), {scenario.trigger.rule} trigger, "
        f"{args.transport} transport, {scenario.clock.mode} clock, seed {scenario.seed}"
        + (f", {args.loss:g}% of state broadcasts lost" if args.loss else "")
        + (f"; set: {', '.join(changed)}" if changed else ""),
        file=sys.stderr,
    )
    if not scenario.arena.anchors:
        print(
            "swarm: warning: no arena anchors: absolute positions are unobservable, so "
            "rmse_m includes the swarm's drift from the reference path (form_m does not)",
            file=sys.stderr,
        )
    if (out / SUMMARY_FILE).exists():  # `swarm run circle` and its variants share one
        print(f"swarm: replacing the earlier run in {out} (--out DIR keeps it)", file=sys.stderr)
    summary = asyncio.run(run_swarm(scenario, opts))
    path = write_summary(summary, out)
    print(format_table(summary))
    print(f"summary: {path}")
    if opts.record:
        print(f"recording: {out / RECORDING}")
    return ExitCode.OK


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from swarm.bench import run_bench

    path = run_bench(list(args.sizes), args.out, min_time_s=args.min_time)
    print(f"bench: {path}")
    return ExitCode.OK


def cmd_bench_bandwidth(args: argparse.Namespace) -> int:
    from swarm.bandwidth import check_goals, format_means, plot, run_bandwidth

    control, trigger = _setting_overrides(args)
    if args.scenario_arg and args.scenario and args.scenario_arg != args.scenario:
        print(
            f"error: two scenarios, {args.scenario_arg!r} and --scenario {args.scenario!r}: "
            "give one",
            file=sys.stderr,
        )
        return ExitCode.USAGE
    if args.hosts_per_process and args.transport == "memory":
        print(f"error: {HOSTS_WITH_MEMORY}", file=sys.stderr)
        return ExitCode.USAGE
    scenario = load_scenario(args.scenario_arg or args.scenario or "circle").with_overrides(
        control=control, trigger=trigger
    )
    rows, means = run_bandwidth(
        scenario,
        args.robots,
        args.triggers,
        args.duration if args.duration is not None else scenario.duration_s,
        args.out,
        transport=args.transport,
        hosts=args.hosts_per_process,
        seeds=args.seeds,
    )
    several = any(len(m["seeds"]) > 1 for m in means)
    if several:
        print("\nmeans over the seeds (ratios of the means; *_worst: the worst seed's ratio):")
        print(format_means(means))
    for line in check_goals(means if several else rows):
        print(line)
    png = plot(rows, args.out / "bandwidth.png", means)
    print(f"bench: {args.out / 'bandwidth.json'}, {png} ({len(rows)} rows)")
    return ExitCode.OK


def cmd_bench_transport(args: argparse.Namespace) -> int:
    from protocol.transport_bench import TransportReport, measure
    from swarm.schemas import write_report

    print(
        f"bench: transport, {args.messages} messages and {args.pings} round trips per path",
        file=sys.stderr,
        flush=True,
    )
    r = measure(args.messages, args.pings, args.repeats)
    columns = (
        Column("path", width=28, left=True),
        Column("msgs/s", width=9),
        Column("rtt_p50_us", ".1f"),
        Column("rtt_p99_us", ".1f"),
    )
    rows = [
        (
            "raw zenoh (BLOCK, express)",
            r["raw_msgs_per_s"],
            r["raw_rtt_us_p50"],
            r["raw_rtt_us_p99"],
        ),
        ("raw zenoh (batched)", r["raw_batched_msgs_per_s"], None, None),
        (
            "protocol (encode..asyncio)",
            r["protocol_msgs_per_s"],
            r["protocol_rtt_us_p50"],
            r["protocol_rtt_us_p99"],
        ),
    ]
    print(format_rows(columns, rows))
    ratio = r["throughput_ratio"]
    ok = "met" if ratio is not None and ratio >= 0.5 else "MISSED"
    print(f"goal protocol throughput >= 50% of raw zenoh (same QoS): {ratio:.0%}, {ok}")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "transport.json"
    write_report(path, r, TransportReport)
    print(f"bench: {path}")
    return ExitCode.OK


def cmd_bench_latency(args: argparse.Namespace) -> int:
    from swarm.latency import GOAL_P99_MS, run_latency

    scenario = load_scenario(args.scenario)
    rows = run_latency(
        scenario, args.robots, args.duration, args.out, hosts=args.hosts_per_process,
        sched=args.sched,
    )  # fmt: skip
    for r in rows:
        if r["robots"] == 4:
            ok = "met" if r["p99_ms"] <= GOAL_P99_MS else "MISSED"
            print(
                f"goal sensor-to-command p99 <= {GOAL_P99_MS:g} ms at 4 robots: "
                f"{r['p99_ms']:.3f} ms, {ok}"
            )
    print(f"bench: {args.out / 'latency.json'}")
    return ExitCode.OK


def cmd_bench_step(args: argparse.Namespace) -> int:
    from swarm.bandwidth import run_once, variant
    from swarm.step_bench import format_table as format_steps
    from swarm.step_bench import run_step_bench

    recording = args.recording
    given = [f for f in ("scenario", "robots", "duration") if getattr(args, f) is not None]
    if recording is not None and given:
        print(f"error: --recording replays a run; drop --{', --'.join(given)}", file=sys.stderr)
        return ExitCode.USAGE
    if recording is None:
        base = load_scenario(args.scenario or "circle")
        robots, duration = args.robots or DEFAULT_ROBOTS, args.duration or DEFAULT_DURATION_S
        scenario = variant(base, robots, duration, base.trigger.rule)
        run_dir = args.out / "run"
        print(
            f"bench: step, recording {scenario.name} ({scenario.robots} robots, "
            f"{scenario.duration_s:g} s) on the memory transport into {run_dir}",
            file=sys.stderr,
            flush=True,
        )
        run_once(scenario, run_dir, "memory")
        recording = run_dir / RECORDING
    report = run_step_bench(
        recording, args.repeat, args.out, args.profile, args.idle, args.instructions
    )
    print(format_steps(report))
    if any(r.commands_differing or r.broadcasts_differing for r in report.rows):
        print(
            "bench: step: the replay differs from the recording: the brain changed since "
            "it was made, or the run had faults or --loss",
            file=sys.stderr,
        )
        return ExitCode.FAILED
    print(f"bench: {args.out / 'step.json'}")
    return ExitCode.OK


def cmd_experiment(args: argparse.Namespace) -> int:
    from swarm.experiment import EXPERIMENTS, run_experiments

    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    command = f"swarm experiment {args.name}" + "".join(
        f" --{flag} {value}"
        for flag, value in (
            ("out", args.out),
            ("seed", args.seed),
            ("duration", args.duration),
            ("transport", args.transport if args.transport != "zenoh" else None),
        )
        if value is not None
    )
    run_experiments(
        names,
        args.out,
        seed=args.seed,
        duration_s=args.duration,
        transport=args.transport,
        command=command,
    )
    return ExitCode.OK


def cmd_replay(args: argparse.Namespace) -> int:
    from swarm.replay import replay

    summary, _, recording = replay(args.recording)
    out = args.out or args.recording.parent / REPLAY_DIR
    path = write_summary(summary, out)
    print(format_table(summary, recorded=True))
    print(f"summary: {path}")
    if not recording.run:  # no run facts: the run never finished (Ctrl-C, a crash)
        print(
            f"swarm: the run did not finish; its recording holds {summary.totals.frames_recorded}"
            f" of its {summary.totals.frames} frames, and its robots count as lost where it "
            "ends",
            file=sys.stderr,
        )
    return ExitCode.OK


def cmd_bench_trigger(args: argparse.Namespace) -> int:
    cases = args.cases or list(DEFAULT_CASES)
    rows = compare_triggers(
        cases, args.configs, args.out, args.transport, args.duration, args.noise_sigmas
    )
    print(format_verdict(verdict(rows)))
    print(f"bench: {args.out / 'trigger.json'} ({len(rows)} runs)")
    return ExitCode.OK


def _bench_scenario(args: argparse.Namespace) -> Scenario:
    """The bench's scenario with its ``--duration`` (warm-up at most half) and ``--seed``."""
    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc = sc.with_overrides(
            duration_s=args.duration, warmup_s=min(sc.warmup_s, args.duration / 2)
        )
    if args.seed is not None:
        sc = sc.with_overrides(seed=args.seed)
    return sc


def cmd_bench_ablation(args: argparse.Namespace) -> int:
    from swarm.ablation import ablation, verdict

    sc = _bench_scenario(args)
    out = args.out or _runs_dir(sc.name, "ablation-")
    print(
        f"ablation: {sc.name}, seed {sc.seed}, {args.transport} transport, {sc.clock.mode} clock",
        file=sys.stderr,
    )
    rows = ablation(sc, out, args.transport)
    print(verdict(rows))
    print(f"ablation: {out / 'ablation.json'}")
    return ExitCode.OK


def cmd_bench_loss(args: argparse.Namespace) -> int:
    from swarm.loss import DEFAULT_LEVELS, bench_loss

    sc = _bench_scenario(args)
    print(
        f"bench loss: {sc.name}, {sc.robots} robots, {sc.duration_s:g} s, seed {sc.seed}, "
        f"{args.transport} transport, {sc.clock.mode} clock",
        file=sys.stderr,
    )
    bench_loss(sc, args.out, levels=args.levels or DEFAULT_LEVELS, transport=args.transport)
    print(f"bench: {args.out / 'loss.json'}")
    return ExitCode.OK


def cmd_bench_chaos(args: argparse.Namespace) -> int:
    from swarm.chaos import bench_chaos, format_report

    print("bench chaos: a 90 s realtime run with a schedule of faults", file=sys.stderr)
    faults = bench_chaos(load_scenario(args.scenario), args.out)
    print(format_report(faults))
    print(f"bench: {args.out / 'chaos.json'}")
    return ExitCode.OK


def cmd_scenarios(_: argparse.Namespace) -> int:
    columns = (Column("name", width=12, left=True), Column("description", left=True))
    rows = [(name, load_scenario(name).description) for name in builtin_names()]
    print(format_rows(columns, rows, header=False))
    return ExitCode.OK


def cmd_schema(args: argparse.Namespace) -> int:
    from swarm.schemas import schema_of

    print(json.dumps(schema_of(args.what), indent=2, ensure_ascii=False))
    return ExitCode.OK


def cmd_router(args: argparse.Namespace) -> int:
    if args.root and not args.config:
        print("error: --root resolves the paths of a --config file: give one", file=sys.stderr)
        return ExitCode.USAGE
    endpoints = args.listen or ([] if args.config else ["tcp/0.0.0.0:7447"])
    where = ", ".join(endpoints) or f"the endpoints in {args.config}"
    if args.config and endpoints:
        where += f" (config {args.config})"

    async def serve(bus: Bus) -> int:
        print(f"swarm router listening on {where}", file=sys.stderr, flush=True)
        await asyncio.Event().wait()
        return ExitCode.OK

    def open_bus() -> Awaitable[Bus]:
        return ZenohBus.open("router", listen=endpoints, config_file=args.config, root=args.root)

    code = run_participant(open_bus, serve)
    return ExitCode.OK if code == ExitCode.INTERRUPTED else code


def cmd_secure_config(args: argparse.Namespace) -> int:
    from swarm.secure import render_json5, router_config

    variant = "TLS with mutual authentication, " if args.tls else ""
    header = (
        f"Router of a secured swarm of {args.robots} robots: {variant}user/password "
        "authentication,\naccess control deny by default. Written by `swarm secure "
        f"config --robots {args.robots}{' --tls' if args.tls else ''} --out FILE`; "
        "regenerate, don't edit.\nRelative paths: against this file's directory."
    )
    conf = router_config(args.robots, tls=args.tls)
    args.out.write_text(render_json5(conf, header))
    print(f"router config: {args.out}")
    return ExitCode.OK


def cmd_secure_credentials(args: argparse.Namespace) -> int:
    from swarm.secure import write_credentials

    files = write_credentials(args.out, args.robots, args.tls_dir)
    print(f"credentials: {args.out / 'passwords.txt'} and {len(files)} client files")
    return ExitCode.OK


def main(argv: list[str] | None = None) -> int:
    single_thread_blas()  # this process (memory transport) and every child it starts
    return run_command(build_parser().parse_args(argv))


def run_command(args: argparse.Namespace) -> int:
    """Run the parsed command (``args.func``); a known error is one line and its exit code."""
    command: Callable[[argparse.Namespace], int] = args.func
    try:
        return command(args)
    except KeyboardInterrupt:
        print(f"{_end_progress()}{INTERRUPTED_LINE}", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except BrokenPipeError:  # the reader of stdout went away (`swarm schema summary | head`)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return ExitCode.FAILED
    except OSError as exc:
        if not _names_a_given_path(exc, args):
            raise  # a path of our own: a bug, with its traceback
        print(f"{_end_progress()}error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return ExitCode.USAGE
    except Exception as exc:
        code = _exit_code_of(exc)
        if code is None:
            raise
        # a run's progress line may be open on stderr: end it first
        lead = _end_progress() if code in (ExitCode.FAILED, ExitCode.BUS) else ""
        print(f"{lead}error: {exc}", file=sys.stderr)
        return code


def _names_a_given_path(exc: OSError, args: argparse.Namespace) -> bool:
    """Whether ``exc`` is about a path of the command line (``--out`` and its default, a
    recording, a scenario file) or one under it: an output directory that cannot be made
    is the user's to fix, and says so in one line."""
    if not isinstance(exc.filename, str | Path):
        return False
    failed = Path(exc.filename).absolute()
    given = [Path(v).absolute() for v in vars(args).values() if isinstance(v, str | Path) and v]
    return any(failed == g or g in failed.parents for g in given)


def _end_progress() -> str:
    """A newline that ends a run's open progress line, which only a terminal has (off a
    terminal, progress lines are whole lines, and the newline was an empty line)."""
    return "\n" if sys.stderr.isatty() else ""


#: the errors a command ends with, as one line and this exit code (the first match)
_ERROR_CODES: tuple[tuple[type[Exception] | tuple[type[Exception], ...], ExitCode], ...] = (
    ((ScenarioError, msgspec.ValidationError), ExitCode.SCENARIO),
    (BusError, ExitCode.BUS),
    (RecordingError, ExitCode.USAGE),
    (RunError, ExitCode.FAILED),
)


def _exit_code_of(exc: Exception) -> ExitCode | None:
    """The exit code of an error a command reports in one line (None: a bug, traceback)."""
    return next((code for kinds, code in _ERROR_CODES if isinstance(exc, kinds)), None)


if __name__ == "__main__":  # `python -m swarm.cli`: as `swarm` (swarm.__main__)
    from swarm.__main__ import main as guarded_main

    sys.exit(guarded_main())
