"""Digital twin geometry cases: flat-planted beds, filled furrows, a sloped floor, overhanging leaves,
and the survey's greenhouse overrides (docs/synthetic.md, "Geometry cases")."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from core.classes import GREENHOUSE
from core.config import ConfigError
from core.tum import read_trajectory
from datasets.synthetic import CameraConfig, GreenhouseConfig, build_greenhouse
from datasets.synthetic.layout import build_layout
from datasets.synthetic.mesh import PLANT
from datasets.synthetic.survey import (
    CASE_SURVEY,
    CASES,
    SurveyConfig,
    case_survey,
    cases_contact_sheet,
    generate_survey,
    main,
)

SMALL = GreenhouseConfig(hall_width=12.0, hall_length=10.0, pole_spacing=6.0)
TINY_CAMERA = CameraConfig(width=96, height=72)
FURROW = GREENHOUSE.id("furrow")


def _case(**fields: object) -> GreenhouseConfig:
    return dataclasses.replace(SMALL, **fields)


def _same_plan(a: object, b: object) -> None:
    """Two layouts with the same beds in plan view (edges, rows, poles) and the same true raster."""
    assert np.array_equal(a.rows_y, b.rows_y) and np.array_equal(a.edges, b.edges)
    assert np.array_equal(a.poles, b.poles) and np.array_equal(a.raster(0.05), b.raster(0.05))


# ---------------------------------------------------------------------- defaults
def test_new_fields_at_their_defaults_change_nothing() -> None:
    plain = build_greenhouse(SMALL, TINY_CAMERA)
    defaults = {"furrow_depth": 0.15, "furrow_fill": 0.0, "floor_slope_deg": 0.0, "plant_spread": 1.0}
    explicit = build_greenhouse(_case(**defaults), TINY_CAMERA)
    for key in ("rows_y", "edges", "bed_z", "furrow_z", "poles", "zone_boundaries"):
        assert np.array_equal(getattr(plain.layout, key), getattr(explicit.layout, key)), key
    assert np.array_equal(plain.mesh.vertices, explicit.mesh.vertices)
    assert plain.scene_dict() == explicit.scene_dict() and "geometry" not in plain.scene_dict()
    pose = plain.robot_pose(4.0, plain.layout.path_centre_y, 80.0)
    frames = zip(plain.render_with_truth(pose), explicit.render_with_truth(pose))
    assert all(np.array_equal(a, b) for a, b in frames)


def test_case_fields_leave_the_other_draws_alone() -> None:
    """Each case changes only its own quantity: the plan, the bed surfaces, the other furrows' draws."""
    base = build_layout(SMALL)
    cases = ({"furrow_depth": 0.0}, {"furrow_fill": 0.6}, {"floor_slope_deg": 3.0}, {"plant_spread": 1.5})
    for fields in cases:
        case = build_layout(_case(**fields))
        _same_plan(base, case)
        assert np.array_equal(base.bed_z, case.bed_z), fields
    assert np.array_equal(base.furrow_z, build_layout(_case(floor_slope_deg=3.0)).furrow_z)


def test_validation_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"^greenhouse\.furrow_depth: must be in 0\.\.0\.5 m"):
        GreenhouseConfig(furrow_depth=-0.01)
    with pytest.raises(ConfigError, match=r"^greenhouse\.furrow_fill: must be in \[0, 1\)"):
        GreenhouseConfig(furrow_fill=1.0)
    with pytest.raises(ConfigError, match=r"^greenhouse\.floor_slope_deg: must be in -5\.\.5 degrees"):
        GreenhouseConfig(floor_slope_deg=-5.5)
    with pytest.raises(ConfigError, match=r"^greenhouse\.plant_spread: must be in 0\.5\.\.2"):
        GreenhouseConfig(plant_spread=2.5)
    GreenhouseConfig(furrow_depth=0.0, furrow_fill=0.99, floor_slope_deg=5.0, plant_spread=2.0)  # limits pass


# ---------------------------------------------------------------------- flat beds and filled furrows
def test_flat_beds_put_furrow_bottoms_on_the_lower_bed() -> None:
    flat = build_layout(_case(furrow_depth=0.0))
    assert np.array_equal(flat.depth_below_lower_bed(), np.zeros_like(flat.furrow_z))
    # shallow furrows: the +/-2 cm jitter never lifts a bottom above its lower bed
    shallow = build_layout(_case(furrow_depth=0.01)).depth_below_lower_bed()
    assert shallow.min() >= 0 and shallow.max() <= 0.02 + 1e-12
    usual = build_layout(SMALL).depth_below_lower_bed()
    assert 0.13 - 1e-12 <= usual.min() and usual.max() <= 0.17 + 1e-12


def test_fill_raises_furrow_bottoms_in_smooth_patches_within_fill_times_depth() -> None:
    base, filled = build_layout(SMALL), build_layout(_case(furrow_fill=0.6))
    depth = base.depth_below_lower_bed()
    raised = filled.furrow_z - base.furrow_z
    assert raised.min() >= 0 and np.all(raised <= 0.6 * depth + 1e-12)
    share = raised / (0.6 * depth)
    assert share.max() > 0.5, "no furrow got a patch"
    assert (share < 0.01).mean() > 0.2, "patches, not whole furrows"
    # smooth: one 0.1 m mesh row raises a bottom by at most a fifth of the fill
    assert np.abs(np.diff(raised, axis=0)).max() <= 0.2 * 0.6 * depth.max()
    mean_depth = [np.mean([f["depth"] for f in lay.scene_dict()["furrows"]]) for lay in (base, filled)]
    assert mean_depth[1] < mean_depth[0]


# ---------------------------------------------------------------------- sloped floor
def test_slope_raises_everything_by_tan_slope_times_dy() -> None:
    level = build_greenhouse(SMALL, TINY_CAMERA)
    sloped = build_greenhouse(_case(floor_slope_deg=3.0), TINY_CAMERA)
    _same_plan(level.layout, sloped.layout)
    k = np.tan(np.radians(3.0))
    ref = level.layout.path_centre_y
    a, b = level.mesh.vertices.astype(np.float64), sloped.mesh.vertices.astype(np.float64)
    assert np.array_equal(a[:, :2], b[:, :2])  # ground, path, kerb, walls, poles and leaves: x, y kept
    assert np.allclose(b[:, 2] - a[:, 2], k * (a[:, 1] - ref), atol=1e-5)
    assert np.isclose(sloped.layout.floor_z(ref), 0.0) and np.isclose(sloped.layout.floor_z(ref + 10), 10 * k)
    # the height field seen from above: a downward ray at any (x, y) hits tan(slope) * dy higher
    xy = np.array([[3.0, 1.5], [3.0, 4.0], [5.3, 7.5], [9.1, 9.0]])
    down = np.column_stack([xy, np.full(4, 10.0), np.zeros((4, 2)), -np.ones(4)])
    rays = o3d.core.Tensor(down.astype(np.float32))
    drop = [10.0 - g.renderer.scene.cast_rays(rays)["t_hit"].numpy() for g in (level, sloped)]
    assert np.allclose(drop[1] - drop[0], k * (xy[:, 1] - ref), atol=1e-4)
    scene = sloped.scene_dict()
    assert scene["geometry"]["floor_slope_deg"] == 3.0 and scene["beds"] == level.scene_dict()["beds"]


def test_robot_pose_stands_on_the_sloped_floor() -> None:
    level = build_greenhouse(SMALL, TINY_CAMERA)
    sloped = build_greenhouse(_case(floor_slope_deg=-4.0), TINY_CAMERA)
    y = level.layout.path_centre_y + 0.5
    a, b = level.robot_pose(5.0, y, 90.0), sloped.robot_pose(5.0, y, 90.0)
    s = np.radians(-4.0)
    tilt = np.array([[1, 0, 0], [0, np.cos(s), -np.sin(s)], [0, np.sin(s), np.cos(s)]])
    assert np.allclose(b[:3, :3], tilt @ a[:3, :3])
    floor_point = np.array([5.0, y, sloped.layout.floor_z(y)])
    assert np.allclose(b[:3, 3], floor_point + tilt @ [0, 0, TINY_CAMERA.height_above_ground])


# ---------------------------------------------------------------------- overhanging leaves
def _leaf_cover_of_furrows(greenhouse: object) -> float:
    """Share of the furrow area (beside the beds, pole lines left out) under a leaf, seen from above."""
    layout = greenhouse.layout
    xs = np.arange(layout.inner_x[0] + 0.3, layout.inner_x[1] - 0.3, 0.01)
    ys = np.arange(layout.beds_y[0] + 0.5, layout.beds_y[1] - 0.5, 0.02)
    x, y = (v.ravel() for v in np.meshgrid(xs, ys))
    rays = np.column_stack([x, y, np.full(x.size, 5.0), np.zeros((x.size, 2)), -np.ones(x.size)])
    hit = greenhouse.renderer.scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    prim = hit["primitive_ids"].numpy()
    leaf = np.append(greenhouse.mesh.labels, 0)[np.minimum(prim, len(greenhouse.mesh.labels))] == PLANT
    off_poles = np.all(np.abs(x[:, None] - layout.zone_boundaries) > 0.25, axis=1)
    furrow = (layout.class_at(x, y) == FURROW) & off_poles
    return float(leaf[furrow].mean())


def test_plant_spread_puts_leaves_over_the_furrows_labelled_as_the_ground() -> None:
    usual = build_greenhouse(_case(growth_stage=28), TINY_CAMERA)
    spread = build_greenhouse(_case(growth_stage=28, plant_spread=1.5), TINY_CAMERA)
    assert _leaf_cover_of_furrows(usual) < 0.05 < 0.15 < _leaf_cover_of_furrows(spread)
    # a leaf pixel takes the class of the ground under it: over a furrow, furrow
    pose = spread.robot_pose(4.0, spread.layout.path_centre_y, 90.0)
    t, prim, _ = spread.renderer.cast(pose)
    _, _, labels, exact = spread.render_with_truth(pose)
    hit = prim < spread.renderer.n_triangles
    leaf = np.zeros_like(hit)
    leaf[hit] = spread.mesh.labels[prim[hit]] == PLANT
    K = spread.intrinsics
    v, u = np.divmod(np.flatnonzero(leaf), K.width)
    z = exact.ravel()[leaf]
    world = np.column_stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z]) @ pose[:3, :3].T + pose[:3, 3]
    ground = spread.layout.class_at(world[:, 0], world[:, 1])
    assert np.mean(ground == labels.ravel()[leaf]) > 0.99 and np.any(labels.ravel()[leaf] == FURROW)


# ---------------------------------------------------------------------- survey overrides and the cases
def test_survey_overrides_reach_the_greenhouse(tmp_path: Path) -> None:
    overrides = {"furrow_depth": 0.0, "floor_slope_deg": 2, "growth_stage": 28, "plant_spread": 1.25}
    cfg = SurveyConfig(name="s", seed=3, hall_width=12.0, start_x=1.0, end_x=1.5, fps=2.0, turn_rate=90.0,
                       revisit=0.5, greenhouse=overrides)
    gh = cfg.greenhouse_config()
    got = (gh.seed, gh.hall_width, gh.furrow_depth, gh.floor_slope_deg, gh.growth_stage, gh.plant_spread)
    assert got == (3, 12.0, 0.0, 2.0, 28, 1.25)
    assert SurveyConfig().greenhouse_config() == GreenhouseConfig(seed=0, hall_width=56.0)
    folder = generate_survey(cfg, tmp_path)
    generator = json.loads((folder / "generator.json").read_text())
    assert generator["survey"]["greenhouse"] == overrides
    assert generator["greenhouse"]["floor_slope_deg"] == 2.0 and generator["greenhouse"]["seed"] == 3
    assert json.loads((folder / "scene.json").read_text())["geometry"]["furrow_depth"] == 0.0
    _, poses = read_trajectory(folder / "groundtruth.txt")
    layout = build_layout(gh)
    height = poses[:, 2, 3] - layout.floor_z(poses[:, 1, 3])  # the camera rides on the sloped floor
    assert np.allclose(height, 0.6 / np.cos(np.radians(2.0)), atol=1e-6)  # 0.6 m along the floor's normal
    sheet = cv2.imread(str(cases_contact_sheet(tmp_path, ["s"])))
    assert sheet.shape == (240, 960, 3)


def test_survey_ends_on_its_first_views_again() -> None:
    """The revisit turns back to the first heading and repeats the first ``revisit`` metres pose for
    pose, so that a SLAM system sees its first views again; ``revisit=0`` ends on the way back."""
    from datasets.synthetic import CameraConfig, build_greenhouse
    from datasets.synthetic.survey import survey_poses

    camera = CameraConfig(width=96, height=72)
    cfg = SurveyConfig(seed=3, hall_width=12.0, start_x=1.0, end_x=4.0, fps=2.0, turn_rate=45.0, revisit=1.0)
    gh = build_greenhouse(cfg.greenhouse_config(), camera)
    plain = survey_poses(dataclasses.replace(cfg, revisit=0.0), gh, camera)
    poses = survey_poses(cfg, gh, camera)
    assert np.array_equal(poses[: len(plain)], plain)
    turn = len(np.arange(cfg.out_yaw, 90.0 + 1e-9, 22.5)) - 1  # turn steps towards yaw 90
    tail = poses[len(plain):]
    assert len(tail) == turn + 1 + 4  # back through the turn's headings to yaw -35, x = 1.25 ... 2.0
    assert np.allclose(tail[-5:], plain[:5])  # the first metre again, the same five poses
    with pytest.raises(ConfigError, match=r"^survey\.revisit: must lie in \[0, end_x - start_x = 3\] m"):
        SurveyConfig(start_x=1.0, end_x=4.0, revisit=3.5)


def test_survey_override_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"^greenhouse\.floor_slope_deg: must be in -5\.\.5 degrees"):
        SurveyConfig(greenhouse={"floor_slope_deg": 9.0})
    with pytest.raises(ConfigError, match=r"^survey\.greenhouse\.seed: set survey\.seed instead"):
        SurveyConfig(greenhouse={"seed": 1})
    with pytest.raises(ConfigError, match=r"^survey\.greenhouse\.furrow_deep: not a GreenhouseConfig field"):
        SurveyConfig(greenhouse={"furrow_deep": 0.0})


def test_cases_are_valid_short_surveys_past_a_pole_line(capsys: pytest.CaptureFixture) -> None:
    assert {"flat_beds", "wet_furrows", "overhang", "sloped_floor"} <= set(CASES)
    assert CASE_SURVEY["end_x"] > 8.0 and CASE_SURVEY["hall_width"] <= 20.0
    gh = {name: case_survey(name).greenhouse_config() for name in CASES}
    assert gh["flat_beds"].furrow_depth == 0.0 and gh["sloped_floor"].floor_slope_deg == 3.0
    assert (gh["wet_furrows"].condition, gh["wet_furrows"].furrow_fill) == ("wet", 0.6)
    assert (gh["overhang"].growth_stage, gh["overhang"].plant_spread) == (28, 1.5)
    assert gh["reference"] == GreenhouseConfig(seed=CASE_SURVEY["seed"], hall_width=CASE_SURVEY["hall_width"])
    with pytest.raises(ConfigError, match="unknown case"):
        case_survey("flooded")
    assert main([]) == 2
    assert "usage" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # bad input: one line and exit status 2 (core.cli)
        main(["cases", "/nonexistent", "flooded"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip() == (
        "python -m datasets.synthetic.survey: cases: unknown case 'flooded'; one of "
        f"{tuple(CASES)}")
