"""A lossy radio between a robot's publisher and the bus (``--loss P``): seeded, counted.

Fault injection for issue 11 (message loss): a fraction of the robot's state broadcasts
never leaves it, as if the radio lost them. The sender does not know (its trigger holds
what it thinks it sent, as a real sender would); what bounds a neighbour's staleness is
the heartbeat and the trigger's hold error. The seq named in the robot's command to the
sim is the last one that really left, so lockstep neighbours never wait for a lost
broadcast and a lossy run is as deterministic as a clean one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LOSS_STREAM", "LossyLink"]

#: a constant mixed into each robot's seed, so the loss draws are a stream of their own
LOSS_STREAM = 0x1055


class LossyLink:
    """Decides which broadcasts of one robot are lost.

    Parameters
    ----------
    probability : float
        Chance in [0, 1] that one broadcast is lost (independent draws).
    seed : int
        The scenario's seed; the draws are seeded with (seed, robot, :data:`LOSS_STREAM`).
    robot : int
    window : (float, float), optional
        [s, sim time] lose broadcasts only from ``window[0]`` until ``window[1]``
        (``swarm bench chaos``: 30 % loss for 10 s); always, by default.
    """

    def __init__(
        self,
        probability: float,
        seed: int,
        robot: int,
        window: tuple[float, float] | None = None,
    ) -> None:
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"loss probability must be in [0, 1], got {probability}")
        self.probability = probability
        self.window = window
        self._rng = np.random.default_rng([seed, robot, LOSS_STREAM])
        #: broadcasts lost so far
        self.dropped = 0
        #: seq of the last broadcast that went out (0: none yet)
        self.sent_seq = 0

    def passes(self, seq: int, t: float = 0.0) -> bool:
        """Whether broadcast ``seq`` (of sim time ``t`` [s]) goes out; a lost one is counted."""
        lossy = self.window is None or self.window[0] <= t < self.window[1]
        if lossy and self.probability > 0.0 and self._rng.random() < self.probability:
            self.dropped += 1
            return False
        self.sent_seq = seq
        return True
