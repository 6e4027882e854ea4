"""Motion primitives of SC-A* (figure 8) and their costs.

From state ``(x, y, h)`` the robot may move one cell forward or backward along its heading
(a diagonal heading moves one diagonal cell, sqrt(2) cells long) or turn 45 degrees in place
to ``h + 1`` or ``h - 1``. Costs are in metre-equivalents: a move costs its length times
``step`` (times ``reverse`` when backing up) and a turn costs ``turn``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FORWARD, BACKWARD, TURN_LEFT, TURN_RIGHT, START = 0, 1, 2, 3, 4
ACTION_NAMES = ("forward", "backward", "turn_left", "turn_right", "start")
# Forward move of one cell along each heading (dx, dy), heading h at angle h * 45 degrees.
MOVE_DX = np.array([1, 1, 0, -1, -1, -1, 0, 1], np.int64)
MOVE_DY = np.array([0, 1, 1, 1, 0, -1, -1, -1], np.int64)


@dataclass(frozen=True)
class Costs:
    """Cost per metre driven forward (``step``), factor for reversing, cost of one 45 degree turn."""

    step: float = 1.0
    reverse: float = 1.0
    turn: float = 0.2

    def __post_init__(self) -> None:
        if not (self.step > 0 and self.reverse >= 1 and self.turn >= 0):
            raise ValueError(f"costs need step > 0, reverse >= 1 and turn >= 0, got {self}")

    def move_cost(self, h: int, resolution: float, backward: bool) -> float:
        """Cost of one move along heading ``h``."""
        length = resolution * (math.sqrt(2.0) if h % 2 else 1.0)
        return length * self.step * (self.reverse if backward else 1.0)

    @property
    def heuristic_weight(self) -> float:
        """Cost per metre of the cheapest motion: Euclidean distance times this is admissible."""
        return self.step
