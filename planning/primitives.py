"""Motion primitives of SC-A* (figure 8, plus lateral shifts) and their costs.

From state ``(x, y, h)`` the robot may move one cell forward or backward along its heading
(a diagonal heading moves one diagonal cell, sqrt(2) cells long) or turn 45 degrees in place
to ``h + 1`` or ``h - 1``. Costs are in metre-equivalents: a move costs its length times
``step`` (times ``reverse`` when backing up) and a turn costs ``turn``.

Lateral shifts (``K = lateral_shift_cells``, off when 0) let the robot follow a furrow that
drifts across the grid's columns, as the rows of a real greenhouse do, without a 45-degree turn
on the bed. On an axis heading ``h`` (0, 90, 180, 270 degrees), with ``d`` the move of figure 8
and ``n`` its left normal, a shift moves ``sign * K * d + side * n`` (``sign`` +1 forward, -1
backward; ``side`` +1 left, -1 right). The robot turns in place by ``alpha = atan(1 / K)`` to
the body angle ``phi = theta_h + sign * side * alpha``, drives straight over the cells
``c_j = c_0 + sign * j * d + side * [2 j >= K] * n`` (``j = 0 .. K``) at that angle, and turns
back to ``theta_h`` at ``c_K``. Theta must hold for every one of these ``K + 1`` states at
``phi``, for the end state at ``theta_h`` and, with the sweep check, for the area swept by both
small turns. A shift costs its length ``sqrt(K^2 + 1)`` cells like a move, plus two turns
charged pro rata (``turn * alpha / 45 degrees`` each); turn zones do not apply to it, since it
is a steering correction along a furrow, not a turn in place on the beds.

Edge cost (``edge``, 0 = off, the paper's cost model): a track cell on an *edge cell* (furrow or
path next to a cell a track may not use, ``planning.constraint.edge_cells``) costs ``edge`` times
the cell size for every state entered by a move or a shift (for a shift, each of ``c_1 .. c_K``
counted with the heading's footprint). It keeps the tracks off a furrow's edges where the
furrow leaves room, which is where a map that is a cell wrong at its edges would put them on a
bed; Theta still decides what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FORWARD, BACKWARD, TURN_LEFT, TURN_RIGHT, START = 0, 1, 2, 3, 4
SHIFT_LEFT, SHIFT_RIGHT, SHIFT_LEFT_BACK, SHIFT_RIGHT_BACK = 5, 6, 7, 8
SHIFTS = (SHIFT_LEFT, SHIFT_RIGHT, SHIFT_LEFT_BACK, SHIFT_RIGHT_BACK)
ACTION_NAMES = (
    "forward",
    "backward",
    "turn_left",
    "turn_right",
    "start",
    "shift_left",
    "shift_right",
    "shift_left_back",
    "shift_right_back",
)
# Forward move of one cell along each heading (dx, dy), heading h at angle h * 45 degrees.
MOVE_DX = np.array([1, 1, 0, -1, -1, -1, 0, 1], np.int64)
MOVE_DY = np.array([0, 1, 1, 1, 0, -1, -1, -1], np.int64)
AXIS_HEADINGS = (0, 2, 4, 6)


@dataclass(frozen=True, kw_only=True)
class Costs:
    """Cost per metre driven forward (``step``), factor for reversing, cost of one 45 degree turn,
    cost per track cell on a furrow's edge per state entered (``edge``, module docstring)."""

    step: float = 1.0
    reverse: float = 1.0
    turn: float = 0.2
    edge: float = 0.0

    def __post_init__(self) -> None:
        if not (self.step > 0 and self.reverse >= 1 and self.turn >= 0 and self.edge >= 0):
            raise ValueError(f"costs need step > 0, reverse >= 1, turn >= 0 and edge >= 0, got {self}")

    def move_cost(self, h: int, resolution: float, backward: bool) -> float:
        """Cost of one move along heading ``h``."""
        length = resolution * (math.sqrt(2.0) if h % 2 else 1.0)
        return length * self.step * (self.reverse if backward else 1.0)

    def shift_cost(self, shift_cells: int, resolution: float, backward: bool) -> float:
        """Cost of one lateral shift of ``shift_cells`` (module docstring)."""
        length = resolution * math.hypot(shift_cells, 1)
        turns = 2 * self.turn * shift_angle(shift_cells) / (math.pi / 4)
        return length * self.step * (self.reverse if backward else 1.0) + turns

    @property
    def heuristic_weight(self) -> float:
        """Cost per metre of the cheapest motion: Euclidean distance times this is admissible."""
        return self.step


def shift_angle(shift_cells: int) -> float:
    """``alpha``: the body's angle to the heading while it shifts one cell over ``shift_cells``."""
    return math.atan2(1.0, shift_cells)


def shift_sign_side(action: int) -> tuple[int, int]:
    """``(sign, side)`` of a shift action: +1 forward / -1 backward, +1 left / -1 right."""
    k = action - SHIFT_LEFT
    return (1 if k < 2 else -1), (1 if k % 2 == 0 else -1)


def shift_body_angle(h: int, action: int, shift_cells: int) -> float:
    """``phi``: the body angle in radians during a shift from axis heading ``h``."""
    sign, side = shift_sign_side(action)
    return h * math.pi / 4 + sign * side * shift_angle(shift_cells)


def shift_offsets(h: int, action: int, shift_cells: int) -> np.ndarray:
    """``(K + 1, 2)`` cell offsets ``(dy, dx)`` of ``c_0 .. c_K`` from ``c_0`` (module docstring)."""
    sign, side = shift_sign_side(action)
    j = np.arange(shift_cells + 1)
    lateral = side * (2 * j >= shift_cells)
    # left normal of (dx, dy) is (-dy, dx)
    dy = sign * j * MOVE_DY[h] + lateral * MOVE_DX[h]
    dx = sign * j * MOVE_DX[h] - lateral * MOVE_DY[h]
    return np.stack([dy, dx], 1).astype(np.int64)
