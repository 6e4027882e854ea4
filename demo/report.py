"""Build ``report.md`` of a demo run from the files its stages wrote.

Every figure in the report is read from the run's own outputs (``stages.json``, the
trainer's ``summary.json``, evaluate.py's ``comparison.json``, infer_rgbd.py's
``metrics.json`` / ``timings.json``, the planner's ``comparison.json``); a missing file stops
the build with an error naming it.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch

from core.classes import UNKNOWN_COLOUR
from core.gridmap import SemanticGridMap
from core.io import read_json, write_text
from core.machine import machine_line
from demo.pipeline import DemoFolders
from mapping.measure import truth_under_built_map
from planning.evaluate import evaluate_path, waypoints_in_frame
from planning.robot import Robot
from planning.types import Waypoint

# Reference figures of the paper (Table 5, mean relative error of the reconstruction), shown
# beside ours for orientation only.
PAPER_MRE = {"bed_width": "5.28 %", "furrow_width": "7.37 %", "path_width": "< 2 %", "pole_spacing": "< 2 %"}
MEASURES = {"bed_width": "bed width", "furrow_width": "furrow width", "path_width": "paved path width",
            "pole_spacing": "support-pole spacing"}


def _num(value: object, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and value != value):
        return "-"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *["| " + " | ".join(row) + " |" for row in rows], ""]


def _rel(path: Path, root: Path) -> str:
    return os.path.relpath(path, root)


def _budget_sentence(budget: dict | None) -> str:
    """What the training's time budget (``schedule.time_budget_min``) did, or nothing without one."""
    if budget is None:
        return ""
    measured = (f"at {budget['seconds_per_step']:.2f} s per step and "
                f"{budget['seconds_per_validation']:.1f} s per validation")
    minutes = f"{budget['minutes']:g}-minute time budget"
    if budget["iterations"] < budget["max_iters"]:
        return (f" The {minutes} cut the run from {budget['max_iters']} to {budget['iterations']} "
                f"iterations ({measured}), so the model is weaker than the full schedule's.")
    return f" All {budget['max_iters']} iterations fit its {minutes} ({measured})."


def segmentation_section(layout: DemoFolders) -> list[str]:
    """Training summary, the Table-4 style metrics, confusion matrix and overlays."""
    summary = read_json(layout.train / "summary.json")
    comparison = read_json(layout.evaluate / "comparison.json")
    rows = comparison["rows"]
    context = comparison.get("context", {})
    lines = ["## 1. Segmentation (SegFormer-B0, `train.py experiment=quick`)", ""]
    lines.append(
        f"Trained {summary['iterations']} iterations in {summary['wall_time_s'] / 60:.1f} min on "
        f"{summary['device']}; best validation mIoU {summary['best_miou']:.4f} "
        f"at step {summary['best_step']}." + _budget_sentence(summary.get("budget"))
    )
    lines.append("")
    lines.append(f"Test split: {context.get('images', '?')} images of `{context.get('dataset', '?')}`; "
                 f"cost at {context.get('profile_size', '?')} (H, W), batch 1, "
                 f"on {context.get('device', '?')}.")
    lines.append("")
    iou_cols = [c for c in comparison["columns"] if c.startswith("iou_")]
    header = ["model", "params (M)", "GFLOPs", "FPS", "OA", "mIoU", "furrow IoU",
              *[c.removeprefix("iou_").replace("_", " ") + " IoU" for c in iou_cols]]
    table = [[r["model"], _num(r["params_m"], 2), _num(r["gflops"], 1), _num(r["fps"], 2),
              _num(r["overall_accuracy"]), _num(r["miou"]), _num(r["furrow_iou"]),
              *[_num(r[c]) for c in iou_cols]] for r in rows]
    lines += _table(header, table)
    for row in rows:
        folder = layout.evaluate / row["model"]
        for picture, caption in (("confusion_matrix.png", "confusion matrix"),
                                 ("overlays.png", "image / ground truth / prediction")):
            if (folder / picture).is_file():
                lines += [f"![{row['model']} {caption}]({_rel(folder / picture, layout.out)})", ""]
    return lines


def draw_map_vs_truth(built: SemanticGridMap, truth: SemanticGridMap, path: Path) -> None:
    """The built map beside the true raster, on the same axes."""
    x0, x1, y0, y1 = built.extent
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.5), sharex=True, sharey=True)
    for ax, grid, title in ((axes[0], built, "semantic map built by the demo"), (axes[1], truth, "true map")):
        ax.imshow(grid.to_rgb(), extent=grid.extent, interpolation="nearest")
        ax.set_title(title)
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    axes[0].set_xlim(x0, x1)
    axes[0].set_ylim(y0, y1)
    table = built.class_table
    handles = [Patch(color=[c / 255 for c in colour], label=name)
               for name, colour in zip(table.names, table.palette)]
    handles.append(Patch(color=[c / 255 for c in UNKNOWN_COLOUR], label="unknown"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _poses_line(metrics: dict, built: SemanticGridMap) -> str:
    """Which poses and which rasterization the map was built with (ground truth named as such)."""
    meta = built.metadata or {}
    poses = meta.get("poses", "?")
    if poses == "given":
        text = "Poses: the survey's TRUE poses (`poses.source=given`; a user's poses are estimated)"
    else:
        trajectory = metrics.get("trajectory", {})
        text = f"Poses: estimated ({poses})"
        if trajectory.get("ate_rmse_m") is not None:
            text += f", ATE RMSE {trajectory['ate_rmse_m']:.3f} m against the true ones"
        if trajectory.get("rpe_trans_rmse_m_per_frame") is not None:
            text += f", RPE {1000 * trajectory['rpe_trans_rmse_m_per_frame']:.1f} mm per frame"
        skipped = metrics.get("skipped", {}).get("no_pose")
        if skipped is not None:
            text += (f"; {metrics['frames_tracked']} of {metrics['frames_tracked'] + skipped} frames with a "
                     "pose")
    geometry = "on" if meta.get("raster_geometry") else "off"
    text = f"{text}; furrows and poles from geometry (`raster.geometry`) {geometry}."
    tracking = metrics.get("tracking", {})
    if tracking.get("attempts", 1) > 1:  # mapping.pipeline.track_and_fuse
        text += (f" Tracked {tracking['attempts']} times: a run before the kept one closed no loop "
                 "(`poses.orbslam_retries`).")
    if tracking.get("excursions_repaired"):  # mapping.orbslam.repair_excursions
        text += (f" {tracking['excursions_repaired']} frame(s) that ORB-SLAM3's final trajectory placed off "
                 "the drive and back were interpolated between their neighbours.")
    alignment = metrics.get("alignment", {})
    if alignment.get("path_plane_laid_flat"):  # mapping.pipeline.reference_path_plane
        text += (f" The paved path's median plane tilted {alignment['path_plane_tilt_deg']:.2f} deg against "
                 "the ground, taken for a pose error: keyframes were levelled flat "
                 "(`align.level_max_path_tilt_deg`).")
    headings = alignment.get("headings") or {}
    if headings.get("keyframes_turned"):  # mapping.pipeline.level_headings
        text += (f" Headings levelled on the beds: {headings['keyframes_turned']} keyframes turned, at most "
                 f"{headings['largest_turn_deg']:.2f} deg (`align.level_headings`).")
    revisit = tracking.get("unclosed_revisit")
    if revisit:  # mapping.odometry.unclosed_revisit: the likeliest cause of a warped map
        first, again = revisit["frames"]
        gap, travelled = revisit["distance_m"], revisit["travelled_m"]
        text += (f" **No loop was closed**, although the drive came back to frame {first}'s place at frame "
                 f"{again} ({gap:.2f} m apart, {travelled:.0f} m driven between): the map may be warped "
                 "between them; a rerun may close it (docs/mapping.md, \"ORB-SLAM3 poses\": a return "
                 "without a loop).")
    return text


def _quality_row(label: str, metrics: dict, names: list[str]) -> list[str]:
    quality = metrics["map"]
    furrow = metrics.get("measurements", {}).get("errors", {}).get("furrow_width", {}).get("mre")
    return [label, _num(quality["overall_accuracy"]), _num(quality["miou"]),
            *[_num(quality["per_class"][n]["iou"]) for n in names],
            "-" if furrow is None else _num(100 * furrow, 2) + " %"]


def map_section(layout: DemoFolders, failed: dict[str, str] | None = None) -> list[str]:
    """Map quality against the true raster and the section-3.2 measurements (Tables 5 and 7); the
    same survey mapped on its true poses, when the demo made that map, as a reference row."""
    failed = failed or {}
    metrics = read_json(layout.map / "metrics.json")
    built = SemanticGridMap.load(layout.map / "grid_map.yaml")
    truth = SemanticGridMap.load(layout.sequence / "gt_map.yaml")
    picture = layout.out / "map_vs_truth.png"
    draw_map_vs_truth(built, truth, picture)
    quality = metrics["map"]
    lines = ["## 2. Semantic map of an unseen greenhouse (robot bundle on ONNX Runtime)", "",
             f"{metrics['keyframes']} keyframes of {metrics['frames_tracked']} frames, "
             f"{metrics['points_kept']:,} points kept; {quality['observed_area_m2']:.0f} m² observed. "
             f"{_poses_line(metrics, built)}", "",
             f"![semantic map beside the true map]({_rel(picture, layout.out)})", ""]
    names = list(quality["per_class"])
    poses = layout.poses
    rows = [_quality_row("this map" if poses == "given" else f"this map ({poses} poses)", metrics, names)]
    reference = layout.reference_map / "metrics.json"
    if poses != "given" and reference.is_file():
        rows.append(_quality_row("the same survey on TRUE poses (reference)", read_json(reference), names))
    lines += _table(["map vs truth (cells observed)", "cell accuracy", "mIoU",
                     *[f"{n.replace('_', ' ')} IoU" for n in names], "furrow width MRE"], rows)
    if "map_reference" in failed:
        lines += [f"**The reference map on true poses failed**: {failed['map_reference']}", ""]
    errors = metrics["measurements"]["errors"]

    def percent(error: dict, key: str, digits: int) -> str:
        # a dimension measured 0 times (no bed or furrow found on the map) has no error
        return _num(100 * error[key], digits) if error.get("count") else "-"

    rows = [[label, str(errors[key]["count"]), percent(errors[key], "mae", 1),
             percent(errors[key], "mre", 2) + (" %" if errors[key].get("count") else ""), PAPER_MRE[key]]
            for key, label in MEASURES.items() if key in errors]
    lines += ["Measured on this map, against the twin's `scene.json` (as the paper's Tables 5 and 7):", ""]
    lines += _table(["dimension", "measurements", "MAE (cm)", "MRE", "paper's MRE"], rows)
    return lines


def _planner_rows(comparison: dict) -> list[list[str]]:
    return [[name, m["status"], f"{m['legs_ok']}/{m['legs']}", _num(1000 * m["time_s"], 1),
             _num(m["length_m"], 2), str(m["turns"]), str(m["violations"]),
             str(m.get("turn_violations", "-"))]
            for name, m in comparison.items()]


def _plan_setting(plan: dict) -> list[str]:
    """The robot the planner used and how far the map's beds reach (a built map ends where the
    survey saw, so its legs are shorter than on the true map)."""
    robot, beds = plan.get("robot"), ((plan.get("layout") or {}).get("beds") or [])
    if not robot:
        return []
    line = (f"Robot {_num(robot['length_m'], 2)} x {_num(robot['width_m'], 2)} m with "
            f"{_num(robot['track_width_m'], 2)} m tracks ({robot.get('note', 'width given')})")
    if beds:
        line += (f"; the map's beds reach y = {_num(float(np.median([b['y_max'] for b in beds])), 2)} m "
                 "(median), where the legs working a bed end")
    cleanup = plan.get("cleanup") or {}
    edits = (("seam_cells_filled", "unknown seams filled"),
             ("path_speck_cells_removed", "path-edge specks removed"),
             ("furrow_row_cells_fitted", "furrow rows fitted"),
             ("furrow_break_cells_closed", "furrow breaks closed"),
             ("path_cells_padded", "path in front of the beds padded as bed"),
             ("pole_cells_padded", "ground around poles padded as background"))
    extra = [f"{cleanup[k]} cells of {what}" for k, what in edits if cleanup.get(k)]
    listed = ", ".join(extra[:-1]) + f" and {extra[-1]}" if len(extra) > 1 else "".join(extra)
    fallback = [leg["name"] for leg in plan.get("legs", []) if leg.get("on_fallback")]
    if fallback:
        line += (f"; {len(fallback)} legs ({', '.join(fallback)}) were planned on the cleanup's fallback "
                 "map (furrow rows fitted, breaks closed), the cleaned map not letting the robot work "
                 "their beds")
    return [line + (f"; the cleanup stage edited the map: {listed} (drawn on the plan)"
                    if extra else "") + ".", ""]


def _plan_lines(folder: Path, stage: str, layout: DemoFolders, failed: dict[str, str]) -> list[str]:
    lines = [f"**The planning stage failed**: {failed[stage]}", ""] if stage in failed else []
    if not (folder / "plan.json").is_file():  # failed before planning: nothing more to show
        return lines
    header = ["planner", "status", "legs ok", "search time (ms)", "length (m)", "turns", "violations",
              "turn violations"]
    plan = read_json(folder / "plan.json")
    metrics = plan["metrics"]
    if metrics.get("reason"):
        lines += [f"SC-A* status: **{metrics['status']}**: {metrics['reason']}", ""]
    lines += _plan_setting(plan)
    lines += [f"![planned path on {stage}]({_rel(folder / 'plan.png', layout.out)})", ""]
    return lines + _table(header, _planner_rows(read_json(folder / "comparison.json")))


def _judged_on_truth(map_dir: Path, plan_dir: Path) -> list[str]:
    """Every planner's path on the built map checked cell by cell on the true map: the crop it
    would crush. Each path is carried into the twin's true raster, in its own frame and cells
    (mapping.measure.truth_under_built_map)."""
    under = truth_under_built_map(map_dir)
    comparison = plan_dir / "comparison.json"
    if under is None or not comparison.is_file():
        return []
    truth, truth_from_map = under
    rows, crushing = [], []
    for k, name in enumerate(read_json(comparison)):
        plan = read_json(plan_dir / "plan.json" if k == 0 else plan_dir / name / "plan.json")
        r = plan["robot"]
        robot = Robot(r["length_m"], r["width_m"], r["track_width_m"])
        m = evaluate_path(truth, robot, waypoints_in_frame(_waypoints(plan["waypoints"]), truth_from_map))
        rows.append([name, str(m["violations"]), str(m["turn_violations"])])
        if k == 0:  # SC-A*: which of its legs crush crop, so that a reader can find them on plan.png
            crushing = _crushing_legs(truth, truth_from_map, robot, plan)
    legs = ", ".join(f"{leg} ({n} cell{'' if n == 1 else 's'})" for leg, n in crushing) or "none"
    return ["The same paths checked on the twin's true map, in its own frame and cells (with estimated "
            "poses, the fit of the trajectory to the true one carries them there: the true poses place "
            "the truth only): the crop each would crush.", "",
            *_table(["planner", "violations on the true map", "turn violations on the true map"], rows), "",
            f"SC-A*'s legs that crush crop on the true map (violations and turn violations): {legs}.", ""]


def _waypoints(items: list[dict]) -> list[Waypoint]:
    """``plan.json``'s waypoints as ``Waypoint``s."""
    return [Waypoint(w["x"], w["y"], w["heading"], w["action"]) for w in items]


def _crushing_legs(
    truth: SemanticGridMap, truth_from_map: np.ndarray, robot: Robot, plan: dict
) -> list[tuple[str, int]]:
    """``(leg name, cells)`` for each leg of ``plan`` whose waypoints, carried onto ``truth`` by
    ``truth_from_map``, break Theta there."""
    out = []
    for k, leg in enumerate(plan.get("legs", [])):
        waypoints = _waypoints([w for w in plan["waypoints"] if w.get("leg") == k])
        on_truth = waypoints_in_frame(waypoints, truth_from_map)
        m = evaluate_path(truth, robot, on_truth) if waypoints else {"violations": 0, "turn_violations": 0}
        if m["violations"] + m["turn_violations"]:
            out.append((leg["name"], m["violations"] + m["turn_violations"]))
    return out


def planning_section(layout: DemoFolders, failed: dict[str, str]) -> list[str]:
    """SC-A* on the built map with the baselines (Table 6), those paths judged on the true map,
    and the same task planned on the true map."""
    lines = ["## 3. The paper's task (entrance, bed 5, bed 15, exit) planned on the built map", ""]
    lines += _plan_lines(layout.plan, "plan", layout, failed)
    if "plan" not in failed:
        lines += _judged_on_truth(layout.map, layout.plan)
    lines += ["The same task on the twin's true map:", ""]
    return lines + _plan_lines(layout.plan_truth, "plan_on_truth", layout, failed)


def timings_section(layout: DemoFolders, failed: dict[str, str]) -> list[str]:
    """Per-stage costs as the paper's Table 8, and the wall time of every demo stage."""
    timings = read_json(layout.map / "timings.json")
    conversion = sum(timings.get(k, 0.0) for k in ("outliers", "align", "raster"))
    rows = [
        ["segmentation per keyframe (ONNX Runtime)", _num(timings["semantics_ms_per_keyframe"], 1) + " ms"],
        ["back-projection + fusion per keyframe", _num(timings["fusion_ms_per_keyframe"], 1) + " ms"],
        ["map conversion (noise filter, ground alignment, rasterization)", _num(conversion, 2) + " s"],
        ["  of which rasterization", _num(timings["raster"], 2) + " s"],
    ]
    plans = ((layout.plan, "plan", "built map"), (layout.plan_truth, "plan_on_truth", "true map"))
    for folder, stage, where in plans:
        if stage not in failed:
            plan = read_json(folder / "plan.json")["metrics"]
            rows += [[f"planning ({where}): constraint precompute", _num(plan.get("precompute_s"), 2) + " s"],
                     [f"planning ({where}): SC-A* search, all legs", _num(1000 * plan["time_s"], 1) + " ms"]]
    seconds = read_json(layout.stages)["seconds"]
    lines = ["## 4. Timings (as the paper's Table 8)", ""]
    lines += _table(["stage", "time"], rows)
    lines += _table(["demo stage", "wall time (s)"], [[k, _num(v, 1)] for k, v in seconds.items()]
                    + [["total", _num(sum(seconds.values()), 1)]])
    return lines


def build_report(layout: DemoFolders, failed: dict[str, str] | None = None) -> Path:
    """Write ``report.md`` (and its map picture) into the demo folder; returns its path.

    ``failed`` maps the stages that failed to their error, which the report shows in place of
    their results.
    """
    failed = failed or {}
    lines = ["# Demo report: greenhouse semantic mapping and SC-A* planning", "",
             f"Run {time.strftime('%Y-%m-%d %H:%M %Z')} on {machine_line()}. Every figure below is read "
             "from this run's own output files in this folder.", ""]
    if layout.recording.is_file():
        lines += [f"Live view of the map and plan stages: `rerun {layout.recording}` "
                  f"({layout.recording.stat().st_size / 1e6:.1f} MB; docs/mapping.md, \"Live view\").", ""]
    lines += segmentation_section(layout) + map_section(layout, failed)
    lines += planning_section(layout, failed)
    lines += timings_section(layout, failed)
    path = layout.out / "report.md"
    write_text(path, "\n".join(lines))
    return path

