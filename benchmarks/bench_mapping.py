"""Mapping benchmark (issue 5): fusion speed, greenhouse-to-grid conversion, odometry accuracy.

    python -m benchmarks.bench_mapping

1. Back-projection + fusion per 640x480 frame (every pixel, semantics from labels) against the
   paper's way on the same frames: Open3D ``create_from_rgbd_image`` per frame for the colour
   and the semantic cloud, concatenated into the global clouds.
2. A whole greenhouse (1200 keyframes over a 56 m hall) converted to a 0.05 m grid by (a) mean
   256-d features + SegFormer-style classifier, (b) running score sums, (c) point-by-point
   majority statistics, on one synthetic cloud (classes from the twin's true raster).
3. The built-in odometry on the real frames in ../shared/data (7-Scenes with its poses,
   Redwood with its trajectory.log): ATE and RPE.
4. Map accuracy and section-3.2 measurements of the last ``infer_rgbd.py`` runs on the
   synthetic survey (given poses and odometry), read from outputs/infer_rgbd/.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from benchmarks.common import SHARED, print_goal_rows, write_result
from core.io import read_json
from core.machine import time_call
from mapping.cloud import SemanticCloud
from mapping.geometry import backproject
from mapping.odometry import RGBDOdometry, trajectory_errors
from mapping.raster import GridSpec, rasterize_features, rasterize_majority, rasterize_scores
from mapping.readers import Frame, open_sequence
from mapping.semantics import LabelSource


def survey_frames(n: int) -> tuple[list[Frame], object]:
    """``n`` rendered 640x480 frames of the survey drive (beds in view), without touching disk."""
    from datasets.synthetic import CameraConfig, GreenhouseConfig, build_greenhouse
    from datasets.synthetic.survey import SurveyConfig, survey_poses

    camera = CameraConfig()
    greenhouse = build_greenhouse(GreenhouseConfig(), camera)
    poses = survey_poses(SurveyConfig(), greenhouse, camera)
    poses = poses[len(poses) - 1 - np.arange(n) * 2]  # the return leg, looking at the beds
    frames = []
    for k, T in enumerate(poses):
        rgb, depth, labels = greenhouse.render(T)
        frames.append(Frame(k, k / 10, rgb, depth, f"{k}", labels, T))
    return frames, greenhouse.intrinsics


def bench_fusion(frames: list[Frame], K) -> dict:
    import open3d as o3d

    source = LabelSource()
    semantics = [source.predict(f) for f in frames]
    backproject(frames[0].depth, K, frames[0].pose)  # compile the kernel outside the timing
    cloud = SemanticCloud()
    start = time.perf_counter()
    for f, sem in zip(frames, semantics):
        cloud.add_frame(backproject(f.depth, K, f.pose, 1, 0.3, 8.0), f.rgb, sem, f.index)
    ours = (time.perf_counter() - start) / len(frames)

    camera = o3d.camera.PinholeCameraIntrinsic(K.width, K.height, K.fx, K.fy, K.cx, K.cy)
    palette = [np.ascontiguousarray(source.class_table.colorize(f.labels)) for f in frames]
    colour_map, semantic_map = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
    per_frame = []
    for f, sem_rgb in zip(frames, palette):
        t0 = time.perf_counter()
        for image, target in ((f.rgb, colour_map), (sem_rgb, semantic_map)):
            rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
                o3d.geometry.Image(np.ascontiguousarray(image)),
                o3d.geometry.Image(f.depth),
                depth_scale=1.0,
                depth_trunc=8.0,
                convert_rgb_to_intensity=False,
            )
            target += o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, camera, np.linalg.inv(f.pose))
        per_frame.append(time.perf_counter() - t0)
    paper = float(np.mean(per_frame))
    return {
        "ours_ms": 1000 * ours,
        "paper_ms": 1000 * paper,
        "paper_last_ms": 1000 * float(np.mean(per_frame[-5:])),
        "points_per_frame": len(cloud) / len(frames),
        "paper_points": len(colour_map.points),
    }


def greenhouse_cloud(keyframes: int = 1200, per_keyframe: int = 2000, C: int = 256, seed: int = 0):
    """Chunks of a synthetic greenhouse cloud: positions over the true raster of a 56 m hall,
    classes from it, 256-d float16 features = class prototype + noise, and the classifier."""
    from datasets.synthetic import GreenhouseConfig, build_greenhouse

    truth = build_greenhouse(GreenhouseConfig()).true_raster(0.05)
    rng = np.random.default_rng(seed)
    K = len(truth.class_table)
    prototypes = rng.normal(size=(K, C)).astype(np.float32)
    W, b = prototypes / C, np.zeros(K, np.float32)
    x0, x1, y0, y1 = truth.extent
    chunks = []
    for k in range(keyframes):  # a drive along the path, each keyframe seeing a 6 m x 30 m swath
        cx = x0 + (x1 - x0) * k / keyframes
        pts = np.column_stack(
            [
                rng.uniform(cx - 3, cx + 3, per_keyframe),
                rng.uniform(y0, y1, per_keyframe),
                rng.normal(0, 0.1, per_keyframe),
            ]
        ).astype(np.float32)
        iy, ix = truth.world_to_cell(pts[:, 0], pts[:, 1])
        iy, ix = np.clip(iy, 0, truth.shape[0] - 1), np.clip(ix, 0, truth.shape[1] - 1)
        cls = np.maximum(truth.classes[iy, ix], 0).astype(np.int64)
        feats = (prototypes[cls] + rng.normal(0, 2.0, (per_keyframe, C)).astype(np.float32)).astype(
            np.float16
        )
        chunks.append((pts, feats, cls))
    return chunks, W, b


def bench_conversion() -> dict:
    chunks, W, b = greenhouse_cloud()
    points = sum(len(c[0]) for c in chunks)
    scores = [(p, f.astype(np.float32) @ W.T + b) for p, f, _ in chunks]  # per point, at fusion time
    spec = GridSpec.covering(np.concatenate([p[:, :2] for p, _, _ in chunks]), 0.05)
    rasterize_scores([(scores[0][0][:10], scores[0][1][:10], None)], spec, len(b))  # compile

    def timed(fn, repeats: int = 1):
        out = fn()  # the result; also the warm-up of the compiled kernels
        return time_call(fn, repeats=repeats, warmup=0), out

    t_a, (cls_a, _) = timed(lambda: rasterize_features(((p, f, None) for p, f, _ in chunks), spec, W, b))
    t_b, grid = timed(lambda: rasterize_scores(((p, s, None) for p, s in scores), spec, len(b)), 5)
    t_final, cls_b = timed(grid.classes, 5)
    t_c, cls_c = timed(lambda: rasterize_majority(((p, s.argmax(axis=1)) for p, s in scores), spec, len(b)))
    return {
        "keyframes": len(chunks),
        "points": points,
        "cells": spec.size,
        # CPU seconds of the process (median of the repeats): steadier than wall time under load
        "a_s": t_a["cpu_median_s"],
        "b_s": t_b["cpu_median_s"] + t_final["cpu_median_s"],
        "b_final_s": t_final["cpu_median_s"],
        "c_s": t_c["cpu_median_s"],
        "wall_s": {
            "a": t_a["median_s"],
            "b_sums": t_b["median_s"],
            "b_final": t_final["median_s"],
            "c": t_c["median_s"],
        },
        "a_equals_b": bool(np.array_equal(cls_a, cls_b)),
        "c_agrees": float((cls_c == cls_b).mean()),
    }


def bench_odometry() -> list[dict]:
    out = []
    for name, folder, fps in (
        ("7-Scenes redkitchen (300 frames)", SHARED / "sevenscenes_redkitchen", 30.0),
        ("Redwood (5 frames, vs trajectory.log)", SHARED / "open3d_redwood" / "RGBD", 30.0),
    ):
        if not folder.is_dir():
            continue
        seq = open_sequence(folder)
        start = time.perf_counter()
        result = RGBDOdometry(seq.intrinsics).run(seq.frames())
        seconds = time.perf_counter() - start
        err = trajectory_errors(result.poses, seq.poses[result.indices], fps)
        out.append(
            {
                "name": name,
                "seconds": seconds,
                "frames": len(result.indices),
                "keyframes": len(result.keyframes),
                **{k: v for k, v in err.items() if k != "alignment"},
            }
        )
    return out


def survey_runs() -> list[dict]:
    """metrics.json of the last infer_rgbd.py runs on the survey and on the twin's own drive."""
    out = []
    for name in ("survey_56m", "greenhouse_56m"):
        for mode in ("given", "odometry"):
            folder = Path("outputs/infer_rgbd") / f"{name}_{mode}"
            if (folder / "metrics.json").is_file():
                source = read_json(folder / "config.json")["semantics"]["source"]
                date = time.strftime("%Y-%m-%d %H:%M", time.gmtime((folder / "metrics.json").stat().st_mtime))
                out.append(
                    {
                        "name": name,
                        "mode": mode,
                        "date": date,
                        "semantics": source,
                        **read_json(folder / "metrics.json"),
                        "timings": read_json(folder / "timings.json")
                        if (folder / "timings.json").is_file()
                        else {},
                    }
                )
    return out


def main() -> None:
    load = os.getloadavg()
    frames, K = survey_frames(24)
    fusion = bench_fusion(frames, K)
    conversion = bench_conversion()
    odometry = bench_odometry()
    runs = survey_runs()
    table = [
        {
            "measure": "back-projection + fusion per 640x480 frame",
            "ours": fusion["ours_ms"],
            "unit": "ms",
            "reference": fusion["paper_ms"],
            "reference_name": "Open3D create_from_rgbd_image x2 + concatenation",
            "ratio": fusion["paper_ms"] / fusion["ours_ms"],
            "goal": "< 30 ms",
            "note": f"{fusion['points_per_frame']:,.0f} points/frame, 24 frames; paper's way "
            f"{fusion['paper_last_ms']:.0f} ms/frame over the last 5 (the concatenation grows)",
        },
        {
            "measure": "greenhouse -> grid, (b) running score sums: all keyframes' sums + argmax",
            "ours": conversion["b_s"],
            "unit": "s CPU",
            "reference": conversion["c_s"],
            "reference_name": "(c) point-by-point majority",
            "ratio": conversion["c_s"] / conversion["b_s"],
            "goal": "(b) < 1 s, (c) >= 100x (b)",
            "note": f"{conversion['keyframes']} keyframes, {conversion['points']:,} points, "
            f"{conversion['cells']:,} cells; one compiled pass per keyframe chunk, then the per-cell argmax "
            "(what infer_rgbd.py does once the map frame is known); (c) agrees with (b) on "
            f"{100 * conversion['c_agrees']:.1f} % of cells",
        },
        {
            "measure": "greenhouse -> grid, (b) final step only: per-cell argmax + unknown mask",
            "ours": conversion["b_final_s"],
            "unit": "s CPU",
            "reference": conversion["c_s"],
            "reference_name": "(c) point-by-point majority",
            "ratio": conversion["c_s"] / conversion["b_final_s"],
            "goal": "(c) >= 100x (b)",
            "note": "the running form's conversion when its sums are updated keyframe by keyframe as they "
            "are fused (a map frame known in advance); the sums then cost "
            f"{1000 * (conversion['b_s'] - conversion['b_final_s']) / conversion['keyframes']:.3f} ms "
            "per keyframe during fusion",
        },
        {
            "measure": "greenhouse -> grid, (a) paper: mean 256-d features + classifier",
            "ours": conversion["a_s"],
            "unit": "s CPU",
            "reference": conversion["c_s"],
            "reference_name": "(c) point-by-point majority",
            "ratio": conversion["c_s"] / conversion["a_s"],
            "goal": "-",
            "note": "same classes as (b): " + ("yes" if conversion["a_equals_b"] else "NO"),
        },
    ]
    for o in odometry:
        table.append(
            {
                "measure": f"odometry ATE RMSE, {o['name']}",
                "ours": 100 * o["ate_rmse_m"],
                "unit": "cm",
                "reference": None,
                "reference_name": "given poses",
                "ratio": None,
                "goal": "< 5 cm" if o["frames"] == 300 else "-",
                "note": f"RPE {1000 * o['rpe_trans_rmse_m_per_frame']:.1f} mm / "
                f"{o['rpe_rot_mean_deg_per_frame']:.2f} deg per frame"
                + (
                    f", {100 * o['rpe_trans_rmse_m_per_second']:.1f} cm / "
                    f"{o['rpe_rot_mean_deg_per_second']:.2f} deg per second"
                    if "rpe_trans_rmse_m_per_second" in o
                    else ""
                )
                + f"; {o['keyframes']} keyframes, {o['seconds']:.0f} s",
            }
        )
    goals = {"bed_width": "< 4 %", "furrow_width": "< 5 %", "path_width": "< 2 %", "pole_spacing": "< 2 %"}
    for run in runs:
        m = run.get("map", {})
        errors = run.get("measurements", {}).get("errors", {})
        extra = f", ATE {100 * run['trajectory']['ate_rmse_m']:.1f} cm" if "trajectory" in run else ""
        label = f"{run['name']}, {run['mode']} poses, semantics {run['semantics']}"
        table.append(
            {
                "measure": f"map mIoU vs true raster, {label}",
                "ours": m.get("miou"),
                "unit": "",
                "goal": ">= 0.90",
                "note": f"cell accuracy {m.get('overall_accuracy', 0):.3f}, "
                f"{m.get('observed_area_m2', 0):.0f} m2 observed{extra}; infer_rgbd.py run of {run['date']}",
            }
        )
        stages = ("outliers", "align", "raster", "shares")
        if run["timings"] and all(k in run["timings"] for k in stages):
            table.append(
                {
                    "measure": f"post-fusion conversion (noise filter, alignment, raster, shares), {label}",
                    "ours": sum(run["timings"][k] for k in stages),
                    "unit": "s",
                    "goal": "a few s (paper ~30 s)",
                    "note": ", ".join(f"{k} {run['timings'][k]:.2f} s" for k in stages)
                    + f"; {run['points_fused']:,} points fused, wall time of that run",
                }
            )
        for key, goal in goals.items():
            e = errors.get(key, {})
            if e.get("count"):
                table.append(
                    {
                        "measure": f"{key.replace('_', ' ')} MRE, {label}",
                        "ours": 100 * e["mre"],
                        "unit": "%",
                        "goal": goal,
                        "note": f"MAE {100 * e['mae']:.1f} cm over {e['count']}, mean deviation "
                        f"{100 * e['mean_deviation']:+.1f} %",
                    }
                )
    notes = [
        f"Load average at the start: {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} (shared 2-core machine).",
        "Paper (Table 8): about 350 ms per frame for point-cloud fusion, about 30 s per greenhouse map "
        "conversion, over 300 s with point-by-point statistics.",
        "Map rows: the last `infer_rgbd.py` runs (survey_56m = the default survey, greenhouse_56m = the "
        "twin's own 3 m bed-facing drive), semantics as named (labels = the ground-truth label images); "
        "widths at 1, 3, 5 m from the path.",
    ]
    scaling = [
        {
            "work": f"{conversion['points']:,} points",
            "measure": "(b) conversion",
            "value": 1e9 * conversion["b_s"] / conversion["points"],
            "unit": "ns/point",
        },
        {
            "work": f"{conversion['points']:,} points",
            "measure": "(c) conversion",
            "value": 1e9 * conversion["c_s"] / conversion["points"],
            "unit": "ns/point",
        },
    ]
    path = write_result(
        "mapping",
        {
            "title": "RGB-D semantic mapping (issue 5)",
            "table": table,
            "notes": notes,
            "scaling": scaling,
            "fusion": fusion,
            "conversion": conversion,
            "odometry": odometry,
        },
    )
    print_goal_rows(table, path)


if __name__ == "__main__":
    main()
