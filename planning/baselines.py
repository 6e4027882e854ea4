"""Baselines of Table 6 with the SC-A* interface: classic grid A* and a seeded RRT.

Both treat the robot as its centre point. A centre cell is free when its class is one of
``centre_classes`` (default: anything but background, i.e. the body rule applied to the
centre alone) and no background or unknown cell lies within a square of half-side
``inflation_m`` around it (default: the robot's inscribed radius, half its shorter side).
A* is 8-connected with moves of 1 and sqrt(2) cells and the Euclidean heuristic; by default
a diagonal move may not cut the corner of a blocked cell (the rule of the public grid
benchmarks). RRT grows a tree from the start with steps of ``step_m``, samples the goal
with probability ``goal_bias`` and checks each edge at half-cell intervals. Their paths
become waypoints whose heading is the direction of motion, with a turn in place wherever
that direction changes, so the shared evaluator can count the states that break Theta.
"""

from __future__ import annotations

import math
import time

import numba as nb
import numpy as np
from scipy.ndimage import maximum_filter

from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap
from planning.heap import heap_new, heap_pop, heap_push
from planning.heuristics import euclidean
from planning.primitives import MOVE_DX, MOVE_DY
from planning.robot import Robot
from planning.sc_astar import pose_cell
from planning.search import FOUND, OUT_OF_EXPANSIONS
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

DEFAULT_CENTRE_CLASSES = ("planting_bed", "furrow", "paved_path")


def centre_free_mask(
    grid: SemanticGridMap,
    inflation_m: float,
    centre_classes: tuple[str, ...] | list[str] = DEFAULT_CENTRE_CLASSES,
) -> np.ndarray:
    """Cells where the baselines' centre point may be (class rule plus square inflation)."""
    allowed = np.zeros(grid.shape, bool)
    for name in centre_classes:
        allowed |= grid.classes == grid.class_table.id(name)
    blocked = (grid.classes == UNKNOWN) | grid.mask("background")
    r = int(math.ceil(inflation_m / grid.resolution - 1e-9))
    if r > 0:
        blocked = maximum_filter(blocked, size=2 * r + 1, mode="constant", cval=False)
    return allowed & ~blocked


def motion_waypoints(
    points: np.ndarray, goal_theta: float | None, start_theta: float | None
) -> list[Waypoint]:
    """Positions as waypoints heading along the motion, turning in place where it changes."""
    out: list[Waypoint] = []
    headings = [math.atan2(b[1] - a[1], b[0] - a[0]) for a, b in zip(points, points[1:])]
    theta = start_theta if start_theta is not None else (headings[0] if headings else 0.0)
    out.append(Waypoint(float(points[0][0]), float(points[0][1]), theta, "start"))
    for k, target in enumerate([*headings, goal_theta]):
        if target is None:
            continue
        rotation = (target - theta + math.pi) % (2 * math.pi) - math.pi
        if abs(rotation) > 1e-9:
            theta = theta + rotation
            out.append(Waypoint(out[-1].x, out[-1].y, theta, "turn_left" if rotation > 0 else "turn_right"))
        if k < len(headings):
            out.append(Waypoint(float(points[k + 1][0]), float(points[k + 1][1]), theta, "forward"))
    return out


class _CentrePointPlanner:
    """Shared validation of start and goal for the centre-point baselines."""

    name = "baseline"

    def __init__(
        self,
        grid: SemanticGridMap,
        robot: Robot,
        *,
        inflation_m: float | None,
        centre_classes: tuple[str, ...] | list[str],
    ) -> None:
        self.grid = grid
        self.robot = robot
        self.inflation_m = (
            min(robot.length_m, robot.width_m) / 2 if inflation_m is None else float(inflation_m)
        )
        self.free = centre_free_mask(grid, self.inflation_m, centre_classes)
        compile_baselines()

    def _endpoint_cells(self, start: Pose, goal: Pose, t0: float) -> np.ndarray | PlanResult:
        """The start and goal cells (``(2, 2)`` int64 rows iy, ix), or the result naming the one
        that is off the map or not free."""
        cells = []
        for which, pose, status in (("start", start, START_INVALID), ("goal", goal, GOAL_INVALID)):
            cell = pose_cell(self.grid, pose)
            if cell is None:
                why = f"({pose.x:.3f}, {pose.y:.3f}) is outside the map"
            elif not self.free[cell]:
                name = self.grid.classes[cell]
                cls = "unknown" if name == UNKNOWN else self.grid.class_table.names[name]
                why = f"centre cell is {cls} or within {self.inflation_m:.3f} m of background/unknown"
            else:
                cells.append(cell)
                continue
            return PlanResult(
                self.name, status, reason=f"{which} invalid: {why}", time_s=time.perf_counter() - t0
            )
        return np.array(cells, np.int64)

    def _result(
        self, points: np.ndarray, start: Pose, goal: Pose, cost: float, expansions: int, t0: float
    ) -> PlanResult:
        """The plan through the world ``points`` ``(n, 2)``, turning in place where needed."""
        return PlanResult(
            self.name,
            OK,
            motion_waypoints(points, goal.theta, start.theta),
            float(cost),
            int(expansions),
            time.perf_counter() - t0,
        )


@nb.njit(cache=True)
def grid_astar_kernel(
    free: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    resolution: float,
    corner_cutting: bool,
    max_expansions: int,
) -> tuple[int, int, float, np.ndarray]:
    """8-connected A* on a free mask; returns ``(status, expansions, cost, path cells (n, 2))``."""
    ny, nx = free.shape
    n = ny * nx
    g = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    closed = np.zeros(n, np.uint8)
    heap = heap_new(1024)
    size = 0
    s0 = start[0] * nx + start[1]
    sg = goal[0] * nx + goal[1]
    g[s0] = 0.0
    h0 = euclidean(start[0], start[1], goal[0], goal[1], resolution)
    heap, size = heap_push(heap, size, h0, h0, s0)
    status = 1
    expansions = 0
    while size > 0:
        s, size = heap_pop(heap, size)
        if closed[s]:
            continue
        if s == sg:
            status = FOUND
            break
        if expansions >= max_expansions:
            status = OUT_OF_EXPANSIONS
            break
        closed[s] = 1
        expansions += 1
        iy = s // nx
        ix = s - iy * nx
        for k in range(8):
            yy = iy + MOVE_DY[k]
            xx = ix + MOVE_DX[k]
            if yy < 0 or yy >= ny or xx < 0 or xx >= nx or not free[yy, xx]:
                continue
            if k % 2 == 1 and not corner_cutting and not (free[iy, xx] and free[yy, ix]):
                continue
            sn = yy * nx + xx
            if closed[sn]:
                continue
            tentative = g[s] + resolution * (1.4142135623730951 if k % 2 else 1.0)
            if tentative < g[sn]:
                g[sn] = tentative
                parent[sn] = s
                hv = euclidean(yy, xx, goal[0], goal[1], resolution)
                heap, size = heap_push(heap, size, tentative + hv, hv, sn)
    if status != FOUND:
        return status, expansions, np.inf, np.empty((0, 2), np.int64)
    m = 1
    s = sg
    while s != s0:
        s = parent[s]
        m += 1
    cells = np.empty((m, 2), np.int64)
    s = sg
    for k in range(m - 1, -1, -1):
        cells[k, 0] = s // nx
        cells[k, 1] = s % nx
        s = parent[s]
    return FOUND, expansions, g[sg], cells


def compile_baselines() -> None:
    """Compile (or load from numba's cache) both baselines so that plan times exclude compilation."""
    free = np.ones((3, 3), np.bool_)
    grid_astar_kernel(free, np.array([0, 0]), np.array([2, 2]), 1.0, False, 100)
    rrt_kernel(free, np.array([0.5, 0.5]), np.array([2.5, 2.5]), 1.0, 0.5, 1.0, 10, 0)


class GridAStar(_CentrePointPlanner):
    """Classic A*: 8-connected centre point on the inflated, semantically filtered grid."""

    name = "astar"

    def __init__(
        self,
        grid: SemanticGridMap,
        robot: Robot,
        *,
        inflation_m: float | None = None,
        centre_classes: tuple[str, ...] | list[str] = DEFAULT_CENTRE_CLASSES,
        corner_cutting: bool = False,
        max_expansions: int = 50_000_000,
    ) -> None:
        super().__init__(grid, robot, inflation_m=inflation_m, centre_classes=centre_classes)
        self.corner_cutting = corner_cutting
        self.max_expansions = int(max_expansions)

    def plan(self, start: Pose, goal: Pose) -> PlanResult:
        t0 = time.perf_counter()
        ends = self._endpoint_cells(start, goal, t0)
        if isinstance(ends, PlanResult):
            return ends
        status, expansions, cost, cells = grid_astar_kernel(
            self.free, ends[0], ends[1], self.grid.resolution, self.corner_cutting, self.max_expansions
        )
        if status != FOUND:
            budget = status == OUT_OF_EXPANSIONS
            return PlanResult(
                self.name,
                BUDGET_EXHAUSTED if budget else UNREACHABLE,
                expansions=int(expansions),
                time_s=time.perf_counter() - t0,
                reason=(
                    f"budget exhausted: {expansions} expansions"
                    if budget
                    else f"unreachable: {expansions} free cells reachable, none is the goal"
                ),
            )
        x, y = self.grid.cell_to_world(cells[:, 0], cells[:, 1])
        return self._result(np.stack([x, y], 1), start, goal, cost, expansions, t0)


@nb.njit(cache=True)
def _segment_free(free: np.ndarray, ay: float, ax: float, by: float, bx: float) -> bool:
    """Every cell met at half-cell steps along the segment (cell units) is free."""
    n = int(math.ceil(2.0 * math.hypot(by - ay, bx - ax))) + 1
    for i in range(n + 1):
        t = i / n
        iy = int(math.floor(ay + t * (by - ay)))
        ix = int(math.floor(ax + t * (bx - ax)))
        if iy < 0 or ix < 0 or iy >= free.shape[0] or ix >= free.shape[1] or not free[iy, ix]:
            return False
    return True


@nb.njit(cache=True)
def rrt_kernel(
    free: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    step: float,
    goal_bias: float,
    tolerance: float,
    max_iterations: int,
    seed: int,
) -> tuple[int, int, np.ndarray]:
    """RRT in cell units (cell (iy, ix) has its centre at (iy + 0.5, ix + 0.5)).

    Returns ``(status, iterations, path points (n, 2))``.
    """
    np.random.seed(seed)  # noqa: NPY002 (numba supports only the legacy global generator)
    ny, nx = free.shape
    nodes = np.empty((max_iterations + 2, 2))
    parent = np.empty(max_iterations + 2, np.int64)
    nodes[0, 0] = start[0]
    nodes[0, 1] = start[1]
    parent[0] = -1
    count = 1
    reached = -1
    it = 0
    while it < max_iterations:
        it += 1
        if np.random.random() < goal_bias:  # noqa: NPY002
            qy, qx = goal[0], goal[1]
        else:
            qy, qx = np.random.random() * ny, np.random.random() * nx  # noqa: NPY002
        best, best_d = 0, np.inf
        for k in range(count):
            d = (nodes[k, 0] - qy) ** 2 + (nodes[k, 1] - qx) ** 2
            if d < best_d:
                best, best_d = k, d
        d = math.sqrt(best_d)
        if d < 1e-9:
            continue
        t = min(1.0, step / d)
        ny_ = nodes[best, 0] + t * (qy - nodes[best, 0])
        nx_ = nodes[best, 1] + t * (qx - nodes[best, 1])
        if not _segment_free(free, nodes[best, 0], nodes[best, 1], ny_, nx_):
            continue
        nodes[count, 0] = ny_
        nodes[count, 1] = nx_
        parent[count] = best
        count += 1
        if math.hypot(ny_ - goal[0], nx_ - goal[1]) <= tolerance and _segment_free(
            free, ny_, nx_, goal[0], goal[1]
        ):
            nodes[count, 0] = goal[0]
            nodes[count, 1] = goal[1]
            parent[count] = count - 1
            reached = count
            count += 1
            break
    if reached < 0:
        return OUT_OF_EXPANSIONS, it, np.empty((0, 2))
    m = 0
    k = reached
    while k >= 0:
        m += 1
        k = parent[k]
    path = np.empty((m, 2))
    k = reached
    for i in range(m - 1, -1, -1):
        path[i] = nodes[k]
        k = parent[k]
    return FOUND, it, path


class RRT(_CentrePointPlanner):
    """Seeded RRT on the same free mask as the A* baseline."""

    name = "rrt"

    def __init__(
        self,
        grid: SemanticGridMap,
        robot: Robot,
        *,
        inflation_m: float | None = None,
        centre_classes: tuple[str, ...] | list[str] = DEFAULT_CENTRE_CLASSES,
        seed: int = 0,
        step_m: float = 0.25,
        goal_bias: float = 0.1,
        goal_tolerance_m: float = 0.5,
        max_iterations: int = 20000,
    ) -> None:
        super().__init__(grid, robot, inflation_m=inflation_m, centre_classes=centre_classes)
        self.seed = int(seed)
        self.step_m = float(step_m)
        self.goal_bias = float(goal_bias)
        self.goal_tolerance_m = float(goal_tolerance_m)
        self.max_iterations = int(max_iterations)

    def plan(self, start: Pose, goal: Pose) -> PlanResult:
        t0 = time.perf_counter()
        ends = self._endpoint_cells(start, goal, t0)
        if isinstance(ends, PlanResult):
            return ends
        res = self.grid.resolution
        centres = ends + 0.5
        status, iterations, path = rrt_kernel(
            self.free,
            centres[0],
            centres[1],
            self.step_m / res,
            self.goal_bias,
            self.goal_tolerance_m / res,
            self.max_iterations,
            self.seed,
        )
        if status != FOUND:
            return PlanResult(
                self.name,
                BUDGET_EXHAUSTED,
                expansions=int(iterations),
                time_s=time.perf_counter() - t0,
                reason=f"budget exhausted: no connection to the goal in {iterations} iterations",
            )
        x0, _, y0, _ = self.grid.extent
        points = np.stack([x0 + path[:, 1] * res, y0 + path[:, 0] * res], 1)
        cost = float(np.hypot(*np.diff(points, axis=0).T).sum())
        return self._result(points, start, goal, cost, iterations, t0)
