"""The default synthetic input: a survey drive through a digital-twin greenhouse.

The twin's ``generate_sequence`` drives with one fixed heading. A map that allows every
section-3.2 measurement needs two views: the paved path seen along its length (its width,
kerb to beds) and the beds seen from the side (bed and furrow widths at 1-5 m, the poles).
So the survey drives out along the path looking ahead and to the kerb side (yaw -35 degrees),
turns in place, and drives back looking at the beds (yaw 90), in one continuous trajectory the
odometry can follow. The outbound heading keeps the beds out of the outbound views: seen from the
path along x, bed points carry the depth noise along x, across the furrows, and narrow them. Frames are
rendered with the twin's ``Greenhouse.render`` and written in the twin's TUM layout.

The way back never sees what the way out saw, so a SLAM system has no loop to close and its drift
stays in the map (ORB-SLAM3 on the 56 m survey: ATE 0.10-0.18 m, several degrees of heading). The
survey therefore ends as a surveyor would: it turns back to the first heading and drives the first
``revisit`` metres again; ORB-SLAM3 recognises the place and closes the loop (figures:
docs/experiments/2026-12-16-survey-loop.md).

``SurveyConfig.greenhouse`` overrides the twin's ``GreenhouseConfig``; the geometry cases
(``CASES``: flat-planted beds, filled wet furrows, leaves overhanging the furrows, a sloped
floor), where a furrow is not the 0.15 m channel a geometric cue expects, are short surveys
rendered by ``python -m datasets.synthetic.survey cases [OUT_DIR [NAME ...]]``.

Part of the twin: only entry points and the demo use it (``infer_rgbd.py`` passes
``ensure_default_sequence`` to ``mapping.pipeline.run`` as the default input's renderer).
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from core.classes import GREENHOUSE
from core.config import require, to_plain, to_typed
from core.tum import read_file_list, read_trajectory
from datasets.synthetic.config import CameraConfig, GreenhouseConfig
from datasets.synthetic.generate import colour_depth, write_sequence
from datasets.synthetic.greenhouse import Greenhouse, build_greenhouse, camera_pose
from datasets.synthetic.layout import Layout, build_layout

log = logging.getLogger(__name__)


@dataclass
class SurveyConfig:
    """Out along the path from ``start_x`` to ``end_x`` at ``out_yaw``, turn, back at yaw 90; then,
    with ``revisit`` > 0, turn back to ``out_yaw`` and drive ``revisit`` metres of the first leg again,
    so that a SLAM system sees its first views again and can close the loop."""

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
    revisit: float = 3.0  # m of the first leg driven again at the end: SLAM closes its loop (0: none)
    # GreenhouseConfig overrides (e.g. growth_stage, condition, furrow_depth, furrow_fill,
    # floor_slope_deg, plant_spread); the greenhouse's seed and hall_width are the two keys above
    greenhouse: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        require(0.0 <= self.revisit <= self.end_x - self.start_x, "survey.revisit",
                f"must lie in [0, end_x - start_x = {self.end_x - self.start_x:g}] m, got {self.revisit}")
        self.greenhouse_config()  # a bad override stops the run here, its key named

    def greenhouse_config(self) -> GreenhouseConfig:
        """The surveyed greenhouse: ``seed``, ``hall_width`` and the ``greenhouse`` overrides."""
        names = {f.name for f in dataclasses.fields(GreenhouseConfig)}
        for key in self.greenhouse:
            require(key in names, f"survey.greenhouse.{key}", "not a GreenhouseConfig field")
            require(key not in ("seed", "hall_width"), f"survey.greenhouse.{key}",
                    f"set survey.{key} instead")
        return to_typed({**self.greenhouse, "seed": self.seed, "hall_width": self.hall_width},
                        GreenhouseConfig)


def survey_poses(cfg: SurveyConfig, greenhouse: Greenhouse, camera: CameraConfig) -> np.ndarray:
    """Camera-to-world poses of the survey (path centre line, the camera's mounting, on the floor)."""
    layout = greenhouse.layout
    y = layout.path_centre_y
    ground, slope = layout.floor_z(y), layout.cfg.floor_slope_deg  # the robot stands on the floor

    def pose(x: float, yaw: float) -> np.ndarray:
        return camera_pose(x, y, yaw, camera, ground, floor_slope_deg=slope)

    step = cfg.speed / cfg.fps
    out_x = np.arange(cfg.start_x, cfg.end_x + 1e-9, step)
    turn = np.arange(cfg.out_yaw, 90.0 + 1e-9, cfg.turn_rate / cfg.fps)[1:]
    poses = [pose(x, cfg.out_yaw) for x in out_x]
    poses += [pose(out_x[-1], a) for a in turn]
    poses += [pose(x, 90.0) for x in out_x[::-1][1:]]
    if cfg.revisit > 0:
        poses += [pose(out_x[0], a) for a in turn[::-1] if a < 90.0 - 1e-9]  # back to the first heading
        poses += [pose(out_x[0], cfg.out_yaw)]
        poses += [pose(x, cfg.out_yaw) for x in out_x[1:] if x <= out_x[0] + cfg.revisit + 1e-9]
    return np.stack(poses)


def generate_survey(cfg: SurveyConfig, out_dir: str | Path) -> Path:
    """Render the survey into ``out_dir/cfg.name`` (TUM layout with labels and ground truth).

    generator.json holds the survey config (its ``greenhouse`` overrides included) and the full
    greenhouse config they gave.
    """
    camera = CameraConfig()
    greenhouse_cfg = cfg.greenhouse_config()
    greenhouse = build_greenhouse(greenhouse_cfg, camera)
    poses = survey_poses(cfg, greenhouse, camera)
    return write_sequence(greenhouse, poses, cfg.fps, Path(out_dir) / cfg.name, cfg.map_resolution,
                          {"survey": to_plain(cfg), "greenhouse": to_plain(greenhouse_cfg)})


def ensure_default_sequence(path: str | Path) -> Path:
    """The default survey at ``path``, rendered first if it does not exist yet."""
    path = Path(path)
    if not (path / "rgb.txt").is_file():
        log.warning(
            "default sequence %s not found: rendering it with the digital twin (a few minutes, once)", path
        )
        generate_survey(SurveyConfig(name=path.name), path.parent)
    return path


# ---------------------------------------------------------------------- geometry cases
#: Greenhouses where the furrow is not the 0.15 m channel a geometric cue expects (docs/synthetic.md),
#: with ``reference``, the same greenhouse with the usual geometry, to compare against.
CASES: dict[str, dict[str, Any]] = {
    "reference": {},
    "flat_beds": {"furrow_depth": 0.0},
    "wet_furrows": {"condition": "wet", "furrow_fill": 0.6},
    "overhang": {"growth_stage": 28, "plant_spread": 1.5},
    "sloped_floor": {"floor_slope_deg": 3.0},
}
#: The short survey of every case: 20 m hall, out to x = 10 m past the first pole line (x = 8 m)
#: and back looking at the beds, 5 frames/s (one frame every 0.1 m): 201 frames
CASE_SURVEY: dict[str, Any] = {"seed": 101, "hall_width": 20.0, "end_x": 10.0, "fps": 5.0, "revisit": 0.0}
CASES_DIR = "data/synthetic/sequences/cases"


def case_survey(name: str) -> SurveyConfig:
    """The survey of geometry case ``name`` (a key of ``CASES``)."""
    require(name in CASES, "cases", f"unknown case {name!r}; one of {tuple(CASES)}")
    return SurveyConfig(name=name, greenhouse=dict(CASES[name]), **CASE_SURVEY)


def generate_cases(out_dir: str | Path = CASES_DIR, names: list[str] | None = None) -> list[dict]:
    """Render the case surveys into ``out_dir/<name>`` and a contact sheet ``out_dir/contact_sheet.jpg``.

    Returns one summary per case: its folder, frames, wall seconds to render, and its furrows'
    depths (``furrow_depth_summary``).
    """
    out_dir = Path(out_dir)
    rows = []
    for name in names or list(CASES):
        cfg = case_survey(name)
        start = time.perf_counter()
        folder = generate_survey(cfg, out_dir)
        seconds = time.perf_counter() - start
        frames = len(read_file_list(folder / "rgb.txt")[0])
        rows.append({"name": name, "folder": str(folder), "frames": frames, "seconds": round(seconds, 1),
                     **furrow_depth_summary(build_layout(cfg.greenhouse_config()))})
    cases_contact_sheet(out_dir, [r["name"] for r in rows])
    return rows


def furrow_depth_summary(layout: Layout) -> dict[str, float]:
    """Furrow depths of a layout (m): the scene.json mean (below the mean of the neighbouring beds),
    the mean, least and greatest depth below the lower neighbouring bed, and the floor's rise
    over the beds' length."""
    scene = np.mean([f["depth"] for f in layout.scene_dict()["furrows"]])
    below = layout.depth_below_lower_bed()
    y0, y1 = layout.beds_y
    figures = {"scene_depth_mean": scene, "below_lower_bed_mean": below.mean(),
               "below_lower_bed_min": below.min(), "below_lower_bed_max": below.max(),
               "floor_rise": layout.floor_z(y1) - layout.floor_z(y0)}
    return {k: round(float(v), 4) for k, v in figures.items()}


def cases_contact_sheet(folder: str | Path, names: list[str], x: float = 7.5) -> Path:
    """``folder/contact_sheet.jpg``: per case one return-leg frame (looking at the beds, camera
    nearest ``x``) as colour | labels | sensor depth, 320 x 240 each."""
    folder = Path(folder)
    rows = []
    for name in names:
        seq = folder / name
        _, poses = read_trajectory(seq / "groundtruth.txt")
        _, files = read_file_list(seq / "rgb.txt")
        at_beds = poses[:, 1, 2] > 0.8  # optical axis along +y
        k = int(np.argmin(np.where(at_beds, np.abs(poses[:, 0, 3] - x), np.inf)))
        png = Path(files[k]).name
        rgb = cv2.imread(str(seq / "rgb" / png))[..., ::-1]
        labels = cv2.imread(str(seq / "labels" / png), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(seq / "depth" / png), cv2.IMREAD_UNCHANGED) / 1000.0
        tiles = [cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA),
                 cv2.resize(GREENHOUSE.colorize(labels), (320, 240), interpolation=cv2.INTER_NEAREST),
                 cv2.resize(colour_depth(depth), (320, 240), interpolation=cv2.INTER_NEAREST)]
        row = np.ascontiguousarray(np.concatenate(tiles, axis=1))
        cv2.putText(row, name, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        rows.append(row)
    out = folder / "contact_sheet.jpg"
    ok, buf = cv2.imencode(".jpg", np.concatenate(rows, axis=0)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])
    if not ok:
        raise OSError(f"{out}: JPEG encoding failed")
    out.write_bytes(buf.tobytes())
    return out


USAGE = f"""usage: python -m datasets.synthetic.survey cases [OUT_DIR [NAME ...]]

Renders the geometry-case surveys ({", ".join(CASES)}) into OUT_DIR/<name>
(default {CASES_DIR}) and OUT_DIR/contact_sheet.jpg."""


def main(argv: list[str] | None = None) -> int:
    """``python -m datasets.synthetic.survey cases [OUT_DIR [NAME ...]]``: render the geometry cases,
    print a summary. Bad input ends on one line, exit status 2 (core.cli)."""
    from core.cli import BAD_INPUT, DONE, one_line_errors

    prog = "python -m datasets.synthetic.survey"
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] != "cases":
        print(USAGE, file=sys.stderr)
        return BAD_INPUT
    with one_line_errors(prog):
        rows = generate_cases(args[1] if len(args) > 1 else CASES_DIR, args[2:] or None)
    for r in rows:
        low, high = r["below_lower_bed_min"], r["below_lower_bed_max"]
        below = f"{r['below_lower_bed_mean']:.3f} m ({low:.3f}..{high:.3f})"
        print(f"{r['name']:>13}: {r['frames']} frames in {r['seconds']:.1f} s -> {r['folder']}; furrow depth "
              f"{r['scene_depth_mean']:.3f} m (scene.json), below the lower bed {below}; "
              f"floor rise {r['floor_rise']:.2f} m")
    return DONE


if __name__ == "__main__":
    sys.exit(main())
