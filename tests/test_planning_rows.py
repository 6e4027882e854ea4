"""Planning on rows that are not parallel to the grid: the fitted slope, lateral shifts, goal regions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.gridmap import SemanticGridMap
from planning.evaluate import evaluate_path
from planning.greenhouse import detect_layout, shear
from planning.robot import Robot
from planning.runner import run_legs
from planning.sc_astar import SCAStar
from planning.task import TaskError, bed_goals, parse_task, task_legs
from planning.types import OK, UNREACHABLE
from tests.test_planning import BED, BG, FURROW, greenhouse_map

ROBOT = Robot(0.5, 0.9, 0.1)  # 5 x 9 cells of 0.1 m: tracks in the 3-cell furrows beside a 5-cell bed


def slanted_map(degrees: float, bed_rows: int = 60, furrow_cells: int = 3) -> SemanticGridMap:
    """The hand-made greenhouse with its bed area sheared so that the rows run at ``degrees``."""
    grid = greenhouse_map(beds=3, bed_cells=5, furrow_cells=furrow_cells, bed_rows=bed_rows)
    classes = grid.classes.copy()
    area = shear(classes[13 : 13 + bed_rows], -math.tan(math.radians(degrees)))
    classes[13 : 13 + bed_rows] = np.where(area < 0, BG, area)  # moved in from outside: wall
    return SemanticGridMap(classes, grid.resolution)


@pytest.mark.parametrize("degrees", [0.0, -2.0, 3.0, 5.0])
def test_layout_fits_the_rows_slope_and_keeps_the_beds(degrees: float) -> None:
    layout = detect_layout(slanted_map(degrees))
    # to half a cell over the 6 m of beds: 0.5 / 60 in slope
    assert layout.slope == pytest.approx(math.tan(math.radians(degrees)), abs=0.5 / 60 + 1e-9)
    assert [b.index for b in layout.beds] == [1, 2, 3] and len(layout.furrows) == 4
    if degrees == 0.0:
        assert layout.slope == 0.0  # a straight map comes out exactly straight


def _work_bed_2(grid: SemanticGridMap, shift_cells: int):
    planner = SCAStar(grid, ROBOT, turn_zone=["paved_path"], lateral_shift_cells=shift_cells)
    layout = detect_layout(grid)
    task = parse_task({"goals": [{"bed": 2}], "end": None})
    legs = task_legs(task, planner.tables, grid=grid, layout=layout, bed_motion="lattice")
    return layout, run_legs(planner, legs, grid=grid, robot=ROBOT, must_satisfy_theta=True)


@pytest.mark.parametrize("degrees", [3.0, 5.0])
def test_lateral_shifts_follow_a_slanted_bed_that_8_headings_cannot(degrees: float) -> None:
    grid = slanted_map(degrees)
    _, straight = _work_bed_2(grid, 0)
    assert straight.legs[0].result.status == UNREACHABLE  # the drift leaves the furrows
    layout, shifted = _work_bed_2(grid, 8)
    totals = shifted.totals()
    assert totals["status"] == OK and totals["legs_ok"] == 2, totals["reason"]
    for leg in shifted.legs:  # checked cell by cell at every state's exact angle, turns swept
        m = evaluate_path(grid, ROBOT, leg.result.waypoints, check_turn_sweep=True)
        assert m["violations"] == 0 and m["turn_violations"] == 0
    actions = {w.action for w in shifted.legs[0].result.waypoints}
    assert "shift_left" in actions or "shift_right" in actions
    far = shifted.legs[0].result.waypoints[-1]
    bed = layout.bed(2)
    # the robot ends over bed 2 where it is on that row (the bed's columns move along the slope)
    iy, ix = (int(v) for v in grid.world_to_cell(far.x, far.y))
    assert bed.ix0 <= ix - layout.row_shift(iy) <= bed.ix1
    assert far.y + ROBOT.length_m / 2 > bed.y_max - 0.5 and grid.classes[iy, ix] == BED


def test_a_bed_blocked_far_up_names_where_and_what() -> None:
    grid = greenhouse_map(beds=3, bed_cells=5, furrow_cells=3, bed_rows=60)
    classes = grid.classes.copy()
    classes[40:44, 8:11] = BED  # a 0.4 m break across the furrow between beds 1 and 2, 2.7 m up
    assert (grid.classes[40, 8:11] == FURROW).all()
    broken = SemanticGridMap(classes, grid.resolution)
    planner = SCAStar(broken, ROBOT, turn_zone=["paved_path"])
    layout = detect_layout(broken)
    # the track's first cell on the break: its first row (y = 4.05 m), inside its columns 8-10
    where = r"track on planting_bed \(\d cells? at x (0\.85|0\.95|1\.05)[^,]*, y 4\.05\)"
    with pytest.raises(TaskError, match=r"bed 1: valid states reach only y = [34]\.\d+ m of the bed ending "
                       rf"at 7\.30 m .*next, centred at \(.*{where}; it would pass if the cells under the "
                       r"tracks were furrow or paved_path$"):
        bed_goals(planner.tables, broken, layout, bed=layout.bed(1), end_tolerance_m=0.5)


def test_goal_regions_give_baselines_a_representative_pose() -> None:
    grid = slanted_map(3.0)
    planner = SCAStar(grid, ROBOT, turn_zone=["paved_path"], lateral_shift_cells=8)
    layout = detect_layout(grid)
    far, back = bed_goals(planner.tables, grid, layout, bed=layout.bed(2), end_tolerance_m=0.5)
    for region in (far, back):
        iy, ix = (int(v) for v in grid.world_to_cell(region.pose.x, region.pose.y))
        assert region.cells[iy - region.iy0, ix - region.ix0]  # the pose is one of the region's states
        assert planner.tables.state_ok[region.heading, iy, ix]
    assert far.heading == back.heading == 2
    assert back.iy1 <= layout.path_iy1 < far.iy0  # back on the path, far up in the beds


def test_edge_cost_keeps_the_tracks_off_the_furrows_edges() -> None:
    from planning.constraint import edge_cells
    from planning.primitives import Costs
    from planning.robot import footprint

    # 5-cell furrows, 1-cell tracks: a 7-cell robot over a 3-cell bed has 3 columns of room, and
    # only the middle one keeps both tracks off the furrows' edge cells
    grid = greenhouse_map(beds=3, bed_cells=3, furrow_cells=5, bed_rows=40)
    robot = Robot(0.5, 1.1, 0.1)
    edges = edge_cells(grid)
    counts = []
    for edge in (0.0, 1.0):
        planner = SCAStar(grid, robot, Costs(edge=edge), turn_zone=["paved_path"])
        layout = detect_layout(grid)
        task = parse_task({"goals": [{"bed": 2}], "end": None})
        legs = task_legs(task, planner.tables, grid=grid, layout=layout, bed_motion="lattice")
        outcome = run_legs(planner, legs, grid=grid, robot=robot, must_satisfy_theta=True)
        assert outcome.totals()["status"] == OK

        n = 0
        for w in outcome.legs[0].result.waypoints:
            iy, ix = (int(v) for v in grid.world_to_cell(w.x, w.y))
            track, _ = footprint(robot, grid.resolution, w.theta)
            n += int(edges[iy + track[:, 0], ix + track[:, 1]].sum()) if iy > layout.path_iy1 else 0
        counts.append(n)
    # off: the robot runs along the first column that fits; on: in the middle, but where the
    # furrow ends (the far wall) every column touches an edge
    assert counts[0] > 50 and counts[1] <= 0.05 * counts[0]
