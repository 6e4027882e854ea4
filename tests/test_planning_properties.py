"""Property tests of SC-A* and the baselines on seeded random semantic grid maps.

1. SC-A* is optimal on the state graph that the definitions describe. The graph is built here
   from scratch, not from the planner's tables: states ``(h, iy, ix)`` valid under Theta (tracks
   on furrow or paved path, no background or unknown under the body, outside the map = unknown:
   planning/constraint.py), moves of one cell, 45-degree turns in place (turn zone, sweep check)
   and the lateral shifts of the planning/primitives.py docstring (cells ``c_0 .. c_K`` at the
   body angle ``phi``, the end state, both small sweeps, no turn zone), each with the cost that
   docstring states (computed here, not by ``Costs``). Theta per cell is a numpy gather of the
   ``footprint`` / ``swept_between`` offsets, itself compared with ``pose_violations`` /
   ``turn_violations`` (the cell-by-cell checks) on samples of every mask of every map, and on
   every cell of a few maps. The numbers: 200 small maps (10 to 24 cells a side), 8 large ones
   (40 to 60), 6 cul-de-sac and 6 drifting-furrow maps, about 3,400 comparisons. An exhaustive Dijkstra
   from random starts must give SC-A*'s cost (to 1e-9) for random reachable goals, and valid
   goals it cannot reach must come back UNREACHABLE, with and without dead-end pruning, for
   several robots, costs, turn zones, sweep settings and shift lengths ``K`` in {0, 3, 4, 6}.
2. Every SC-A* path is a chain of edges of that graph from the start to the goal, its edge costs
   add up to ``result.cost``, and ``evaluate_path`` finds no violation and no turn violation.
3. The baselines: grid A* equals a Dijkstra over its free mask (8-connected, no corner cutting),
   its path steps between free 8-neighbours, the free mask follows its docstring; RRT paths start
   at the start, end at the goal after a node within the goal tolerance, and every edge is free at
   half-cell steps; ``evaluate_path`` reads every path.
4. Random poses (off the map, invalid, any angle or none) never raise: START_INVALID /
   GOAL_INVALID with a reason, and otherwise the Dijkstra optimum.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numba
import numpy as np
import pytest

from core.classes import GREENHOUSE, UNKNOWN
from core.gridmap import SemanticGridMap
from planning.baselines import RRT, GridAStar
from planning.constraint import pose_violations, turn_violations
from planning.evaluate import evaluate_path
from planning.primitives import MOVE_DX, MOVE_DY, Costs
from planning.robot import Robot, footprint, heading_angle, swept_between
from planning.sc_astar import SCAStar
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

BG, BED, FURROW, PATH = (GREENHOUSE.id(n) for n in ("background", "planting_bed", "furrow", "paved_path"))
RES = 0.1
# at 0.1 m cells: 3 x 3, 5 x 3, 5 x 5 and 3 x 5 cells (length x width), tracks one cell wide
ROBOTS = (Robot(0.3, 0.3, 0.1), Robot(0.5, 0.3, 0.1), Robot(0.5, 0.5, 0.1), Robot(0.3, 0.5, 0.1))
SHIFT_CELLS = (0, 3, 4, 6)
AXIS_HEADINGS = (0, 2, 4, 6)
# (sign, side) of each lateral shift: sign +1 forward / -1 backward, side +1 left / -1 right
SHIFT_NAMES = {
    (1, 1): "shift_left",
    (1, -1): "shift_right",
    (-1, 1): "shift_left_back",
    (-1, -1): "shift_right_back",
}
MOVES = ("forward", "backward")
TURNS = ("turn_left", "turn_right")


def _wrap(angle: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _at(mask: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``out[iy, ix] = mask[iy + dy, ix + dx]``, False where that cell is off the map."""
    ny, nx = mask.shape
    m = max(abs(dy), abs(dx))
    padded = np.zeros((ny + 2 * m, nx + 2 * m), bool)
    padded[m : m + ny, m : m + nx] = mask
    return padded[m + dy : m + dy + ny, m + dx : m + dx + nx]


# ------------------------------------------------------------------ Theta for every cell at once
class _Theta:
    """Theta at every cell centre for a footprint, by gathering the class under each offset.

    Every mask computed is kept (``masks``) so that it can be compared with the cell-by-cell
    checks of planning/constraint.py afterwards.
    """

    def __init__(self, grid: SemanticGridMap, robot: Robot) -> None:
        self.grid, self.robot = grid, robot
        self.pad = int(math.ceil(robot.half_diagonal_m / grid.resolution)) + 3
        padded = np.pad(grid.classes.astype(np.int64), self.pad, constant_values=UNKNOWN)
        self.track_ok = np.isin(padded, [FURROW, PATH])
        self.body_bad = np.isin(padded, [BG, UNKNOWN])
        self.masks: dict[tuple[str, float, float], np.ndarray] = {}

    def _clear(self, track: np.ndarray, body: np.ndarray) -> np.ndarray:
        ny, nx = self.grid.shape
        p = self.pad
        ok = np.ones((ny, nx), bool)
        for dy, dx in track.tolist():
            ok &= self.track_ok[p + dy : p + dy + ny, p + dx : p + dx + nx]
        for dy, dx in body.tolist():
            ok &= ~self.body_bad[p + dy : p + dy + ny, p + dx : p + dx + nx]
        return ok

    def pose(self, theta: float) -> np.ndarray:
        """Theta of the pose at angle ``theta`` centred on each cell."""
        key = ("pose", theta, theta)
        if key not in self.masks:
            self.masks[key] = self._clear(*footprint(self.robot, self.grid.resolution, theta))
        return self.masks[key]

    def sweep(self, theta0: float, theta1: float) -> np.ndarray:
        """The rule for the area swept turning in place from ``theta0`` to ``theta1`` at each cell."""
        key = ("sweep", theta0, theta1)
        if key not in self.masks:
            self.masks[key] = self._clear(*swept_between(self.robot, self.grid.resolution, theta0, theta1))
        return self.masks[key]

    def check_against_cell_by_cell(self, rng: np.random.Generator, samples: int | None) -> int:
        """Compare every mask with pose_violations / turn_violations at ``samples`` cells each (half
        where the mask holds, half where it fails), or at every cell when ``samples`` is None."""
        grid, robot = self.grid, self.robot
        checked = 0
        for (kind, t0, t1), mask in self.masks.items():
            if samples is None:
                cells = np.argwhere(np.ones_like(mask))
            else:
                parts = []
                for side in (mask, ~mask):
                    where = np.argwhere(side)
                    if len(where):
                        pick = rng.choice(len(where), min(samples // 2, len(where)), replace=False)
                        parts.append(where[pick])
                cells = np.concatenate(parts)
            for iy, ix in cells.tolist():
                x, y = (float(v) for v in grid.cell_to_world(iy, ix))
                if kind == "pose":
                    bad = pose_violations(grid, robot, x, y, t0)
                else:
                    bad = turn_violations(grid, robot, x, y, t0, t1)
                assert mask[iy, ix] == (not bad), (kind, t0, t1, iy, ix, bad)
                checked += 1
        return checked


# ------------------------------------------------------------------ the state graph from the definitions
def _shift_cells(h: int, sign: int, side: int, k: int) -> list[tuple[int, int]]:
    """Offsets ``(dy, dx)`` of ``c_0 .. c_K`` from ``c_0``: ``c_j = c_0 + sign j d + side [2 j >= K] n``."""
    dx, dy = int(MOVE_DX[h]), int(MOVE_DY[h])
    nx_, ny_ = -dy, dx  # left normal of (dx, dy)
    out = []
    for j in range(k + 1):
        lateral = side * (1 if 2 * j >= k else 0)
        out.append((sign * j * dy + lateral * ny_, sign * j * dx + lateral * nx_))
    return out


def _shift_phi(h: int, sign: int, side: int, k: int) -> float:
    return heading_angle(h) + sign * side * math.atan(1.0 / k)


def _move_cost(costs: Costs, h: int, res: float, backward: bool) -> float:
    """One cell (sqrt(2) cells on a diagonal heading) times ``step``, times ``reverse`` backing up."""
    return res * (math.sqrt(2.0) if h % 2 else 1.0) * costs.step * (costs.reverse if backward else 1.0)


def _shift_cost(costs: Costs, k: int, res: float, backward: bool) -> float:
    """Length sqrt(K^2 + 1) cells like a move, plus two turns of atan(1 / K) charged pro rata."""
    move = res * math.sqrt(k * k + 1.0) * costs.step * (costs.reverse if backward else 1.0)
    return move + 2 * costs.turn * math.atan(1.0 / k) / (math.pi / 4)


@dataclass
class _Graph:
    """States ``(h, iy, ix)`` numbered ``(h * ny + iy) * nx + ix``; ``edges[s] = {t: (cost, action)}``."""

    shape: tuple[int, int]
    state_ok: np.ndarray
    edges: list[dict[int, tuple[float, str]]]
    theta: _Theta
    counts: dict[str, int] = field(default_factory=dict)

    def sid(self, h: int, iy: int, ix: int) -> int:
        ny, nx = self.shape
        return (h * ny + iy) * nx + ix

    def state(self, s: int) -> tuple[int, int, int]:
        ny, nx = self.shape
        h, rest = divmod(s, ny * nx)
        return h, *divmod(rest, nx)  # type: ignore[return-value]

    def valid_ids(self) -> np.ndarray:
        return np.flatnonzero(self.state_ok.ravel())


@dataclass(frozen=True)
class _Case:
    """A map and the SC-A* settings planned on it (``k``: lateral shift cells, 0 = off)."""

    grid: SemanticGridMap
    robot: Robot
    costs: Costs
    check_turn_sweep: bool
    turn_zone: tuple[str, ...] | None
    k: int

    def planner(self, **options) -> SCAStar:
        """SC-A* with the case's settings and ``options``."""
        return SCAStar(self.grid, self.robot, self.costs, check_turn_sweep=self.check_turn_sweep,
                       turn_zone=self.turn_zone, lateral_shift_cells=self.k, **options)


def _build_graph(case: _Case) -> _Graph:
    grid, robot, costs, check_turn_sweep, k = case.grid, case.robot, case.costs, case.check_turn_sweep, case.k
    res = grid.resolution
    ny, nx = grid.shape
    theta = _Theta(grid, robot)
    ok = np.stack([theta.pose(heading_angle(h)) for h in range(8)])
    zone = np.ones(grid.shape, bool)
    if case.turn_zone:
        zone = np.isin(grid.classes, [grid.class_table.id(n) for n in case.turn_zone])
    graph = _Graph((ny, nx), ok, [{} for _ in range(ok.size)], theta)

    def add(mask: np.ndarray, h0: int, h1: int, dy: int, dx: int, cost: float, action: str) -> None:
        for iy, ix in np.argwhere(mask).tolist():
            graph.edges[graph.sid(h0, iy, ix)][graph.sid(h1, iy + dy, ix + dx)] = (cost, action)
        graph.counts[action] = graph.counts.get(action, 0) + int(mask.sum())

    for h in range(8):
        dy, dx = int(MOVE_DY[h]), int(MOVE_DX[h])
        for sign, action in zip((1, -1), MOVES):
            add(ok[h] & _at(ok[h], sign * dy, sign * dx), h, h, sign * dy, sign * dx,
                _move_cost(costs, h, res, sign < 0), action)
        for sign, action in zip((1, -1), TURNS):
            h1 = (h + sign) % 8
            mask = ok[h] & ok[h1] & zone
            if check_turn_sweep:
                mask &= theta.sweep(heading_angle(h), heading_angle(h) + sign * math.pi / 4)
            add(mask, h, h1, 0, 0, costs.turn, action)
    if k:
        for h in AXIS_HEADINGS:
            th = heading_angle(h)
            for (sign, side), action in SHIFT_NAMES.items():
                phi = _shift_phi(h, sign, side, k)
                at_phi = theta.pose(phi)
                cells = _shift_cells(h, sign, side, k)
                mask = ok[h].copy()
                for cy, cx in cells:
                    mask &= _at(at_phi, cy, cx)
                ey, ex = cells[-1]
                mask &= _at(ok[h], ey, ex)
                if check_turn_sweep:
                    mask &= theta.sweep(th, th + _wrap(phi - th))
                    mask &= _at(theta.sweep(phi, phi + _wrap(th - phi)), ey, ex)
                add(mask, h, h, ey, ex, _shift_cost(costs, k, res, sign < 0), action)
    return graph


def _dijkstra(graph: _Graph, start: int) -> dict[int, float]:
    """Exhaustive uniform-cost search: the distance of every state reachable from ``start``."""
    dist = {start: 0.0}
    queue = [(0.0, start)]
    done: set[int] = set()
    while queue:
        d, s = heapq.heappop(queue)
        if s in done:
            continue
        done.add(s)
        for t, (c, _) in graph.edges[s].items():
            if d + c < dist.get(t, math.inf):
                dist[t] = d + c
                heapq.heappush(queue, (d + c, t))
    return dist


# ------------------------------------------------------------------ paths
def _heading_of(theta: float) -> int:
    q = theta / (math.pi / 4)
    assert abs(q - round(q)) < 1e-9, f"waypoint angle {theta} is not one of the 8 headings"
    return int(round(q)) % 8


def _same_angle(a: float, b: float) -> bool:
    return abs(_wrap(a - b)) < 1e-9


def _path_cost(
    graph: _Graph, grid: SemanticGridMap, waypoints: list[Waypoint], k: int
) -> tuple[float, list[int]]:
    """Walk the waypoints as edges of ``graph``; returns the summed edge cost and the states."""

    def cell(w: Waypoint) -> tuple[int, int]:
        iy, ix = grid.world_to_cell(w.x, w.y)
        cx, cy = grid.cell_to_world(iy, ix)
        assert abs(cx - w.x) < 1e-9 and abs(cy - w.y) < 1e-9, "waypoint off its cell centre"
        return int(iy), int(ix)

    assert waypoints[0].action == "start"
    states = [graph.sid(_heading_of(waypoints[0].theta), *cell(waypoints[0]))]
    total, i = 0.0, 1
    while i < len(waypoints):
        w = waypoints[i]
        h, iy, ix = graph.state(states[-1])
        if w.action in MOVES or w.action in TURNS:
            nxt = graph.sid(_heading_of(w.theta), *cell(w))
            i += 1
        else:
            sign, side = next(key for key, name in SHIFT_NAMES.items() if name == w.action)
            assert k and h in AXIS_HEADINGS, f"{w.action} from heading {h} with K = {k}"
            phi = _shift_phi(h, sign, side, k)
            run = waypoints[i : i + k + 2]
            assert len(run) == k + 2 and all(r.action == w.action for r in run)
            for (dy, dx), r in zip(_shift_cells(h, sign, side, k), run):
                assert cell(r) == (iy + dy, ix + dx) and _same_angle(r.theta, phi)
            assert cell(run[-1]) == cell(run[-2]) and _same_angle(run[-1].theta, heading_angle(h))
            nxt = graph.sid(h, *cell(run[-1]))
            i += k + 2
        assert nxt in graph.edges[states[-1]], f"{w.action} from {graph.state(states[-1])} is not an edge"
        cost, action = graph.edges[states[-1]][nxt]
        assert action == w.action
        total += cost
        states.append(nxt)
    return total, states


def _pose(grid: SemanticGridMap, graph: _Graph, s: int) -> Pose:
    h, iy, ix = graph.state(s)
    x, y = grid.cell_to_world(iy, ix)
    return Pose(float(x), float(y), heading_angle(h))


@dataclass
class _Stats:
    compared: int = 0
    unreachable: int = 0
    evaluated: int = 0
    shift_paths: int = 0
    rule_checks: int = 0


def _check_plan(
    planner: SCAStar, graph: _Graph, result: PlanResult, start: int, goal: int, expected: float,
    evaluate: bool, stats: _Stats,
) -> None:
    grid, k = planner.grid, planner.shift_cells
    assert result.status == OK, result.reason
    assert result.cost == pytest.approx(expected, abs=1e-9)
    total, states = _path_cost(graph, grid, result.waypoints, k)
    assert states[0] == start and states[-1] == goal
    assert total == pytest.approx(result.cost, abs=1e-9)
    stats.shift_paths += any(w.action.startswith("shift") for w in result.waypoints)
    if evaluate:
        m = evaluate_path(grid, planner.robot, result.waypoints,
                          check_turn_sweep=planner.tables.check_turn_sweep)
        assert m["violations"] == 0 and m["turn_violations"] == 0, m["violation_details"]
        assert m["states"] == len(result.waypoints)
        stats.evaluated += 1


def _compare(
    case: _Case,
    rng: np.random.Generator,
    starts: int,
    goals: int,
    evaluate_per_start: int = 1,
    rule_samples: int | None = 8,
    prune: tuple[bool, ...] = (False, True),
    landmarks: tuple[int, ...] = (0,),
) -> _Stats:
    """SC-A* (with each pruning setting and number of landmarks) against Dijkstra on the graph
    from the definitions."""
    grid = case.grid
    graph = _build_graph(case)
    stats = _Stats()
    stats.rule_checks = graph.theta.check_against_cell_by_cell(rng, rule_samples)
    planners = [case.planner(prune_dead_ends=p, landmarks=n) for p in prune for n in landmarks]
    valid = graph.valid_ids()
    assert len(valid) > 0
    tried = 0
    done = 0
    while done < starts and tried < 6 * starts:
        tried += 1
        start = int(valid[rng.integers(len(valid))])
        dist = _dijkstra(graph, start)
        reachable = np.array(sorted(s for s in dist if s != start))
        if len(reachable) < 2:
            continue
        done += 1
        chosen = rng.choice(reachable, min(goals, len(reachable)), replace=False).tolist()
        for n, goal in enumerate(chosen):
            for planner in planners:
                result = planner.plan(_pose(grid, graph, start), _pose(grid, graph, goal))
                _check_plan(planner, graph, result, start, goal, dist[goal], n < evaluate_per_start, stats)
                stats.compared += 1
        unreachable = np.setdiff1d(valid, np.fromiter(dist, np.int64))
        for goal in rng.choice(unreachable, min(2, len(unreachable)), replace=False).tolist():
            for planner in planners:
                result = planner.plan(_pose(grid, graph, start), _pose(grid, graph, goal))
                assert result.status == UNREACHABLE and result.reason.startswith("unreachable")
                assert not result.waypoints
                stats.unreachable += 1
    return stats


@pytest.fixture(autouse=True, scope="module")
def _one_numba_thread() -> Iterator[None]:
    """Run the planner's parallel table kernels on one thread here: on these small maps the
    start-up of the thread team costs more than the work (three times the file's run time when
    pytest-xdist workers share the cores). The tables do not depend on the thread count."""
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


# ------------------------------------------------------------------ random maps
def _random_map(rng: np.random.Generator, ny: int, nx: int) -> np.ndarray:
    """Mostly paved path and furrow, with blocks and single cells of bed, background and unknown."""
    classes = np.where(rng.random((ny, nx)) < rng.uniform(0.3, 0.9), PATH, FURROW).astype(np.int8)
    for _ in range(int(rng.integers(0, 2 + ny * nx // 40))):
        cls = rng.choice([BED, BG, UNKNOWN], p=[0.6, 0.25, 0.15])
        h, w = (int(v) for v in rng.integers(1, 5, 2))
        y, x = int(rng.integers(0, ny)), int(rng.integers(0, nx))
        classes[y : y + h, x : x + w] = cls
    sprinkle = rng.random((ny, nx)) < rng.uniform(0.0, 0.03)
    classes[sprinkle] = rng.choice([BED, BG, UNKNOWN], size=int(sprinkle.sum()), p=[0.5, 0.3, 0.2])
    return classes


def _furrow_map(rng: np.random.Generator, ny: int, nx: int, robot: Robot) -> np.ndarray:
    """A paved path band, then furrows along +y with beds between them (the robot straddles a
    bed with its tracks on the furrows either side), drifting one column every few rows; a
    background wall, a few unknown cells; sometimes transposed (furrows along +x)."""
    transpose = bool(rng.random() < 0.4)
    if transpose:
        ny, nx = nx, ny
    across = int(round(robot.width_m / RES)) + 1  # cells under the body across the heading
    bed, furrow = across - 2, int(rng.integers(1, 3))
    period = bed + furrow
    drift = int(rng.choice([2, 3, 4, 5, 6, 8, 1000]))
    direction = int(rng.choice([-1, 1]))
    size = int(round(max(robot.length_m, robot.width_m) / RES)) + 1
    band = int(rng.integers(size + 1, size + 4))  # room to turn on the path
    ys, xs = np.mgrid[0:ny, 0:nx]
    phase = (xs + direction * (ys // drift)) % period
    classes = np.where(phase < furrow, FURROW, BED).astype(np.int8)
    classes[:band] = PATH
    if rng.random() < 0.5:
        classes[ny - band // 2 :] = PATH  # a second path at the far end: the beds are not cul-de-sacs
    if rng.random() < 0.5:
        classes[0] = BG
    holes = rng.random((ny, nx)) < rng.uniform(0.0, 0.01)
    classes[holes] = rng.choice([UNKNOWN, BG, BED], size=int(holes.sum()))
    return classes.T.copy() if transpose else classes


def _case(seed: int, sizes: tuple[int, int], structured_every: int = 3) -> tuple[_Case, np.random.Generator]:
    """Map and settings of one seed: robot, K and sweep cycle through all 32 combinations."""
    rng = np.random.default_rng(seed)
    robot = ROBOTS[seed % 4]
    k = SHIFT_CELLS[(seed // 4) % 4]
    sweep = bool((seed // 16) % 2)
    zone = ("paved_path",) if rng.random() < 0.5 else None
    costs = Costs(step=float(rng.choice([1.0, 0.7, 1.6])), reverse=float(rng.uniform(1.0, 2.0)),
                  turn=float(rng.uniform(0.05, 0.5)))
    ny, nx = (int(v) for v in rng.integers(sizes[0], sizes[1] + 1, 2))
    for _ in range(20):
        if seed % structured_every == 0:
            classes = _furrow_map(rng, ny, nx, robot)
        else:
            classes = _random_map(rng, ny, nx)
        grid = SemanticGridMap(classes, RES)
        theta = _Theta(grid, robot)
        turnable = theta.pose(heading_angle(0)) & theta.pose(heading_angle(1)) & theta.pose(heading_angle(2))
        if turnable.sum() >= 4:
            break
    return _Case(grid, robot, costs, sweep, zone, k), rng


# ------------------------------------------------------------------ 1 + 2: SC-A* against Dijkstra
N_SMALL = 200


@pytest.mark.parametrize("seed", range(N_SMALL))
def test_sc_astar_equals_dijkstra_on_small_maps(seed: int) -> None:
    case, rng = _case(seed, (10, 24))
    stats = _compare(
        case, rng, starts=3, goals=4, rule_samples=None if seed % 50 == 7 else 8,
        prune=(False, True) if case.k == 0 else (bool(seed % 2),), landmarks=(0, 1 + seed % 4),
    )
    assert stats.compared >= 4, stats
    assert stats.evaluated >= 1 and stats.rule_checks > 0


@pytest.mark.parametrize("seed", [1000 + 5 * i - 4 * (i // 4) for i in range(8)])  # every robot and K twice
def test_sc_astar_equals_dijkstra_on_large_maps(seed: int) -> None:
    case, rng = _case(seed, (40, 60), structured_every=2)
    stats = _compare(
        case, rng, starts=2, goals=5, prune=(False, True) if case.k == 0 else (False,), landmarks=(0, 4),
    )
    assert stats.compared >= 8, stats


def test_shifts_are_used_where_the_furrows_drift() -> None:
    """On drifting furrows with turns only on the path, optimal paths use the lateral shifts."""
    shift_paths = compared = 0
    for seed in range(6):
        rng = np.random.default_rng(500 + seed)
        robot = ROBOTS[seed % 4]
        k = SHIFT_CELLS[1 + seed % 3]
        grid = SemanticGridMap(_open_drift_map(k, robot), RES)
        case = _Case(grid, robot, Costs(reverse=1.5, turn=0.3), bool(seed % 2), ("paved_path",), k)
        stats = _compare(case, rng, starts=3, goals=5, prune=(False,))
        shift_paths += stats.shift_paths
        compared += stats.compared
    assert compared >= 60
    assert shift_paths >= 10


def _open_drift_map(k: int, robot: Robot) -> np.ndarray:
    """A path band and furrows two cells wide drifting one column per ``k`` rows: a shift per ``k`` rows
    follows them."""
    across = int(round(robot.width_m / RES)) + 1
    period = across  # furrows 2 cells wide, beds across - 2
    ny, nx = 6 + 4 * k, 3 * period + 4
    ys, xs = np.mgrid[0:ny, 0:nx]
    phase = (xs - (ys // k)) % period
    classes = np.where(phase < 2, FURROW, BED).astype(np.int8)
    classes[:5] = PATH
    return classes


@pytest.mark.parametrize("seed", range(6))
def test_dead_end_pruning_is_exact_in_cul_de_sacs(seed: int) -> None:
    """Beds entered from the path and turns only on the path: goals deep in the cul-de-sacs."""
    rng = np.random.default_rng(700 + seed)
    robot = ROBOTS[seed % 4]
    across = int(round(robot.width_m / RES)) + 1
    pattern = np.tile(np.where(np.arange(across - 1) == 0, FURROW, BED), 5)
    classes = np.tile(np.append(pattern, FURROW), (22, 1))
    classes[:6] = PATH
    classes[-1] = BG
    # behind a background wall, a paved pocket of valid states that cannot be reached
    pocket = np.full((classes.shape[0], 7), PATH)
    pocket[:, 0] = BG
    grid = SemanticGridMap(np.concatenate([classes, pocket], 1).astype(np.int8), RES)
    costs = Costs(reverse=float(rng.uniform(1, 2)), turn=float(rng.uniform(0.05, 0.5)))
    stats = _compare(_Case(grid, robot, costs, bool(seed % 2), ("paved_path",), 0), rng, starts=3, goals=6)
    assert stats.compared >= 30 and stats.unreachable >= 2


# ------------------------------------------------------------------ 3: baselines
def _free_by_docstring(grid: SemanticGridMap, inflation_m: float) -> np.ndarray:
    """Centre class not background/unknown and no background/unknown cell within the square."""
    blocked = np.isin(grid.classes, [BG, UNKNOWN])
    r = int(math.ceil(inflation_m / grid.resolution - 1e-9))
    near = np.zeros_like(blocked)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            near |= _at(blocked, dy, dx)
    return ~blocked & ~near


def _grid_dijkstra(free: np.ndarray, start: tuple[int, int], res: float) -> dict[tuple[int, int], float]:
    ny, nx = free.shape
    dist = {start: 0.0}
    queue = [(0.0, start)]
    done: set[tuple[int, int]] = set()
    while queue:
        d, (y, x) = heapq.heappop(queue)
        if (y, x) in done:
            continue
        done.add((y, x))
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                yy, xx = y + dy, x + dx
                if (dy, dx) == (0, 0) or not (0 <= yy < ny and 0 <= xx < nx) or not free[yy, xx]:
                    continue
                if dy and dx and not (free[y, xx] and free[yy, x]):
                    continue
                c = d + res * (math.sqrt(2.0) if dy and dx else 1.0)
                if c < dist.get((yy, xx), math.inf):
                    dist[(yy, xx)] = c
                    heapq.heappush(queue, (c, (yy, xx)))
    return dist


def _centre(grid: SemanticGridMap, iy: int, ix: int, theta: float | None) -> Pose:
    x, y = grid.cell_to_world(iy, ix)
    return Pose(float(x), float(y), theta)


def _check_motion_waypoints(waypoints: list[Waypoint], start: Pose, goal: Pose) -> None:
    """Headings follow the motion; turns in place only change the heading."""
    assert waypoints[0].action == "start" and _same_angle(waypoints[0].theta, start.theta or 0.0)
    assert (waypoints[0].x, waypoints[0].y) == pytest.approx((start.x, start.y), abs=1e-9)
    assert (waypoints[-1].x, waypoints[-1].y) == pytest.approx((goal.x, goal.y), abs=1e-9)
    if goal.theta is not None:
        assert _same_angle(waypoints[-1].theta, goal.theta)
    for a, b in zip(waypoints, waypoints[1:]):
        if b.action == "forward":
            assert _same_angle(b.theta, math.atan2(b.y - a.y, b.x - a.x)) and _same_angle(a.theta, b.theta)
        else:
            assert b.action in TURNS and (a.x, a.y) == (b.x, b.y)


@pytest.mark.parametrize("seed", range(10))
def test_baselines_paths_are_what_they_promise(seed: int) -> None:
    case, rng = _case(2000 + seed, (14, 30))
    grid, robot = case.grid, case.robot
    astar = GridAStar(grid, robot)
    rrt = RRT(grid, robot, seed=seed, max_iterations=4000)
    res = grid.resolution
    assert np.array_equal(astar.free, _free_by_docstring(grid, min(robot.length_m, robot.width_m) / 2))
    free = np.argwhere(astar.free).tolist()
    if len(free) < 2:
        pytest.skip("map without free cells")  # pragma: no cover - the maps are built with room
    compared = found = 0
    for _ in range(6):
        (sy, sx), (gy, gx) = (free[i] for i in rng.choice(len(free), 2, replace=False))
        start = _centre(grid, sy, sx, float(rng.uniform(-4, 4)))
        goal = _centre(grid, gy, gx, None if rng.random() < 0.3 else float(rng.uniform(-4, 4)))
        dist = _grid_dijkstra(astar.free, (sy, sx), res)
        a = astar.plan(start, goal)
        compared += 1
        if (gy, gx) not in dist:
            assert a.status == UNREACHABLE and a.reason
        else:
            assert a.status == OK and a.cost == pytest.approx(dist[(gy, gx)], abs=1e-9)
            _check_motion_waypoints(a.waypoints, start, goal)
            cells = [tuple(int(v) for v in grid.world_to_cell(w.x, w.y)) for w in a.waypoints]
            for (y0, x0), (y1, x1) in zip(cells, cells[1:]):
                assert astar.free[y1, x1] and max(abs(y1 - y0), abs(x1 - x0)) <= 1
                if y1 != y0 and x1 != x0:
                    assert astar.free[y0, x1] and astar.free[y1, x0]  # no corner cut
            m = evaluate_path(grid, robot, a.waypoints)
            assert m["length_m"] == pytest.approx(a.cost, abs=1e-9) and m["states"] == len(a.waypoints)
            found += 1
        r = rrt.plan(start, goal)
        assert r.status in (OK, BUDGET_EXHAUSTED)
        if r.status != OK:
            assert r.reason.startswith("budget exhausted") and not r.waypoints
            continue
        assert (gy, gx) in dist  # RRT on the same free mask cannot reach what A* cannot
        _check_motion_waypoints(r.waypoints, start, goal)
        points = [(w.x, w.y) for k, w in enumerate(r.waypoints) if k == 0 or w.action == "forward"]
        assert len(points) >= 2
        assert math.dist(points[-2], (goal.x, goal.y)) <= rrt.goal_tolerance_m + 1e-9
        x0, _, y0, _ = grid.extent
        for (ax, ay), (bx, by) in zip(points, points[1:]):
            assert math.dist((ax, ay), (bx, by)) <= max(rrt.step_m, rrt.goal_tolerance_m) + 1e-9
            ay_, ax_, by_, bx_ = (ay - y0) / res, (ax - x0) / res, (by - y0) / res, (bx - x0) / res
            n = int(math.ceil(2.0 * math.hypot(by_ - ay_, bx_ - ax_))) + 1
            for i in range(n + 1):
                t = i / n
                iy, ix = int(math.floor(ay_ + t * (by_ - ay_))), int(math.floor(ax_ + t * (bx_ - ax_)))
                assert astar.free[iy, ix]
        m = evaluate_path(grid, robot, r.waypoints)
        assert m["length_m"] == pytest.approx(r.cost, abs=1e-9) and m["states"] == len(r.waypoints)
    assert compared == 6 and found >= 1


# ------------------------------------------------------------------ 4: any pose, no crash
def _expected_validity(grid: SemanticGridMap, robot: Robot, pose: Pose) -> list[int]:
    """Valid headings of the pose (the nearest of 8, or all of them without theta); empty off the map."""
    iy, ix = (int(v) for v in grid.world_to_cell(pose.x, pose.y))
    if not (0 <= iy < grid.shape[0] and 0 <= ix < grid.shape[1]):
        return []
    x, y = (float(v) for v in grid.cell_to_world(iy, ix))
    headings = range(8) if pose.theta is None else [int(round(pose.theta / (math.pi / 4))) % 8]
    return [h for h in headings if not pose_violations(grid, robot, x, y, heading_angle(h))]


def _random_pose(rng: np.random.Generator, grid: SemanticGridMap) -> Pose:
    x0, x1, y0, y1 = grid.extent
    x, y = rng.uniform(x0 - 0.6, x1 + 0.6), rng.uniform(y0 - 0.6, y1 + 0.6)
    if rng.random() < 0.15:  # exactly on the map's edges: x1 and y1 are outside, x0 and y0 inside
        x, y = float(rng.choice([x0, x1])), float(rng.choice([y0, y1]))
    theta = None if rng.random() < 0.25 else float(rng.uniform(-8.0, 8.0))
    return Pose(float(x), float(y), theta)


@pytest.mark.parametrize("seed", range(8))
def test_random_poses_never_raise(seed: int) -> None:
    case, rng = _case(3000 + seed, (10, 18))
    grid, robot = case.grid, case.robot
    planner = case.planner()
    graph = _build_graph(case)
    baselines = (GridAStar(grid, robot), RRT(grid, robot, seed=seed, max_iterations=500))
    seen: dict[str, int] = {}
    for _ in range(60):
        start, goal = _random_pose(rng, grid), _random_pose(rng, grid)
        r = planner.plan(start, goal)
        seen[r.status] = seen.get(r.status, 0) + 1
        start_ok, goal_ok = _expected_validity(grid, robot, start), _expected_validity(grid, robot, goal)
        if not start_ok:
            assert r.status == START_INVALID and r.reason.startswith("start invalid: ") and len(r.reason) > 15
        elif not goal_ok:
            assert r.status == GOAL_INVALID and r.reason.startswith("goal invalid: ") and len(r.reason) > 14
        else:
            # a start without heading takes its first valid heading; a goal without one is any valid heading
            (iy, ix), (gy, gx) = (tuple(int(v) for v in grid.world_to_cell(p.x, p.y)) for p in (start, goal))
            dist = _dijkstra(graph, graph.sid(start_ok[0], iy, ix))
            best = min(dist.get(graph.sid(h, gy, gx), math.inf) for h in goal_ok)
            if math.isinf(best):
                assert r.status == UNREACHABLE and r.reason
            else:
                assert r.status == OK and r.cost == pytest.approx(best, abs=1e-9)
                total, _ = _path_cost(graph, grid, r.waypoints, case.k)
                assert total == pytest.approx(r.cost, abs=1e-9)
        for baseline in baselines:
            b = baseline.plan(start, goal)
            assert b.status in (OK, START_INVALID, GOAL_INVALID, UNREACHABLE, BUDGET_EXHAUSTED)
            if b.status != OK:
                assert b.reason and not b.waypoints
            else:
                evaluate_path(grid, robot, b.waypoints)
    assert seen.get(START_INVALID, 0) >= 5 and sum(seen.values()) == 60
