"""The demo report is built from a run's own files: every section, every number from them."""

import numpy as np
import pytest

from core.classes import GREENHOUSE
from core.gridmap import SemanticGridMap
from core.io import read_json, write_json
from demo.config import DemoConfig
from demo.pipeline import DemoFolders, stage_commands
from demo.report import _poses_line, build_report


def _planner(time_s, length, turns, violations):
    return {"status": "ok", "legs": 5, "legs_ok": 5, "time_s": time_s, "length_m": length, "turns": turns,
            "violations": violations, "turn_violations": 0, "precompute_s": 0.75, "reason": ""}


@pytest.fixture
def tiny_run(tmp_path) -> DemoFolders:
    layout = DemoFolders(tmp_path / "demo", tmp_path / "data")
    write_json(layout.train / "summary.json", {"iterations": 123, "wall_time_s": 456.0, "device": "cpu",
                                               "best_miou": 0.8765, "best_step": 100})
    write_json(layout.evaluate / "comparison.json", {
        "columns": ["model", "params_m", "gflops", "fps", "overall_accuracy", "miou", "furrow_iou",
                    "iou_background", "iou_planting_bed", "iou_furrow", "iou_paved_path"],
        "rows": [{"model": "segformer_b0", "params_m": 3.715, "gflops": 8.4, "fps": 7.25,
                  "overall_accuracy": 0.9512, "miou": 0.8911, "furrow_iou": 0.7777, "iou_background": 0.9,
                  "iou_planting_bed": 0.93, "iou_furrow": 0.7777, "iou_paved_path": 0.99}],
        "context": {"images": 24, "dataset": "data/x", "profile_size": [480, 640], "device": "cpu"},
    })
    classes = np.zeros((40, 60), np.int8)
    classes[:10] = 3
    classes[10:, ::4] = 2
    classes[10:, 1::4] = 1
    SemanticGridMap(classes, 0.05).save(layout.map / "grid_map.yaml")
    SemanticGridMap(classes, 0.05).save(layout.sequence / "gt_map.yaml")
    per_class = {n: {"iou": v} for n, v in
                 [("background", 0.91), ("planting_bed", 0.97), ("furrow", 0.8642), ("paved_path", 0.98)]}
    write_json(layout.map / "metrics.json", {
        "keyframes": 250, "frames_tracked": 491, "points_kept": 1234567,
        "map": {"overall_accuracy": 0.9713, "miou": 0.9321, "observed_area_m2": 182.0,
                "per_class": per_class},
        "measurements": {"errors": {
            "bed_width": {"count": 33, "mae": 0.0123, "mre": 0.0345},
            "furrow_width": {"count": 36, "mae": 0.0111, "mre": 0.0456},
            "path_width": {"count": 1, "mae": 0.01, "mre": 0.0055},
            "pole_spacing": {"count": 1, "mae": 0.05, "mre": 0.0123}}},
    })
    write_json(layout.map / "timings.json", {"semantics_ms_per_keyframe": 61.5,
                                             "fusion_ms_per_keyframe": 12.3,
                                             "outliers": 1.0, "align": 2.0, "raster": 0.25})
    for folder, sc_time, bed_end in ((layout.plan, 0.0421, 7.05), (layout.plan_truth, 0.0333, 32.6)):
        write_json(folder / "plan.json", {
            "metrics": _planner(sc_time, 71.25, 9, 0),
            "robot": {"length_m": 0.8, "width_m": 1.4, "track_width_m": 0.1,
                      "note": "width given (robot.width_m)"},
            "layout": {"beds": [{"y_max": bed_end}, {"y_max": bed_end + 0.1}, {"y_max": bed_end - 0.1}]},
            "cleanup": None if bed_end > 10 else {"seam_cells_filled": 556, "furrow_break_cells_closed": 587,
                                                             "path_cells_padded": 12},
            "legs": [{"name": "bed 5: up to the far end", "on_fallback": bed_end < 10},
                     {"name": "bed 5: back to the path", "on_fallback": bed_end < 10},
                     {"name": "to the exit", "on_fallback": False}],
        })
        write_json(folder / "comparison.json", {"sc_astar": _planner(sc_time, 71.25, 9, 0),
                                                "astar": _planner(0.0101, 60.5, 30, 17)})
    write_json(layout.stages, {"seconds": {"data": 10.0, "train": 300.0, "map": 90.0}, "failed": {}})
    return layout


def test_report_has_every_section_and_the_run_numbers(tiny_run):
    text = build_report(tiny_run).read_text()
    for heading in ("## 1. Segmentation", "## 2. Semantic map", "## 3. The paper's task", "## 4. Timings"):
        assert heading in text
    # segmentation, from summary.json and comparison.json
    assert "123 iterations" in text and "0.8765" in text
    assert "| segformer_b0 | 3.71 | 8.4 | 7.25 | 0.951 | 0.891 | 0.778 |" in text
    # map quality and measurements, from metrics.json
    assert "| this map | 0.971 | 0.932 |" in text and "0.864" in text
    assert "| bed width | 33 | 1.2 | 3.45 % |" in text
    assert "| furrow width | 36 | 1.1 | 4.56 % |" in text
    # planning, both maps, from comparison.json
    assert "| sc_astar | ok | 5/5 | 42.1 | 71.25 | 9 | 0 |" in text
    assert "| sc_astar | ok | 5/5 | 33.3 | 71.25 | 9 | 0 |" in text
    assert "| astar | ok | 5/5 | 10.1 | 60.50 | 30 | 17 |" in text
    # the robot and the map's bed ends, from plan.json
    assert ("Robot 0.80 x 1.40 m with 0.10 m tracks (width given (robot.width_m)); the map's beds reach "
            "y = 7.05 m (median), where the "
            "legs working a bed end; 2 legs (bed 5: up to the far end, bed 5: back to the path) were "
            "planned on the cleanup's fallback map (furrow rows fitted, breaks closed), the cleaned map not "
            "letting the robot work "
            "their beds; "
            "the cleanup stage edited the map: 556 cells of unknown seams filled, "
            "587 cells of furrow breaks closed and 12 cells of path in front of the beds padded as bed "
            "(drawn on the plan).") in text
    assert "the map's beds reach y = 32.60 m (median), where the legs working a bed end." in text
    # timings, from timings.json, plan.json and stages.json
    assert "| segmentation per keyframe (ONNX Runtime) | 61.5 ms |" in text
    assert "| map conversion (noise filter, ground alignment, rasterization) | 3.25 s |" in text
    assert "| total | 400.0 |" in text
    assert (tiny_run.out / "map_vs_truth.png").stat().st_size > 0


def test_failed_planning_stage_is_shown_with_its_reason(tiny_run):
    for name in ("plan.json", "comparison.json"):
        (tiny_run.plan / name).unlink()
    reason = "stage 'plan' failed (exit 1): python -m planning: bed 5 not found; the map shows beds 1..2"
    text = build_report(tiny_run, {"plan": reason}).read_text()
    assert f"**The planning stage failed**: {reason}" in text
    assert "| sc_astar | ok | 5/5 | 33.3 | 71.25 | 9 | 0 |" in text  # the true-map plan still shown


def test_plan_left_undone_is_shown_with_its_partial_path(tiny_run):
    partial = {**_planner(0.0058, 14.04, 2, 0), "status": "goal_invalid", "legs_ok": 2, "legs": 4,
               "reason": "bed 15: goal invalid: the robot can drive only to y = 2.53 m"}
    write_json(tiny_run.plan / "plan.json", {"metrics": partial})
    write_json(tiny_run.plan / "comparison.json", {"sc_astar": partial})
    reason = "stage 'plan' failed (exit 1): python -m planning: sc_astar completed 2 of 4 legs"
    text = build_report(tiny_run, {"plan": reason}).read_text()
    assert f"**The planning stage failed**: {reason}" in text
    assert "SC-A* status: **goal_invalid**: bed 15: goal invalid" in text
    assert "| sc_astar | goal_invalid | 2/4 | 5.8 | 14.04 | 2 | 0 |" in text


def test_missing_stage_output_names_the_file(tiny_run):
    (tiny_run.map / "metrics.json").unlink()
    with pytest.raises(FileNotFoundError, match="metrics.json"):
        build_report(tiny_run)


def test_stage_commands_point_every_stage_into_the_demo_folder(tmp_path):
    layout = DemoFolders(tmp_path / "out", tmp_path / "data", "odometry")
    commands = stage_commands(DemoConfig(poses="odometry"), layout)
    assert list(commands) == ["train", "evaluate", "export", "map", "map_reference", "cleanup", "plan",
                              "plan_on_truth"]
    assert f"semantics.bundle={layout.bundle}" in commands["map"]
    assert "poses.source=odometry" in commands["map"] and "poses.source=given" in commands["map_reference"]
    assert layout.map.name == "demo_survey_odometry" and layout.reference_map.name == "demo_survey_given"
    assert f"map={layout.map / 'grid_map.yaml'}" in commands["cleanup"]  # the estimated map is cleaned
    assert f"map={layout.cleaned / 'grid_map.yaml'}" in commands["plan"]  # and planned on
    for name, command in commands.items():
        assert any(str(layout.out) in part for part in command), name
    no_reference = stage_commands(DemoConfig(poses="odometry", reference_map=False), layout)
    assert "map_reference" not in no_reference
    truth = DemoFolders(tmp_path / "out", tmp_path / "data", "given")
    given = stage_commands(DemoConfig(poses="given"), truth)
    assert "poses.source=given" in given["map"] and "map_reference" not in given
    # the live view: the built map and the plan on it, each into its own folder (merged after the run)
    assert [name for name, command in commands.items() if "viewer=rerun" in command] == ["map", "plan"]
    assert not any("viewer=rerun" in c for c in stage_commands(DemoConfig(live_view=False), layout).values())


def test_orbslam3_poses_come_with_a_vocabulary_from_other_greenhouses(tmp_path):
    pytest.importorskip("pyorbslam3")
    layout = DemoFolders(tmp_path / "out", tmp_path / "data", "orbslam3")
    commands = stage_commands(DemoConfig(), layout)
    assert str(layout.data / "segmentation" / "images") in commands["vocabulary"]
    assert f"poses.vocabulary={layout.vocabulary}" in commands["map"]
    assert list(commands).index("vocabulary") < list(commands).index("map")


def test_estimated_pose_map_with_the_true_pose_map_as_reference_row(tiny_run):
    """The map on estimated poses is the one reported, measured and planned on: ATE and RPE named,
    the true-pose map only a reference row; a failed reference map is shown with its reason."""
    layout = DemoFolders(tiny_run.out, tiny_run.data, "orbslam3")
    classes = SemanticGridMap.load(tiny_run.map / "grid_map.yaml").classes
    SemanticGridMap(classes, 0.05, metadata={"poses": "orbslam3"}).save(layout.map / "grid_map.yaml")
    SemanticGridMap(classes, 0.05, metadata={"poses": "given"}).save(layout.reference_map / "grid_map.yaml")
    reference = read_json(tiny_run.map / "metrics.json")
    write_json(layout.reference_map / "metrics.json", reference)
    metrics = {**reference, "map": {**reference["map"], "miou": 0.6414}}
    metrics["trajectory"] = {"ate_rmse_m": 0.3012, "rpe_trans_rmse_m_per_frame": 0.0025}
    metrics["skipped"] = {"no_pose": 9}
    write_json(layout.map / "metrics.json", metrics)
    write_json(layout.map / "timings.json", read_json(tiny_run.map / "timings.json"))
    text = build_report(layout).read_text()
    section = text[text.index("## 2."):text.index("## 3.")]
    assert "estimated (orbslam3), ATE RMSE 0.301 m" in section and "RPE 2.5 mm per frame" in section
    assert "491 of 500 frames with a pose" in section
    assert "| this map (orbslam3 poses) | 0.971 | 0.641 |" in section
    assert "| the same survey on TRUE poses (reference) | 0.971 | 0.932 |" in section
    assert "| furrow width | 36 | 1.1 | 4.56 % |" in section  # measured on the estimated map
    (layout.reference_map / "metrics.json").unlink()
    failed = {"map_reference": "stage 'map_reference' failed (exit 2): no trajectory"}
    section = build_report(layout, failed).read_text()
    assert "TRUE poses (reference)" not in section.split("## 3.")[0].split("failed")[0]
    assert "**The reference map on true poses failed**: stage 'map_reference' failed" in section


def test_demo_config_rejects_a_hall_too_small_for_bed_15():
    from core.config import ConfigError

    with pytest.raises(ConfigError, match="survey_hall_width"):
        DemoConfig(survey_hall_width=12.0)


@pytest.mark.parametrize("shift", [0.0, 0.2])
def test_paths_on_the_built_map_are_judged_on_the_true_map(tiny_run, shift):
    from core.gridmap import SemanticGridMap
    from demo.report import planning_section

    layout = tiny_run
    built = SemanticGridMap.load(layout.map / "grid_map.yaml")
    # the truth holds a bed where the built map says furrow, at column 20 (x = 1.025 m)
    truth = built.classes.copy()
    truth[10:, 20] = 1
    SemanticGridMap(truth, built.resolution).save(layout.sequence / "gt_map.yaml")
    named = SemanticGridMap(built.classes, built.resolution, metadata={"sequence": str(layout.sequence)})
    named.save(layout.map / "grid_map.yaml")  # infer_rgbd.py names the sequence a map was built from
    # given poses; the map frame ``shift`` metres behind the world's along x: a path is carried
    # into the truth's frame before it is judged there
    map_from_input = np.eye(4)
    map_from_input[0, 3] = -shift
    write_json(layout.map / "alignment.json", {"map_from_input": map_from_input.tolist()})
    heading = np.pi / 2
    along_20 = [{"x": 1.025 - shift, "y": 0.5 + 0.05 * k, "heading": heading, "action": "forward", "leg": 0}
                for k in range(10)]
    along_24 = [dict(w, x=1.225 - shift) for w in along_20]  # another furrow column, bed-free in the truth
    point_robot = {"length_m": 0.0, "width_m": 0.0, "track_width_m": 0.0}
    for folder, waypoints in ((layout.plan, along_20), (layout.plan / "astar", along_24)):
        plan = read_json(layout.plan / "plan.json")
        write_json(folder / "plan.json", {**plan, "waypoints": waypoints, "robot": point_robot})
    text = "\n".join(planning_section(layout, {}))
    # a point robot on column 20: every state lies on the true bed; on column 24 none does
    assert "| sc_astar | 10 | 0 |" in text and "| astar | 0 | 0 |" in text
    assert "violations on the true map" in text
    first = read_json(layout.plan / "plan.json")["legs"][0]["name"]
    assert f"on the true map (violations and turn violations): {first} (10 cells)." in text


def test_the_map_section_names_its_poses_and_geometry() -> None:
    def grid(meta: dict) -> SemanticGridMap:
        return SemanticGridMap(np.zeros((2, 2), np.int8), 0.05, (0.0, 0.0), GREENHOUSE, meta)

    given = _poses_line({}, grid({"poses": "given", "raster_geometry": True}))
    assert "TRUE poses" in given and "`raster.geometry`) on" in given
    estimated = _poses_line({"trajectory": {"ate_rmse_m": 0.1234}}, grid({"poses": "orbslam3"}))
    assert "estimated (orbslam3)" in estimated and "0.123 m" in estimated and ") off" in estimated
    assert "loop" not in estimated
    revisit = {"frames": [261, 701], "distance_m": 0.941, "travelled_m": 20.0}
    unclosed = _poses_line({"tracking": {"unclosed_revisit": revisit}}, grid({"poses": "orbslam3"}))
    assert ("**No loop was closed**, although the drive came back to frame 261's place at frame 701 "
            "(0.94 m apart, 20 m driven between)") in unclosed
    assert "Tracked" not in unclosed
    assert "laid flat" not in unclosed and "levelled flat" not in unclosed
    tilted = {"alignment": {"path_plane_tilt_deg": 1.388, "path_plane_laid_flat": True}}
    flat = _poses_line(tilted, grid({"poses": "orbslam3"}))
    assert "median plane tilted 1.39 deg against the ground, taken for a pose error" in flat
    level = {"alignment": {"path_plane_tilt_deg": 0.3, "path_plane_laid_flat": False}}
    assert "tilted" not in _poses_line(level, grid({"poses": "orbslam3"}))
    assert "Headings" not in _poses_line(level, grid({"poses": "orbslam3"}))
    turned = {"alignment": {"headings": {"keyframes_turned": 160, "largest_turn_deg": 1.151}}}
    assert "Headings levelled on the beds: 160 keyframes turned, at most 1.15 deg" in _poses_line(
        turned, grid({"poses": "orbslam3"}))
    retried = _poses_line({"tracking": {"attempts": 2}}, grid({"poses": "orbslam3"}))
    assert "Tracked 2 times: a run before the kept one closed no loop" in retried and "No loop" not in retried
    assert "interpolated" not in retried
    repaired = _poses_line({"tracking": {"excursions_repaired": 1}}, grid({"poses": "orbslam3"}))
    assert "1 frame(s) that ORB-SLAM3's final trajectory placed off the drive and back" in repaired


def test_the_report_points_to_the_live_view_when_there_is_one(tiny_run):
    assert "rerun " not in build_report(tiny_run).read_text()
    tiny_run.recording.write_bytes(b"0" * 2_000_000)
    assert f"Live view of the map and plan stages: `rerun {tiny_run.recording}` (2.0 MB" in (
        build_report(tiny_run).read_text()
    )


def test_report_says_what_the_training_time_budget_did(tiny_run):
    summary = tiny_run.train / "summary.json"
    budget = {"minutes": 15, "iterations": 450, "max_iters": 1600, "decided_at_step": 20,
              "seconds_per_step": 1.93, "seconds_per_validation": 21.4}
    write_json(summary, read_json(summary) | {"budget": budget})
    assert ("The 15-minute time budget cut the run from 1600 to 450 iterations (at 1.93 s per step and "
            "21.4 s per validation)") in build_report(tiny_run).read_text()
    write_json(summary, read_json(summary) | {"budget": budget | {"iterations": 1600}})
    assert "All 1600 iterations fit its 15-minute time budget" in build_report(tiny_run).read_text()
