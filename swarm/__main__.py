"""``swarm`` and ``python -m swarm``: the command line of :mod:`swarm.cli`.

The console script's entry point. It guards Ctrl-C before :mod:`swarm.cli`'s imports
(zenoh, numpy, the launcher: a second on a loaded machine), which would otherwise end in a
``KeyboardInterrupt`` traceback, and hands Ctrl-C back to :func:`swarm.cli.run_command`'s
one line once they are loaded, SIGTERM too.
"""

from __future__ import annotations

import signal
import sys
from types import FrameType

from protocol.exitcode import ExitCode, exit_on_interrupt
from swarm import INTERRUPTED_LINE


def main() -> int:
    """Run ``swarm`` with ``sys.argv``; return its exit code."""
    ignored = {s for s in (signal.SIGINT, signal.SIGTERM) if signal.getsignal(s) == signal.SIG_IGN}
    exit_on_interrupt(INTERRUPTED_LINE)
    from swarm.cli import main as cli_main

    for sig, handler in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, _as_ctrl_c)):
        if sig not in ignored:  # a background job's ignored Ctrl-C stays ignored
            signal.signal(sig, handler)
    try:
        return cli_main()
    except KeyboardInterrupt:  # before swarm.cli.run_command's own (its parser, BLAS set-up)
        print(INTERRUPTED_LINE, file=sys.stderr)
        return ExitCode.INTERRUPTED


def _as_ctrl_c(signum: int, frame: FrameType | None) -> None:
    """SIGTERM (`kill`, a service manager) ends ``swarm`` as Ctrl-C does: every process
    it started stopped, one line, exit code 130 (README, "Exit codes")."""
    signal.raise_signal(signal.SIGINT)


if __name__ == "__main__":
    sys.exit(main())
