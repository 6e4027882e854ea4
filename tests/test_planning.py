"""Planning: footprints, Theta, SC-A* optimality, the evaluator, no-path reasons, tasks, real map."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from core.classes import GREENHOUSE, UNKNOWN
from core.gridmap import SemanticGridMap
from planning.baselines import RRT, GridAStar, motion_waypoints
from planning.constraint import compute_tables, pose_violations, turn_violations, violations_of
from planning.evaluate import evaluate_path, waypoints_in_frame
from planning.greenhouse import detect_layout, fit_robot_width
from planning.io import occupancy_grid, read_movingai_map, read_movingai_scen
from planning.primitives import MOVE_DX, MOVE_DY, Costs
from planning.robot import Robot, footprint, heading_angle, swept_footprint
from planning.runner import run_legs
from planning.sc_astar import SCAStar
from planning.task import TaskError, parse_task, task_legs
from planning.types import BUDGET_EXHAUSTED, GOAL_INVALID, OK, START_INVALID, UNREACHABLE, Pose, Waypoint

BG, BED, FURROW, PATH = (GREENHOUSE.id(n) for n in ("background", "planting_bed", "furrow", "paved_path"))


def greenhouse_map(
    beds: int = 3,
    bed_cells: int = 5,
    furrow_cells: int = 2,
    path_rows: int = 12,
    bed_rows: int = 12,
    res: float = 0.1,
) -> SemanticGridMap:
    """Hand-made greenhouse: a background wall row, the paved path, then furrow/bed columns along +y."""
    columns = [FURROW] * furrow_cells
    for _ in range(beds):
        columns += [BED] * bed_cells + [FURROW] * furrow_cells
    width = len(columns)
    rows = [np.full(width, BG)] + [np.full(width, PATH)] * path_rows + [np.array(columns)] * bed_rows
    rows.append(np.full(width, BG))
    return SemanticGridMap(np.stack(rows).astype(np.int8), res)


# ------------------------------------------------------------------ footprint
def _as_set(offsets: np.ndarray) -> set[tuple[int, int]]:
    return {(int(a), int(b)) for a, b in offsets}


def test_footprint_axis_aligned_by_hand() -> None:
    robot = Robot(0.5, 0.3, 0.1)
    track, body = footprint(robot, 0.1, heading_angle(0))
    # |x_l| <= 0.25 -> dx in -2..2; |y_l| <= 0.15 -> dy in -1..1; tracks |y_l| >= 0.05 -> dy = +-1
    assert _as_set(body) == {(dy, dx) for dy in (-1, 0, 1) for dx in range(-2, 3)}
    assert _as_set(track) == {(dy, dx) for dy in (-1, 1) for dx in range(-2, 3)}
    track2, body2 = footprint(robot, 0.1, heading_angle(2))
    assert _as_set(body2) == {(dy, dx) for dx in (-1, 0, 1) for dy in range(-2, 3)}
    assert _as_set(track2) == {(dy, dx) for dx in (-1, 1) for dy in range(-2, 3)}


@pytest.mark.parametrize("h", range(8))
def test_footprint_symmetries_at_every_heading(h: int) -> None:
    robot, res = Robot(0.8, 0.6, 0.15), 0.05
    track, body = footprint(robot, res, heading_angle(h))
    track90, body90 = footprint(robot, res, heading_angle(h + 2))
    rot = lambda s: {(dx, -dy) for dy, dx in s}  # noqa: E731 - (dy, dx) rotated by +90 degrees
    assert _as_set(body90) == rot(_as_set(body)) and _as_set(track90) == rot(_as_set(track))
    flip = {(-dy, -dx) for dy, dx in _as_set(body)}
    assert flip == _as_set(footprint(robot, res, heading_angle(h + 4))[1])
    assert _as_set(track) <= _as_set(body)
    # area within the rasterization error of the boundary cells
    cells = robot.length_m * robot.width_m / res**2
    assert abs(len(body) - cells) < 2 * (robot.length_m + robot.width_m) / res
    swept_track, swept_body = swept_footprint(robot, res, h)
    assert _as_set(body) | _as_set(footprint(robot, res, heading_angle(h + 1))[1]) <= _as_set(swept_body)
    assert _as_set(track) <= _as_set(swept_track)
    # the turn sweeps the corners out to the half diagonal
    radius = max(math.hypot(dy, dx) for dy, dx in _as_set(swept_body)) * res
    assert robot.half_diagonal_m - res <= radius <= robot.half_diagonal_m + res


# ------------------------------------------------------------------ Theta
def test_theta_tracks_on_furrows_and_violations_named() -> None:
    grid = greenhouse_map()
    robot = Robot(0.5, 0.7, 0.2)
    tables = compute_tables(grid, robot, check_turn_sweep=False)
    # bed 1 spans columns 2..6, furrows 0..1 and 7..8; a 7-cell robot centred on column 4 has its
    # 2-cell tracks on columns 1..2 and 6..7: columns 2 and 6 (5 rows each) are bed -> invalid
    row = 18
    assert not tables.state_ok[2, row, 4]
    v = violations_of(grid, *footprint(robot, 0.1, heading_angle(2)), row, 4)
    assert v == {"track on planting_bed": 10}
    # a 9-cell wide robot with 2-cell tracks: tracks on columns 0..1 and 7..8 (both furrows)
    fit = Robot(0.5, 0.9, 0.2)
    t2 = compute_tables(grid, fit, check_turn_sweep=False)
    assert t2.state_ok[2, row, 4]
    assert not t2.state_ok[2, row, 5]  # one cell over: a track on the bed
    assert not t2.state_ok[0, row, 4]  # across the beds
    # body on background: a stone under the chassis between the tracks
    stones = SemanticGridMap(grid.classes.copy(), grid.resolution)
    stones.classes[row, 4] = BG
    assert not compute_tables(stones, fit, check_turn_sweep=False).state_ok[2, row, 4]
    assert violations_of(stones, *footprint(fit, 0.1, heading_angle(2)), row, 4) == {"body on background": 1}
    # unknown under a track and under the body are forbidden too
    holes = SemanticGridMap(grid.classes.copy(), grid.resolution)
    holes.classes[row, 0] = UNKNOWN
    holes.classes[row + 1, 3] = UNKNOWN
    assert violations_of(holes, *footprint(fit, 0.1, heading_angle(2)), row, 4) == {
        "track on unknown": 1,
        "body on unknown": 1,
    }
    # cells outside the map count as unknown
    assert not t2.state_ok[2, row, 3] and "track on unknown" in violations_of(
        grid, *footprint(fit, 0.1, heading_angle(2)), row, 3
    )


def test_theta_tables_equal_cell_by_cell_check() -> None:
    rng = np.random.default_rng(3)
    classes = rng.choice([BG, BED, FURROW, PATH, UNKNOWN], size=(16, 18), p=[0.03, 0.1, 0.3, 0.55, 0.02])
    grid = SemanticGridMap(classes.astype(np.int8), 0.1)
    robot = Robot(0.3, 0.3, 0.1)
    tables = compute_tables(grid, robot, check_turn_sweep=True)
    for h in range(8):
        track, body = footprint(robot, 0.1, heading_angle(h))
        for iy in range(16):
            for ix in range(18):
                assert tables.state_ok[h, iy, ix] == (not violations_of(grid, track, body, iy, ix))
                x, y = grid.cell_to_world(iy, ix)
                sweep_ok = not turn_violations(
                    grid, robot, float(x), float(y), heading_angle(h), heading_angle(h) + math.pi / 4
                )
                both = tables.state_ok[h, iy, ix] and tables.state_ok[(h + 1) % 8, iy, ix]
                assert tables.turn_ok[h, iy, ix] == (both and sweep_ok)


# ------------------------------------------------------------------ SC-A* optimality
def _dijkstra(tables, start: tuple[int, int, int], costs: Costs, res: float) -> dict:
    """Exhaustive uniform-cost search over the same state graph, written independently: all distances."""
    ok, turn = tables.state_ok, tables.turn_ok
    _, ny, nx = ok.shape
    dist = {start: 0.0}
    queue = [(0.0, start)]
    while queue:
        d, (h, y, x) = heapq.heappop(queue)
        if d > dist[(h, y, x)]:
            continue
        succ = []
        for sign in (1, -1):
            yy, xx = y + sign * MOVE_DY[h], x + sign * MOVE_DX[h]
            if 0 <= yy < ny and 0 <= xx < nx and ok[h, yy, xx]:
                succ.append(((h, int(yy), int(xx)), costs.move_cost(h, res, sign < 0)))
        if turn[h, y, x]:
            succ.append((((h + 1) % 8, y, x), costs.turn))
        if turn[(h - 1) % 8, y, x]:
            succ.append((((h - 1) % 8, y, x), costs.turn))
        for s, c in succ:
            if d + c < dist.get(s, math.inf) - 1e-12:
                dist[s] = d + c
                heapq.heappush(queue, (d + c, s))
    return dist


def _check_transitions(planner: SCAStar, waypoints: list[Waypoint]) -> None:
    """Every step of the path is one primitive between valid states."""
    grid, tables = planner.grid, planner.tables
    for a, b in zip(waypoints, waypoints[1:]):
        (ay, ax), (by, bx) = (tuple(int(v) for v in grid.world_to_cell(w.x, w.y)) for w in (a, b))
        ha, hb = round(a.theta / (math.pi / 4)) % 8, round(b.theta / (math.pi / 4)) % 8
        assert tables.state_ok[hb, by, bx]
        if b.action in ("forward", "backward"):
            sign = 1 if b.action == "forward" else -1
            assert ha == hb and (by - ay, bx - ax) == (sign * MOVE_DY[ha], sign * MOVE_DX[ha])
        else:
            assert (ay, ax) == (by, bx) and (hb - ha) % 8 in (1, 7)


@pytest.mark.parametrize("seed", range(4))
def test_sc_astar_is_optimal_against_dijkstra(seed: int) -> None:
    rng = np.random.default_rng(seed)
    classes = rng.choice([BG, BED, FURROW, PATH], size=(14, 15), p=[0.02, 0.1, 0.3, 0.58]).astype(np.int8)
    grid = SemanticGridMap(classes, 0.1)
    robot = Robot(0.3, 0.3, 0.1)  # 3 x 3 cells: tracks on the outer rows, the chassis in the middle
    costs = Costs(step=1.0, reverse=1.5, turn=0.07)
    planner = SCAStar(grid, robot, costs, check_turn_sweep=bool(seed % 2), prune_dead_ends=seed < 2)
    valid = [tuple(int(c) for c in v) for v in np.argwhere(planner.tables.state_ok)]
    pose = lambda v: Pose(*(float(c) for c in grid.cell_to_world(v[1], v[2])), heading_angle(v[0]))  # noqa: E731
    compared = 0
    for _ in range(4):
        start = valid[rng.integers(len(valid))]
        dist = _dijkstra(planner.tables, start, costs, 0.1)
        reachable = sorted(dist)
        for k in rng.choice(len(reachable), size=min(4, len(reachable)), replace=False):
            goal = reachable[k]
            result = planner.plan(pose(start), pose(goal))
            assert result.status == OK
            assert result.cost == pytest.approx(dist[goal], abs=1e-9)
            _check_transitions(planner, result.waypoints)
            assert (
                evaluate_path(grid, robot, result.waypoints,
                              check_turn_sweep=planner.tables.check_turn_sweep)["violations"]
                == 0
            )
            compared += 1
        unreachable = [v for v in valid if v not in dist]
        if unreachable:
            result = planner.plan(pose(start), pose(unreachable[0]))
            assert result.status == UNREACHABLE and "unreachable" in result.reason
    assert compared >= 8


# ------------------------------------------------------------------ evaluator
def test_evaluator_counts_violations_length_and_turns() -> None:
    grid = greenhouse_map()
    robot = Robot(0.5, 0.9, 0.2)
    x = lambda ix: float(grid.cell_to_world(0, ix)[0])  # noqa: E731
    y = lambda iy: float(grid.cell_to_world(iy, 0)[1])  # noqa: E731
    up = math.pi / 2
    # straddling bed 1 (centre column 4) up the bed, then two states one column over (tracks on the bed)
    path = [
        Waypoint(x(4), y(17), up, "start"),
        Waypoint(x(4), y(18), up, "forward"),
        Waypoint(x(5), y(18), up, "forward"),
        Waypoint(x(5), y(19), up, "forward"),
    ]
    m = evaluate_path(grid, robot, path)
    assert m["violations"] == 2 and m["length_m"] == pytest.approx(0.1 + 0.1 + 0.1)
    assert m["violation_details"][0]["cells"].startswith("track on planting_bed")
    # a turn in place on the bed: both end states break Theta and so does the swept area
    turn = [
        Waypoint(x(4), y(18), up, "start"),
        Waypoint(x(4), y(18), up - math.pi / 4, "turn_right"),
        Waypoint(x(4), y(18), 0.0, "turn_right"),
    ]
    m = evaluate_path(grid, robot, turn)
    assert m["turns"] == 1 and m["turn_angle_deg"] == pytest.approx(90.0)
    assert m["violations"] == 2 and m["turn_violations"] == 2
    # the evaluator's per-pose check is the table's rule at the 8 headings
    tables = compute_tables(grid, robot, check_turn_sweep=False)
    for h in range(8):
        assert (not pose_violations(grid, robot, x(4), y(18), heading_angle(h))) == tables.state_ok[h, 18, 4]


def test_waypoints_carried_into_another_frame() -> None:
    # a quarter turn about the vertical, then 2 m along x and 1 m along y
    T = np.eye(4)
    T[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]
    T[:2, 3] = [2.0, 1.0]
    path = [Waypoint(1.0, 0.0, 0.0, "start"), Waypoint(1.0, 0.5, math.pi / 2, "turn_left")]
    moved = waypoints_in_frame(path, T)
    assert [(w.x, w.y) for w in moved] == [pytest.approx((2.0, 2.0)), pytest.approx((1.5, 2.0))]
    assert moved[0].theta == pytest.approx(math.pi / 2)
    assert moved[1].theta == pytest.approx(-math.pi)  # wrapped into [-pi, pi)
    assert [w.action for w in moved] == ["start", "turn_left"]
    back = waypoints_in_frame(moved, np.linalg.inv(T))
    for a, b in zip(back, path):
        assert (a.x, a.y) == pytest.approx((b.x, b.y)) and math.cos(a.theta - b.theta) == pytest.approx(1.0)


def test_motion_waypoints_turn_where_direction_changes() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    wps = motion_waypoints(pts, goal_theta=math.pi, start_theta=0.0)
    assert [w.action for w in wps] == ["start", "forward", "turn_left", "forward", "turn_left"]
    assert wps[2].theta == pytest.approx(math.pi / 2) and wps[-1].theta == pytest.approx(math.pi)


# ------------------------------------------------------------------ no path
def test_no_path_reasons() -> None:
    grid = greenhouse_map()
    robot = Robot(0.5, 0.9, 0.2)
    planner = SCAStar(grid, robot, turn_zone=["paved_path"])
    on_path = Pose(0.45, 0.75, 0.0)
    assert planner.state_reason(on_path) == ""
    r = planner.plan(Pose(-1.0, 0.3, 0.0), on_path)
    assert r.status == START_INVALID and "outside the map" in r.reason
    r = planner.plan(on_path, Pose(0.55, 1.85, math.pi / 2))  # straddles column 5: tracks on the bed
    # tracks on columns 1-2 and 8-9, rows 16-20; columns 2 and 9 are bed (x = 0.25 and 0.95 m)
    assert r.status == GOAL_INVALID
    assert r.reason == (
        "goal invalid: heading 90 deg: track on planting_bed (10 cells at x 0.25-0.95, y 1.65-2.05)"
    )
    r = planner.plan(Pose(0.55, 1.85, math.pi / 2), on_path)
    assert r.status == START_INVALID
    # a wall across the path and the beds: the right part is unreachable
    walled = SemanticGridMap(grid.classes.copy(), grid.resolution)
    walled.classes[:, 12] = BG
    r = SCAStar(walled, robot).plan(on_path, Pose(1.95, 0.75, 0.0))
    assert r.status == UNREACHABLE and r.reason.startswith("unreachable")
    r = SCAStar(grid, robot, max_expansions=3).plan(on_path, Pose(2.05, 0.75, 0.0))
    assert r.status == BUDGET_EXHAUSTED and "3 expansions" in r.reason
    a = GridAStar(walled, robot, inflation_m=0.0).plan(on_path, Pose(1.95, 0.75, 0.0))
    assert a.status == UNREACHABLE
    assert (
        RRT(walled, robot, inflation_m=0.0, max_iterations=50).plan(on_path, Pose(1.95, 0.75, 0.0)).status
        == BUDGET_EXHAUSTED
    )


def test_an_unreachable_goal_names_the_place_and_cells_that_stop_the_search() -> None:
    grid = greenhouse_map()
    robot = Robot(0.5, 0.9, 0.2)  # body dx -2..2, dy -4..4; tracks dy +-3, +-4 (at 0.1 m)
    walled = SemanticGridMap(grid.classes.copy(), grid.resolution)
    walled.classes[:, 12] = BG  # cell centres at x = 1.25
    start, goal = Pose(0.45, 0.75, 0.0), Pose(1.95, 0.75, 0.0)
    # centred at x = 1.05 the body's front column lands on the wall: 4 track and 5 other body cells
    blocked = (
        "centred at (1.05, 0.75): body on background (5 cells at x 1.25, y 0.55-0.95), track on background "
        "(4 cells at x 1.25, y 0.35-1.15); it would pass if the cells under the tracks were furrow or "
        "paved_path and those under the body were neither background nor unknown"
    )
    plain = SCAStar(walled, robot, prune_dead_ends=False).plan(start, goal)
    assert plain.status == UNREACHABLE
    assert "closest at (0.95, 0.75), 1.00 m from the goal; 1 cell on at heading 0 deg, " in plain.reason
    assert plain.reason.endswith(blocked)
    # dead-end pruning never expands the run that ends at the wall; the same wall is named
    pruned = SCAStar(walled, robot).plan(start, goal)
    assert "closest at (0.75, 0.75), 1.20 m from the goal; 3 cells on at heading 0 deg, " in pruned.reason
    assert pruned.reason.endswith(blocked)
    # the goal cell itself is reached, but turning to face 90 deg there sweeps the corridor's walls
    corridor = np.full((9, 30), PATH, np.int8)
    corridor[[0, -1]] = BG
    r = SCAStar(SemanticGridMap(corridor, 0.1), Robot(0.7, 0.4, 0.1)).plan(
        Pose(0.55, 0.45, 0.0), Pose(2.05, 0.45, math.pi / 2)
    )
    assert r.status == UNREACHABLE
    assert r.reason.endswith(
        "it came closest at (2.05, 0.45), 0.00 m from the goal; turning there from 45 to 90 deg: track on "
        "background (2 cells at x 2.05, y 0.05-0.85); it would pass if the cells under the tracks were "
        "furrow or paved_path"
    )


# ------------------------------------------------------------------ baselines on plain grids
def test_grid_astar_on_a_movingai_map(tmp_path) -> None:
    (tmp_path / "t.map").write_text("type octile\nheight 4\nwidth 5\nmap\n.....\n.@@@.\n...@.\n.....\n")
    (tmp_path / "t.scen").write_text("version 1\n0\tt.map\t5\t4\t0\t2\t4\t0\t6\n")
    grid = read_movingai_map(tmp_path / "t.map")
    assert grid.mask("background").sum() == 4
    scen = read_movingai_scen(tmp_path / "t.scen")[0]
    point = Robot(0.0, 0.0, 0.0)
    pose = lambda c: Pose(c[0] + 0.5, c[1] + 0.5)  # noqa: E731 - (x, y) cell -> centre
    r = GridAStar(grid, point, inflation_m=0.0).plan(pose(scen["start"]), pose(scen["goal"]))
    assert r.status == OK and r.cost == pytest.approx(scen["optimal"], abs=1e-6)
    cut = GridAStar(grid, point, inflation_m=0.0, corner_cutting=True).plan(
        pose(scen["start"]), pose(scen["goal"])
    )
    # up, then diagonally past the corner of the blocked cell at (1, 1): 1 + sqrt(2) + 3
    assert cut.cost == pytest.approx(4 + math.sqrt(2))
    # a point robot on the occupancy grid: SC-A* with free turns checks states only, so it cuts the corner too
    sc = SCAStar(occupancy_grid(~grid.mask("background")), point, Costs(turn=0.0), check_turn_sweep=False)
    assert sc.plan(pose(scen["start"]), Pose(4.5, 0.5)).cost == pytest.approx(cut.cost)


def test_layout_numbers_beds_past_slivers_and_merged_beds() -> None:
    grid = greenhouse_map(beds=5, furrow_cells=3)  # beds of 5 cells at columns 3, 11, 19, 27, 35
    classes = grid.classes.copy()
    bed_rows = slice(13, 25)
    classes[bed_rows, 0] = BED  # a 1-cell sliver against the wall: not a bed
    classes[bed_rows, 16:19] = BED  # the furrow between beds 2 and 3 mapped as bed: they merge
    layout = detect_layout(SemanticGridMap(classes, grid.resolution))
    beds = [(b.index, b.ix0, b.ix1) for b in layout.beds]
    assert beds == [(1, 3, 7), (2, 11, 23), (4, 27, 31), (5, 35, 39)]


def test_rrt_is_seeded() -> None:
    grid = occupancy_grid(np.ones((30, 30), bool), 0.1)
    robot = Robot(0.0, 0.0, 0.0)
    plans = [
        RRT(grid, robot, inflation_m=0.0, seed=s).plan(Pose(0.15, 0.15), Pose(2.85, 2.85)) for s in (4, 4, 5)
    ]
    assert all(p.status == OK for p in plans)
    assert [(w.x, w.y) for w in plans[0].waypoints] == [(w.x, w.y) for w in plans[1].waypoints]
    assert [(w.x, w.y) for w in plans[0].waypoints] != [(w.x, w.y) for w in plans[2].waypoints]


# ------------------------------------------------------------------ greenhouse tasks
def test_layout_task_and_bed_work() -> None:
    grid = greenhouse_map(beds=3)
    layout = detect_layout(grid)
    assert [b.index for b in layout.beds] == [1, 2, 3] and len(layout.furrows) == 4
    assert (layout.path_iy0, layout.path_iy1, layout.beds_towards_y) == (1, 12, 1)
    assert layout.bed(2).ix0 == 9 and layout.bed(2).ix1 == 13
    width = fit_robot_width(grid, layout, beds=[2], track_width_m=0.2)
    assert width == pytest.approx(0.9)  # 9 cells: tracks on the two 2-cell furrows
    robot = Robot(0.5, width, 0.2)
    planner = SCAStar(grid, robot, turn_zone=["paved_path"])
    task = parse_task({"goals": [{"bed": 2}, {"bed": 9}], "end": "exit"})
    legs = task_legs(task, planner.tables, grid=grid, layout=layout, bed_motion="lattice")
    assert [leg.name for leg in legs] == [
        "bed 2: up to the far end",
        "bed 2: back to the path",
        "bed 9",
        "to the exit",
    ]
    assert "bed 9 not found" in legs[2].error
    outcome = run_legs(planner, legs, grid=grid, robot=robot, must_satisfy_theta=True)
    assert [leg.result.status for leg in outcome.legs] == [OK, OK, GOAL_INVALID, OK]
    up = outcome.legs[0].result.waypoints
    assert up[-1].theta == pytest.approx(math.pi / 2) and up[-1].x == pytest.approx(1.15)
    back = outcome.legs[1].result.waypoints
    assert {w.action for w in back[1:]} == {"backward"}  # reverses out of the bed
    # turning happens only on the paved path
    for w in (w for _, w in outcome.waypoints if w.action.startswith("turn")):
        assert grid.classes[grid.world_to_cell(w.x, w.y)] == PATH
    totals = outcome.totals()
    assert totals["violations"] == 0 and totals["status"] == GOAL_INVALID and "bed 9" in totals["reason"]


def test_task_errors_name_the_entry() -> None:
    with pytest.raises(TaskError, match=r"goals\[1\]"):
        parse_task({"goals": [{"bed": 1}, {"row": 2}]}, "t.yaml")
    with pytest.raises(TaskError, match="bed must be a positive integer"):
        parse_task({"goals": [{"bed": 0}]})
    with pytest.raises(TaskError, match="unknown keys"):
        parse_task({"goal": []})


# ------------------------------------------------------------------ the authors' real map
def test_real_csv_map_multi_bed_task(shared_data) -> None:
    grid = SemanticGridMap.load(shared_data / "paper_grid_maps" / "grid_map_small.csv")
    assert grid.shape == (67, 157) and grid.resolution == pytest.approx(0.03)
    layout = detect_layout(grid)
    assert len(layout.beds) == 13 and layout.beds_towards_y == 1
    assert layout.path_y_max == pytest.approx(0.54, abs=0.031)
    task = parse_task({"goals": [{"bed": 3}, {"bed": 7}, {"bed": 11}], "end": "exit"})
    robot = Robot(0.3, fit_robot_width(grid, layout, beds=[3, 7, 11], track_width_m=0.03), 0.03)
    planner = SCAStar(grid, robot, turn_zone=["paved_path"])
    legs = task_legs(task, planner.tables, grid=grid, layout=layout, bed_motion="lattice")
    sc = run_legs(planner, legs, grid=grid, robot=robot, must_satisfy_theta=True).totals()
    astar = run_legs(GridAStar(grid, robot), legs, grid=grid, robot=robot).totals()
    assert sc["status"] == OK and sc["legs_ok"] == 7 and sc["violations"] == 0 and sc["turn_violations"] == 0
    assert astar["violations"] > 0  # Table 6: the centre-point baseline crosses the beds


# ------------------------------------------------------------------ the command
def test_pipeline_writes_plan_files(tmp_path) -> None:
    import json

    from core.config import to_typed
    from planning.config import PlanConfig
    from planning.pipeline import run

    greenhouse_map().save(tmp_path / "map.yaml")
    greenhouse_map(beds=5).save(tmp_path / "reference.yaml")  # the greenhouse the robot was built for
    (tmp_path / "task.yaml").write_text("start: entrance\ngoals:\n  - {bed: 2, operate: true}\nend: exit\n")
    base_map = str(tmp_path / "map.yaml")
    base = {
        "map": base_map,
        "task": str(tmp_path / "task.yaml"),
        "robot": {"length_m": 0.5, "width_m": "auto", "track_width_m": 0.2, "fit_on": base_map},
        "output_dir": str(tmp_path / "out"),
        "planners": ["sc_astar", "astar"],
    }
    with pytest.raises(ValueError, match="robot.fit_on: .*map.yaml is the map planned on"):
        run(to_typed(base, PlanConfig))
    base["robot"]["fit_on"] = str(tmp_path / "reference.yaml")
    result = run(to_typed(base, PlanConfig))
    out = tmp_path / "out"
    assert result.robot.width_m == pytest.approx(0.9) and "reference.yaml" in result.robot_note
    lines = (out / "plan.csv").read_text().splitlines()
    assert lines[0] == "x,y,heading,action,leg" and len(lines) > 20
    plan = json.loads((out / "plan.json").read_text())
    m = plan["metrics"]
    assert m["status"] == OK and m["violations"] == 0 and m["legs_ok"] == 3
    assert set(m) >= {"time_s", "length_m", "turns", "violations", "expansions", "status", "reason"}
    assert len(plan["waypoints"]) == len(lines) - 1
    for name in ("plan.png", "comparison.png", "comparison.md", "astar/plan.json"):
        assert (out / name).stat().st_size > 0
    assert "| sc_astar | ok |" in (out / "comparison.md").read_text()


def test_config_errors_name_the_key() -> None:
    from core.config import ConfigError, to_typed
    from planning.config import PlanConfig

    with pytest.raises(ConfigError, match="robot.fit_on: width_m: auto needs"):
        to_typed({"robot": {"width_m": "auto"}}, PlanConfig)
    with pytest.raises(ConfigError, match="robot.width_m: must be metres or auto"):
        to_typed({"robot": {"width_m": "wide"}}, PlanConfig)
    with pytest.raises(ConfigError, match="costs.reverse"):
        to_typed({"costs": {"reverse": 0.5}}, PlanConfig)
    with pytest.raises(ConfigError, match="planners"):
        to_typed({"planners": ["dijkstra"]}, PlanConfig)
    with pytest.raises(ConfigError, match="search.landmarks"):
        to_typed({"search": {"landmarks": -1}}, PlanConfig)


def test_dead_ends_are_the_runs_without_a_turn() -> None:
    from planning.search import DEAD_BACKWARD, DEAD_FORWARD, dead_ends

    grid = greenhouse_map()
    planner = SCAStar(grid, Robot(0.5, 0.9, 0.2), turn_zone=["paved_path"])
    ok, turn, _ = planner.tables.cell_major()
    dead = dead_ends(ok, turn)
    fwd, bwd = (dead & DEAD_FORWARD) > 0, (dead & DEAD_BACKWARD) > 0
    # up bed 2 (centre column 11, heading +y): no turn ahead -> dead forward; backward leads to the path
    assert fwd[18, 11, 2] and not bwd[18, 11, 2]
    # facing -y in the bed: forward leads back to the path, reversing goes deeper into the bed
    assert not fwd[18, 11, 6] and bwd[18, 11, 6]
    # bed 1 hugs the map's edge: its column has no room to turn on the path, so it is dead both ways
    assert fwd[18, 4, 2] and bwd[18, 4, 2]
    # on the path where the robot can turn, nothing is dead
    turnable = turn[:, :, 2] | turn[:, :, 1]
    iy, ix = np.argwhere(turnable)[0]
    assert not fwd[iy, ix, 2] and not bwd[iy, ix, 2]
    # invalid states are never marked
    assert not (fwd & ~ok).any() and not (bwd & ~ok).any()


def test_beds_towards_negative_y_are_worked_too() -> None:
    grid = greenhouse_map()
    flipped = SemanticGridMap(grid.classes[::-1].copy(), grid.resolution)  # path at the top, beds below
    layout = detect_layout(flipped)
    assert layout.beds_towards_y == -1 and [b.index for b in layout.beds] == [1, 2, 3]
    robot = Robot(0.5, fit_robot_width(flipped, layout, beds=[2], track_width_m=0.2), 0.2)
    planner = SCAStar(flipped, robot, turn_zone=["paved_path"])
    legs = task_legs(parse_task({"goals": [{"bed": 2}]}), planner.tables, grid=flipped, layout=layout,
                     bed_motion="lattice")
    outcome = run_legs(planner, legs, grid=flipped, robot=robot, must_satisfy_theta=True)
    totals = outcome.totals()
    assert totals["status"] == OK and totals["violations"] == 0
    far = outcome.legs[0].result.waypoints[-1]  # where working the bed ended
    # the bed ends at y = 0.1 m; the far state stands half a robot length (and a cell) inside that end
    assert far.theta == pytest.approx(3 * math.pi / 2) and far.y < layout.path_y_min - 0.9
