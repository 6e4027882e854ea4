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

from core.config import to_plain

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
    from datasets.synthetic.generate import write_sequence

    camera = CameraConfig()
    greenhouse = build_greenhouse(GreenhouseConfig(seed=cfg.seed, hall_width=cfg.hall_width), camera)
    poses = survey_poses(cfg, greenhouse, camera)
    return write_sequence(greenhouse, poses, cfg.fps, Path(out_dir) / cfg.name, cfg.map_resolution,
                          {"survey": to_plain(cfg)})


def ensure_default_sequence(path: str | Path) -> Path:
    """The default survey at ``path``, rendered first if it does not exist yet."""
    path = Path(path)
    if not (path / "rgb.txt").is_file():
        log.warning(
            "default sequence %s not found: rendering it with the digital twin (a few minutes, once)", path
        )
        generate_survey(SurveyConfig(name=path.name), path.parent)
    return path
