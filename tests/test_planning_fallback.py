"""The fallback map: a bed the cleaned map does not let the robot work is planned on the
cleanup's row-fitted map, only that bed, from the same start; the outputs say which legs."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from core.gridmap import SemanticGridMap
from planning.cleanup import (
    BREAK_CLOSED,
    FALLBACK_DIR,
    ROW_FITTED,
    CleanupCLIConfig,
    CleanupConfig,
    clean_map,
    fallback_config,
    map_digest,
)
from planning.cleanup import run as run_cleanup
from planning.config import PlanConfig, RobotConfig, robot_profile
from planning.evaluate import evaluate_path
from planning.greenhouse import detect_layout
from planning.pipeline import drawn_layer
from planning.pipeline import run as run_plan
from planning.runner import Fallback, run_legs
from planning.sc_astar import SCAStar
from planning.task import parse_task, task_legs
from planning.types import OK
from tests.test_planning import BED, BG, FURROW
from tests.test_planning_inputs import _cli
from tests.test_planning_rows import ROBOT, slanted_map

TASK = {"goals": [{"bed": 1}, {"bed": 2}], "end": None}


def _truth_and_broken() -> tuple[SemanticGridMap, SemanticGridMap]:
    """The hand-made greenhouse (0.1 m cells) and a map of it whose furrow right of bed 2 is
    broken by 0.4 m of bed halfway up: twice what ``close_furrow_breaks_m`` closes."""
    truth = slanted_map(0.0)
    c = truth.classes.copy()
    after_bed_2 = np.nonzero(c[40] == BED)[0][9] + 1 + np.arange(3)  # beds of 5 cells, furrows of 3
    assert (c[40, after_bed_2] == FURROW).all()
    c[40:44, after_bed_2] = BED
    return truth, SemanticGridMap(c, truth.resolution)


def _legs(grid: SemanticGridMap) -> tuple[SCAStar, list]:
    planner = SCAStar(grid, ROBOT, turn_zone=["paved_path"])
    return planner, task_legs(parse_task(TASK), planner.tables, grid=grid, layout=detect_layout(grid),
                              bed_motion="row")


def _fallback(grid: SemanticGridMap) -> Fallback:
    return Fallback(grid, lambda: _legs(grid))


def test_fallback_config_adds_the_row_fit_and_its_break_closing_to_the_cleanup() -> None:
    cfg = CleanupConfig(close_furrow_breaks_m=None, remove_path_specks_m2=0.01)
    rows = fallback_config(cfg)
    assert rows.fit_furrow_rows_margin_m == cfg.fallback_fit_furrow_rows_margin_m == 0.0125
    assert rows.pad_beds_m is None and cfg.pad_beds_m == 0.05  # the padding is left out
    assert rows.close_furrow_breaks_m == cfg.fallback_close_furrow_breaks_m == 0.2  # its own setting
    assert rows.fallback_fit_furrow_rows_margin_m is None and rows.fallback_close_furrow_breaks_m is None
    assert rows.remove_path_specks_m2 == 0.01 and rows.fill_unknown_seams_m == 0.5  # the rest is kept
    assert fallback_config(CleanupConfig(fallback_close_furrow_breaks_m=None)).close_furrow_breaks_m is None
    assert fallback_config(CleanupConfig(fallback_fit_furrow_rows_margin_m=None)) is None
    assert fallback_config(CleanupConfig(fit_furrow_rows_margin_m=0.0)) is None  # it fits the rows itself
    with pytest.raises(ValueError, match="fallback_fit_furrow_rows_margin_m"):
        CleanupConfig(fallback_fit_furrow_rows_margin_m=-0.01)
    with pytest.raises(ValueError, match="fallback_close_furrow_breaks_m"):
        CleanupConfig(fallback_close_furrow_breaks_m=0.0)


def test_a_furrow_mouth_mapped_as_bed_is_opened_on_the_fallback_only() -> None:
    # make demo's case: the cleaned map closes no breaks, and the mouth of the furrow right of
    # bed 2 reads bed in the path's last row (12), outside the bed area the row fit mends
    truth, _ = _truth_and_broken()
    c = truth.classes.copy()
    right_of_bed_2 = np.nonzero(c[40] == BED)[0][9] + 1 + np.arange(3)
    c[12, right_of_bed_2] = BED
    lipped = SemanticGridMap(c, truth.resolution)
    cfg = CleanupConfig(close_furrow_breaks_m=None)
    cleaned = clean_map(lipped, cfg).grid
    assert (cleaned.classes[12, right_of_bed_2] == BED).all()  # the cleaned map keeps the lip
    rows = clean_map(lipped, fallback_config(cfg))
    assert (rows.layer[12, right_of_bed_2] == BREAK_CLOSED).all()  # the fallback's break closing opens it
    assert (rows.grid.classes[12, right_of_bed_2] == FURROW).all()
    without = clean_map(lipped, fallback_config(replace(cfg, fallback_close_furrow_breaks_m=None)))
    assert (without.grid.classes[12, right_of_bed_2] == BED).all()  # the row fit alone does not

    planner, legs = _legs(cleaned)
    alone = run_legs(planner, legs, grid=cleaned, robot=ROBOT, must_satisfy_theta=True)
    assert [leg.result.found for leg in alone.legs] == [True, True, False]  # bed 2 blocked at its mouth
    both = run_legs(planner, legs, grid=cleaned, robot=ROBOT, must_satisfy_theta=True,
                    fallback=_fallback(rows.grid))
    assert [leg.on_fallback for leg in both.legs] == [False, False, True, True]
    assert all(leg.result.found for leg in both.legs)
    waypoints = [w for leg in both.legs for w in leg.result.waypoints]
    assert evaluate_path(truth, ROBOT, waypoints)["violations"] == 0  # clean on the truth


def test_a_bed_the_cleaned_map_blocks_is_worked_on_the_fallback_only() -> None:
    truth, broken = _truth_and_broken()
    cleaned = clean_map(broken, CleanupConfig()).grid
    rows = clean_map(broken, fallback_config(CleanupConfig()))
    assert (rows.grid.classes[40:44] == truth.classes[40:44]).all()  # the row fit mends the break
    planner, legs = _legs(cleaned)

    alone = run_legs(planner, legs, grid=cleaned, robot=ROBOT, must_satisfy_theta=True)
    assert [leg.result.status == OK for leg in alone.legs] == [True, True, False]  # bed 2 not placed
    assert "bed 2" in alone.legs[2].leg.name

    both = run_legs(planner, legs, grid=cleaned, robot=ROBOT, must_satisfy_theta=True,
                    fallback=_fallback(rows.grid))
    names = [leg.leg.name for leg in both.legs]
    assert names == ["bed 1: up to the far end", "bed 1: back to the path",
                     "bed 2: up to the far end", "bed 2: back to the path"]
    assert [leg.on_fallback for leg in both.legs] == [False, False, True, True]
    assert both.totals()["status"] == OK
    assert both.precompute_s > alone.precompute_s  # the fallback's own tables were built
    # bed 1 is planned exactly as without the fallback; bed 2 starts where bed 1 ended
    assert both.legs[1].result.waypoints == alone.legs[1].result.waypoints
    end = alone.legs[1].result.waypoints[-1]
    first = both.legs[2].result.waypoints[0]
    assert (first.x, first.y, first.theta) == (end.x, end.y, end.theta)
    for leg in both.legs:  # and nothing is crushed on the truth
        assert evaluate_path(truth, ROBOT, leg.result.waypoints, check_turn_sweep=True)["violations"] == 0


def test_a_fallback_that_cannot_help_leaves_the_first_maps_reason() -> None:
    _, broken = _truth_and_broken()
    cleaned = clean_map(broken, CleanupConfig()).grid
    planner, legs = _legs(cleaned)
    alone = run_legs(planner, legs, grid=cleaned, robot=ROBOT)
    same = run_legs(planner, legs, grid=cleaned, robot=ROBOT, fallback=_fallback(cleaned))
    assert [leg.result.reason for leg in same.legs] == [leg.result.reason for leg in alone.legs]
    assert not any(leg.on_fallback for leg in same.legs)
    nothing = Fallback(cleaned, lambda: None)  # the task cannot be placed on the fallback at all
    assert not any(leg.on_fallback for leg in run_legs(planner, legs, grid=cleaned, robot=ROBOT,
                                                       fallback=nothing).legs)


def _plan_cfg(tmp_path: Path, map_path: Path, **kw) -> PlanConfig:
    task = tmp_path / "task.yaml"
    task.write_text(yaml.safe_dump(TASK))
    return PlanConfig(map=str(map_path), task=str(task), planners=["sc_astar"],
                      robot=RobotConfig(ROBOT.length_m, ROBOT.width_m, ROBOT.track_width_m),
                      output_dir=str(tmp_path / "plan"), **kw)


def test_the_cleanup_writes_the_fallback_and_the_planner_finds_it(tmp_path: Path) -> None:
    _, broken = _truth_and_broken()
    broken.save(tmp_path / "map" / "grid_map.yaml")
    out, _ = run_cleanup(CleanupCLIConfig(map=str(tmp_path / "map" / "grid_map.yaml")))
    fallback = SemanticGridMap.load(out / FALLBACK_DIR / "grid_map.yaml")
    assert fallback.metadata["cleanup"]["fit_furrow_rows_margin_m"] == 0.0125
    assert (np.load(out / FALLBACK_DIR / "cleanup_layer.npy") == ROW_FITTED).any()

    result = run_plan(_plan_cfg(tmp_path, out / "grid_map.yaml"))
    plan = json.loads((tmp_path / "plan" / "plan.json").read_text())
    assert plan["fallback_map"] == str(out / FALLBACK_DIR / "grid_map.yaml")
    assert [leg["on_fallback"] for leg in plan["legs"]] == [False, False, True, True]
    assert result.outcomes[0].totals()["status"] == OK

    # plan.png draws the fallback's fitted rows and closed breaks over the cleaned map's edits,
    # only when it was used
    own = np.load(out / "cleanup_layer.npy")
    rows = np.load(out / FALLBACK_DIR / "cleanup_layer.npy")
    drawn = drawn_layer(own, rows, result.outcomes)
    through = np.isin(rows, (ROW_FITTED, BREAK_CLOSED))
    assert (drawn[rows == ROW_FITTED] == ROW_FITTED).all()
    assert (drawn[through] == rows[through]).all()
    assert (drawn[~through] == own[~through]).all()

    off = run_plan(_plan_cfg(tmp_path, out / "grid_map.yaml", fallback_map=None))
    assert drawn_layer(own, rows, off.outcomes) is own

    # the command line says which legs went to the fallback, and the task counts as done
    r = ROBOT
    done = _cli(f"map={out / 'grid_map.yaml'}", f"task={tmp_path / 'task.yaml'}", "planners=[sc_astar]",
                f"output_dir={tmp_path / 'cli'}", f"robot.length_m={r.length_m}",
                f"robot.width_m={r.width_m}", f"robot.track_width_m={r.track_width_m}")
    assert done.returncode == 0, done.stderr
    assert "sc_astar, bed 2: up to the far end: ok on the fallback map" in done.stdout
    assert "sc_astar, bed 1: up to the far end: ok on the fallback map" not in done.stdout
    assert off.outcomes[0].totals()["legs_ok"] == 2  # bed 2 left undone, with its reason

    # a cleanup without a fallback removes the one an earlier run left, which would no longer match
    run_cleanup(CleanupCLIConfig(map=str(tmp_path / "map" / "grid_map.yaml"),
                                 fallback_fit_furrow_rows_margin_m=None))
    assert not (out / FALLBACK_DIR).exists()


def test_a_fallback_map_that_is_missing_or_on_another_grid_is_one_error(tmp_path: Path) -> None:
    _, broken = _truth_and_broken()
    broken.save(tmp_path / "map" / "grid_map.yaml")
    with pytest.raises(FileNotFoundError, match="fallback_map: .*nowhere.yaml not found"):
        run_plan(_plan_cfg(tmp_path, tmp_path / "map" / "grid_map.yaml",
                           fallback_map=str(tmp_path / "nowhere.yaml")))
    other = SemanticGridMap(broken.classes[:-5], broken.resolution)
    other.save(tmp_path / "other" / "grid_map.yaml")
    with pytest.raises(ValueError, match="fallback_map: .* is not on the grid of the map planned on"):
        run_plan(_plan_cfg(tmp_path, tmp_path / "map" / "grid_map.yaml",
                           fallback_map=str(tmp_path / "other" / "grid_map.yaml")))


def test_a_fallback_cleaned_from_another_map_on_the_same_grid_is_one_error(tmp_path: Path) -> None:
    truth, broken = _truth_and_broken()
    for name, grid in (("broken", broken), ("truth", truth)):
        grid.save(tmp_path / name / "grid_map.yaml")
        run_cleanup(CleanupCLIConfig(map=str(tmp_path / name / "grid_map.yaml")))
    cleaned = tmp_path / "broken" / "cleaned"
    own = SemanticGridMap.load(cleaned / FALLBACK_DIR / "grid_map.yaml")
    assert own.metadata["cleanup"]["source_digest"] == map_digest(broken)
    # a fallback/ copied by hand from the cleanup of another map of the same grid
    shutil.rmtree(cleaned / FALLBACK_DIR)
    shutil.copytree(tmp_path / "truth" / "cleaned" / FALLBACK_DIR, cleaned / FALLBACK_DIR)
    with pytest.raises(ValueError, match="fallback_map: .* was cleaned from another map .*truth"):
        run_plan(_plan_cfg(tmp_path, cleaned / "grid_map.yaml"))
    # the map itself, uncleaned, may be planned on with the fallback made from it
    made = tmp_path / "truth" / "cleaned" / FALLBACK_DIR / "grid_map.yaml"
    result = run_plan(_plan_cfg(tmp_path, tmp_path / "truth" / "grid_map.yaml", fallback_map=str(made)))
    assert result.outcomes[0].totals()["status"] == OK


def test_the_authors_map_is_planned_on_the_fallback_when_the_padding_blocks_it(shared_data, tmp_path) -> None:
    # the authors' map (3 cm cells) with its own robot: a gauge wider than the furrows' spacing
    # puts each track along a furrow's outer edge, which the bed padding closes at the mouth
    source = shared_data / "paper_grid_maps" / "grid_map_small.csv"
    out, _ = run_cleanup(CleanupCLIConfig(map=str(source), output_dir=str(tmp_path / "cleaned")))
    base = {"map": str(out / "grid_map.yaml"), "task": "conf/tasks/grid_map_small.yaml",
            "planners": ["sc_astar"], "robot": robot_profile("grid_map_small")}
    alone = run_plan(PlanConfig(**base, fallback_map=None, output_dir=str(tmp_path / "alone")))
    assert alone.outcomes[0].totals()["legs_ok"] < 3
    both = run_plan(PlanConfig(**base, output_dir=str(tmp_path / "both")))
    totals = both.outcomes[0].totals()
    assert totals["status"] == OK and totals["legs_ok"] == 7 and totals["violations"] == 0
    assert all(leg.on_fallback for leg in both.outcomes[0].legs if leg.leg.name.startswith("bed "))


def test_the_drive_on_from_a_bed_worked_on_the_fallback_may_use_it_too() -> None:
    _, broken = _truth_and_broken()
    cleaned = clean_map(broken, CleanupConfig()).grid
    rows = clean_map(broken, fallback_config(CleanupConfig())).grid
    task = {**TASK, "end": "exit"}

    def legs_on(grid: SemanticGridMap) -> tuple[SCAStar, list]:
        planner = SCAStar(grid, ROBOT, turn_zone=["paved_path"])
        return planner, task_legs(parse_task(task), planner.tables, grid=grid, layout=detect_layout(grid),
                                  bed_motion="row")

    planner, legs = legs_on(cleaned)
    first = run_legs(planner, legs, grid=cleaned, robot=ROBOT, fallback=Fallback(rows, lambda: legs_on(rows)))
    assert [leg.on_fallback for leg in first.legs] == [False, False, True, True, False]  # exit: cleaned map
    # where bed 2's way back ends becomes a wall cell on the cleaned map only: the robot stands
    # where only the fallback map lets it, so the drive to the exit is planned there
    end = first.legs[3].result.waypoints[-1]
    c = cleaned.classes.copy()
    c[cleaned.world_to_cell(end.x, end.y)] = BG
    walled = SemanticGridMap(c, cleaned.resolution)
    planner, legs = legs_on(walled)
    outcome = run_legs(planner, legs, grid=walled, robot=ROBOT,
                       fallback=Fallback(rows, lambda: legs_on(rows)))
    assert [leg.on_fallback for leg in outcome.legs] == [False, False, True, True, True]
    assert outcome.totals()["status"] == OK
