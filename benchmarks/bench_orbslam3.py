"""ORB-SLAM3 poses over several runs (issue 12): ATE, RPE, the map they make, and its speed.

ORB-SLAM3 runs threads of its own (local mapping, loop closing), so the same frames give a
different trajectory on every run; one run says little about the pose goals. Each sequence is
mapped ``--runs`` times with ``poses.source=orbslam3`` and, when it has a true raster, once more
on its true poses (the map reference, a row no user has). Reported per sequence: the ATE and RPE
of every run against the sequence's own poses, the share of runs within the goal, the map mIoU
of each run and how far below the true-pose map it lies, and the mapping rate without the
segmentation (frames per second of the whole run less its ``semantics`` time).

Sequences: the demo's survey (``make demo``: its quick model's labels, its vocabulary, the demo's
mapping settings) and 7-Scenes redkitchen from ``../shared/data`` (ATE against its KinectFusion
poses; no labels, so no map score) when present. The vocabulary is the demo's, built from the
twin's training images: for the kitchen a vocabulary of another domain.

    .venv/bin/python -m benchmarks.bench_orbslam3             # 3 runs per sequence
    .venv/bin/python -m benchmarks.bench_orbslam3 --runs 5
"""

from __future__ import annotations

import os
import statistics
import tempfile
from dataclasses import dataclass
from pathlib import Path

from benchmarks.common import DEMO_SURVEY, QUICK_BUNDLE, SHARED, print_goal_rows, write_result
from core.cli import ArgumentParser
from mapping.config import InferRGBDConfig
from mapping.pipeline import run as map_sequence

VOCABULARY = Path("data/demo/orb_vocabulary.txt")


@dataclass(frozen=True)
class Sequence:
    """One benchmark sequence: where it is, how it is segmented, its ATE goal."""

    name: str
    path: Path
    semantics: str  # bundle | none
    ate_goal_m: float
    max_depth: float | None = None  # fusion.max_depth, as the demo maps


def sequences() -> list[Sequence]:
    """The sequences present (module docstring); raises when the demo's vocabulary is missing."""
    if not VOCABULARY.is_file():
        raise SystemExit(f"bench_orbslam3: {VOCABULARY} is missing: run `make demo` first (it builds it)")
    found = []
    if (DEMO_SURVEY / "rgb.txt").is_file() and (QUICK_BUNDLE / "model.onnx").is_file():
        found.append(Sequence("twin demo survey", DEMO_SURVEY, "bundle", 0.05, max_depth=5.0))
    kitchen = SHARED / "sevenscenes_redkitchen"
    if kitchen.is_dir():
        found.append(Sequence("7-Scenes redkitchen", kitchen, "none", 0.03))
    if not found:
        raise SystemExit("bench_orbslam3: no sequence: run `make demo` (or provide ../shared/data)")
    return found


def map_config(seq: Sequence, poses: str, out_dir: str) -> InferRGBDConfig:
    """The mapping settings of one run: ``poses`` is ``orbslam3`` or ``given``."""
    cfg = InferRGBDConfig()
    cfg.input.sequence = str(seq.path)
    cfg.poses.source = poses
    cfg.poses.vocabulary = str(VOCABULARY)
    cfg.semantics.source = seq.semantics
    if seq.semantics == "bundle":
        cfg.semantics.bundle = str(QUICK_BUNDLE)
    if seq.max_depth is not None:
        cfg.fusion.max_depth = seq.max_depth
    cfg.output.clouds = False
    cfg.output.dir = out_dir
    return cfg


def run_figures(metrics: dict, timings: dict) -> dict:
    """The figures of one mapping run from its metrics and timings."""
    traj = metrics.get("trajectory", {})
    frames = metrics.get("frames_tracked", 0)
    busy = timings["total"] - timings.get("semantics", 0.0)
    return {
        "ate_m": traj.get("ate_rmse_m"),
        "ate_max_m": traj.get("ate_max_m"),
        "rpe_mm_per_frame": None if "rpe_trans_rmse_m_per_frame" not in traj
        else 1000 * traj["rpe_trans_rmse_m_per_frame"],
        "miou": metrics.get("map", {}).get("miou"),
        "frames": frames,
        "frames_per_s": frames / busy if busy > 0 else None,
        "loop_events": metrics.get("tracking", {}).get("loop_events"),
        "attempts": metrics.get("tracking", {}).get("attempts", 1),
        "path_laid_flat": metrics.get("alignment", {}).get("path_plane_laid_flat", False),
        "jumps": metrics.get("tracking", {}).get("jumps"),
        "excursions_repaired": metrics.get("tracking", {}).get("excursions_repaired", 0),
    }


def _spread(values: list[float], scale: float = 1.0) -> str:
    return ", ".join(f"{scale * v:.3g}" for v in values)


def sequence_rows(seq: Sequence, runs: list[dict], reference_miou: float | None) -> list[dict]:
    """The table rows of one sequence: ATE, map mIoU (with a true-pose reference) and speed."""
    ates = [r["ate_m"] for r in runs]
    within = sum(a <= seq.ate_goal_m for a in ates)
    worst, rpe = _spread([r["ate_max_m"] for r in runs]), _spread([r["rpe_mm_per_frame"] for r in runs])
    retracked = sum(r.get("attempts", 1) > 1 for r in runs)  # poses.orbslam_retries
    flat = sum(r.get("path_laid_flat", False) for r in runs)  # align.level_max_path_tilt_deg
    repaired = [r.get("excursions_repaired", 0) for r in runs]  # mapping.orbslam.repair_excursions
    rows = [{
        "measure": f"{seq.name}: ATE RMSE, median of {len(runs)} runs",
        "ours": 100 * statistics.median(ates), "unit": "cm", "reference": None, "reference_name": "-",
        "ratio": None, "goal": f"<= {100 * seq.ate_goal_m:g} cm",
        "note": f"runs: {_spread(ates, 100)} cm; {within}/{len(runs)} within the goal; max error per run "
                f"{worst} m; RPE {rpe} mm/frame; tracked again (no loop closed) in {retracked}/{len(runs)}; "
                f"path plane laid flat in {flat}/{len(runs)}; frames put back from an excursion "
                f"{', '.join(map(str, repaired))}",
    }]
    mious = [r["miou"] for r in runs if r["miou"] is not None]
    if mious and reference_miou is not None:
        gaps = [reference_miou - m for m in mious]
        rows.append({
            "measure": f"{seq.name}: map mIoU, median of {len(mious)} runs",
            "ours": statistics.median(mious), "unit": "share", "reference": reference_miou,
            "reference_name": "the same map on TRUE poses", "ratio": None,
            "goal": "within 0.02 of the reference",
            "note": f"runs: {_spread(mious)}; {sum(g <= 0.02 for g in gaps)}/{len(gaps)} within 0.02 "
                    f"(below by {_spread(gaps)})",
        })
    rates = [r["frames_per_s"] for r in runs if r["frames_per_s"]]
    rows.append({
        "measure": f"{seq.name}: mapping rate with ORB-SLAM3 poses, segmentation excluded",
        "ours": statistics.median(rates), "unit": "frames/s", "reference": None, "reference_name": "-",
        "ratio": None, "goal": ">= 5 frames/s",
        "note": f"{runs[0]['frames']} frames; runs: {_spread(rates)} frames/s (the whole run less its "
                "semantics time: tracking, fusion, rasterization, outputs)",
    })
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="ORB-SLAM3 runs per sequence (default 3)")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error("--runs must be at least 1")
    load = os.getloadavg()
    table, records = [], []
    with tempfile.TemporaryDirectory(prefix="bench_orbslam3_") as tmp:
        for seq in sequences():
            runs = []
            for k in range(args.runs):
                result = map_sequence(map_config(seq, "orbslam3", f"{tmp}/{k}"))
                runs.append(run_figures(result.metrics, result.timings))
                print(f"{seq.name}, run {k + 1}: {runs[-1]}", flush=True)
            reference = None
            if seq.semantics != "none":
                reference = map_sequence(map_config(seq, "given", f"{tmp}/given")).metrics["map"]["miou"]
            table += sequence_rows(seq, runs, reference)
            records.append({"sequence": seq.name, "runs": runs, "true_pose_miou": reference})
    notes = [
        f"Load average at the start: {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; the runs one after another "
        "(ORB-SLAM3's threads make its results depend on timing: run it with nothing else running).",
        "ATE after rigid alignment against each sequence's own poses: the twin's TRUE poses, 7-Scenes' "
        "KinectFusion poses. The map mIoU is scored against the twin's TRUE raster; its reference is the "
        "same map built on the TRUE poses.",
        f"Vocabulary {VOCABULARY} (`make demo`: built from the twin's training images); the demo survey is "
        "segmented by the demo's quick model, 7-Scenes not at all (semantics.source=none).",
        "Experiments behind the defaults: docs/experiments/2026-12-23-orbslam3-repeatability.md.",
    ]
    path = write_result("orbslam3", {"title": "ORB-SLAM3 poses over several runs (issue 12)", "table": table,
                                     "notes": notes, "runs": records})
    print_goal_rows(table, path)


if __name__ == "__main__":
    main()
