"""Plan the legs of a task with one planner and verify every path with the shared evaluator."""

from __future__ import annotations

import time
from collections.abc import Callable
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
    on_fallback: bool = False  # planned and evaluated on the fallback map (``Fallback``)


@dataclass
class Fallback:
    """A second map for the beds the first does not let the robot work: the cleanup's row-fitted
    map without the bed padding (``planning.cleanup.fallback_config``). ``build`` gives its
    planner and the task's legs placed on it, on first use (None: the task cannot be placed
    there)."""

    grid: SemanticGridMap
    build: Callable[[], tuple[Planner, list[Leg]] | None]
    build_s: float = field(default=0.0, init=False)  # building its planner's tables and legs
    _built: tuple[Planner, list[Leg]] | None = field(default=None, init=False, repr=False)
    _tried: bool = field(default=False, init=False, repr=False)

    def legs_of(self, bed: str | None, name: str = "") -> tuple[Planner | None, list[Leg]]:
        """The fallback's planner and its legs that work ``bed`` (``bed N``), in task order; for
        ``bed`` None, its leg called ``name`` (a drive between beds)."""
        if not self._tried:
            self._tried = True
            start = time.perf_counter()
            self._built = self.build()
            self.build_s = time.perf_counter() - start
        if self._built is None:
            return None, []
        planner, legs = self._built
        return planner, [leg for leg in legs if bed_of(leg) == bed and (bed is not None or leg.name == name)]


def bed_of(leg: Leg) -> str | None:
    """``bed N`` for a leg that works bed N (``bed N: up to the far end``), None for the others."""
    head = leg.name.split(":")[0]
    return head if head.startswith("bed ") else None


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
    fallback: Fallback | None = None,
) -> TaskOutcome:
    """Plan the legs one after another from where the robot last arrived.

    A leg whose goal could not be placed (``leg.error``) or whose search fails is recorded with
    its reason and the robot stays put. A planner that takes goal points only is given a goal
    region's representative pose, or where a drive along a bed's rows ends.
    ``must_satisfy_theta`` (SC-A*) turns any violation the evaluator finds into the status
    ``verification_failed``. With a ``fallback``, when a leg of a bed is not done on ``grid``
    (or the bed's goals could not be placed there), that bed's legs not yet done are planned on
    the fallback map instead, from the same start, and marked ``on_fallback``. When the
    fallback cannot do the first of them either, the first map's outcome and reason stay. A drive
    between beds that fails on ``grid`` right after a bed worked on the fallback is planned there
    too: the robot may stand where only the fallback map lets it. The task's ``precompute_s``
    then includes building the fallback's planner.
    """
    outcomes: list[LegOutcome] = []
    here = legs[0].start if legs else None

    def attempt(p: Planner, leg: Leg, on: SemanticGridMap) -> tuple[LegOutcome, Pose | None]:
        """The leg planned by ``p`` from ``here`` and evaluated on ``on``; where the robot ends."""
        if leg.error or leg.goal is None:
            return LegOutcome(leg, PlanResult(p.name, GOAL_INVALID, reason=leg.error)), here
        regions = getattr(p, "accepts_regions", False)
        goal = leg.goal.pose if isinstance(leg.goal, GoalRegion | RowDrive) and not regions else leg.goal
        result = p.plan(here, goal)
        if not result.found:
            return LegOutcome(leg, result), here
        metrics = evaluate_path(on, robot, result.waypoints, check_turn_sweep=check_turn_sweep)
        if must_satisfy_theta and (metrics["violations"] or metrics["turn_violations"]):
            result.status = VERIFICATION_FAILED
            result.reason = f"the evaluator found violations: {metrics['violation_details'][:3]}"
            return LegOutcome(leg, result, metrics), here
        end = result.waypoints[-1] if result.waypoints else None
        return LegOutcome(leg, result, metrics), goal if end is None else Pose(end.x, end.y, end.theta)

    def on_the_fallback(bed: str | None, name: str) -> list[LegOutcome]:
        """``bed``'s legs not yet done (for None: the leg ``name``), planned on the fallback map;
        empty unless the first is done."""
        nonlocal here
        other, legs_there = fallback.legs_of(bed, name)
        done = {o.leg.name for o in outcomes if o.result.found}
        legs_there = [leg for leg in legs_there if leg.name not in done]
        if not legs_there:
            return []
        start, planned = here, []
        for leg in legs_there:
            outcome, here = attempt(other, leg, fallback.grid)
            outcome.on_fallback = True
            planned.append(outcome)
            if not planned[0].result.found:  # the fallback cannot start the bed either
                here = start
                return []
        return planned

    on_fallback: set[str] = set()  # the beds worked on the fallback map
    tried: set[str] = set()  # the beds the fallback was asked for (once each)
    for leg in legs:
        bed = bed_of(leg)
        if bed in on_fallback:  # its legs were planned there
            continue
        outcome, arrived = attempt(planner, leg, grid)
        # a bed the cleaned map blocks, or a drive from a bed worked on the fallback map (where the
        # robot stands may be a state that only the fallback map allows)
        after_fallback = bool(outcomes) and outcomes[-1].on_fallback and outcomes[-1].result.found
        ask = bed not in tried if bed is not None else after_fallback
        if not outcome.result.found and fallback is not None and ask:
            if bed is not None:
                tried.add(bed)
            there = on_the_fallback(bed, leg.name)
            if there:
                if bed is not None:
                    on_fallback.add(bed)
                outcomes += there
                continue
        outcomes.append(outcome)
        here = arrived
    precompute = float(getattr(planner, "precompute_s", 0.0))
    return TaskOutcome(planner.name, outcomes, precompute + (0.0 if fallback is None else fallback.build_s))
