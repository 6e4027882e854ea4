"""Poses, waypoints and plan results shared by every planner, the evaluator and the files."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

OK = "ok"
START_INVALID = "start_invalid"
GOAL_INVALID = "goal_invalid"
UNREACHABLE = "unreachable"
BUDGET_EXHAUSTED = "budget_exhausted"


@dataclass(frozen=True)
class Pose:
    """``x, y`` in metres in the map frame; ``theta`` in radians, or None for "any heading"."""

    x: float
    y: float
    theta: float | None = None


@dataclass(frozen=True)
class GoalRegion:
    """A set of goal states: heading index ``heading`` (None = any) at the marked cells of the box
    rows ``iy0..iy1`` x columns ``ix0..ix1`` (``cells[iy - iy0, ix - ix0]``).

    SC-A* plans to the cheapest of them; planners that take one goal point are given ``pose``,
    a representative state of the set. ``name`` says in words what the set is (for reasons).
    """

    heading: int | None
    iy0: int
    iy1: int
    ix0: int
    ix1: int
    cells: np.ndarray
    pose: Pose
    name: str = "goal region"

    def __post_init__(self) -> None:
        if self.cells.shape != (self.iy1 - self.iy0 + 1, self.ix1 - self.ix0 + 1) or not self.cells.any():
            raise ValueError(f"{self.name}: the goal box holds no marked cell")


@dataclass(frozen=True)
class RowDrive:
    """A bed worked along its rows (``planning.rows``): the robot's centre at ``states`` (x, y),
    one cell apart from the entry on the paved path to the far end, body at ``theta``; at the
    entry it turns in place between ``entry_theta`` (a lattice heading) and ``theta``.

    ``forward``: the leg up the bed (SC-A* to the entry, then the drive); else the leg back down
    in reverse to the entry. ``pose`` is where the leg ends, for planners that take a goal point.
    """

    states: tuple[tuple[float, float], ...]
    theta: float
    entry_theta: float
    forward: bool
    name: str

    @property
    def entry(self) -> Pose:
        return Pose(*self.states[0], self.entry_theta)

    @property
    def pose(self) -> Pose:
        return Pose(*self.states[-1], self.theta) if self.forward else self.entry


@dataclass(frozen=True)
class Waypoint:
    """One state of a path and the action that reached it (``start`` for the first)."""

    x: float
    y: float
    theta: float
    action: str


@dataclass
class PlanResult:
    """What a planner returns: waypoints on success, otherwise the status and the reason."""

    planner: str
    status: str
    waypoints: list[Waypoint] = field(default_factory=list)
    cost: float = float("nan")
    expansions: int = 0
    time_s: float = 0.0
    reason: str = ""

    @property
    def found(self) -> bool:
        return self.status == OK
