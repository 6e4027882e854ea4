"""Plan the legs of a task with one planner and verify every path with the shared evaluator."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from core.gridmap import SemanticGridMap
from planning.evaluate import evaluate_path
from planning.robot import Robot
from planning.task import Leg
from planning.types import GOAL_INVALID, OK, GoalRegion, PlanResult, Pose, RowDrive, Waypoint

VERIFICATION_FAILED = "verification_failed"


class Planner(Protocol):
    """A planner from a start pose to a goal pose (or, where ``accepts_regions``, a goal region or
    a drive along a bed's rows)."""

    name: str

    def plan(self, start: Pose, goal: Pose) -> PlanResult: ...


@dataclass
class LegOutcome:
    leg: Leg
    result: PlanResult
    metrics: dict = field(default_factory=dict)


@dataclass
class TaskOutcome:
    """Every leg of a task as one planner planned it."""

    planner: str
    legs: list[LegOutcome]
    precompute_s: float = 0.0

    @property
    def waypoints(self) -> list[tuple[int, Waypoint]]:
        """All waypoints with their leg index; the first waypoint of a later leg repeats the last one."""
        return [(k, w) for k, leg in enumerate(self.legs) for w in leg.result.waypoints]

    def totals(self) -> dict:
        """Task metrics: sums over the legs, ``status`` ok only when every leg is."""
        failed = [leg for leg in self.legs if leg.result.status != OK]
        keys = ("length_m", "turns", "turn_angle_deg", "violations", "turn_violations")
        out = {k: sum(leg.metrics.get(k, 0) for leg in self.legs) for k in keys}
        out.update(
            time_s=sum(leg.result.time_s for leg in self.legs),
            expansions=sum(leg.result.expansions for leg in self.legs),
            precompute_s=self.precompute_s,
            legs=len(self.legs),
            legs_ok=len(self.legs) - len(failed),
            status=OK if not failed else failed[0].result.status,
            reason="; ".join(f"{leg.leg.name}: {leg.result.reason}" for leg in failed),
        )
        return out


def run_legs(
    planner: Planner,
    legs: list[Leg],
    *,
    grid: SemanticGridMap,
    robot: Robot,
    check_turn_sweep: bool = True,
    must_satisfy_theta: bool = False,
) -> TaskOutcome:
    """Plan the legs one after another from where the robot last arrived.

    A leg whose goal could not be placed (``leg.error``) or whose search fails is recorded with
    its reason and the robot stays put. A planner that takes goal points only is given a goal
    region's representative pose, or where a drive along a bed's rows ends.
    ``must_satisfy_theta`` (SC-A*) turns any violation the evaluator finds into the status
    ``verification_failed``.
    """
    outcomes = []
    here = legs[0].start if legs else None
    regions = getattr(planner, "accepts_regions", False)
    for leg in legs:
        if leg.error or leg.goal is None:
            outcomes.append(LegOutcome(leg, PlanResult(planner.name, GOAL_INVALID, reason=leg.error)))
            continue
        goal = leg.goal.pose if isinstance(leg.goal, GoalRegion | RowDrive) and not regions else leg.goal
        result = planner.plan(here, goal)
        metrics = {}
        if result.found:
            metrics = evaluate_path(grid, robot, result.waypoints, check_turn_sweep=check_turn_sweep)
        if result.found and must_satisfy_theta and (metrics["violations"] or metrics["turn_violations"]):
            result.status = VERIFICATION_FAILED
            result.reason = f"the evaluator found violations: {metrics['violation_details'][:3]}"
        if result.found:
            end = result.waypoints[-1] if result.waypoints else None
            here = goal if end is None else Pose(end.x, end.y, end.theta)
        outcomes.append(LegOutcome(leg, result, metrics))
    return TaskOutcome(planner.name, outcomes, float(getattr(planner, "precompute_s", 0.0)))
