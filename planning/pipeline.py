"""``python -m planning``: load a map, build the planners, plan the task, write plan files and pictures.

Outputs (in ``output_dir``): ``plan.csv``, ``plan.json`` and ``plan.png`` of the first planner
(SC-A* by default), ``<planner>/plan.{csv,json}`` for the others, ``comparison.json`` and
``comparison.md`` (the Table 6 view: time, length, turns, violations per planner) and
``comparison.png`` with one panel per planner.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.classes import UNKNOWN
from core.config import to_plain
from core.gridmap import SemanticGridMap
from core.io import write_json, write_text
from core.viewer import Viewer, open_viewer
from planning.baselines import RRT, GridAStar
from planning.cleanup import BREAK_CLOSED, FALLBACK_DIR, ROW_FITTED, load_layer, source_digest
from planning.config import PlanConfig
from planning.draw import draw_plans
from planning.greenhouse import DetectedLayout, detect_layout, fit_robot_width
from planning.io import read_movingai_map, write_plan
from planning.primitives import Costs
from planning.robot import Robot
from planning.runner import Fallback, TaskOutcome, run_legs
from planning.sc_astar import SCAStar
from planning.task import Leg, Task, TaskError, load_task, task_legs
from planning.types import Pose


@dataclass
class PlanRun:
    out_dir: Path
    outcomes: list[TaskOutcome]
    robot: Robot
    robot_note: str = ""  # where the robot's width came from


#: Named map sources (``map=twin``): a name -> a function giving the map and its scene
#: (entrance, exit). The entry point passes them in; planning reads map files only.
MapSources = dict[str, Callable[[], tuple[SemanticGridMap, dict]]]


def load_map(name: str, cfg: PlanConfig, sources: MapSources | None = None) -> tuple[SemanticGridMap, dict]:
    """The map called ``name``: a named source, or a file (STEM.yaml, the authors' .csv, a
    MovingAI .map); the scene (entrance, exit) comes only with a source."""
    sources = sources or {}
    if name in sources:
        return sources[name]()
    path = Path(name)
    if name == "twin":
        raise ValueError("map: twin is a data source that python -m planning passes in; give a map file here")
    if path.suffix.lower() == ".map":
        return read_movingai_map(path, cfg.map_resolution), {}
    return SemanticGridMap.load(path), {}


def fallback_path(cfg: PlanConfig, sources: MapSources | None = None) -> Path | None:
    """The fallback map's file (``fallback_map``): ``auto`` finds the one the cleanup wrote beside
    ``map`` (``fallback/grid_map.yaml``), if any; None for none."""
    if cfg.fallback_map is None or cfg.map in (sources or {}):
        return None
    if cfg.fallback_map == "auto":
        path = Path(cfg.map).parent / FALLBACK_DIR / "grid_map.yaml"
        return path if path.is_file() else None
    path = Path(cfg.fallback_map)
    if not path.is_file():
        raise FileNotFoundError(f"fallback_map: {path} not found (auto: the cleanup's fallback/ beside "
                                "the map, if any; null: none)")
    return path


def load_fallback(path: Path, grid: SemanticGridMap) -> tuple[SemanticGridMap, np.ndarray | None]:
    """The fallback map at ``path`` and its cleanup layer; it must cover ``grid``'s cells exactly
    and, when the cleanup made it, have been cleaned from the map ``grid`` is or was cleaned from
    (``planning.cleanup.source_digest``)."""
    fallback = SemanticGridMap.load(path)

    def cells(g: SemanticGridMap) -> str:
        return f"{g.shape} cells of {g.resolution} m from {tuple(float(v) for v in g.origin)}"

    if cells(fallback) != cells(grid):
        raise ValueError(f"fallback_map: {path} is not on the grid of the map planned on "
                         f"({cells(fallback)} against {cells(grid)})")
    made = (fallback.metadata or {}).get("cleanup") or {}
    made_from, planned_from = made.get("source_digest"), source_digest(grid)
    if made_from and planned_from and made_from != planned_from:
        source = made.get("source", "?")
        raise ValueError(f"fallback_map: {path} was cleaned from another map ({source}, fingerprint "
                         f"{made_from}) than the map planned on (fingerprint {planned_from}); clean "
                         "the map again or set fallback_map=null")
    return fallback, load_layer(fallback, path)


def _task_beds(task: Task) -> list[int] | None:
    beds = [g.bed for g in task.goals if g.bed is not None]
    return beds or None


def make_robot(cfg: PlanConfig, task: Task, sources: MapSources | None = None) -> tuple[Robot, str]:
    """The robot of the config and a note on its width; ``width_m: auto`` is fitted to the beds
    of ``robot.fit_on``, which may not be the map planned on."""
    r = cfg.robot
    if r.width_m != "auto":
        return Robot(r.length_m, float(r.width_m), r.track_width_m), "width given (robot.width_m)"
    files = "twin" not in (r.fit_on, cfg.map)
    if r.fit_on == cfg.map or files and Path(r.fit_on).resolve() == Path(cfg.map).resolve():
        raise ValueError(
            f"robot.fit_on: {r.fit_on} is the map planned on; fit the width on another map "
            "(a robot is built once), or give robot.width_m"
        )
    grid, _ = load_map(r.fit_on, cfg, sources)
    layout, why = _detect(grid)
    if layout is None:
        raise ValueError(f"robot.fit_on: {r.fit_on} shows no greenhouse layout to fit the width to ({why})")
    width = fit_robot_width(
        grid, layout, beds=_task_beds(task), track_width_m=r.track_width_m,
        end_tolerance_m=cfg.bed_end_tolerance_m,
    )
    return Robot(r.length_m, width, r.track_width_m), f"width {width:.2f} m fitted to the beds of {r.fit_on}"


def make_planner(
    name: str, cfg: PlanConfig, *, grid: SemanticGridMap, robot: Robot
) -> SCAStar | GridAStar | RRT:
    """The planner called ``name`` with the settings of ``cfg``."""
    b = cfg.baselines
    if name == "sc_astar":
        s = cfg.search
        return SCAStar(
            grid,
            robot,
            costs=Costs(
                step=cfg.costs.step, reverse=cfg.costs.reverse, turn=cfg.costs.turn, edge=cfg.costs.edge
            ),
            check_turn_sweep=s.check_turn_sweep,
            turn_zone=s.turn_zone,
            max_expansions=s.max_expansions,
            time_budget_s=s.time_budget_s,
            prune_dead_ends=s.prune_dead_ends,
            lateral_shift_cells=s.lateral_shift_cells,
            landmarks=s.landmarks,
        )
    centre = {"inflation_m": b.inflation_m, "centre_classes": b.centre_classes}
    if name == "astar":
        return GridAStar(
            grid, robot, **centre, corner_cutting=b.corner_cutting, max_expansions=cfg.search.max_expansions
        )
    return RRT(
        grid,
        robot,
        **centre,
        seed=b.rrt_seed,
        step_m=b.rrt_step_m,
        goal_bias=b.rrt_goal_bias,
        goal_tolerance_m=b.rrt_goal_tolerance_m,
        max_iterations=b.rrt_max_iterations,
    )


def _detect(grid: SemanticGridMap) -> tuple[DetectedLayout | None, str]:
    """The map's greenhouse layout, or None and why none was found."""
    try:
        return detect_layout(grid), ""
    except ValueError as err:
        return None, str(err)


def comparison_table(outcomes: list[TaskOutcome]) -> str:
    """Markdown table in the form of Table 6."""
    lines = [
        "| planner | status | time (ms) | length (m) | turns | violations | turn violations | legs ok |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for o in outcomes:
        m = o.totals()
        lines.append(
            f"| {o.planner} | {m['status']} | {m['time_s'] * 1000:.1f} | {m['length_m']:.2f} | "
            f"{m['turns']} | {m['violations']} | {m['turn_violations']} | {m['legs_ok']}/{m['legs']} |"
        )
    return "\n".join(lines) + "\n"


def show_plans(viewer: Viewer, grid: SemanticGridMap, outcomes: list[TaskOutcome]) -> None:
    """viewer=rerun: the map planned on with each planner's path over it (``plan/grid/<planner>``)
    and the paths on the ground of the map frame (``world/plan/<planner>``), as static data."""
    viewer.time(None)
    paths = {o.planner: np.array([(w.x, w.y) for _, w in o.waypoints]).reshape(-1, 2) for o in outcomes}
    viewer.grid("plan/grid", grid.classes, grid.origin, grid.resolution, paths)
    for name, xy in paths.items():
        viewer.line(f"world/plan/{name}", np.column_stack([xy, np.zeros(len(xy))]))
    viewer.close()


def drawn_layer(
    cleanup: np.ndarray | None, fallback_layer: np.ndarray | None, outcomes: list[TaskOutcome]
) -> np.ndarray | None:
    """The edits ``plan.png`` draws: the planned map's cleanup layer, with the fallback map's fitted
    furrow rows and closed breaks over it when a leg was planned there (the edits that let it
    through)."""
    if fallback_layer is None or not any(leg.on_fallback for o in outcomes for leg in o.legs):
        return cleanup
    base = np.zeros(fallback_layer.shape, np.int8) if cleanup is None else cleanup
    through = np.isin(fallback_layer, (ROW_FITTED, BREAK_CLOSED))
    return np.where(through, fallback_layer, base).astype(np.int8)


def sc_fallback(cfg: PlanConfig, task: Task, grid: SemanticGridMap, robot: Robot) -> Fallback:
    """SC-A* on the fallback map, with the task's legs placed there, built when a bed first needs it."""

    def build() -> tuple[SCAStar, list[Leg]] | None:
        layout, _ = _detect(grid)
        sc = make_planner("sc_astar", cfg, grid=grid, robot=robot)
        try:
            return sc, task_legs(task, sc.tables, grid=grid, layout=layout,
                                 end_tolerance_m=cfg.bed_end_tolerance_m, bed_motion=cfg.search.bed_motion)
        except TaskError:
            return None

    return Fallback(grid, build)


def run(cfg: PlanConfig, sources: MapSources | None = None) -> PlanRun:
    """Plan the task of ``cfg`` with every planner listed and write the outputs; ``sources``
    are the named maps (``twin``) the entry point offers."""
    grid, scene = load_map(cfg.map, cfg, sources)
    if not (grid.classes != UNKNOWN).any():  # bad input, not a task left undone: nothing is written
        raise ValueError(f"map: {cfg.map} has no observed cell ({grid.classes.size} cells, every one "
                         "unknown): nothing to plan on")
    cleanup = None if cfg.map in (sources or {}) else load_layer(grid, cfg.map)
    viewer = open_viewer(cfg.viewer, cfg.rerun, Path(cfg.output_dir) / "live.rrd", grid.class_table)
    task = load_task(cfg.task)
    if scene:
        task.entrance = task.entrance or tuple(scene["entrance"])
        task.exit = task.exit or tuple(scene["exit"])
    layout, no_layout = _detect(grid)
    robot, robot_note = make_robot(cfg, task, sources)
    sc = make_planner("sc_astar", cfg, grid=grid, robot=robot)
    where = fallback_path(cfg, sources)
    fallback, fallback_layer = (None, None) if where is None else load_fallback(where, grid)
    # Goal states are placed with SC-A*'s tables, so every planner gets the same legs.
    try:
        legs = task_legs(task, sc.tables, grid=grid, layout=layout, end_tolerance_m=cfg.bed_end_tolerance_m,
                         bed_motion=cfg.search.bed_motion)
    except TaskError as err:
        # the map cannot hold the task at all (no paved path, nowhere to stand): one undone leg
        # carries the reason, so that the outputs are written and the CLI exits 1 with it
        x0, _, y0, _ = grid.extent
        why = f"{err} ({no_layout})" if no_layout else str(err)
        legs = [Leg("the task", Pose(x0, y0), None, error=f"goal invalid: {why}")]
    outcomes = []
    for name in cfg.planners:
        planner = sc if name == "sc_astar" else make_planner(name, cfg, grid=grid, robot=robot)
        backup = None if fallback is None or name != "sc_astar" else sc_fallback(cfg, task, fallback, robot)
        outcomes.append(
            run_legs(
                planner, legs, grid=grid, robot=robot, check_turn_sweep=cfg.search.check_turn_sweep,
                must_satisfy_theta=name == "sc_astar", fallback=backup,
            )
        )
    cleanup = drawn_layer(cleanup, fallback_layer, outcomes)
    out = Path(cfg.output_dir)
    info = {
        "map": cfg.map,
        "resolution": grid.resolution,
        "shape": list(grid.shape),
        "cleanup": (grid.metadata or {}).get("cleanup"),
        "fallback_map": None if where is None else str(where),
        "robot": {
            "length_m": robot.length_m,
            "width_m": robot.width_m,
            "track_width_m": robot.track_width_m,
            "note": robot_note,
        },
        "layout": layout.to_dict() if layout else None,
        "config": to_plain(cfg),
    }
    for k, outcome in enumerate(outcomes):
        write_plan(out if k == 0 else out / outcome.planner, outcome, info)
    write_json(out / "comparison.json", {o.planner: o.totals() for o in outcomes})
    write_text(out / "comparison.md", comparison_table(outcomes))
    title = (
        f"{cfg.map}: robot {robot.length_m:.2f} x {robot.width_m:.2f} m, tracks {robot.track_width_m:.2f} m"
    )
    drawing = {"footprint_every_m": cfg.footprint_every_m, "title": title, "cleanup_layer": cleanup}
    draw_plans(grid, robot, outcomes[:1], path=out / "plan.png", **drawing)
    if len(outcomes) > 1:
        draw_plans(grid, robot, outcomes, path=out / "comparison.png", **drawing)
    show_plans(viewer, grid, outcomes)
    return PlanRun(out, outcomes, robot, robot_note)
