"""``python -m sim``: the simulator process of one swarm."""

from __future__ import annotations

from protocol.exitcode import exit_on_interrupt

# First: Ctrl-C among the imports below (zenoh, numpy, scipy: a second on a loaded
# machine) ends the process with its exit code, not a traceback. Only when run, not
# when a test imports the module.
if __name__ == "__main__":
    exit_on_interrupt()

import argparse
import logging
import sys
import textwrap
import time

from protocol.bus import Bus
from protocol.exitcode import ExitCode
from protocol.keys import Keys
from protocol.runtime import (
    add_bus_arguments,
    run_participant,
    settle_gc,
    single_thread_blas,
    yield_cpu,
)
from protocol.scenario import ScenarioError, load_scenario
from protocol.zenoh_bus import ZenohBus
from sim.params import format_params


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim",
        description=textwrap.fill(
            "The swarm simulator: moves the robots (the paper's 3-wheel omni robot with wheel "
            "limits and motor lag, or the eq. (8) double integrator), and every h publishes "
            "to each robot its UWB ranges (two modules per robot, to the other robots' "
            "modules and to fixed anchors within range; noise, NLOS bias, outliers, "
            "dropouts; a line of sight through an obstacle is NLOS), its odometry and, for "
            "lidar carriers, a lidar scan of the obstacles; takes their commands (lockstep: "
            "waits up to clock.deadline_s, realtime: applies them as they arrive; misses "
            "are counted) and publishes ground truth. Every physical parameter comes from "
            "the scenario file; all of them are listed below, and docs/scenario.md explains "
            "each. Normally started by `swarm run`.",
            88,
        ),
        epilog="scenario parameters (name = default (type): meaning [unit]):\n\n" + format_params(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", required=True, help="built-in scenario name or .toml/.json path")
    p.add_argument(
        "--clock",
        choices=["lockstep", "realtime"],
        help="override the scenario's clock.mode (lockstep: deterministic, faster than real "
        "time; realtime: wall clock, late commands apply when they arrive)",
    )
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    single_thread_blas()  # before numpy loads (sim.shell imports it)
    yield_cpu()  # before zenoh starts its threads
    from sim.shell import SimError, run_sim

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="sim: %(message)s")
    try:
        scenario = load_scenario(args.scenario)
        if args.clock:
            scenario = scenario.with_overrides(clock={"mode": args.clock})
        if args.seed is not None:
            scenario = scenario.with_overrides(seed=args.seed)
    except ScenarioError as exc:  # a bad file or override (a negative --seed): one line
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.SCENARIO
    keys = Keys(args.swarm_id)
    settle_gc()  # start-up is done: what it built is never collected

    async def serve(bus: Bus) -> int:
        try:
            await run_sim(bus, scenario, keys, cpu=time.process_time)  # its own process
        except SimError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return ExitCode.FAILED
        return ExitCode.OK

    return run_participant(
        lambda: ZenohBus.open(args.mode, connect=args.connect, config_file=args.zenoh_config),
        serve,
    )


if __name__ == "__main__":
    sys.exit(main())
