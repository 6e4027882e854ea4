"""The campus-scale data structures of SC-A* (issue 17): the search's tiles, the landmark lower
bounds, the cell-major tables and the small integer types, against known answers."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from core.classes import GREENHOUSE
from core.gridmap import SemanticGridMap
from planning.constraint import compute_tables
from planning.landmarks import (
    AXIS_UNITS,
    DIAGONAL_UNITS,
    UNREACHED,
    _shift_moves,
    landmark_table,
    relaxed_distances,
    shift_units,
    turn_units,
)
from planning.primitives import MOVE_DX, MOVE_DY, SHIFT_RIGHT_BACK, Costs
from planning.robot import Robot
from planning.sc_astar import SCAStar
from planning.search import _CLOSED, TILE, SearchState, _landmark_bound
from planning.types import OK, UNREACHABLE, Pose

PATH, BG, FURROW, BED = (GREENHOUSE.id(n) for n in ("paved_path", "background", "furrow", "planting_bed"))
ROBOT = Robot(0.3, 0.3, 0.1)  # 3 x 3 cells at 0.1 m
RES = 0.1


def _pose(grid: SemanticGridMap, iy: int, ix: int, h: int) -> Pose:
    x, y = grid.cell_to_world(iy, ix)
    return Pose(float(x), float(y), h * math.pi / 4)


def _reachable(tables, start: tuple[int, int, int]) -> int:
    """States reachable from ``start`` (h, iy, ix) by moves and turns, counted by breadth-first search."""
    ok, turn = tables.state_ok, tables.turn_ok
    _, ny, nx = ok.shape
    seen = {start}
    queue = deque([start])
    while queue:
        h, y, x = queue.popleft()
        nxt = [((h + 1) % 8, y, x)] if turn[h, y, x] else []
        nxt += [((h - 1) % 8, y, x)] if turn[(h - 1) % 8, y, x] else []
        for sign in (1, -1):
            yy, xx = y + sign * int(MOVE_DY[h]), x + sign * int(MOVE_DX[h])
            if 0 <= yy < ny and 0 <= xx < nx and ok[h, yy, xx]:
                nxt.append((h, yy, xx))
        for s in nxt:
            if s not in seen:
                seen.add(s)
                queue.append(s)
    return len(seen)


def test_search_tiles_grow_cover_partial_edges_and_reset() -> None:
    """A 70 x 300 floor (5 x 19 tiles, the last ones partial) with a walled-in pocket: planning
    into the pocket exhausts every reachable state (so the pool grows past its first 64 tiles),
    leaves the tile index empty, and the next legs give the known costs, twice alike."""
    classes = np.full((70, 300), PATH, np.int8)
    classes[20:40, 200:230] = BG
    classes[25:35, 205:225] = PATH  # the pocket: valid, but walled in
    grid = SemanticGridMap(classes, RES)
    planner = SCAStar(grid, ROBOT, Costs(), prune_dead_ends=False)
    assert planner.tables.state_ok[0, 30, 215]
    start = (0, 10, 10)
    result = planner.plan(_pose(grid, 10, 10, 0), _pose(grid, 30, 215, 0))
    assert result.status == UNREACHABLE
    assert result.expansions == _reachable(planner.tables, start)
    search = planner._search
    assert (search.index == -1).all()
    assert search.tile_of.shape[0] >= math.ceil(70 / TILE) * math.ceil(300 / TILE) - 4  # past the first 64
    for _ in range(2):
        straight = planner.plan(_pose(grid, 60, 5, 0), _pose(grid, 60, 297, 0))  # into the partial tiles
        assert straight.status == OK and straight.cost == pytest.approx(292 * RES, abs=1e-9)
        back = planner.plan(_pose(grid, 60, 297, 0), _pose(grid, 60, 5, 4))  # turn around: 4 turns
        assert back.status == OK and back.cost == pytest.approx(292 * RES + 4 * Costs().turn, abs=1e-9)
    assert (search.index == -1).all()


def test_relaxed_distances_on_an_open_floor_are_octile_plus_a_turn() -> None:
    """On an open floor, where every heading and turn is valid (a rectangle) a cell reaches every
    other by one straight run or two: the relaxed distance (the least over the axis classes) is the
    octile distance in units (99 per axis step, 140 per diagonal one) plus one 45-degree turn where
    both runs are needed; nearer the border, where fewer headings fit, it is longer."""
    grid = SemanticGridMap(np.full((20, 30), PATH, np.int8), RES)
    ok, turn, shift = compute_tables(grid, ROBOT).cell_major()
    turn_w = turn_units(Costs().turn, RES / AXIS_UNITS)
    assert turn_w == 198  # 0.2 at 0.1 m / 99 a unit
    dist = np.empty((20, 30, 4), np.uint32)
    assert relaxed_distances(ok, turn, shift, _shift_moves(0), 0, turn_w, 5 * 30 + 7, dist)
    iy, ix = np.mgrid[:20, :30]
    dy, dx = np.abs(iy - 5), np.abs(ix - 7)
    octile = DIAGONAL_UNITS * np.minimum(dy, dx) + AXIS_UNITS * np.abs(dy - dx)
    expected = octile + turn_w * ((dy != dx) & (dy > 0) & (dx > 0))
    least = dist.min(2)
    everywhere, valid = ok.all(2) & turn.all(2), ok.any(2)
    assert everywhere[5, 7] and everywhere.sum() > 150
    assert (least[everywhere] == expected[everywhere]).all()
    border = valid & ~everywhere
    assert (least[valid] >= octile[valid]).all() and (least[border] > expected[border]).any()
    assert (least[~valid] == UNREACHED).all()  # the border, where a track leaves the map
    # the class that arrives: along the run's direction, so a straight run east is class 0 only
    assert dist[5, 20, 0] == 13 * AXIS_UNITS and dist[5, 20, 1] == 13 * AXIS_UNITS + turn_w


def ours_turn_w(costs: Costs) -> int:
    return turn_units(costs.turn, costs.step * RES / AXIS_UNITS)


def _random_map(seed: int) -> SemanticGridMap:
    rng = np.random.default_rng(seed)
    classes = rng.choice([BG, BED, FURROW, PATH], size=(24, 28), p=[0.02, 0.08, 0.3, 0.6]).astype(np.int8)
    classes[:, 12] = BED  # two halves joined only through a gap: long detours
    classes[20:, 12] = PATH
    return SemanticGridMap(classes, RES)


@pytest.mark.parametrize("seed", range(3))
def test_landmark_bound_is_admissible_consistent_and_keeps_costs(seed: int) -> None:
    grid = _random_map(seed)
    costs = Costs(reverse=1.3, turn=0.1)
    plain = SCAStar(grid, ROBOT, costs, check_turn_sweep=False)
    ours = SCAStar(grid, ROBOT, costs, check_turn_sweep=False, landmarks=3)
    table = ours._landmarks
    assert table.shape == (*grid.shape, 3, 4) and table.dtype == np.uint32
    # consistency: along every relaxed edge a landmark's distance changes by at most the edge's weight
    ok, turn, _ = ours.tables.cell_major()
    lm = table.astype(np.int64)
    for a in range(4):
        dy, dx = int(MOVE_DY[a]), int(MOVE_DX[a])
        here = (slice(max(0, -dy), 24 - max(0, dy)), slice(max(0, -dx), 28 - max(0, dx)))
        there = (slice(max(0, dy), 24 + min(0, dy)), slice(max(0, dx), 28 + min(0, dx)))
        joined = (ok[here][..., a] & ok[there][..., a]) | (ok[here][..., a + 4] & ok[there][..., a + 4])
        weight = DIAGONAL_UNITS if a % 2 else AXIS_UNITS
        assert (np.abs(lm[here][..., a] - lm[there][..., a])[joined] <= weight).all()
        turnable = turn[..., a] | turn[..., a + 4]  # classes a <-> a + 1
        assert (np.abs(lm[..., a] - lm[..., (a + 1) % 4])[turnable] <= ours_turn_w(costs)).all()
    rng = np.random.default_rng(seed)
    valid = np.argwhere(ours.tables.state_ok)
    unit = costs.step * RES / AXIS_UNITS
    compared, tried = 0, 0
    while compared < 10 and tried < 300:
        tried += 1
        (h0, y0, x0), (h1, y1, x1) = valid[rng.integers(len(valid), size=2)]
        start, goal = _pose(grid, y0, x0, h0), _pose(grid, y1, x1, h1)
        exact, fast = plain.plan(start, goal), ours.plan(start, goal)
        assert fast.status == exact.status
        if exact.status != OK:
            continue
        compared += 1
        assert fast.cost == pytest.approx(exact.cost, abs=1e-9)
        box, cells, _ = ours._goal_set(goal)
        bound = unit * _landmark_bound(table, ours._landmark_bounds(box, cells), y0, x0, h0)
        assert bound <= exact.cost + 1e-9
    assert compared >= 10


def test_landmarks_are_farthest_first_and_off_by_default() -> None:
    grid = SemanticGridMap(np.full((12, 40), PATH, np.int8), RES)
    ok, turn, shift = compute_tables(grid, ROBOT).cell_major()
    table = landmark_table(ok, turn, shift, 0, 198, 2)
    sources = sorted({(int(k), int(y), int(x)) for y, x, k, _ in np.argwhere(table == 0)})  # landmark cells
    assert [k for k, _, _ in sources] == [0, 1]
    (_, y0, x0), (_, y1, x1) = sources
    # the first: the cell farthest from the first cell where the robot may turn; the second: farthest
    # from the first
    seed = np.empty((12, 40, 4), np.uint32)
    relaxed_distances(ok, turn, shift, _shift_moves(0), 0, 198, int(np.flatnonzero(turn.any(2))[0]), seed)
    for dist, (y, x) in ((seed, (y0, x0)), (table[:, :, 0], (y1, x1))):
        least = dist.min(2).astype(np.int64)
        assert least[y, x] == least[least != int(UNREACHED)].max()
    assert abs(x1 - x0) >= 35  # at the two ends of the 40-cell floor
    assert SCAStar(grid, ROBOT)._landmarks.shape == (12, 40, 0, 4)


def test_cell_major_tables_are_the_storage() -> None:
    grid = _random_map(0)
    tables = compute_tables(grid, ROBOT, shift_cells=2)
    for view, stored in zip((tables.state_ok, tables.turn_ok, tables.shift_ok), tables.cell_major()):
        assert stored.flags.c_contiguous and np.shares_memory(view, stored)
    ok, _, shift = tables.cell_major()
    assert ok.shape == (*grid.shape, 8) and shift.shape == (*grid.shape, 8, 4)
    assert (ok.transpose(2, 0, 1) == tables.state_ok).all()


def test_small_types_hold_on_the_largest_map() -> None:
    """The 200 m campus at 5 cm (4000 x 4000 cells): a state's record fits int8, the tile index
    int32; relaxed distances are checked against uint32 as they are found (one line naming the
    key when one does not fit: forced here by a turn weighing half of what uint32 holds)."""
    assert SHIFT_RIGHT_BACK | _CLOSED <= np.iinfo(np.int8).max
    state = SearchState((4000, 4000))
    assert state.index.size == (4000 // TILE) ** 2 <= np.iinfo(np.int32).max
    assert state.memory_bytes() == state.index.nbytes  # an empty pool until a search runs
    # the moves alone: a shortest walk has at most cells - 1 of them, so their sum fits
    assert (4000 * 4000 - 1) * max(DIAGONAL_UNITS, shift_units(2)) < int(UNREACHED)
    grid = SemanticGridMap(np.full((12, 40), PATH, np.int8), RES)
    ok, turn, shift = compute_tables(grid, ROBOT).cell_major()
    with pytest.raises(ValueError, match=r"^search.landmarks: relaxed distances on this 12 x 40 map exceed"):
        landmark_table(ok, turn, shift, 0, 2**31, 1)  # a cell two turns from the landmark's classes
