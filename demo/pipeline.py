"""The demo's stages: each one calls a user-facing entry point exactly as a user would.

Every stage is a subprocess running ``train.py``, ``evaluate.py``, ``export.py``,
``infer_rgbd.py`` or ``python -m planning`` with Hydra overrides that point it into the demo
folder, so the report can only show what those commands produced.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from core.io import read_json, write_json
from core.viewer import merge_recordings
from demo.config import DemoConfig

log = logging.getLogger(__name__)

SURVEY_NAME = "demo_survey"


@dataclass(frozen=True)
class DemoFolders:
    """Where each stage of one demo run writes; ``poses``: the pose source of its map."""

    out: Path
    data: Path
    poses: str = "given"

    @property
    def train(self) -> Path:
        return self.out / "train"

    @property
    def evaluate(self) -> Path:
        return self.out / "evaluate"

    @property
    def export(self) -> Path:
        return self.out / "export"

    @property
    def bundle(self) -> Path:
        return self.export / "bundle"

    @property
    def sequence(self) -> Path:
        return self.data / "sequences" / SURVEY_NAME

    @property
    def map(self) -> Path:
        """infer_rgbd writes one folder per sequence and pose source below its output dir."""
        return self.out / "map" / f"{SURVEY_NAME}_{self.poses}"

    @property
    def reference_map(self) -> Path:
        """The same survey mapped on its true poses: a reference row, never planned on."""
        return self.out / "map_reference" / f"{SURVEY_NAME}_given"

    @property
    def cleaned(self) -> Path:
        return self.out / "cleanup"

    @property
    def plan(self) -> Path:
        return self.out / "plan"

    @property
    def plan_truth(self) -> Path:
        return self.out / "plan_on_truth"

    @property
    def recording(self) -> Path:
        """The run's live view: the map stage's recording and the plan stage's, merged."""
        return self.out / "live.rrd"

    @property
    def stages(self) -> Path:
        return self.out / "stages.json"

    @property
    def vocabulary(self) -> Path:
        """ORB-SLAM3's vocabulary, built from the training greenhouses' images (not the survey's)."""
        return self.data / "orb_vocabulary.txt"

# Stages whose failure leaves nothing for the later ones to work on.
CRITICAL = ("data", "train", "export", "vocabulary", "map", "cleanup")


class StageFailed(RuntimeError):
    """A stage's command exited non-zero; the message names the stage and its last error line."""


def _run(name: str, command: list[str]) -> float:
    """Run one stage's command with its output shown; returns its wall time in seconds."""
    log.info("== stage %s: %s", name, " ".join(command))
    start = time.perf_counter()
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, errors="replace")
    last_lines: list[str] = []
    for line in proc.stderr:  # echoed as it comes; the last lines explain a failure
        sys.stderr.write(line)
        if line.strip():
            last_lines = (last_lines + [line.strip().split("\r")[-1]])[-3:]
    seconds = time.perf_counter() - start
    if proc.wait() != 0:
        raise StageFailed(f"stage {name!r} failed (exit {proc.returncode}): {' / '.join(last_lines)}")
    log.info("== stage %s done in %.0f s", name, seconds)
    return seconds


def _render_survey(cfg: DemoConfig, layout: DemoFolders) -> None:
    from datasets.synthetic.survey import SurveyConfig, generate_survey

    survey = SurveyConfig(name=SURVEY_NAME, seed=cfg.survey_seed, hall_width=cfg.survey_hall_width,
                          end_x=cfg.survey_end_x, fps=cfg.survey_fps)
    generate_survey(survey, layout.sequence.parent)


def pose_source(cfg: DemoConfig) -> str:
    """``cfg.poses``, with the built-in odometry for ``orbslam3`` when pyorbslam3 does not import."""
    if cfg.poses == "orbslam3":
        try:
            import pyorbslam3  # noqa: F401
        except ImportError as err:
            log.warning("poses: ORB-SLAM3 unavailable (%s), the built-in odometry instead", err)
            return "odometry"
    return cfg.poses


def stage_commands(cfg: DemoConfig, layout: DemoFolders) -> dict[str, list[str]]:
    """The command line of every subprocess stage, in the order they run; the map is built on
    ``layout.poses`` (and, with ``cfg.reference_map``, once more on the true poses)."""
    py = sys.executable
    plan_common = [f"task={cfg.task}"]
    mapping = [py, "infer_rgbd.py", f"input.sequence={layout.sequence}", "semantics.source=bundle",
               f"semantics.bundle={layout.bundle}"]
    commands = {
        "train": [py, "train.py", f"dataset.root={layout.data / 'segmentation'}",
                  "dataset.generate_synthetic=true", *cfg.train_overrides,
                  f"hydra.run.dir={layout.train}", f"run_dir={layout.train}"],
        "evaluate": [py, "evaluate.py", f"checkpoints=[{layout.train}]",
                     f"output_dir={layout.evaluate}", *cfg.evaluate_overrides],
        "export": [py, "export.py", f"run_dir={layout.train}", f"output_dir={layout.export}"],
    }
    pose_args = [f"poses.source={layout.poses}"]
    view = ["viewer=rerun"] if cfg.live_view else []  # each writes live.rrd into its output folder
    if layout.poses == "orbslam3":
        images = layout.data / "segmentation" / "images"  # other greenhouses than the survey's
        commands["vocabulary"] = [py, "-m", "mapping.vocabulary", str(images), str(layout.vocabulary)]
        pose_args.append(f"poses.vocabulary={layout.vocabulary}")
    commands["map"] = [*mapping, *pose_args, f"output.dir={layout.map.parent}", *view, *cfg.map_overrides]
    if cfg.reference_map and layout.poses != "given":
        commands["map_reference"] = [*mapping, "poses.source=given",
                                     f"output.dir={layout.reference_map.parent}", *cfg.map_overrides]
    commands["cleanup"] = [py, "-m", "planning.cleanup", f"map={layout.map / 'grid_map.yaml'}",
                           f"output_dir={layout.cleaned}", *cfg.cleanup_overrides]
    commands["plan"] = [py, "-m", "planning", f"map={layout.cleaned / 'grid_map.yaml'}", *plan_common,
                        f"output_dir={layout.plan}", f"hydra.run.dir={layout.plan}", *view,
                        *cfg.plan_overrides]
    commands["plan_on_truth"] = [py, "-m", "planning", f"map={layout.sequence / 'gt_map.yaml'}", *plan_common,
                                 f"output_dir={layout.plan_truth}", f"hydra.run.dir={layout.plan_truth}",
                                 *cfg.plan_overrides]
    return commands


def _done(name: str, layout: DemoFolders) -> bool:
    """Whether a stage's main output already exists (for ``skip_existing``)."""
    marker = {
        "data": layout.sequence / "groundtruth.txt",
        "train": layout.train / "summary.json",
        "evaluate": layout.evaluate / "comparison.json",
        "export": layout.bundle / "metadata.json",
        "map": layout.map / "metrics.json",
        "map_reference": layout.reference_map / "metrics.json",
        "cleanup": layout.cleaned / "cleanup.json",
        "plan": layout.plan / "plan.json",
        "plan_on_truth": layout.plan_truth / "plan.json",
        "vocabulary": layout.vocabulary,
    }[name]
    return marker.is_file()


def run_demo(cfg: DemoConfig) -> tuple[DemoFolders, dict[str, str]]:
    """Run every stage, recording wall times and failures in ``stages.json``.

    A failed planning stage is recorded and the others go on, so that the report shows why;
    a failed critical stage (``CRITICAL``) stops the run. Returns the layout and the failures.
    """
    layout = DemoFolders(Path(cfg.out_dir), Path(cfg.data_dir), pose_source(cfg))
    layout.out.mkdir(parents=True, exist_ok=True)
    resume = cfg.skip_existing and layout.stages.is_file()
    record = read_json(layout.stages) if resume else {"seconds": {}, "failed": {}}
    times, failed = record["seconds"], record["failed"]
    commands = stage_commands(cfg, layout)
    for name in ("data", *commands):
        if cfg.skip_existing and _done(name, layout) and name in times:
            log.info("== stage %s: outputs exist, skipped", name)
            continue
        failed.pop(name, None)
        start = time.perf_counter()
        try:
            if name == "data":
                _render_survey(cfg, layout)
            else:
                _run(name, commands[name])
        except StageFailed as err:
            failed[name] = str(err)
        times[name] = time.perf_counter() - start
        write_json(layout.stages, record)
        if name in failed and name in CRITICAL:
            break
    parts = [p for p in (layout.map / "live.rrd", layout.plan / "live.rrd") if p.is_file()]
    if cfg.live_view and parts:
        merge_recordings(parts, layout.recording)
    return layout, failed
