"""Typed config of ``python -m planning`` (conf/plan.yaml); defaults are the paper's values."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from core.config import require, to_typed
from core.viewer import RerunConfig
from planning.task import BED_END_TOLERANCE_M, BED_MOTIONS

ROBOT_PROFILES = Path(__file__).resolve().parents[1] / "conf" / "robot"

PLANNERS = ("sc_astar", "astar", "rrt")


@dataclass
class RobotConfig:
    """Figure 7: chassis length, outer width and track width, metres (profiles in conf/robot/).

    ``width_m: auto`` fits the width to the beds of another map, ``fit_on`` (``twin`` or a map
    file), never to the map planned on: a robot is built once and then drives any greenhouse.
    """

    length_m: float = 0.8
    width_m: float | str = 1.35  # conf/robot/paper.yaml (a test keeps them equal)
    track_width_m: float = 0.10
    fit_on: str | None = None

    def __post_init__(self) -> None:
        require(self.length_m >= 0, "robot.length_m", "must be non-negative")
        require(self.track_width_m >= 0, "robot.track_width_m", "must be non-negative")
        if isinstance(self.width_m, str):
            require(self.width_m == "auto", "robot.width_m", f"must be metres or auto, got {self.width_m!r}")
            require(self.fit_on is not None, "robot.fit_on",
                    "width_m: auto needs the map to fit the width to (twin or a map file)")
        else:
            require(self.width_m >= 2 * self.track_width_m, "robot.width_m", "must hold both tracks")
            require(self.fit_on is None, "robot.fit_on", "is used only with width_m: auto")


def robot_profile(name: str = "paper") -> RobotConfig:
    """The robot profile ``conf/robot/<name>.yaml`` (what ``robot=<name>`` selects), validated."""
    path = ROBOT_PROFILES / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in ROBOT_PROFILES.glob("*.yaml"))
        raise FileNotFoundError(f"{path}: no robot profile {name!r} (known: {known})")
    return to_typed(yaml.safe_load(path.read_text()), RobotConfig)


@dataclass
class CostConfig:
    """Cost per metre forward, factor for reversing (>= 1), cost of a 45 degree turn, cost per track
    cell on a furrow's edge per state entered (metre-equivalents; planning/primitives.py).

    The edge cost is not the paper's (its cost model is ``edge = 0``, the library's ``Costs()``):
    measured on the imperfect-map benchmark and confirmed on the demo's built map, it keeps the
    tracks off furrow edges that a map places a cell wrong (docs/planning.md).
    """

    step: float = 1.0
    reverse: float = 1.0
    turn: float = 0.2
    edge: float = 1.0

    def __post_init__(self) -> None:
        require(self.step > 0, "costs.step", "must be positive")
        require(self.reverse >= 1, "costs.reverse", "must be >= 1 (the heuristic assumes it)")
        require(self.turn >= 0, "costs.turn", "must be non-negative")
        require(self.edge >= 0, "costs.edge", "must be non-negative")


@dataclass
class SearchConfig:
    """SC-A* options: turn-sweep check, where turning is allowed, budgets, dead-end pruning, landmarks,
    lateral shifts, and how a bed is worked (``bed_motion``)."""

    check_turn_sweep: bool = True
    turn_zone: list[str] | None = field(default_factory=lambda: ["paved_path"])
    max_expansions: int = 50_000_000
    time_budget_s: float = 30.0
    prune_dead_ends: bool = True  # exact: skip moves into runs where the robot can never turn
    landmarks: int = 2  # exact landmark lower bounds added to the heuristic (planning/landmarks.py); 0 = off
    lateral_shift_cells: int = 0  # shift one cell sideways over this many (planning/primitives.py); 0 = off
    bed_motion: str = "row"  # row: along the fitted rows (planning/rows.py); lattice: on the 8 headings

    def __post_init__(self) -> None:
        require(self.bed_motion in BED_MOTIONS, "search.bed_motion", f"must be one of {BED_MOTIONS}")
        require(
            self.lateral_shift_cells == 0 or self.lateral_shift_cells >= 2,
            "search.lateral_shift_cells",
            "must be 0 (off) or at least 2",
        )
        require(self.max_expansions > 0, "search.max_expansions", "must be positive")
        require(self.landmarks >= 0, "search.landmarks", "must be >= 0 (0 = off)")
        require(self.time_budget_s >= 0, "search.time_budget_s", "must be >= 0 (0 = no limit)")


@dataclass
class BaselineConfig:
    """Centre-point baselines: inflation (null = inscribed radius min(L, W) / 2), classes, A*/RRT options."""

    inflation_m: float | None = None
    centre_classes: list[str] = field(default_factory=lambda: ["planting_bed", "furrow", "paved_path"])
    corner_cutting: bool = False
    rrt_seed: int = 0
    rrt_step_m: float = 0.25
    rrt_goal_bias: float = 0.1
    rrt_goal_tolerance_m: float = 0.5
    rrt_max_iterations: int = 20000

    def __post_init__(self) -> None:
        require(self.inflation_m is None or self.inflation_m >= 0, "baselines.inflation_m", "must be >= 0")
        require(self.rrt_step_m > 0, "baselines.rrt_step_m", "must be positive")
        require(0 <= self.rrt_goal_bias <= 1, "baselines.rrt_goal_bias", "must be in 0..1")
        require(self.rrt_max_iterations > 0, "baselines.rrt_max_iterations", "must be positive")


@dataclass
class TwinMapConfig:
    """The digital twin greenhouse planned on when ``map`` is ``twin``."""

    seed: int = 0
    hall_width: float = 56.0
    growth_stage: int = 21
    resolution: float = 0.05

    def __post_init__(self) -> None:
        require(self.resolution > 0, "twin.resolution", "must be positive")


@dataclass
class PlanConfig:
    """``map``: a map file (.yaml, authors' .csv, MovingAI .map) or ``twin``; ``task``: a task YAML."""

    map: str = "twin"
    map_resolution: float = 1.0  # cell size of a MovingAI .map (they carry none)
    # auto: the cleanup's row-fitted map beside ``map`` (fallback/grid_map.yaml) when there is one;
    # a bed the robot cannot work on ``map`` is planned there (planning.runner.Fallback); null: never
    fallback_map: str | None = "auto"
    twin: TwinMapConfig = field(default_factory=TwinMapConfig)
    task: str = "conf/tasks/paper_system_test.yaml"
    planners: list[str] = field(default_factory=lambda: list(PLANNERS))
    robot: RobotConfig = field(default_factory=RobotConfig)
    costs: CostConfig = field(default_factory=CostConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    baselines: BaselineConfig = field(default_factory=BaselineConfig)
    bed_end_tolerance_m: float = BED_END_TOLERANCE_M
    footprint_every_m: float | None = None  # null = a twelfth of the map's longer side
    output_dir: str = "outputs/plan"
    viewer: str = "none"  # none | rerun: the map and the paths to rerun (core/viewer.py)
    rerun: RerunConfig = field(default_factory=RerunConfig)

    def __post_init__(self) -> None:
        require(
            len(self.planners) >= 1 and all(p in PLANNERS for p in self.planners),
            "planners",
            f"must be a non-empty list drawn from {PLANNERS}",
        )
        require(self.bed_end_tolerance_m >= 0, "bed_end_tolerance_m", "must be >= 0")
        require(
            self.footprint_every_m is None or self.footprint_every_m > 0,
            "footprint_every_m",
            "must be null (automatic) or positive",
        )
