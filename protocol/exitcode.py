"""The exit codes of every swarm process: ``swarm``, ``python -m sim``, ``python -m agents``.

One enum in the lowest layer that exits, so that the launcher, the sim and the agents
agree on what a code means. README "Exit codes" lists the same table (a test compares).
"""

from __future__ import annotations

import os
import signal
import sys
from enum import IntEnum
from types import FrameType

__all__ = ["ExitCode", "exit_code_table", "exit_on_interrupt"]


class ExitCode(IntEnum):
    """Why a swarm process ended (``meaning`` says it in words); ``sys.exit`` takes it."""

    OK = 0
    FAILED = 1
    USAGE = 2
    SCENARIO = 3
    BUS = 4
    INTERRUPTED = 130

    @property
    def meaning(self) -> str:
        """One line: when a process exits with this code."""
        return _MEANINGS[self]


_MEANINGS = {
    ExitCode.OK: "success",
    ExitCode.FAILED: "the run failed (the sim or a process it needs died, robots never joined)",
    ExitCode.USAGE: "bad command line or input file (e.g. a recording that cannot be read)",
    ExitCode.SCENARIO: "bad scenario (unknown name, invalid file, a value out of its bounds)",
    ExitCode.BUS: "bus failure (zenoh could not open, connect, or refused a setting)",
    ExitCode.INTERRUPTED: "interrupted (Ctrl-C or SIGTERM); every process of the run stopped",
}


def exit_code_table() -> str:
    """The codes as aligned ``code  meaning`` lines (for ``--help`` epilogs)."""
    return "\n".join(f"  {int(c):>3}  {c.meaning}" for c in ExitCode)


def exit_on_interrupt(said: str | None = None) -> None:
    """From now on Ctrl-C or SIGTERM ends this process at once: ``said`` on stderr (if
    given), then :attr:`ExitCode.INTERRUPTED`, never a traceback.

    For a process's start-up (and for the transport bench's disposable child, all its
    life). Its imports (numpy, scipy, zenoh) take a second or more on a loaded machine,
    and Ctrl-C among them printed a ``KeyboardInterrupt`` traceback where ``swarm run``
    promises one line (tests/integration/test_faults_mistakes.py caught the sim's). Only
    stdlib is imported here, so that the handler is in place before the rest. While a
    participant serves, :func:`protocol.runtime.run_participant`'s handlers take over. A
    signal the parent left ignored (a background job's Ctrl-C) stays ignored.

    Notes
    -----
    ``os._exit``, not ``SystemExit``: start-up holds nothing to close, and an exception
    raised from a signal handler can land in a finalizer, which prints it as "Exception
    ignored in ..." with its traceback and goes on (seen 1 in 40 Ctrl-Cs of `swarm run`,
    as was a second one raised while the interpreter shut down).
    """

    def exit_interrupted(signum: int, frame: FrameType | None) -> None:
        if said is not None:
            print(said, file=sys.stderr, flush=True)
        os._exit(ExitCode.INTERRUPTED)

    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) != signal.SIG_IGN:  # ignored by the parent: stays so
            signal.signal(sig, exit_interrupted)
