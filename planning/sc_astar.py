"""SC-A*: the semantically constrained A* planner of section 2.2.4 with precomputed Theta."""

from __future__ import annotations

import math
import time

import numpy as np

from core.gridmap import SemanticGridMap
from planning.constraint import (
    ConstraintTables,
    compute_tables,
    describe_cells,
    edge_counts,
    violation_cells,
    what_would_pass,
)
from planning.landmarks import AXIS_UNITS, goal_bounds, landmark_table, turn_units
from planning.primitives import (
    ACTION_NAMES,
    MOVE_DX,
    MOVE_DY,
    SHIFT_LEFT,
    Costs,
    shift_body_angle,
    shift_offsets,
)
from planning.robot import (
    HEADING_STEP,
    N_HEADINGS,
    Robot,
    footprint,
    heading_angle,
    heading_index,
    swept_between,
)
from planning.rows import drive_cost, drive_waypoints
from planning.search import (
    FOUND,
    OUT_OF_EXPANSIONS,
    OUT_OF_TIME,
    SearchState,
    closed_states,
    compile_search,
    dead_ends,
    sc_astar_kernel,
)
from planning.types import (
    BUDGET_EXHAUSTED,
    GOAL_INVALID,
    OK,
    START_INVALID,
    UNREACHABLE,
    GoalRegion,
    PlanResult,
    Pose,
    RowDrive,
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
    """Plans on one map for one robot; Theta is computed once here and reused for every leg.

    ``lateral_shift_cells`` (0 = off) adds the lateral shifts of planning/primitives.py. With
    them a path may leave a cul-de-sac on another column than it entered, so dead-end pruning
    (exact only for straight runs) is not used. ``landmarks`` (0 = off, the paper's Euclidean
    heuristic alone) adds the exact landmark bound of planning/landmarks.py to the heuristic.
    """

    name = "sc_astar"
    accepts_regions = True

    def __init__(
        self,
        grid: SemanticGridMap,
        robot: Robot,
        costs: Costs | None = None,
        *,
        check_turn_sweep: bool = True,
        turn_zone: tuple[str, ...] | list[str] | None = None,
        max_expansions: int = 50_000_000,
        time_budget_s: float = 30.0,
        prune_dead_ends: bool = True,
        lateral_shift_cells: int = 0,
        landmarks: int = 0,
    ) -> None:
        self.grid = grid
        self.robot = robot
        self.costs = costs or Costs()
        self.max_expansions = int(max_expansions)
        self.time_budget_s = float(time_budget_s)
        self.shift_cells = int(lateral_shift_cells)
        if self.shift_cells == 1 or self.shift_cells < 0:
            raise ValueError(f"lateral_shift_cells must be 0 (off) or at least 2, got {lateral_shift_cells}")
        start = time.perf_counter()
        self.tables: ConstraintTables = compute_tables(
            grid, robot, check_turn_sweep=check_turn_sweep, turn_zone=turn_zone, shift_cells=self.shift_cells
        )
        # The search reads the tables laid out (iy, ix, h): one cell's 8 states side by side.
        self._state_ok, self._turn_ok, self._shift_ok = self.tables.cell_major()
        # read only when the edge cost is on
        self._edge_count = np.zeros((1, 1, 1), np.int32)
        if self.costs.edge > 0:
            counts = edge_counts(grid, robot, self.tables.state_ok)
            self._edge_count = np.ascontiguousarray(counts.transpose(1, 2, 0))
        self._dead = np.zeros((1, 1, 8), np.uint8)  # (1, 1, 8): no pruning
        if prune_dead_ends and not self.shift_cells:
            self._dead = dead_ends(self._state_ok, self._turn_ok)
        self._landmark_unit = self.costs.step * grid.resolution / AXIS_UNITS
        self._landmarks = landmark_table(
            self._state_ok, self._turn_ok, self._shift_ok, self.shift_cells,
            turn_units(self.costs.turn, self._landmark_unit), int(landmarks),
        )
        self.precompute_s = time.perf_counter() - start
        compile_search()
        self._search = SearchState(grid.shape)

    def memory_bytes(self) -> int:
        """Bytes held for this map: Theta, turn and shift tables, dead ends, landmarks, edge counts,
        the search's tile index and its pool (as large as the largest search so far needed)."""
        arrays = (self._state_ok, self._turn_ok, self._shift_ok, self._dead, self._landmarks)
        return self._edge_count.nbytes + sum(a.nbytes for a in arrays) + self._search.memory_bytes()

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
            bad = violation_cells(self.grid, *self._footprint(h), *cell)
            parts.append(f"heading {45 * h} deg: {describe_cells(self.grid, bad)}")
        return "; ".join(parts)

    def _start_state(self, pose: Pose) -> np.ndarray:
        iy, ix = pose_cell(self.grid, pose)  # type: ignore[misc]
        if pose.theta is not None:
            return np.array([heading_index(pose.theta), iy, ix], np.int64)
        valid = np.nonzero(self.tables.state_ok[:, iy, ix])[0]
        return np.array([int(valid[0]), iy, ix], np.int64)

    def _goal_set(self, goal: Pose | GoalRegion) -> tuple[np.ndarray, np.ndarray, str]:
        """The kernel's goal box and marked cells, or an empty box and the reason none is valid."""
        if isinstance(goal, GoalRegion):
            heading = -1 if goal.heading is None else goal.heading
            box = np.array([heading, goal.iy0, goal.iy1, goal.ix0, goal.ix1], np.int64)
            ok = self.tables.state_ok[:, goal.iy0 : goal.iy1 + 1, goal.ix0 : goal.ix1 + 1]
            ok = ok.any(0) if goal.heading is None else ok[goal.heading]
            cells = np.ascontiguousarray(goal.cells & ok)
            return box, cells, "" if cells.any() else f"no state of {goal.name} satisfies Theta"
        why = self.state_reason(goal)
        if why:
            return np.zeros(5, np.int64), np.zeros((1, 1), bool), why
        iy, ix = pose_cell(self.grid, goal)  # type: ignore[misc]
        heading = -1 if goal.theta is None else heading_index(goal.theta)
        return np.array([heading, iy, iy, ix, ix], np.int64), np.ones((1, 1), bool), ""

    # ------------------------------------------------------------------ planning
    def plan(self, start: Pose, goal: Pose | GoalRegion | RowDrive) -> PlanResult:
        """Plan from ``start`` to ``goal`` (a pose, the cheapest state of a region, or a drive along
        a bed's rows); a start without heading takes its first valid heading."""
        if isinstance(goal, RowDrive):
            return self._follow_row(start, goal)
        t0 = time.perf_counter()
        why = self.state_reason(start)
        box, cells, goal_why = self._goal_set(goal)
        for which, reason, status in (("start", why, START_INVALID), ("goal", goal_why, GOAL_INVALID)):
            if reason:
                return PlanResult(
                    self.name, status, reason=f"{which} invalid: {reason}", time_s=time.perf_counter() - t0
                )
        s0 = self._start_state(start)
        c = self.costs
        res = self.grid.resolution
        search = self._search
        out = sc_astar_kernel(
            self._state_ok,
            self._turn_ok,
            self._shift_ok,
            self._edge_count,
            self._dead,
            self._landmarks,
            self._landmark_bounds(box, cells),
            self._landmark_unit,
            s0,
            box,
            cells,
            c.step,
            c.reverse,
            c.turn,
            self.shift_cells,
            c.shift_cost(self.shift_cells, res, backward=False) if self.shift_cells else 0.0,
            c.edge * res,
            res,
            self.max_expansions,
            self.time_budget_s,
            search.index,
            search.tiles_x,
            search.g,
            search.record,
            search.tile_of,
        )
        status, expansions, cost, states, actions, search.g, search.record, search.tile_of, n_used = out
        elapsed = time.perf_counter() - t0
        if status != FOUND:
            return PlanResult(
                self.name,
                self._failure_status(status),
                expansions=int(expansions),
                time_s=elapsed,
                reason=self._failure_reason(status, expansions, n_used, box, cells),
            )
        return PlanResult(
            self.name, OK, self.waypoints(states, actions), float(cost), int(expansions), elapsed
        )

    def _follow_row(self, start: Pose, drive: RowDrive) -> PlanResult:
        """Up a bed: SC-A* to the drive's entry, then the drive; back: the drive in reverse, from
        its far end only (``planning.rows``, whose drives were checked with Theta when built)."""
        c = self.costs
        cost = drive_cost(drive, step=c.step, reverse=c.reverse, turn=c.turn)
        if drive.forward:
            result = self.plan(start, drive.entry)
            if result.found:
                result.waypoints += drive_waypoints(drive)
                result.cost += cost
            return result
        far = drive.states[-1]
        if math.hypot(start.x - far[0], start.y - far[1]) > 0.5 * self.grid.resolution:
            return PlanResult(self.name, START_INVALID, reason=(
                f"start invalid: ({start.x:.2f}, {start.y:.2f}) is not the far end of the drive to "
                f"{drive.name} at ({far[0]:.2f}, {far[1]:.2f})"))
        return PlanResult(self.name, OK, drive_waypoints(drive), cost)

    def _landmark_bounds(self, box: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Per landmark the goal states' least and greatest relaxed distance (planning/landmarks.py)."""
        dy, dx = np.nonzero(cells)
        return goal_bounds(self._landmarks, box[1] + dy, box[3] + dx, int(box[0]))

    def _failure_status(self, status: int) -> str:
        return BUDGET_EXHAUSTED if status in (OUT_OF_EXPANSIONS, OUT_OF_TIME) else UNREACHABLE

    def _failure_reason(
        self, status: int, expansions: int, n_used: int, box: np.ndarray, cells: np.ndarray
    ) -> str:
        if status == OUT_OF_EXPANSIONS:
            return f"budget exhausted: {expansions} expansions (max_expansions = {self.max_expansions})"
        if status == OUT_OF_TIME:
            return f"budget exhausted: time limit of {self.time_budget_s} s after {expansions} expansions"
        why = (
            f"unreachable: the search visited all {expansions} states that can be reached from the start "
            "without breaking Theta, and the goal is not among them"
        )
        if not self.tables.turn_ok.any():
            zone = f" with its centre on {', '.join(self.tables.turn_zone)}" if self.tables.turn_zone else ""
            return why + f"; the robot cannot turn in place anywhere on this map{zone}"
        return why + self._stuck_place(n_used, box, cells)

    def _stuck_place(self, n_used: int, box: np.ndarray, cells: np.ndarray) -> str:
        """Where the exhausted search came closest to the goal and what stops it there: the
        cells breaking Theta towards the goal, where they lie and what they would have to be."""
        closest = self._closest_state(n_used, box, cells)
        if closest is None:
            return ""
        (cy, cx), (ty, tx), reached = closest
        res = self.grid.resolution
        x, y = self.grid.cell_to_world(cy, cx)
        gap = math.hypot(ty - cy, tx - cx) * res
        where = f"; it came closest at ({x:.2f}, {y:.2f}), {gap:.2f} m from the goal"
        toward = int(box[0]) if (cy, cx) == (ty, tx) else heading_index(math.atan2(ty - cy, tx - cx))
        what, bad = self._what_blocks(cy, cx, toward, reached)
        if bad:
            return where + f"; {what}: {describe_cells(self.grid, bad)}; {what_would_pass(bad)}"
        zone = ", ".join(self.tables.turn_zone or ())  # Theta holds: only the turn zone forbids it
        return where + (f"; {what}: Theta holds, but the turn zone is {zone}" if zone else "")

    def _closest_state(
        self, n_used: int, box: np.ndarray, cells: np.ndarray
    ) -> tuple[tuple[int, int], tuple[int, int], np.ndarray] | None:
        """The expanded cell nearest a goal cell, that goal cell, and the headings expanded there."""
        iy, ix, h = closed_states(self._search, n_used)
        if not len(iy):
            return None
        gy, gx = np.nonzero(cells)
        gy, gx = gy + box[1], gx + box[3]
        # nearest to the goal's box first (cheap), then the exact distance to its cells among those
        box_d = np.hypot(np.clip(box[1] - iy, 0, None) + np.clip(iy - box[2], 0, None),
                         np.clip(box[3] - ix, 0, None) + np.clip(ix - box[4], 0, None))
        near = np.argpartition(box_d, min(255, len(box_d) - 1))[:256]
        d = np.hypot(iy[near, None] - gy, ix[near, None] - gx)
        k, g = np.unravel_index(np.argmin(d), d.shape)
        cy, cx = int(iy[near[k]]), int(ix[near[k]])
        return (cy, cx), (int(gy[g]), int(gx[g])), h[(iy == cy) & (ix == cx)]

    def _what_blocks(
        self, cy: int, cx: int, toward: int, reached: np.ndarray
    ) -> tuple[str, dict[str, np.ndarray]]:
        """What stops a robot at cell ``(cy, cx)``, expanded at headings ``reached``, from going
        on at heading ``toward``, and the cells breaking Theta there (``violation_cells``)."""
        res = self.grid.resolution
        if toward in reached:
            # the first state on that breaks Theta; those before it are valid but were not
            # expanded: a cul-de-sac, pruned as a dead end
            dy, dx = int(MOVE_DY[toward]), int(MOVE_DX[toward])
            n = 1
            while self._valid(toward, cy + n * dy, cx + n * dx):
                n += 1
            by, bx = cy + n * dy, cx + n * dx
            x, y = self.grid.cell_to_world(by, bx)
            cells = f"{n} cell{'s' if n != 1 else ''}"
            what = f"{cells} on at heading {45 * toward} deg, centred at ({x:.2f}, {y:.2f})"
            return what, violation_cells(self.grid, *self._footprint(toward), by, bx)
        if not self.tables.state_ok[toward, cy, cx]:
            return f"facing the goal there ({45 * toward} deg)", violation_cells(
                self.grid, *self._footprint(toward), cy, cx)
        # it could face the goal there but did not get to: the turn towards it fails
        steps = (toward - reached + 4) % 8 - 4  # signed heading steps from each heading expanded there
        first = int(np.argmin(np.abs(steps)))
        h0, side = int(reached[first]), int(np.sign(steps[first]))
        h1 = (h0 + side) % 8
        if not self.tables.state_ok[h1, cy, cx]:
            return f"facing {45 * h1} deg there, on the turn to face the goal", violation_cells(
                self.grid, *self._footprint(h1), cy, cx)
        what = f"turning there from {45 * h0} to {45 * h1} deg"
        if not self.tables.check_turn_sweep:
            return what, {}
        theta0 = heading_angle(h0)
        sweep = swept_between(self.robot, res, theta0, theta0 + side * HEADING_STEP)
        return what, violation_cells(self.grid, *sweep, cy, cx)

    def _footprint(self, h: int) -> tuple[np.ndarray, np.ndarray]:
        return footprint(self.robot, self.grid.resolution, heading_angle(h))

    def _valid(self, h: int, iy: int, ix: int) -> bool:
        """Whether state ``(h, iy, ix)`` lies on the map and satisfies Theta."""
        ny, nx = self.tables.shape
        return 0 <= iy < ny and 0 <= ix < nx and bool(self.tables.state_ok[h, iy, ix])

    def waypoints(self, states: np.ndarray, actions: np.ndarray) -> list[Waypoint]:
        """Path states as metric waypoints with the action that reached each; a lateral shift
        becomes its small turn, the states along it at its body angle and the turn back."""
        _, nx = self.tables.shape
        cell, hs = np.divmod(states, 8)
        iys, ixs = np.divmod(cell, nx)
        out: list[Waypoint] = []
        for iy, ix, h, a in zip(iys.tolist(), ixs.tolist(), hs.tolist(), actions.tolist()):
            name = ACTION_NAMES[a]
            if a >= SHIFT_LEFT:
                offsets = shift_offsets(h, a, self.shift_cells)
                y0, x0 = iy - offsets[-1, 0], ix - offsets[-1, 1]  # where the shift started
                phi = shift_body_angle(h, a, self.shift_cells)
                for dy, dx in offsets.tolist():
                    out.append(self._waypoint(y0 + dy, x0 + dx, phi, name))
            out.append(self._waypoint(iy, ix, heading_angle(h), name))
        return out

    def _waypoint(self, iy: int, ix: int, theta: float, action: str) -> Waypoint:
        x, y = self.grid.cell_to_world(iy, ix)
        return Waypoint(float(x), float(y), theta, action)
