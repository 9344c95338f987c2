"""What an agent's frames cost: the wall and CPU time of each ``Brain.step``, kept bounded.

The shell times every step (``time.perf_counter`` and ``time.thread_time`` around
:meth:`agents.brain.Brain.step`) and its final status carries the wall time's median, 99th
percentile and maximum (``AgentStatus.step_p50_ms`` ...) and the mean CPU time
(``step_cpu_ms``), so that a run's summary.json says what each robot's own computation
took per frame, beside the latency ``swarm bench latency`` measures on the bus. The wall
time counts a step's wait for a core, as the command does; the CPU time does not, so the
two apart say whether a step was long or waited. The same record keeps each frame's
turnaround in the agent's process (``AgentStatus.turnaround_p50_ms`` ...): from the
frame's arrival to its command's publication, so that the rest of the bench's latency is
the network's.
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
        self.cpu_s = 0.0

    def add(self, seconds: float, cpu_seconds: float = 0.0) -> None:
        """Record one step of ``seconds`` [s, wall, >= 0: a monotonic clock's difference]
        that took ``cpu_seconds`` [s, the thread's CPU time, >= 0]."""
        self._recent.append(seconds)
        self.count += 1
        self.max_s = max(self.max_s, seconds)
        self.cpu_s += cpu_seconds

    def mean_cpu_ms(self) -> float | None:
        """The steps' mean CPU time [ms], rounded to the microsecond; None before a step."""
        return round(1e3 * self.cpu_s / self.count, 3) if self.count else None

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
