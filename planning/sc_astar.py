"""SC-A*: the semantically constrained A* planner of section 2.2.4 with precomputed Theta."""

from __future__ import annotations

import time

import numpy as np

from core.gridmap import SemanticGridMap
from planning.constraint import ConstraintTables, compute_tables, describe, violations_of
from planning.primitives import ACTION_NAMES, Costs
from planning.robot import N_HEADINGS, Robot, footprint, heading_angle, heading_index
from planning.search import FOUND, OUT_OF_EXPANSIONS, OUT_OF_TIME, compile_search, dead_ends, sc_astar_kernel
from planning.types import (
    BUDGET_EXHAUSTED,
    GOAL_INVALID,
    OK,
    START_INVALID,
    UNREACHABLE,
    PlanResult,
    Pose,
    Waypoint,
)


def pose_cell(grid: SemanticGridMap, pose: Pose) -> tuple[int, int] | None:
    """Cell ``(iy, ix)`` holding the pose, or None outside the map."""
    iy, ix = grid.world_to_cell(pose.x, pose.y)
    iy, ix = int(iy), int(ix)
    if 0 <= iy < grid.shape[0] and 0 <= ix < grid.shape[1]:
        return iy, ix
    return None


class SCAStar:
    """Plans on one map for one robot; Theta is computed once here and reused for every leg."""

    name = "sc_astar"

    def __init__(
        self,
        grid: SemanticGridMap,
        robot: Robot,
        costs: Costs | None = None,
        check_turn_sweep: bool = True,
        turn_zone: tuple[str, ...] | list[str] | None = None,
        max_expansions: int = 50_000_000,
        time_budget_s: float = 30.0,
        prune_dead_ends: bool = True,
    ) -> None:
        self.grid = grid
        self.robot = robot
        self.costs = costs or Costs()
        self.max_expansions = int(max_expansions)
        self.time_budget_s = float(time_budget_s)
        start = time.perf_counter()
        self.tables: ConstraintTables = compute_tables(grid, robot, check_turn_sweep, turn_zone)
        # The search reads the tables laid out (iy, ix, h): one cell's 8 states side by side.
        self._state_ok = np.ascontiguousarray(self.tables.state_ok.transpose(1, 2, 0))
        self._turn_ok = np.ascontiguousarray(self.tables.turn_ok.transpose(1, 2, 0))
        if prune_dead_ends:
            self._dead_fwd, self._dead_bwd = dead_ends(self._state_ok, self._turn_ok)
        else:
            self._dead_fwd = self._dead_bwd = np.zeros_like(self._state_ok)
        self.precompute_s = time.perf_counter() - start
        n = self.tables.state_ok.size
        compile_search()
        self._g = np.full(n, np.inf)
        self._closed = np.zeros(n, np.uint8)
        self._act = np.full(n, -1, np.int8)

    def memory_bytes(self) -> int:
        """Bytes held for this map: Theta and turn tables (both layouts), dead ends, search state."""
        arrays = (
            self.tables.state_ok,
            self.tables.turn_ok,
            self._state_ok,
            self._turn_ok,
            self._dead_fwd,
            self._dead_bwd,
            self._g,
            self._closed,
            self._act,
        )
        return sum(a.nbytes for a in {id(a): a for a in arrays}.values())

    # ------------------------------------------------------------------ validation
    def state_reason(self, pose: Pose) -> str:
        """Why no valid state stands at the pose (empty string when one does)."""
        cell = pose_cell(self.grid, pose)
        if cell is None:
            x0, x1, y0, y1 = self.grid.extent
            return (
                f"({pose.x:.3f}, {pose.y:.3f}) is outside the map [{x0:.2f}, {x1:.2f}] x [{y0:.2f}, {y1:.2f}]"
            )
        headings = range(N_HEADINGS) if pose.theta is None else [heading_index(pose.theta)]
        if any(self.tables.state_ok[h, cell[0], cell[1]] for h in headings):
            return ""
        parts = []
        for h in headings:
            v = violations_of(
                self.grid, *footprint(self.robot, self.grid.resolution, heading_angle(h)), *cell
            )
            parts.append(f"heading {45 * h} deg: {describe(v)}")
        return "; ".join(parts)

    def _start_state(self, pose: Pose) -> np.ndarray:
        iy, ix = pose_cell(self.grid, pose)  # type: ignore[misc]
        if pose.theta is not None:
            return np.array([heading_index(pose.theta), iy, ix], np.int64)
        valid = np.nonzero(self.tables.state_ok[:, iy, ix])[0]
        return np.array([int(valid[0]), iy, ix], np.int64)

    # ------------------------------------------------------------------ planning
    def plan(self, start: Pose, goal: Pose) -> PlanResult:
        """Plan from ``start`` to ``goal``; a start without heading takes its first valid heading."""
        t0 = time.perf_counter()
        for which, pose, status in (("start", start, START_INVALID), ("goal", goal, GOAL_INVALID)):
            why = self.state_reason(pose)
            if why:
                return PlanResult(
                    self.name, status, reason=f"{which} invalid: {why}", time_s=time.perf_counter() - t0
                )
        s0 = self._start_state(start)
        iy, ix = pose_cell(self.grid, goal)  # type: ignore[misc]
        sg = np.array([-1 if goal.theta is None else heading_index(goal.theta), iy, ix], np.int64)
        c = self.costs
        status, expansions, cost, states, actions = sc_astar_kernel(
            self._state_ok,
            self._turn_ok,
            self._dead_fwd,
            self._dead_bwd,
            s0,
            sg,
            c.step,
            c.reverse,
            c.turn,
            self.grid.resolution,
            self.max_expansions,
            self.time_budget_s,
            self._g,
            self._closed,
            self._act,
        )
        elapsed = time.perf_counter() - t0
        if status != FOUND:
            return PlanResult(
                self.name,
                self._failure_status(status),
                expansions=int(expansions),
                time_s=elapsed,
                reason=self._failure_reason(status, expansions),
            )
        return PlanResult(
            self.name, OK, self.waypoints(states, actions), float(cost), int(expansions), elapsed
        )

    def _failure_status(self, status: int) -> str:
        return BUDGET_EXHAUSTED if status in (OUT_OF_EXPANSIONS, OUT_OF_TIME) else UNREACHABLE

    def _failure_reason(self, status: int, expansions: int) -> str:
        if status == OUT_OF_EXPANSIONS:
            return f"budget exhausted: {expansions} expansions (max_expansions = {self.max_expansions})"
        if status == OUT_OF_TIME:
            return f"budget exhausted: time limit of {self.time_budget_s} s after {expansions} expansions"
        return (
            f"unreachable: the search visited all {expansions} states that can be reached from the start "
            "without breaking Theta, and the goal is not among them"
        )

    def waypoints(self, states: np.ndarray, actions: np.ndarray) -> list[Waypoint]:
        """Path states as metric waypoints with the action that reached each."""
        _, nx = self.tables.shape
        cell, h = np.divmod(states, 8)
        iy, ix = np.divmod(cell, nx)
        x, y = self.grid.cell_to_world(iy, ix)
        return [
            Waypoint(float(a), float(b), heading_angle(int(k)), ACTION_NAMES[int(u)])
            for a, b, k, u in zip(x, y, h, actions)
        ]
