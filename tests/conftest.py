"""Suite-wide settings: no test asserts the wall clock; Ctrl-C works in every child.

Hypothesis' per-example deadline is a wall-clock assertion: on a loaded 2-core machine a
200 ms deadline failed examples that take 20 ms when quiet. Speed is measured by the
benchmarks (`swarm bench ...`), not here.

A suite started in the background by a non-interactive shell (`make test &`, a CI
script's `&`) inherits SIGINT ignored, and so would every process it starts: a `swarm
run` would then never see the Ctrl-C the SIGINT tests send. Here SIGINT gets a handler
again, so the processes the tests start begin with it at its default, as in a terminal.
"""

import signal

from hypothesis import settings

if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

settings.register_profile("swarm", deadline=None)
settings.load_profile("swarm")
