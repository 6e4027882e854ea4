"""Poses, waypoints and plan results shared by every planner, the evaluator and the files."""

from __future__ import annotations

from dataclasses import dataclass, field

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
