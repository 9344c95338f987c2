"""``python -m agents --id I`` or ``--ids 1-50``: the agent process of one or more robots."""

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
import time

from protocol.bus import Bus
from protocol.exitcode import ExitCode
from protocol.handshake import Refused
from protocol.keys import Keys
from protocol.runtime import (
    add_bus_arguments,
    loss_percent,
    run_participant,
    settle_gc,
    single_thread_blas,
    yield_cpu,
)
from protocol.scenario import MAX_ROBOTS, ScenarioError, load_scenario
from protocol.zenoh_bus import ZenohBus


def parse_ids(text: str) -> list[int]:
    """Robot ids from ``"3"``, ``"1-50"`` or ``"0,4-6,9"`` (ascending, no repeats)."""
    ids: set[int] = set()
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            a = int(lo)
            b = int(hi) if sep else a
            if a < 0 or b < a or b >= MAX_ROBOTS:  # 0-100000000 once built the whole set
                raise ValueError
            ids.update(range(a, b + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected ids like 3, 1-50 or 0,4-6,9 (0 to {MAX_ROBOTS - 1}, ranges ascending), "
            f"got {text!r}"
        ) from None
    return sorted(ids)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m agents",
        description=(
            "Robot agents: each estimates its state from its UWB ranges and odometry, "
            "computes its control input by eq. (11) from its own estimate and its "
            "neighbours' last broadcast states, and broadcasts its own state only when "
            "the trigger of eqs. (12)-(14) fires (plus a heartbeat). One process may host "
            "several robots (--ids): one zenoh session for the process, and per robot its "
            "own keys, liveliness token, brain and status. Normally started by `swarm run`."
        ),
    )
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", type=int, help="robot id: 0 is the leader")
    who.add_argument(
        "--ids", type=parse_ids, metavar="IDS", help="robots to host, e.g. 1-50 or 0,4-6,9"
    )
    p.add_argument("--scenario", required=True, help="built-in scenario name or .toml/.json path")
    p.add_argument(
        "--loss",
        type=loss_percent,
        default=0.0,
        metavar="P",
        help="fault injection: lose P%% of this agent's state broadcasts before the bus "
        "(seeded from the scenario's seed, counted in the status; default 0)",
    )
    p.add_argument(
        "--loss-window",
        type=_window,
        metavar="FROM:UNTIL",
        help="with --loss: lose broadcasts only from sim time FROM until UNTIL [s]",
    )
    add_bus_arguments(p)
    return p


def _window(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        lo, hi = 0.0, -1.0
    if not 0.0 <= lo < hi:
        raise argparse.ArgumentTypeError(f"expected FROM:UNTIL seconds, FROM < UNTIL, got {text!r}")
    return lo, hi


def main(argv: list[str] | None = None) -> int:
    single_thread_blas()  # before numpy loads (agents.shell imports it)
    yield_cpu()  # before zenoh starts its threads
    from agents.shell import run_agents

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.loss_window is not None and not args.loss:
        parser.error("--loss-window limits the loss of --loss P: give --loss")
    ids: list[int] = [args.id] if args.id is not None else args.ids
    label = str(ids[0]) if len(ids) == 1 else f"{ids[0]}..{ids[-1]}"
    logging.basicConfig(level=logging.WARNING, format=f"agent {label}: %(message)s")
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.SCENARIO
    outside = [i for i in ids if not 0 <= i < scenario.robots]
    if outside:
        many = f"{len(outside)} of them, {outside[0]} to {outside[-1]}"
        named = f"{outside}" if len(outside) <= 5 else f"({many})"
        print(f"error: robot ids {named} are outside 0..{scenario.robots - 1}", file=sys.stderr)
        return ExitCode.USAGE
    keys = Keys(args.swarm_id)
    settle_gc()  # start-up is done: what it built is never collected

    async def serve(bus: Bus) -> int:
        try:
            await run_agents(
                bus,
                scenario,
                keys,
                ids,
                loss=args.loss / 100.0,
                loss_window=args.loss_window,
                process_cpu=time.process_time,  # the process is these robots' own
            )
        except Refused as exc:
            print(f"error: agent {label}: {exc}", file=sys.stderr)
            return ExitCode.USAGE
        return ExitCode.OK

    return run_participant(
        lambda: ZenohBus.open(args.mode, connect=args.connect, config_file=args.zenoh_config),
        serve,
    )


if __name__ == "__main__":
    sys.exit(main())
