"""The robot's UWB module layout: part of the wire contract.

``RobotRange.module`` and ``AnchorRange.module`` index a robot's modules: 0 is A, on the
robot's left at body (0, +l0/2), 1 is B at body (0, -l0/2); the robot's centre D lies
midway (Fig. 1 of the paper). The sim places modules with this function and the agents
interpret ranges with it, so the two can never disagree.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MODULE_A", "MODULE_B", "module_offsets"]

MODULE_A = 0
MODULE_B = 1


def module_offsets(heading: ArrayLike, l0: float) -> NDArray[np.float64]:
    """World-frame offsets of modules A and B from the robot centre D.

    Parameters
    ----------
    heading : float or (...,) array [rad, world]
    l0 : float [m]
        Baseline between modules A and B.

    Returns
    -------
    (..., 2, 2) [m, world]
        ``[..., 0, :]`` is A's offset ``(l0/2)(-sin ψ, cos ψ)``; ``[..., 1, :]`` is B's, its
        negative.

    Notes
    -----
    The module layout of Fig. 1 of the paper: A and B on the robot, baseline l0, centre D.
    """
    psi = np.asarray(heading, dtype=np.float64)
    left = np.stack([-np.sin(psi), np.cos(psi)], axis=-1) * (0.5 * l0)
    return np.stack([left, -left], axis=-2)
