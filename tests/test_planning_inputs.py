"""Planning on imperfect input: unknown seams on built maps, and bad files or tasks given to the CLI."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from core.classes import UNKNOWN
from core.gridmap import SemanticGridMap
from planning.cleanup import close_furrow_breaks, fill_axis, fill_unknown_seams
from planning.greenhouse import BedNotFoundError, clear_reach, detect_layout, fit_robot_width
from planning.robot import Robot
from planning.runner import run_legs
from planning.sc_astar import SCAStar
from planning.task import TaskError, parse_task, task_legs
from planning.types import GOAL_INVALID, OK
from tests.test_planning import BED, BG, FURROW, PATH, greenhouse_map


def seamed_map() -> SemanticGridMap:
    """The hand-made greenhouse (0.1 m cells) with what a drive along the path leaves unobserved:
    a 2-row seam between path and beds (rows 13-14), the far end unknown up to the border, and a
    0.6 m long hole in bed 3."""
    grid = greenhouse_map(beds=3, bed_rows=20)
    classes = grid.classes.copy()
    classes[13:15, 3:20] = UNKNOWN  # seam: furrow columns 7-8 and 14-15 and parts of beds 1-3
    classes[30:, :] = UNKNOWN  # far end, touches the border
    classes[18:24, 17:19] = UNKNOWN  # inside bed 3, thicker than 0.5 m along the beds
    return SemanticGridMap(classes, grid.resolution)


def test_seams_are_filled_along_the_beds_and_real_gaps_stay_unknown() -> None:
    grid = seamed_map()
    assert fill_axis(grid.classes) == 0  # beds run along y: classes change least along the rows' axis
    filled, n = fill_unknown_seams(grid, 0.5)
    assert n == 2 * 17  # only the seam
    seam = filled.classes[13:15, 3:20]
    # each cell takes the nearer known cell of its column: row 13 the path below, row 14 the row above
    assert (seam[0] == PATH).all()
    assert (seam[1] == grid.classes[15, 3:20]).all()
    assert (filled.classes[14, 7:9] == FURROW).all() and (filled.classes[14, 3:7] == BED).all()
    assert (filled.classes[30:] == UNKNOWN).all() and (filled.classes[18:24, 17:19] == UNKNOWN).all()
    assert (filled.classes[grid.classes != UNKNOWN] == grid.classes[grid.classes != UNKNOWN]).all()
    assert fill_unknown_seams(greenhouse_map(), 0.5)[1] == 0  # nothing unknown: the same map


def test_a_seam_blocks_the_bed_until_filled() -> None:
    grid = seamed_map()
    robot = Robot(0.5, 0.9, 0.2)
    task = parse_task({"goals": [{"bed": 2}], "end": None})
    statuses = []
    for g in (grid, fill_unknown_seams(grid, 0.5)[0]):
        planner = SCAStar(g, robot, turn_zone=["paved_path"])
        layout = detect_layout(g)
        legs = task_legs(task, planner.tables, grid=g, layout=layout, end_tolerance_m=1.0,
                         bed_motion="lattice")
        outcome = run_legs(planner, legs, grid=g, robot=robot, must_satisfy_theta=True)
        statuses.append([leg.result.status for leg in outcome.legs])
        if statuses[-1][0] != OK:
            assert "unknown" in outcome.legs[0].result.reason
        else:
            assert outcome.totals()["violations"] == 0
            # the far end is worked as far as mapped: up to the unknown far end, not into it
            assert outcome.legs[0].result.waypoints[-1].y + robot.length_m / 2 <= 3.0 + 1e-9
    assert statuses == [[GOAL_INVALID], [OK, OK]]


def broken_furrows_map() -> SemanticGridMap:
    """The hand-made greenhouse (0.1 m cells; furrows on columns 0-1, 7-8, 14-15, 21-22, beds
    from row 13) with the breaks a reconstructed map shows, and what must stay."""
    grid = greenhouse_map(beds=3, bed_rows=20)
    c = grid.classes.copy()
    c[13:15, 7:9] = BED  # a 0.2 m bed band at the mouth of a furrow of bed 2, right behind the path
    c[13:15, 14:16] = BED  # and of its other furrow
    c[25, 14] = BED  # a single bed cell far up a furrow
    c[20:23, 21] = BED  # 0.3 m: longer than the breaks closed
    c[18, 1] = BG  # a pole, with a bed cell right beyond it: an obstacle end, so kept
    c[19, 1] = BED
    return SemanticGridMap(c, grid.resolution)


def test_short_furrow_breaks_are_closed_and_obstacles_and_beds_stay() -> None:
    grid = broken_furrows_map()
    closed, n = close_furrow_breaks(grid, 0.2)
    assert n == 2 * 4 + 1
    c = closed.classes
    assert (c[13:15, 7:9] == FURROW).all() and (c[13:15, 14:16] == FURROW).all() and c[25, 14] == FURROW
    assert (c[20:23, 21] == BED).all() and c[18, 1] == BG and c[19, 1] == BED
    changed = c != grid.classes
    assert (grid.classes[changed] == BED).all() and changed.sum() == n  # only bed cells become furrow
    assert close_furrow_breaks(greenhouse_map(), 0.2)[1] == 0  # whole furrows, whole beds: unchanged
    # the same on a map whose beds run along x
    turned, m = close_furrow_breaks(SemanticGridMap(grid.classes.T.copy(), grid.resolution), 0.2)
    assert m == n and (turned.classes == c.T).all()


def test_a_furrow_mouth_band_blocks_the_bed_until_closed() -> None:
    grid = broken_furrows_map()
    robot = Robot(0.5, 0.9, 0.2)  # tracks on columns 7-8 and 14-15 when centred on bed 2
    task = parse_task({"goals": [{"bed": 2}], "end": None})
    statuses = []
    for g in (grid, close_furrow_breaks(grid, 0.2)[0]):
        planner = SCAStar(g, robot, turn_zone=["paved_path"])
        legs = task_legs(task, planner.tables, grid=g, layout=detect_layout(g), end_tolerance_m=1.0,
                         bed_motion="lattice")
        outcome = run_legs(planner, legs, grid=g, robot=robot, must_satisfy_theta=True)
        statuses.append([leg.result.status for leg in outcome.legs])
        if statuses[-1][0] != OK:
            assert "track on planting_bed" in outcome.legs[0].result.reason
    assert statuses == [[GOAL_INVALID], [OK, OK]]


def test_bed_not_on_the_map_says_what_was_detected() -> None:
    grid = greenhouse_map(beds=3)
    layout = detect_layout(grid)
    with pytest.raises(BedNotFoundError) as err:
        fit_robot_width(grid, layout, beds=[5, 15], track_width_m=0.2)
    message = str(err.value)
    assert message.startswith("bed 5 not found; detected: paved path y 0.10..1.30 m, 3 beds (x 0.20-0.70")
    assert "3 beds" in message and "4 furrows" in message and "merge" in message
    # beds the map holds are fitted, the others are left to the planner, which reports them
    assert fit_robot_width(grid, layout, beds=[2, 15], track_width_m=0.2) == pytest.approx(0.9)


def test_task_poses_outside_the_map_and_empty_tasks_are_errors() -> None:
    grid = greenhouse_map()
    planner = SCAStar(grid, Robot(0.5, 0.9, 0.2))
    layout = detect_layout(grid)
    for data, where in (
        ({"start": {"pose": [-5.0, 0.5, 0.0]}, "goals": [{"bed": 1}]}, "start"),
        ({"goals": [{"pose": [0.5, 0.5]}, {"pose": [0.5, 99.0]}]}, r"goals\[1\]"),
        ({"goals": [], "end": {"pose": [40.0, 0.5, 0.0]}}, "end"),
    ):
        outside = rf"t\.yaml: {where}: pose .* lies outside the map \(x 0.00\.\.2\.30"
        with pytest.raises(TaskError, match=outside):
            task_legs(parse_task(data, "t.yaml"), planner.tables, grid=grid, layout=layout,
                      bed_motion="lattice")
    with pytest.raises(TaskError, match="nothing to plan"):
        parse_task({"goals": [], "end": None}, "t.yaml")
    with pytest.raises(TaskError, match=r"unknown keys \['foo'\] \(a task has start, goals, end"):
        parse_task({"goals": [], "foo": 1}, "t.yaml")


def _cli(*overrides: str) -> subprocess.CompletedProcess:
    """``python -m planning`` with Hydra's run folder beside ``output_dir``, not in the repository."""
    out = next(o.removeprefix("output_dir=") for o in overrides if o.startswith("output_dir="))
    return subprocess.run(
        [sys.executable, "-m", "planning", *overrides, f"hydra.run.dir={out}_hydra"],
        capture_output=True, text=True, timeout=300,
    )


def test_cli_bad_files_end_with_one_line(tmp_path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,R,G,B\n0.015,0.015,0,127,0\n0.045,0.015,1,2,3\n")
    for override, expected in (
        (f"map={tmp_path / 'missing.yaml'}", "missing.yaml: grid map header not found"),
        (f"map={bad}", "bad.csv:3: colour (1, 2, 3) is not in the palette (background (0, 0, 0),"),
    ):
        done = _cli(override, f"output_dir={tmp_path / 'out'}")
        assert done.returncode != 0
        assert "Traceback" not in done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("python -m planning: ") and expected in lines[0]


def test_cli_exits_non_zero_when_sc_astar_leaves_a_leg_undone(tmp_path) -> None:
    greenhouse_map(beds=3).save(tmp_path / "map.yaml")
    (tmp_path / "task.yaml").write_text("goals:\n  - {bed: 2}\n  - {bed: 9}\nend: exit\n")
    done = _cli(f"map={tmp_path / 'map.yaml'}", f"task={tmp_path / 'task.yaml'}",
                f"output_dir={tmp_path / 'out'}", "planners=[sc_astar]", "robot.length_m=0.5",
                "robot.width_m=0.9", "robot.track_width_m=0.2")
    assert done.returncode == 1 and (tmp_path / "out" / "plan.json").is_file()  # written all the same
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("python -m planning: sc_astar completed 3 of 4 legs; the first left undone: bed 9")


def test_csv_rows_with_missing_fields_name_the_line(tmp_path) -> None:
    path = tmp_path / "short.csv"
    path.write_text("x,y,R,G,B\n0.015,0.015,0,127,0\n0.045,0.015,0\n")
    with pytest.raises(ValueError, match=r"short\.csv:3: expected 5 fields x,y,R,G,B, got 3"):
        SemanticGridMap.load(path)


def test_cleanup_stage_writes_its_edits_as_a_layer_and_the_planner_edits_nothing(tmp_path) -> None:
    import json

    import numpy as np

    from core.config import to_typed
    from planning.cleanup import LAYER_FILE, SEAM_FILLED, UNCHANGED, CleanupCLIConfig
    from planning.cleanup import run as clean
    from planning.config import PlanConfig
    from planning.pipeline import run

    raw = seamed_map()
    raw.save(tmp_path / "map.yaml")
    out, result = clean(CleanupCLIConfig(map=str(tmp_path / "map.yaml"), close_furrow_breaks_m=None))
    assert out == tmp_path / "cleaned"
    assert result.counts == {"seam_cells_filled": 34, "path_speck_cells_removed": 0,
                             "furrow_row_cells_fitted": 0, "furrow_break_cells_closed": 0,
                             "path_cells_padded": 0,  # 0.1 m cells: the 0.05 m padding is under one
                             "pole_cells_padded": 0}  # off by default
    layer = np.load(out / LAYER_FILE)
    cleaned = SemanticGridMap.load(out / "grid_map.yaml")
    changed = cleaned.classes != raw.classes
    assert (layer[changed] == SEAM_FILLED).all() and (layer[~changed] == UNCHANGED).all()
    assert changed.sum() == 34
    assert cleaned.metadata["cleanup"]["source"] == str(tmp_path / "map.yaml")
    assert (out / "cleanup.png").stat().st_size > 0
    assert json.loads((out / "cleanup.json").read_text())["layer"] == LAYER_FILE
    (tmp_path / "task.yaml").write_text("goals:\n  - {bed: 2}\nend: null\n")
    base = {
        "task": str(tmp_path / "task.yaml"),
        "robot": {"length_m": 0.5, "width_m": 0.9, "track_width_m": 0.2},
        "planners": ["sc_astar"],
        "bed_end_tolerance_m": 1.0,
    }
    cases = ((out / "grid_map.yaml", OK, 34), (tmp_path / "map.yaml", GOAL_INVALID, None))
    for source, status, cleanup in cases:
        plan_dir = tmp_path / f"plan_{status}"
        run(to_typed({**base, "map": str(source), "output_dir": str(plan_dir)}, PlanConfig))
        plan = json.loads((plan_dir / "plan.json").read_text())
        assert plan["metrics"]["status"] == status
        assert (plan["cleanup"] or {}).get("seam_cells_filled") == cleanup
    # planning edited nothing
    assert (SemanticGridMap.load(tmp_path / "map.yaml").classes == raw.classes).all()


def test_width_fit_asks_what_working_the_bed_asks() -> None:
    # bed 2 on columns 11-15 between furrows 8-10 and 16-18 (0.1 m cells), 2-cell tracks: a
    # 9-cell robot runs its tracks on columns 9-10 and 16-17, an 11-cell one on 8-9 and 17-18
    grid = greenhouse_map(beds=3, furrow_cells=3, bed_rows=40)  # bed rows 13..52
    layout = detect_layout(grid)
    assert clear_reach(grid, layout)[[0, 3, 8]].tolist() == [40, 0, 40]  # furrow, bed, furrow
    width = fit_robot_width(grid, layout, beds=[2], track_width_m=0.2, end_tolerance_m=0.0)
    assert width == pytest.approx(1.1)

    def fit(stray: list[tuple[int, list[int]]], tolerance: float = 0.0) -> float:
        classes = grid.classes.copy()
        for row, cols in stray:
            classes[row, cols] = BED
        return fit_robot_width(SemanticGridMap(classes, grid.resolution), layout, beds=[2], track_width_m=0.2,
                               end_tolerance_m=tolerance)

    # one stray cell where a furrow column meets the path rules out the width that uses it
    assert fit([(13, [10])]) == pytest.approx(1.1)
    assert fit([(13, [8])]) == pytest.approx(0.9)
    # stray cells far up both furrows: no width works the whole bed; the one that drives
    # farthest wins (the 9-cell robot, 32 rows), and within an end tolerance both may pass
    far = [(40, [8]), (45, [16])]  # the 11-cell robot reaches 27 rows, the 9-cell one 32
    assert fit(far) == pytest.approx(0.9)
    assert fit(far, tolerance=1.0) == pytest.approx(0.9)  # 30 rows asked: only the 9-cell reaches
    assert fit(far, tolerance=1.5) == pytest.approx(1.1)  # 25 rows asked: both, the middle wins


def test_width_fit_never_puts_both_tracks_in_one_furrow() -> None:
    # furrows 6 cells wide: a 5-cell robot fits inside one, tracks on its columns 0-1 and 3-4
    grid = greenhouse_map(beds=3, furrow_cells=6, bed_rows=40)  # bed 2 on columns 17-21
    layout = detect_layout(grid)
    assert fit_robot_width(grid, layout, beds=[2], track_width_m=0.2) > 0.5  # straddles bed 2
    classes = grid.classes.copy()
    classes[13, 22:28] = BED  # the high-x furrow of bed 2 is closed at the path
    with pytest.raises(ValueError, match="no robot width"):
        fit_robot_width(SemanticGridMap(classes, grid.resolution), layout, beds=[2], track_width_m=0.2)


def test_map_header_without_its_class_array_names_what_is_missing(tmp_path) -> None:
    (tmp_path / "m.yaml").write_text("resolution: 0.05\n")
    with pytest.raises(FileNotFoundError, match=r"m\.yaml: neither the class array m\.npy nor an 'image'"):
        SemanticGridMap.load(tmp_path / "m.yaml")


@pytest.mark.parametrize(
    ("case", "expected"),
    [
        ("no_paved_path", r"^the task: goal invalid: .*no greenhouse layout .*\(no paved path found: no row"),
        ("bed_beyond_the_map", r"^bed 9: goal invalid: bed 9 not found; detected: .* 3 beds"),
        ("wider_than_every_bed", r"^bed 2: goal invalid: bed 2 \(rows at \+0\.0 deg, furrows 0\.70-0\.70 "
                                 r"m apart, track gauge 0\.90 m\): no state along its rows over the bed"),
        ("cannot_turn_anywhere", r"^bed 2: goal invalid: bed 2: nowhere on the paved path in front of it"),
    ],
)
def test_maps_and_robots_that_cannot_do_the_task_say_why_and_still_write(tmp_path, case, expected) -> None:
    import json

    import numpy as np

    from core.config import to_typed
    from planning.config import PlanConfig
    from planning.pipeline import run

    grid = greenhouse_map(beds=3)
    robot = {"length_m": 0.5, "width_m": 0.9, "track_width_m": 0.2}
    goals = "  - {bed: 2}\n"
    if case == "no_paved_path":
        grid = SemanticGridMap(np.full((20, 30), BED, np.int8), 0.1)
    elif case == "bed_beyond_the_map":
        goals = "  - {bed: 9}\n"
    elif case == "wider_than_every_bed":
        robot["width_m"] = 1.1  # still fits the 1.2 m path facing +x
    else:  # a 1.1 m robot stands on the 1.2 m path facing +x but sweeps beyond it when turning
        robot["length_m"] = 1.1
    grid.save(tmp_path / "map.yaml")
    (tmp_path / "task.yaml").write_text(f"goals:\n{goals}end: exit\n")
    cfg = {"map": str(tmp_path / "map.yaml"), "task": str(tmp_path / "task.yaml"), "robot": robot,
           "planners": ["sc_astar"], "output_dir": str(tmp_path / "out")}
    result = run(to_typed(cfg, PlanConfig))
    undone = [leg for leg in result.outcomes[0].legs if leg.result.status != OK]
    reason = f"{undone[0].leg.name}: {undone[0].result.reason}"
    assert re.search(expected, reason), reason
    assert "\n" not in reason
    plan = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert plan["metrics"]["status"] != OK and (tmp_path / "out" / "plan.png").stat().st_size > 0
