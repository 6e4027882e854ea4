"""The default synthetic input: a survey drive through a digital-twin greenhouse.

The twin's ``generate_sequence`` drives with one fixed heading. A map that allows every
section-3.2 measurement needs two views: the paved path seen along its length (its width,
kerb to beds) and the beds seen from the side (bed and furrow widths at 1-5 m, the poles).
So the survey drives out along the path looking ahead and to the kerb side (yaw -35 degrees),
turns in place, and drives back looking at the beds (yaw 90), in one continuous trajectory the
odometry can follow. The outbound heading keeps the beds out of the outbound views: seen from the
path along x, bed points carry the depth noise along x, across the furrows, and narrow them. Frames are
rendered with the twin's ``Greenhouse.render`` and written in the twin's TUM layout.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from core.config import to_plain
from core.io import atomic_path, write_json
from core.tum import write_file_list, write_trajectory

log = logging.getLogger(__name__)


@dataclass
class SurveyConfig:
    """Out along the path from ``start_x`` to ``end_x`` at ``out_yaw``, turn, back at yaw 90."""

    name: str = "survey_56m"
    start_x: float = 1.0
    end_x: float = 18.0  # past the second pole line (poles every 8 m along x)
    out_yaw: float = -35.0  # deg, outbound heading (0 = along +x, negative = towards the kerb)
    speed: float = 0.5  # m/s
    turn_rate: float = 30.0  # deg/s, turning in place
    fps: float = 10.0
    map_resolution: float = 0.05
    seed: int = 0
    hall_width: float = 56.0


def survey_poses(cfg: SurveyConfig, greenhouse, camera) -> np.ndarray:
    """Camera-to-world poses of the survey (path centre line, the camera's mounting)."""
    from datasets.synthetic import camera_pose

    layout = greenhouse.layout
    y = (layout.path_y0 + layout.path_y1) / 2
    step = cfg.speed / cfg.fps
    out_x = np.arange(cfg.start_x, cfg.end_x + 1e-9, step)
    turn = np.arange(cfg.out_yaw, 90.0 + 1e-9, cfg.turn_rate / cfg.fps)[1:]
    poses = [camera_pose(x, y, cfg.out_yaw, camera) for x in out_x]
    poses += [camera_pose(out_x[-1], y, a, camera) for a in turn]
    poses += [camera_pose(x, y, 90.0, camera) for x in out_x[::-1][1:]]
    return np.stack(poses)


def generate_survey(cfg: SurveyConfig, out_dir: str | Path) -> Path:
    """Render the survey into ``out_dir/cfg.name`` (TUM layout with labels and ground truth)."""
    from datasets.synthetic import CameraConfig, GreenhouseConfig, build_greenhouse
    from datasets.synthetic.generate import depth_to_png, write_png

    folder = Path(out_dir) / cfg.name
    camera = CameraConfig()
    greenhouse = build_greenhouse(GreenhouseConfig(seed=cfg.seed, hall_width=cfg.hall_width), camera)
    poses = survey_poses(cfg, greenhouse, camera)
    stamps = np.arange(len(poses)) / cfg.fps
    names = [f"{t:.6f}.png" for t in stamps]
    K = greenhouse.intrinsics
    with atomic_path(folder) as tmp:
        for sub in ("rgb", "depth", "labels"):
            (tmp / sub).mkdir(parents=True)
        for pose, name in tqdm(list(zip(poses, names)), desc=f"rendering survey {cfg.name}", unit="frame"):
            rgb, depth, labels = greenhouse.render(pose)
            write_png(tmp / "rgb" / name, rgb)
            write_png(tmp / "depth" / name, depth_to_png(depth, K.depth_scale))
            write_png(tmp / "labels" / name, labels)
        write_file_list(tmp / "rgb.txt", stamps, [f"rgb/{n}" for n in names], "colour images")
        write_file_list(tmp / "depth.txt", stamps, [f"depth/{n}" for n in names], "depth images (mm)")
        write_trajectory(tmp / "groundtruth.txt", stamps, poses)
        K.save(tmp / "intrinsics.json")
        write_json(tmp / "scene.json", greenhouse.scene_dict())
        greenhouse.true_raster(cfg.map_resolution).save(tmp / "gt_map.yaml")
        write_json(tmp / "generator.json", {"survey": to_plain(cfg)})
    return folder


def ensure_default_sequence(path: str | Path) -> Path:
    """The default survey at ``path``, rendered first if it does not exist yet."""
    path = Path(path)
    if not (path / "rgb.txt").is_file():
        log.warning(
            "default sequence %s not found: rendering it with the digital twin (a few minutes, once)", path
        )
        generate_survey(SurveyConfig(name=path.name), path.parent)
    return path
