"""Typed config of ``python -m demo`` (conf/demo.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field

from core.config import require


@dataclass
class DemoConfig:
    """Where the demo writes, and the unseen greenhouse it maps and plans in."""

    out_dir: str = "outputs/demo"
    data_dir: str = "data/demo"
    # The unseen greenhouse: a seed no training greenhouse uses, wide enough for bed 15.
    survey_seed: int = 101
    survey_hall_width: float = 28.0
    survey_end_x: float = 24.5
    survey_fps: float = 10.0
    # Stage options passed to the entry points as Hydra overrides.
    train_overrides: list[str] = field(default_factory=lambda: ["experiment=quick"])
    evaluate_overrides: list[str] = field(default_factory=lambda: ["profile.repeats=5"])
    map_overrides: list[str] = field(default_factory=lambda: ["fusion.max_depth=5.0"])
    # no break closing: the map alone leads the tracks into the furrows' mouths
    cleanup_overrides: list[str] = field(default_factory=lambda: ["close_furrow_breaks_m=null"])
    plan_overrides: list[str] = field(default_factory=list)
    task: str = "conf/tasks/paper_system_test.yaml"
    # The poses the map is built on, as a user without true poses would: orbslam3 (the paper's
    # SLAM; odometry when pyorbslam3 is not installed) or odometry; given = the survey's TRUE poses.
    poses: str = "orbslam3"
    reference_map: bool = True  # also map on the true poses, shown as a reference row only
    skip_existing: bool = False  # reuse a stage's outputs when they are already there
    # viewer=rerun for the map and plan stages, their recordings merged into <out_dir>/live.rrd
    live_view: bool = True

    def __post_init__(self) -> None:
        require(self.survey_hall_width >= 24.0, "survey_hall_width",
                "the paper's task needs bed 15: use a hall of at least 24 m")
        require(0 < self.survey_end_x <= self.survey_hall_width - 1.0, "survey_end_x",
                "must lie inside the hall, at least 1 m from the far wall")
        require(self.survey_fps > 0, "survey_fps", "must be positive")
        require(self.poses in ("orbslam3", "odometry", "given"), "poses",
                "must be orbslam3, odometry or given")
