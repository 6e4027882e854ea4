"""Planning on the digital twin's true rasters (the twin is part of the repository: a failing
import fails these tests, it does not skip them)."""

from __future__ import annotations

import pytest

import datasets.synthetic as synthetic
from planning.greenhouse import detect_layout


@pytest.fixture(scope="module")
def small_greenhouse():
    from datasets.synthetic.config import GreenhouseConfig

    gh = synthetic.build_greenhouse(GreenhouseConfig(seed=3, hall_width=12.0, hall_length=10.0))
    return gh.true_raster(0.05), gh.scene_dict()


def test_layout_matches_the_twin_scene(small_greenhouse) -> None:
    grid, scene = small_greenhouse
    layout = detect_layout(grid)
    assert len(layout.beds) == scene["bed_count"]
    for bed, truth in zip(layout.beds, scene["beds"]):
        assert bed.index == truth["index"]
        assert bed.x_min == pytest.approx(truth["x_min"], abs=0.1)
        assert bed.x_max == pytest.approx(truth["x_max"], abs=0.1)
    assert layout.path_y_min == pytest.approx(scene["path"]["y_min"], abs=0.06)
    assert layout.path_y_max == pytest.approx(scene["path"]["y_max"], abs=0.06)


@pytest.mark.parametrize("bed_motion", ["row", "lattice"])
def test_paper_system_task_on_a_40m_twin_greenhouse(bed_motion: str) -> None:
    """Section 3.4: entrance, work bed 5, work bed 15, exit, with zero violations of Theta,
    working the beds along their rows (the default) and on the paper's 8 headings."""
    from datasets.synthetic.config import GreenhouseConfig
    from planning.robot import Robot
    from planning.runner import run_legs
    from planning.sc_astar import SCAStar
    from planning.task import parse_task, task_legs

    gh = synthetic.build_greenhouse(GreenhouseConfig(seed=2, hall_width=40.0, growth_stage=10))
    grid, scene = gh.true_raster(0.05), gh.scene_dict()
    layout = detect_layout(grid)
    # the paper's robot (conf/robot/paper.yaml), not fitted to this map: 10 cm tracks at the
    # twin's furrows; the pole-line furrows leave room for a track beside the poles
    robot = Robot(0.8, 1.35, 0.10)
    planner = SCAStar(grid, robot, turn_zone=["paved_path"])
    task = parse_task(
        {
            "goals": [{"bed": 5}, {"bed": 15}],
            "end": "exit",
            "entrance": scene["entrance"],
            "exit": scene["exit"],
        }
    )
    outcome = run_legs(
        planner, task_legs(task, planner.tables, grid=grid, layout=layout, bed_motion=bed_motion), grid=grid,
        robot=robot,
        must_satisfy_theta=True,
    )
    totals = outcome.totals()
    assert totals["status"] == "ok" and totals["legs_ok"] == 5, totals["reason"]
    assert totals["violations"] == 0 and totals["turn_violations"] == 0
    # working bed 5 reaches within half a metre of its far end, between its own furrows
    far = outcome.legs[0].result.waypoints[-1]
    bed5 = next(b for b in scene["beds"] if b["index"] == 5)
    assert bed5["x_min"] < far.x < bed5["x_max"]
    assert far.y + robot.length_m / 2 > bed5["y_max"] - 0.5
