"""Suite-wide settings: no test asserts the wall clock; Ctrl-C works in every child.

Hypothesis' per-example deadline is a wall-clock assertion: on a loaded 2-core machine a
200 ms deadline failed examples that take 20 ms when quiet. Speed is measured by the
benchmarks (`swarm bench ...`), not here.

A suite started in the background by a non-interactive shell (`make test &`, a CI
script's `&`) inherits SIGINT ignored, and so would every process it starts: a `swarm
run` would then never see the Ctrl-C the SIGINT tests send. Here SIGINT gets a handler
again, so the processes the tests start begin with it at its default, as in a terminal.

The tests in this process read the brain as Python source: they monkeypatch its modules,
subclass and deep-copy it, which the compiled core's classes refuse (agents/accel.py).
So ``agents`` is imported here as pure Python; the processes the tests start run the
compiled core as ``make`` built it, and tests/integration/test_accel.py compares the two.
"""

import signal

from hypothesis import settings

import agents
from agents.accel import deactivate

deactivate(agents.__path__)  # before any of the compiled modules is imported

if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

settings.register_profile("swarm", deadline=None)
settings.load_profile("swarm")
