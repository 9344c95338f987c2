"""What an agent's frames cost: the wall time of each ``Brain.step``, kept bounded.

The shell times every step (``time.perf_counter`` around :meth:`agents.brain.Brain.step`)
and its final status carries the median, the 99th percentile and the maximum
(``AgentStatus.step_p50_ms`` ...), so that a run's summary.json says what each robot's own
computation took per frame, beside the latency ``swarm bench latency`` measures on the bus.
Wall time, not CPU time: a step that waits for a core counts the wait, as the command does.
"""

from __future__ import annotations

import math
from collections import deque

#: steps the quantiles are taken over: the latest ~33 min at 10 Hz (the maximum counts all)
STEP_SAMPLES = 20_000


class StepTimes:
    """The latest ``size`` step durations and the longest of all.

    Parameters
    ----------
    size : int
        How many of the latest steps the quantiles are taken over, >= 1.
    """

    def __init__(self, size: int = STEP_SAMPLES) -> None:
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self._recent: deque[float] = deque(maxlen=size)
        self.max_s = 0.0
        self.count = 0

    def add(self, seconds: float) -> None:
        """Record one step of ``seconds`` [s, wall, >= 0: a monotonic clock's difference]."""
        self._recent.append(seconds)
        self.count += 1
        self.max_s = max(self.max_s, seconds)

    def quantiles_ms(self) -> tuple[float, float, float] | None:
        """(p50, p99, max) [ms], nearest rank, rounded to the microsecond; None before a step.

        Sorts the kept steps: for a run's final status, not for every frame.
        """
        if not self._recent:
            return None
        s = sorted(self._recent)
        n = len(s)

        def rank(q: float) -> float:
            return s[min(n - 1, max(0, math.ceil(q * n) - 1))]

        return (
            round(1e3 * rank(0.50), 3),
            round(1e3 * rank(0.99), 3),
            round(1e3 * self.max_s, 3),
        )
