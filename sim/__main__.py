"""``python -m sim``: the simulator process of one swarm."""

from __future__ import annotations

import argparse
import logging
import sys

import msgspec

from protocol.bus import Bus
from protocol.keys import Keys
from protocol.runtime import add_bus_arguments, run_participant
from protocol.scenario import ScenarioError, load_scenario
from protocol.zenoh_bus import ZenohBus
from sim.shell import SimError, run_sim


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim",
        description=(
            "The swarm simulator: integrates the robots (eq. (8) double integrator), "
            "publishes every h each robot's UWB ranges (two modules, to the other robots' "
            "modules and to fixed anchors) and odometry, takes their commands and publishes "
            "ground truth. All physical parameters come from the scenario file "
            "(docs/scenario.md). Normally started by `swarm run`."
        ),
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
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="sim: %(message)s")
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.clock:
        scenario = msgspec.structs.replace(
            scenario, clock=msgspec.structs.replace(scenario.clock, mode=args.clock)
        )
    if args.seed is not None:
        scenario = msgspec.structs.replace(scenario, seed=args.seed)
    keys = Keys(args.swarm_id)

    async def serve(bus: Bus) -> int:
        try:
            await run_sim(bus, scenario, keys)
        except SimError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 3
        return 0

    return run_participant(lambda: ZenohBus.open(args.mode, connect=args.connect), serve)


if __name__ == "__main__":
    sys.exit(main())
