"""Row following (``search.bed_motion: row``): a bed worked along its fitted rows at their angle."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from planning.evaluate import evaluate_path
from planning.greenhouse import detect_layout
from planning.rows import bed_axis, drive_waypoints
from planning.runner import run_legs
from planning.sc_astar import SCAStar
from planning.task import parse_task, task_legs
from planning.types import OK, START_INVALID, PlanResult, Pose, RowDrive, Waypoint
from tests.test_planning import BED
from tests.test_planning_rows import ROBOT, slanted_map


def _work(grid, bed: int = 2, motion: str = "row", robot=ROBOT):
    planner = SCAStar(grid, robot, turn_zone=["paved_path"])
    layout = detect_layout(grid)
    task = parse_task({"goals": [{"bed": bed}], "end": None})
    legs = task_legs(task, planner.tables, grid=grid, layout=layout, bed_motion=motion)
    return legs, run_legs(planner, legs, grid=grid, robot=robot, must_satisfy_theta=True)


@pytest.mark.parametrize("degrees", [0.0, -3.0, 5.0])
def test_the_bed_axis_runs_at_the_rows_angle_between_the_furrow_centres(degrees: float) -> None:
    grid = slanted_map(degrees)
    layout = detect_layout(grid)
    axis = bed_axis(grid, layout, layout.bed(2), ROBOT)
    # the shear moves a row by rint(depth tan): a quarter cell of slope error over 60 rows at most
    assert axis.slant_deg == pytest.approx(degrees, abs=0.3)
    # bed 2 is 5 cells between two 3-cell furrows: their centres 8 cells (0.8 m) apart
    assert axis.spacing[0] == pytest.approx(0.8, abs=0.05) and axis.spacing[1] == pytest.approx(0.8, abs=0.05)
    # at the path's edge the axis is over the middle of bed 2's cells on the first bed row
    row = grid.classes[layout.edge_row]
    bed_cols = np.nonzero(row == BED)[0]
    middle = bed_cols[(bed_cols >= layout.bed(2).ix0) & (bed_cols <= layout.bed(2).ix1)].mean()
    x_mid, _ = grid.cell_to_world(layout.edge_row, middle)
    assert axis.x0 == pytest.approx(float(x_mid), abs=0.06)


@pytest.mark.parametrize("degrees", [3.0, 5.0])
def test_row_following_works_a_slanted_bed_that_8_headings_cannot(degrees: float) -> None:
    grid = slanted_map(degrees)
    _, lattice = _work(grid, motion="lattice")
    assert lattice.legs[0].result.status != OK  # on 8 headings the drift leaves the furrows
    legs, outcome = _work(grid)
    totals = outcome.totals()
    assert totals["status"] == OK and totals["legs_ok"] == 2, totals["reason"]
    up, back = (leg.result.waypoints for leg in outcome.legs)
    drive = legs[0].goal
    assert isinstance(drive, RowDrive)
    # the body drives at the rows' angle from +x: 90 degrees less the lean towards +x
    assert math.degrees(drive.theta) == pytest.approx(90.0 - degrees, abs=0.5)
    for path in (up, back):  # every state at its exact angle, both small turns swept
        m = evaluate_path(grid, ROBOT, path, check_turn_sweep=True)
        assert m["violations"] == 0 and m["turn_violations"] == 0
    # back down the same line in reverse, ending where the drive began, facing the beds again
    assert [(w.x, w.y) for w in back[:-1]] == [(w.x, w.y) for w in reversed(up[-len(back) : -1])]
    assert {w.action for w in back[:-1]} == {"backward"}
    assert back[-1].theta == pytest.approx(math.pi / 2) and (back[-1].x, back[-1].y) == drive.states[0]
    # the front reaches the bed's end within the tolerance
    bed = detect_layout(grid).bed(2)
    assert bed.y_max - (up[-1].y + ROBOT.length_m / 2) <= 0.5 + 1e-9


def test_a_blocked_furrow_is_named_with_the_place_and_the_cells() -> None:
    grid = slanted_map(3.0)
    layout = detect_layout(grid)
    left, _ = layout.furrows_beside(layout.bed(2))
    classes = grid.classes.copy()
    iy = layout.edge_row + 30  # halfway up: planting_bed right across the left furrow
    classes[iy, :] = np.where(classes[iy, :] == 2, BED, classes[iy, :])
    blocked = type(grid)(classes, grid.resolution)
    legs, outcome = _work(blocked)
    assert legs[0].goal is None
    why = legs[0].error
    assert re.search(r"bed 2 \(rows at \+(2\.[89]|3\.[01]) deg", why) and "track gauge 0.80 m" in why
    assert "track on planting_bed" in why
    # the front stops at the blocked row: its lower edge, to a cell
    front = float(re.search(r"reaches only y = ([0-9.]+) m \(the bed ends at", why).group(1))
    _, y_row = blocked.cell_to_world(iy, 0)
    assert front == pytest.approx(float(y_row) - blocked.resolution / 2, abs=blocked.resolution + 1e-9)
    assert outcome.legs[0].result.status == "goal_invalid"


def test_the_way_back_starts_only_at_the_far_end() -> None:
    grid = slanted_map(3.0)
    legs, _ = _work(grid)
    back = legs[1].goal
    planner = SCAStar(grid, ROBOT, turn_zone=["paved_path"])
    wrong = planner.plan(Pose(*back.states[0], back.theta), back)
    assert wrong.status == START_INVALID and "not the far end" in wrong.reason
    right = planner.plan(Pose(*back.states[-1], back.theta), back)
    assert right.found and right.waypoints == drive_waypoints(back)


def test_planners_that_take_goal_points_get_where_the_drive_ends() -> None:
    grid = slanted_map(3.0)
    legs, _ = _work(grid)
    asked = []

    class PointPlanner:  # a baseline's interface: a start and a goal pose
        name = "points"

        def plan(self, start: Pose, goal: Pose) -> PlanResult:
            asked.append(goal)
            return PlanResult(self.name, OK, [Waypoint(goal.x, goal.y, goal.theta or 0.0, "start")])

    run_legs(PointPlanner(), legs, grid=grid, robot=ROBOT)
    up, back = legs[0].goal, legs[1].goal
    assert asked == [Pose(*up.states[-1], up.theta), Pose(*back.states[0], back.entry_theta)]


def test_states_ok_agrees_with_the_cell_by_cell_check() -> None:
    from core.classes import UNKNOWN
    from core.gridmap import SemanticGridMap
    from planning.constraint import pose_violations, states_ok

    rng = np.random.default_rng(7)
    classes = rng.choice(
        np.array([0, 1, 2, 3, UNKNOWN], np.int64), size=(30, 30), p=[0.05, 0.15, 0.4, 0.35, 0.05]
    )
    grid = SemanticGridMap(classes.astype(np.int8), 0.1)
    for theta in rng.uniform(-math.pi, math.pi, 12):
        xs, ys = rng.uniform(-0.5, 3.5, 60), rng.uniform(-0.5, 3.5, 60)  # some off the map
        ok = states_ok(grid, ROBOT, xs, ys, theta)
        assert ok.tolist() == [not pose_violations(grid, ROBOT, x, y, theta) for x, y in zip(xs, ys)]


def test_every_drive_on_imperfect_maps_holds_theta_on_the_map_planned_on() -> None:
    from benchmarks.imperfect_maps import Degradation, imperfect_map
    from planning.cleanup import CleanupConfig, clean_map
    from planning.robot import Robot

    robot = Robot(0.8, 1.35, 0.10)  # conf/robot/paper.yaml
    drives = 0
    for severity in (0.5, 1.0):
        m = imperfect_map(1, Degradation(severity=severity))
        grid = clean_map(m.observed, CleanupConfig()).grid
        planner = SCAStar(grid, robot, turn_zone=["paved_path"])
        task = parse_task(
            {"goals": [{"bed": b} for b in (3, 8, 13)], "end": None, "entrance": m.scene["entrance"]}
        )
        for leg in task_legs(task, planner.tables, grid=grid, layout=detect_layout(grid), bed_motion="row"):
            drive = leg.goal
            if not isinstance(drive, RowDrive):
                assert leg.error.startswith("goal invalid: bed ")  # an undone bed says why
                continue
            drives += 1
            # where the leg starts: at the entry facing the beds, or at the far end
            start = drive.entry if drive.forward else Pose(*drive.states[-1], drive.theta)
            path = [Waypoint(start.x, start.y, start.theta, "start"), *drive_waypoints(drive)]
            judged = evaluate_path(grid, robot, path, check_turn_sweep=True)
            assert judged["violations"] == 0 and judged["turn_violations"] == 0, leg.name
    assert drives >= 4
