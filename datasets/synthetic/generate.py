"""Writers of the twin's outputs in the formats of docs/design.md ("Formats").

- ``generate_segmentation_dataset``: images/, labels/, splits.csv, dataset.json, scenes/
  (``render_segmentation_dataset``: the same from a dict of overrides, as ``train.py`` passes it);
- ``generate_sequence``: a TUM RGB-D folder with labels/, depth_gt/ (exact depth, same
  format as depth/), groundtruth.txt, intrinsics.json, scene.json and the true raster
  gt_map.{yaml,png,npy};
- ``generate_truth``: scene.json and true rasters of one greenhouse, without rendering;
- ``generate_preview``: a contact sheet (colour | labels | depth) across stages and conditions.

Each output folder is assembled beside its destination and swapped in at the end
(``core.io.atomic_path``), so an interrupted run never leaves half a data set.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from core.classes import GREENHOUSE
from core.config import to_plain, to_typed
from core.io import atomic_path, write_json, write_text
from core.tum import write_file_list, write_trajectory
from datasets.synthetic.config import (
    CameraConfig,
    GreenhouseConfig,
    SegmentationDatasetConfig,
    SequenceConfig,
)
from datasets.synthetic.greenhouse import Greenhouse, build_greenhouse

SPLITS = ("train", "val", "test")


def write_png(path: Path, image: np.ndarray) -> None:
    """PNG of an RGB uint8, a uint8 label or a uint16 depth image; errors name the file."""
    img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.write_bytes(buf.tobytes())


def depth_to_png(depth_m: np.ndarray, depth_scale: float = 1000.0) -> np.ndarray:
    """Metres -> uint16 (millimetres by default); 0 stays 0 (no reading)."""
    return np.clip(np.rint(depth_m * depth_scale), 0, 65535).astype(np.uint16)


# ---------------------------------------------------------------------- segmentation dataset
def assign_splits(groups: list[tuple], sizes: list[int], ratios: list[float], seed: int) -> dict[tuple, str]:
    """Whole groups to train/val/test so that image counts follow ``ratios`` as closely as possible.

    Groups are taken in a seeded random order; every split with a positive ratio first gets one
    group (when there are enough), then each group goes to the split furthest below its target.
    """
    rng = np.random.default_rng([seed, 11])
    order = rng.permutation(len(groups))
    ratios_arr = np.asarray(ratios, float) / sum(ratios)
    target = ratios_arr * sum(sizes)
    have = np.zeros(3)
    out: dict[tuple, str] = {}
    wanted = [s for s in np.argsort(ratios_arr) if ratios_arr[s] > 0]  # smallest share first
    for k, gi in enumerate(order):
        if k < len(wanted) and len(groups) >= len(wanted):
            split = wanted[k]
        else:
            split = int(np.argmax(np.where(ratios_arr > 0, target - have, -np.inf)))
        have[split] += sizes[gi]
        out[groups[gi]] = SPLITS[split]
    return out


def _path_yaw(along_path_fraction: float, rng: np.random.Generator) -> float:
    """Heading of a view from the path: at the beds (90 +/- 55 degrees) or, for a share of the
    views, along the path in either direction, turned up to 60 degrees towards the kerb."""
    if rng.random() < along_path_fraction:
        return float(rng.uniform(-60, 0) if rng.random() < 0.5 else 180 + rng.uniform(0, 60))
    return float(90 + rng.uniform(-55, 55))


def _views(greenhouse: Greenhouse, n: int, furrow_fraction: float, along_path_fraction: float,
           rng: np.random.Generator) -> list[np.ndarray]:
    """Camera poses: from the paved path (at the beds or along the path), or from a furrow pair
    along a bed."""
    layout = greenhouse.layout
    W = layout.cfg.hall_width
    path_mid = layout.path_centre_y
    poses = []
    for _ in range(n):
        roll, pitch = rng.normal(0, 1.0, 2)
        if rng.random() < furrow_fraction:
            # the tracked robot straddles a bed: camera above the bed centre, wheels in the furrows
            bed = int(rng.integers(layout.bed_count))
            y = rng.uniform(layout.path_y1 + 0.5, max(layout.path_y1 + 0.6, layout.beds_y[1] - 5.0))
            left, right = layout.edges_at(np.array([y]))[0, 2 * bed: 2 * bed + 2]
            j, _ = layout.row_at(np.array([y]))
            ground = float(layout.furrow_z[j[0], bed])
            poses.append(greenhouse.robot_pose((left + right) / 2 + rng.normal(0, 0.05), y,
                                               90 + rng.normal(0, 8), ground, roll, pitch))
        else:
            x = rng.uniform(1.5, W - 1.5)
            y = path_mid + rng.uniform(-0.5, 0.5) * layout.cfg.path_width / 2
            poses.append(greenhouse.robot_pose(x, y, _path_yaw(along_path_fraction, rng), 0.0, roll, pitch))
    return poses


def generate_segmentation_dataset(cfg: SegmentationDatasetConfig, out_dir: str | Path) -> Path:
    """Render ``greenhouses x growth_stages x conditions x views_per_condition`` labelled images.

    Writes ``images/NAME.png``, ``labels/NAME.png`` (uint8 0..3), ``splits.csv``
    (``name,split,greenhouse,growth_stage``; each greenhouse x growth-stage group in one split),
    ``dataset.json`` and ``scenes/GREENHOUSE_dSTAGE.json``; returns ``out_dir``.
    """
    out_dir = Path(out_dir)
    groups = [(g, s) for g in range(cfg.greenhouses) for s in cfg.growth_stages]
    per_group = len(cfg.conditions) * cfg.views_per_condition
    split_of = assign_splits(groups, [per_group] * len(groups), cfg.split_ratios, cfg.seed)
    rows = []
    with atomic_path(out_dir) as tmp:
        for sub in ("images", "labels", "scenes"):
            (tmp / sub).mkdir(parents=True)
        bar = tqdm(total=len(groups) * per_group, desc="segmentation images", unit="img")
        for g, stage in groups:
            gh_name = f"gh{g:02d}"
            gcfg = dataclasses.replace(cfg.greenhouse, seed=cfg.seed * 1000 + g, growth_stage=stage,
                                       hall_width=cfg.hall_widths[g % len(cfg.hall_widths)],
                                       hall_length=cfg.hall_length, condition=cfg.conditions[0])
            greenhouse = build_greenhouse(gcfg, cfg.camera, cfg.depth)
            write_json(tmp / "scenes" / f"{gh_name}_d{stage:02d}.json", greenhouse.scene_dict())
            rng = np.random.default_rng([cfg.seed, g, stage])
            for condition in cfg.conditions:
                greenhouse.set_condition(condition)
                views = _views(greenhouse, cfg.views_per_condition, cfg.furrow_view_fraction,
                               cfg.along_path_view_fraction, rng)
                for k, pose in enumerate(views):
                    name = f"{gh_name}_d{stage:02d}_{condition}_{k:03d}"
                    rgb, _, labels = greenhouse.render(pose)
                    write_png(tmp / "images" / f"{name}.png", rgb)
                    write_png(tmp / "labels" / f"{name}.png", labels)
                    rows.append((name, split_of[(g, stage)], gh_name, stage))
                    bar.update()
        bar.close()
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["name", "split", "greenhouse", "growth_stage"])
        writer.writerows(rows)
        write_text(tmp / "splits.csv", buf.getvalue())
        counts = {s: sum(r[1] == s for r in rows) for s in SPLITS}
        write_json(tmp / "dataset.json", {
            "name": "synthetic greenhouse digital twin",
            "classes": GREENHOUSE.to_dict(), "ignore_label": 255,
            "image_size": [cfg.camera.height, cfg.camera.width],
            "images": len(rows), "split_counts": counts,
            "groups": {f"gh{g:02d}_d{s:02d}": split_of[(g, s)] for g, s in groups},
            "generator": to_plain(cfg),
        })
    return out_dir


# ---------------------------------------------------------------------- sequences
def sequence_poses(cfg: SequenceConfig, greenhouse: Greenhouse) -> np.ndarray:
    """Camera-to-world poses of a drive along the path with smooth chassis wobble."""
    layout = greenhouse.layout
    rng = np.random.default_rng([cfg.greenhouse.seed, 21])
    n = cfg.frames
    x = cfg.start_x + cfg.speed * np.arange(n) / cfg.fps
    y = layout.path_centre_y + cfg.lateral_offset
    kernel = np.exp(-0.5 * (np.arange(-15, 16) / 5.0) ** 2)

    def wobble(std: float) -> np.ndarray:  # low-pass noise, rescaled to the requested std
        w = np.convolve(rng.normal(0, 1, n + 30), kernel, mode="same")[15:15 + n]
        return std * w / max(w.std(), 1e-9) if n > 1 else np.zeros(n)

    roll, pitch, bob = wobble(cfg.jitter_deg), wobble(cfg.jitter_deg), wobble(0.005)
    return np.stack([greenhouse.robot_pose(x[k], y, cfg.yaw_deg, bob[k], roll[k], pitch[k])
                     for k in range(n)])


def write_sequence(
    greenhouse: Greenhouse,
    poses: np.ndarray,
    fps: float,
    folder: str | Path,
    map_resolution: float,
    generator: dict,
    write_exact_depth: bool = False,
) -> Path:
    """Render ``poses`` of ``greenhouse`` into ``folder`` in the TUM layout, with ground truth.

    Writes rgb/, depth/ (mm), labels/ (and depth_gt/ with the exact depth), rgb.txt,
    depth.txt, groundtruth.txt, intrinsics.json, scene.json, gt_map.* and ``generator`` as
    generator.json; the folder appears only once complete.
    """
    folder = Path(folder)
    stamps = np.arange(len(poses)) / fps
    names = [f"{t:.6f}.png" for t in stamps]
    K = greenhouse.intrinsics
    with atomic_path(folder) as tmp:
        for sub in ("rgb", "depth", "labels") + (("depth_gt",) if write_exact_depth else ()):
            (tmp / sub).mkdir(parents=True)
        for pose, name in tqdm(list(zip(poses, names)), desc=f"sequence {folder.name}", unit="frame"):
            rgb, depth, labels, exact = greenhouse.render_with_truth(pose)
            write_png(tmp / "rgb" / name, rgb)
            write_png(tmp / "depth" / name, depth_to_png(depth, K.depth_scale))
            write_png(tmp / "labels" / name, labels)
            if write_exact_depth:
                write_png(tmp / "depth_gt" / name, depth_to_png(exact, K.depth_scale))
        write_file_list(tmp / "rgb.txt", stamps, [f"rgb/{n}" for n in names], "colour images")
        write_file_list(tmp / "depth.txt", stamps, [f"depth/{n}" for n in names], "depth images (mm)")
        write_trajectory(tmp / "groundtruth.txt", stamps, poses)
        K.save(tmp / "intrinsics.json")
        write_json(tmp / "scene.json", greenhouse.scene_dict())
        greenhouse.true_raster(map_resolution).save(tmp / "gt_map.yaml")
        write_json(tmp / "generator.json", generator)
    return folder


def render_segmentation_dataset(overrides: dict[str, Any], out_dir: str | Path) -> Path:
    """``generate_segmentation_dataset`` of ``SegmentationDatasetConfig`` with ``overrides`` (the
    training config's ``dataset.synthetic``): the renderer ``train.py`` passes to the trainer for a
    missing ``dataset.root``."""
    return generate_segmentation_dataset(to_typed(overrides, SegmentationDatasetConfig), out_dir)


def generate_sequence(cfg: SequenceConfig, out_dir: str | Path) -> Path:
    """Render a TUM RGB-D sequence into ``out_dir/cfg.name`` and return that folder."""
    greenhouse = build_greenhouse(cfg.greenhouse, cfg.camera, cfg.depth)
    return write_sequence(greenhouse, sequence_poses(cfg, greenhouse), cfg.fps, Path(out_dir) / cfg.name,
                          cfg.map_resolution, to_plain(cfg), cfg.write_exact_depth)


def generate_truth(cfg: GreenhouseConfig, out_dir: str | Path, resolutions: list[float]) -> Path:
    """scene.json and ``gt_map_<res>cm`` rasters of one greenhouse (no rendering) in ``out_dir``."""
    out_dir = Path(out_dir)
    greenhouse = build_greenhouse(cfg)
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        write_json(tmp / "scene.json", greenhouse.scene_dict())
        for res in resolutions:
            greenhouse.true_raster(res).save(tmp / f"gt_map_{res * 100:g}cm.yaml")
        write_json(tmp / "generator.json", to_plain(cfg))
    return out_dir


def colour_depth(depth_m: np.ndarray, max_m: float = 6.0) -> np.ndarray:
    """Depth (metres, 0 = no reading) as viridis RGB up to ``max_m``, holes black."""
    grey = (np.clip(depth_m / max_m, 0, 1) * 255).astype(np.uint8)
    rgb = cv2.applyColorMap(grey, cv2.COLORMAP_VIRIDIS)[..., ::-1].copy()
    rgb[depth_m == 0] = 0
    return rgb


def generate_preview(cfg: GreenhouseConfig, out_path: str | Path,
                     camera: CameraConfig | None = None) -> Path:
    """A contact sheet PNG: one row per growth stage x condition, columns colour | labels | depth."""
    camera = camera or CameraConfig(width=320, height=240)
    rows = []
    for stage, condition in zip((7, 14, 21, 28), ("overcast", "sunny", "wet", "overcast")):
        variant = dataclasses.replace(cfg, growth_stage=stage, condition=condition)
        greenhouse = build_greenhouse(variant, camera)
        pose = greenhouse.robot_pose(min(10.0, cfg.hall_width / 2), greenhouse.layout.path_centre_y, 75.0)
        rgb, depth, labels = greenhouse.render(pose)
        rows.append(np.concatenate([rgb, GREENHOUSE.colorize(labels), colour_depth(depth)], axis=1))
    out_path = Path(out_path)
    with atomic_path(out_path) as tmp:
        write_png(tmp, np.concatenate(rows, axis=0))
    return out_path
