"""Planning on imperfect maps: plan on the degraded map, count the crop crushed on the true one.

For every map of ``benchmarks.imperfect_maps`` (the twin's beds with slanted rows as the truth,
and that truth degraded as a reconstruction is), the paper's robot (conf/robot/paper.yaml, not
fitted to any of these maps) works the task's beds:

1. on the true map, with SC-A*: which bed legs the robot can do at all (the reference);
2. on the observed map, after the cleanup stage (``planning.cleanup`` with its defaults; SC-A*
   works a bed it blocks on the cleanup's fallback map, as ``python -m planning`` does), with
   SC-A* and the grid A* / RRT baselines; every path is then checked cell by cell against the
   *true* map (``planning.evaluate.evaluate_path``): its violations there are crop crushed.

Reported per planner and per SC-A* variant (beds worked along their rows or on the lattice,
lateral shifts, edge cost, which cleanup, with or without the fallback map): the share of the
bed legs possible on the truth that were completed on the observed map, the share of completed
bed legs with 0 violations against the truth, the mean violations per completed leg and the
search time per leg; for the defaults, the same shares by the lateral room the truth leaves
each bed (``lateral_room``). The variants are the measurement behind ``search.bed_motion``,
``search.lateral_shift_cells``, ``costs.edge``, the cleanup defaults and ``fallback_map``.

    .venv/bin/python -m benchmarks.bench_imperfect_maps            # the 50-map set
    .venv/bin/python -m benchmarks.bench_imperfect_maps --quick    # 10 maps, SC-A* only
"""

from __future__ import annotations

import argparse
import math
import re
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.common import RESULTS_DIR, write_result
from benchmarks.imperfect_maps import DEFAULT_SEEDS, DEFAULT_SEVERITIES, ImperfectMap, imperfect_maps
from core.gridmap import SemanticGridMap
from core.io import read_json
from core.machine import machine_line
from mapping.measure import (
    built_map_sequence,
    map_from_world_points,
    truth_under_built_map,
)
from planning.baselines import RRT, GridAStar
from planning.cleanup import CleanupConfig, clean_map, fallback_config
from planning.config import PlanConfig, robot_profile
from planning.constraint import states_ok
from planning.draw import draw_plans
from planning.evaluate import evaluate_path, waypoints_in_frame
from planning.greenhouse import detect_layout
from planning.primitives import Costs
from planning.robot import Robot
from planning.rows import RowError, bed_axis
from planning.runner import Fallback, LegOutcome, TaskOutcome, run_legs
from planning.sc_astar import SCAStar
from planning.task import TaskError, parse_task, task_legs


def paper_robot(width_m: float | None = None) -> Robot:
    """The robot of conf/robot/paper.yaml (its width replaced by ``width_m`` when given)."""
    profile = robot_profile("paper")
    return Robot(profile.length_m, width_m or float(profile.width_m), profile.track_width_m)


BEDS = (3, 8, 13)
TURN_ZONE = ["paved_path"]


ROW_FIT_MARGIN_M = CleanupConfig().fallback_fit_furrow_rows_margin_m  # the fallback map's margin
CLEANUPS = {
    "none": None,
    "default": CleanupConfig(),  # conf/cleanup.yaml: seams, path-edge specks, short breaks, bed padding
    "fallback": fallback_config(CleanupConfig()),  # the fallback map: the row fit, no bed padding
    "pole padding fallback": fallback_config(CleanupConfig(pad_poles_m=0.05)),
    "row fit": CleanupConfig(fit_furrow_rows_margin_m=ROW_FIT_MARGIN_M),  # the defaults plus the row fit
    "row fit, no margin": CleanupConfig(fit_furrow_rows_margin_m=0.0),  # every cell centre in the band
    "no breaks": CleanupConfig(close_furrow_breaks_m=None),  # the defaults less the furrow breaks
    "no padding": CleanupConfig(pad_beds_m=None),  # the defaults less the bed padding
    "pole padding": CleanupConfig(pad_poles_m=0.05),  # the defaults plus a cell's keep-out around poles
}


@dataclass(frozen=True)
class Variant:
    """One way of planning on the observed map: a planner, how it works a bed, its lateral shifts,
    its edge cost, the cleanup used and the cleanup of the fallback map for the beds the first
    map does not let it work (``python -m planning``'s ``fallback_map``; None: no fallback)."""

    name: str
    planner: str = "sc_astar"
    bed_motion: str = "row"  # conf/plan.yaml search.bed_motion
    shift_cells: int = 0
    cleanup: str = "default"
    edge: float = 1.0  # conf/plan.yaml
    fallback: str | None = None


BUILT_EXTRA = "SC-A*, lattice, cleanup default"  # the defaults before row following
NO_PADDING = "SC-A*, row following, cleanup without bed padding"
POLE_PADDING = "SC-A*, row following, cleanup default plus pole padding (5 cm), row-fitted fallback map"
ROW_FIT = f"SC-A*, row following, cleanup with the row fit ({1000 * ROW_FIT_MARGIN_M:g} mm margin)"
NO_FALLBACK = "SC-A*, row following, cleanup default, no fallback map"
VARIANTS = (
    Variant("SC-A* (the defaults: row following, cleanup default, row-fitted fallback map)",
            fallback="fallback"),
    Variant(NO_FALLBACK),  # also reported for built maps
    Variant(ROW_FIT, cleanup="row fit"),  # also reported for built maps
    Variant("SC-A*, row following, cleanup with the row fit (no margin)", cleanup="row fit, no margin"),
    Variant("SC-A*, row following, no cleanup", cleanup="none"),
    Variant("SC-A*, row following, cleanup without furrow breaks", cleanup="no breaks"),
    Variant(NO_PADDING, cleanup="no padding"),  # also reported for built maps
    Variant(POLE_PADDING, cleanup="pole padding", fallback="pole padding fallback"),  # also for built maps
    Variant(BUILT_EXTRA, bed_motion="lattice"),
    Variant("SC-A*, lattice, cleanup with the row fit", bed_motion="lattice", cleanup="row fit"),
    Variant("SC-A*, lattice K=8", bed_motion="lattice", shift_cells=8),
    Variant("SC-A*, lattice, edge cost 0 (the paper's costs)", bed_motion="lattice", edge=0.0),
    Variant("grid A*", planner="astar"),
    Variant("RRT", planner="rrt"),
)


class MapRun:
    """One map's cleaned versions, SC-A* tables and legs, built once and shared by the variants."""

    def __init__(self, m: ImperfectMap | BuiltMap, robot: Robot, beds: tuple[int, ...] = BEDS) -> None:
        self.m = m
        self.robot = robot
        self.beds = beds
        self._grids: dict[str, SemanticGridMap] = {}
        self._legs: dict[tuple[str, int, float, str], tuple[SCAStar, list] | None] = {}

    def grid(self, cleanup: str) -> SemanticGridMap:
        if cleanup not in self._grids:
            cfg = CLEANUPS[cleanup]
            self._grids[cleanup] = self.m.observed if cfg is None else clean_map(self.m.observed, cfg).grid
        return self._grids[cleanup]

    def legs(
        self, grid: SemanticGridMap, key: tuple[str, int, float, str], scene: dict
    ) -> tuple[SCAStar, list] | None:
        """SC-A* for the map and the task's legs from the entrance to the exit of ``scene`` (in
        ``grid``'s frame; goal states from its tables, so that every planner gets the same legs,
        as in python -m planning); None when none can be placed."""
        if key not in self._legs:
            self._legs[key] = None
            try:
                layout = detect_layout(grid)
                sc = SCAStar(grid, self.robot, Costs(edge=key[2]), turn_zone=TURN_ZONE,
                             lateral_shift_cells=key[1])
                task = parse_task({"goals": [{"bed": b} for b in self.beds], "end": "exit",
                                   "entrance": scene["entrance"], "exit": scene["exit"]})
                self._legs[key] = sc, task_legs(task, sc.tables, grid=grid, layout=layout, bed_motion=key[3])
            except (ValueError, TaskError):
                pass
        return self._legs[key]

    def plan(self, variant: Variant, on_truth: bool = False) -> TaskOutcome | None:
        grid = self.m.truth if on_truth else self.grid(variant.cleanup)
        sc_only = variant.planner == "sc_astar"
        key = ("truth" if on_truth else variant.cleanup, variant.shift_cells if sc_only else 0,
               variant.edge if sc_only else 0.0, variant.bed_motion)
        built = self.legs(grid, key, self.m.truth_scene if on_truth else self.m.scene)
        if built is None:
            return None
        sc, legs = built
        planner = sc if variant.planner == "sc_astar" else _baseline(variant.planner, grid, self.robot)
        fallback = None
        if variant.fallback is not None and not on_truth:
            other = self.grid(variant.fallback)
            fallback = Fallback(other, lambda: self.legs(other, (variant.fallback, *key[1:]), self.m.scene))
        return run_legs(planner, legs, grid=grid, robot=self.robot, must_satisfy_theta=False,
                        fallback=fallback)


@dataclass(frozen=True)
class BuiltMap:
    """A map ``infer_rgbd.py`` built (estimated poses, network labels), with the twin's truth under
    it in the truth's own frame and cells (``mapping.measure.truth_under_map``) and the transform
    that carries a path planned on the map onto the truth: the true poses serve only to place
    the truth, as in its metrics. ``scene`` holds the entrance and exit in the map's frame,
    ``truth_scene`` in the truth's."""

    name: str
    truth: SemanticGridMap
    observed: SemanticGridMap
    scene: dict
    truth_scene: dict
    truth_from_map: np.ndarray
    beds: tuple[int, ...] = BEDS
    severity: float = float("nan")


def built_name(out_dir: str | Path) -> str:
    """``built_<folder above>_<folder>``: maps of one sequence built two ways keep apart."""
    out = Path(out_dir)
    return f"built_{out.parent.name}_{out.name}"


def built_map(out_dir: str | Path) -> BuiltMap:
    """The map in an ``infer_rgbd.py`` output folder and its sequence's true raster in its frame."""
    out = Path(out_dir)
    grid = SemanticGridMap.load(out / "grid_map.yaml")
    under = truth_under_built_map(out)
    if under is None:
        raise FileNotFoundError(f"{out}: its sequence has no gt_map.yaml to judge plans on")
    truth, truth_from_map = under
    twin = read_json(built_map_sequence(out) / "scene.json")
    ends = map_from_world_points(truth_from_map, np.array([twin["entrance"], twin["exit"]], float))
    x0, x1, _, _ = grid.extent  # the survey maps part of the hall: its exit is where the map ends
    ends[:, 0] = np.clip(ends[:, 0], x0, x1)
    scene = {"entrance": ends[0].tolist(), "exit": ends[1].tolist()}
    on_truth = map_from_world_points(np.linalg.inv(truth_from_map), ends)  # the same ends on the truth
    truth_scene = {"entrance": on_truth[0].tolist(), "exit": on_truth[1].tolist()}
    beds = _common_beds(grid, truth)
    return BuiltMap(built_name(out), truth, grid, scene, truth_scene, truth_from_map, beds)


def _common_beds(grid: SemanticGridMap, truth: SemanticGridMap) -> tuple[int, ...]:
    """The beds numbered on both maps' layouts (BEDS when either has none): a built map is judged
    on every bed its survey saw, not on three."""
    try:
        seen, true = ({b.index for b in detect_layout(g).beds} for g in (grid, truth))
    except ValueError:
        return BEDS
    return tuple(sorted(seen & true)) or BEDS


def _baseline(name: str, grid: SemanticGridMap, robot: Robot) -> GridAStar | RRT:
    return GridAStar(grid, robot) if name == "astar" else RRT(grid, robot, seed=0)


def _bed_legs(outcome: TaskOutcome | None) -> dict[str, tuple[bool, list]]:
    """Per bed leg name: (completed, waypoints). The way back from a bed counts as completed only
    when the way up it was: a robot that never went up a bed has not worked it, however easily
    it reaches the path in front of it."""
    if outcome is None:
        return {}
    legs = {leg.leg.name: (leg.result.found, leg.result.waypoints)
            for leg in outcome.legs if leg.leg.name.startswith("bed ")}
    for name, (_, waypoints) in list(legs.items()):
        up = name.replace(": back to the path", ": up to the far end")
        if up != name and not legs.get(up, (False, []))[0]:
            legs[name] = (False, waypoints)
    return legs


def undone_cause(reason: str) -> str:
    """The kind of a planner's reason for a bed leg it did not do, for counting: what the first
    state it could not take stands on ("track on planting_bed"), or the search's own verdict."""
    blocked = re.search(r"next, centred at [^:]*: (track on \w+|body on \w+|[^;(]+)", reason)
    if blocked:
        return blocked.group(1).strip()
    for kind in ("unreachable", "no state along its rows", "start invalid", "goal invalid"):
        if kind in reason:
            return kind
    return "other"


def _undone(outcome: TaskOutcome | None, possible: dict[str, bool]) -> list[dict]:
    """The bed legs possible on the truth that the plan did not do, each with its reason. A bed
    whose goals could not be placed is one leg named after the bed, with the error as reason."""
    legs = {} if outcome is None else {leg.leg.name: leg for leg in outcome.legs}
    done = _bed_legs(outcome)
    undone = []
    for name, ok in possible.items():
        if not ok or done.get(name, (False,))[0]:
            continue
        leg = legs.get(name) or legs.get(name.split(":")[0])
        if leg is None:
            reason, cause = None, "no legs (no layout or task on the map)"
        elif leg.result.found:  # a way back from a bed the robot never went up
            reason, cause = None, "its way up was not done"
        else:
            reason = getattr(leg.leg, "error", "") or leg.result.reason or ""
            cause = undone_cause(reason)
        undone.append({"leg": name, "reason": reason, "cause": cause})
    return undone


def reference(run: MapRun) -> dict[str, bool]:
    """The bed legs the robot can do on the true map: those SC-A* completes there working the beds
    along their rows or on the lattice with K=8 lateral shifts (which follows the rows' drift)."""
    possible: dict[str, bool] = {}
    for variant in (Variant("truth, rows"), Variant("truth, K=8", bed_motion="lattice", shift_cells=8)):
        for name, (ok, _) in _bed_legs(run.plan(variant, on_truth=True)).items():
            possible[name] = possible.get(name, False) or ok
    return possible


ROOM_STEP_M, ROOM_REACH_M = 0.005, 0.2
END_TOLERANCE_M = PlanConfig().bed_end_tolerance_m  # how near a bed's far end its drive must reach
ROOM_BINS = ((0.0, 1.0, "< 1 cell"), (1.0, 2.0, "1-2 cells"), (2.0, math.inf, ">= 2 cells"))


def lateral_room(grid: SemanticGridMap, robot: Robot, beds: tuple[int, ...]) -> dict[int, float]:
    """Per bed, the sideways room the truth ``grid`` leaves a drive up it, in cells of ``grid``.

    The straight drive along the bed's axis fitted on ``grid`` (``planning.rows.bed_axis``), from
    the path's edge until the front is as near the far end as the planner asks
    (``bed_end_tolerance_m``: a bed may end at the map's edge), is shifted sideways in ``ROOM_STEP_M``
    steps up to ``ROOM_REACH_M`` either way; the room is the span of the shifts at which every
    state holds Theta (0 where none does or the bed is not found). A map whose furrow edges are
    off by a cell cannot be expected to place the tracks where the truth leaves less than that.
    """
    try:
        layout = detect_layout(grid)
    except ValueError:
        return {}
    shifts = np.arange(-ROOM_REACH_M, ROOM_REACH_M + 1e-9, ROOM_STEP_M)
    room = {}
    for bed in layout.beds:
        if bed.index not in beds:
            continue
        try:
            axis = bed_axis(grid, layout, bed, robot)
        except RowError:
            room[bed.index] = 0.0
            continue
        step = layout.beds_towards_y
        far = (bed.y_max if step > 0 else bed.y_min) - step * (robot.length_m / 2 + END_TOLERANCE_M)
        depth = np.linspace(0.0, axis.depth_at(far), int(abs(axis.depth_at(far))) + 2)
        xs, ys = axis.point(depth)
        theta = math.atan2(ys[-1] - ys[0], xs[-1] - xs[0])
        ok = sum(bool(states_ok(grid, robot, xs + d, ys, theta).all()) for d in shifts)
        room[bed.index] = ok * ROOM_STEP_M / grid.resolution
    return room


def room_bin(cells: float | None) -> str:
    """The ``ROOM_BINS`` label of a bed's lateral room (``lateral_room``); "not found" for None."""
    if cells is None:
        return "not found"
    return next(label for lo, hi, label in ROOM_BINS if lo <= cells < hi)


def judge(
    run: MapRun, variant: Variant, possible: dict[str, bool], room: dict[int, float] | None = None
) -> dict:
    """Plan on the observed map; judge every completed bed leg on the true map. ``done`` counts
    the completed legs that are possible on the truth; ``clean`` and ``violations`` cover every
    completed leg, also one the truth does not allow (the map let the robot onto a bed it cannot
    work: the crop it crushes there counts). ``legs`` keeps each bed leg possible or completed,
    with its bed's ``room`` on the truth (``lateral_room``; None when not measured)."""
    start = time.perf_counter()
    outcome = run.plan(variant)
    elapsed = time.perf_counter() - start
    done, clean, violations = 0, 0, []
    fallback = set() if outcome is None else {leg.leg.name for leg in outcome.legs if leg.on_fallback}
    on_fallback = []  # per completed leg: planned on the fallback map
    planned = _bed_legs(outcome)
    legs = {}  # per bed leg possible or completed: its bed's room on the truth, done, violations
    for name, (found, waypoints) in planned.items():
        if not found:
            continue
        done += bool(possible.get(name))
        v = evaluate_path(run.m.truth, run.robot, waypoints_in_frame(waypoints, run.m.truth_from_map),
                          check_turn_sweep=True)
        violations.append(v["violations"] + v["turn_violations"])
        clean += violations[-1] == 0
        on_fallback.append(name in fallback)
        legs[name] = {"done": True, "violations": violations[-1]}
    for name, ok in possible.items():
        if ok and name not in legs:
            legs[name] = {"done": False, "violations": None}
    for name, leg in legs.items():
        leg["possible"] = bool(possible.get(name))
        leg["room_cells"] = (room or {}).get(int(name.split(":")[0].removeprefix("bed ")))
    times = [] if outcome is None else [leg.result.time_s for leg in outcome.legs if leg.result.time_s]
    return {"map": run.m.name, "variant": variant.name, "possible": sum(possible.values()), "done": done,
            "completed": len(violations), "clean": clean, "violations": violations,
            "on_fallback": on_fallback, "search_ms": [1000 * t for t in times], "wall_s": elapsed,
            "undone": _undone(outcome, possible), "legs": legs}


def _seed(name: str) -> int:
    return int(name.split("_")[0].removeprefix("seed"))


def summarize(rows: list[dict], variant: str) -> dict:
    mine = [r for r in rows if r["variant"] == variant]
    possible = sum(r["possible"] for r in mine)
    done = sum(r["done"] for r in mine)
    clean = sum(r["clean"] for r in mine)
    violations = [v for r in mine for v in r["violations"]]
    search = [t for r in mine for t in r["search_ms"]]
    completed = sum(r["completed"] for r in mine)
    fallback = [v for r in mine for v, f in zip(r["violations"], r.get("on_fallback", [])) if f]
    return {"variant": variant, "maps": len(mine), "bed_legs_possible": possible, "bed_legs_done": done,
            "bed_legs_completed": completed, "completed_on_fallback": len(fallback),
            "clean_on_fallback": sum(v == 0 for v in fallback),
            "done_share": done / possible if possible else float("nan"),
            "clean_share": clean / completed if completed else float("nan"),
            "mean_violations_per_done_leg": float(np.mean(violations)) if violations else float("nan"),
            "mean_search_ms_per_leg": float(np.mean(search)) if search else float("nan"),
            "undone_causes": dict(Counter(u["cause"] for r in mine for u in r["undone"]).most_common())}


def by_room(rows: list[dict], variant: str) -> dict[str, dict]:
    """Per ``ROOM_BINS`` label of the beds' room on the truth: the bed legs possible there, the
    share done, the completed legs and the share of them clean."""
    out = {}
    legs = [leg for r in rows if r["variant"] == variant for leg in r.get("legs", {}).values()]
    for label in [b[2] for b in ROOM_BINS] + ["not found"]:
        mine = [leg for leg in legs if room_bin(leg["room_cells"]) == label]
        if not mine:
            continue
        possible = [leg for leg in mine if leg["possible"]]
        completed = [leg for leg in mine if leg["done"]]
        out[label] = {"possible": len(possible), "done": sum(leg["done"] for leg in possible),
                      "completed": len(completed), "clean": sum(leg["violations"] == 0 for leg in completed)}
        b = out[label]
        b["done_share"] = b["done"] / b["possible"] if b["possible"] else float("nan")
        b["clean_share"] = b["clean"] / b["completed"] if b["completed"] else float("nan")
    return out


def _fallback_note(summary: dict) -> str:
    """How many of a variant's completed legs the fallback map carried, and how many of them clean."""
    n = summary["completed_on_fallback"]
    return f"; {n} legs on the fallback map, {summary['clean_on_fallback']} of them clean" if n else ""


def _picture(run: MapRun, variant: Variant, stem: str = "imperfect_maps") -> None:
    """The SC-A* plan on one observed map, and the same path drawn on the true map (carried into
    its frame)."""
    m, robot = run.m, run.robot
    outcome = run.plan(variant)
    if outcome is None:
        return
    drawn = ((run.grid(variant.cleanup), "observed", np.eye(4)), (m.truth, "truth", m.truth_from_map))
    for grid, name, T in drawn:
        legs = []
        for leg in outcome.legs:
            if leg.result.found:
                result = replace(leg.result, waypoints=waypoints_in_frame(leg.result.waypoints, T))
                leg = LegOutcome(leg.leg, result, evaluate_path(grid, robot, result.waypoints))
            legs.append(leg)
        judged = TaskOutcome(outcome.planner, legs)
        draw_plans(grid, robot, [judged], path=RESULTS_DIR / f"{stem}_{name}.png",
                   title=f"{m.name}: {variant.name}, planned on the observed map, drawn on the {name} map")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 cm maps only, SC-A* variants only")
    parser.add_argument("--split", type=int, default=3,
                        help="seeds below this are the tuning set, the others the check set (reported apart)")
    parser.add_argument("--seeds", type=int, nargs="*", default=list(DEFAULT_SEEDS),
                        help="twin seeds (tune on some, confirm on the others)")
    parser.add_argument("--out", default="imperfect_maps", help="result name under outputs/bench/")
    parser.add_argument("--robot-width", type=float, help="replace the profile's width (a measurement)")
    parser.add_argument("--built", nargs="*", default=[],
                        help="infer_rgbd.py output folders: their maps are planned on too, judged on truth")
    args = parser.parse_args()
    robot = paper_robot(args.robot_width)
    print(f"machine: {machine_line()}")
    resolutions = (0.05,) if args.quick else (0.05, 0.025)
    variants = [v for v in VARIANTS if v.planner == "sc_astar"] if args.quick else list(VARIANTS)
    maps = list(imperfect_maps(args.seeds, DEFAULT_SEVERITIES, resolutions))
    rows = []
    for m in tqdm(maps, desc="imperfect maps"):
        run = MapRun(m, robot)
        possible, room = reference(run), lateral_room(m.truth, robot, run.beds)
        rows += [judge(run, v, possible, room) for v in variants]
    built_rows, built_beds = [], {}
    for folder in args.built:
        m = built_map(folder)
        built_beds[m.name] = m.beds
        run = MapRun(m, robot, m.beds)
        possible, room = reference(run), lateral_room(m.truth, robot, m.beds)
        built_rows += [judge(run, v, possible, room) for v in variants]
        _picture(run, variants[0], stem=m.name)
    summary = [summarize(rows, v.name) for v in variants]
    tune = [r for r in rows if _seed(r["map"]) < args.split]
    check = [r for r in rows if _seed(r["map"]) >= args.split]
    split = {"tune": [summarize(tune, v.name) for v in variants],
             "check": [summarize(check, v.name) for v in variants]}
    best = summary[0]  # the defaults
    by_severity = {f"{sev:g}": summarize([r for r in rows if f"_sev{sev:.2f}_" in r["map"]], best["variant"])
                   for sev in DEFAULT_SEVERITIES}
    rooms = by_room(rows, best["variant"])
    # a middling map, where some beds are worked and some are not
    shown = next((m for m in maps if m.severity == 0.5), None)
    if shown is not None:
        _picture(MapRun(shown, robot), variants[0])
    def by_set(key: str, k: int) -> str:
        return f"seeds < {args.split}: {split['tune'][k][key]:.3f}, others: {split['check'][k][key]:.3f}"

    table = [{"measure": f"{r['variant']}: bed legs done / possible on the truth", "ours": r["done_share"],
              "unit": "share", "reference": r["bed_legs_possible"], "reference_name": "legs possible",
              "goal": ">= 0.95 (SC-A*)", "note": by_set("done_share", k)} for k, r in enumerate(summary)]
    table += [{"measure": f"{r['variant']}: completed bed legs with 0 violations on the truth",
               "ours": r["clean_share"], "unit": "share",
               "reference": r["mean_violations_per_done_leg"], "reference_name": "mean violations per leg",
               "goal": ">= 0.95 (SC-A*)",
               "note": f"{by_set('clean_share', k)}; {r['mean_search_ms_per_leg']:.1f} ms per leg"
                       + _fallback_note(r)}
              for k, r in enumerate(summary)]
    notes = [f"{len(maps)} maps (seeds {args.seeds} x {len(DEFAULT_SEVERITIES)} severities x "
             f"{len(resolutions)} resolutions, 24 m x 7 m of beds); robot {robot.length_m} x "
             f"{robot.width_m} m, {robot.track_width_m} m tracks (the paper's profile); beds {list(BEDS)}, "
             "entrance to exit.",
             "Planned on the observed (degraded) map after the named cleanup; every path judged on the TRUE "
             "map (the twin's layout with slanted rows): its violations there are crop crushed. Legs "
             "possible = the bed legs the same robot completes on the true map (SC-A* along the rows or "
             "with K=8 shifts); a bed's way back counts only after its way up. The clean share covers "
             "every completed bed leg, also one on a bed the truth does not let the robot work.",
             f"Pictures ({best['variant']}, {shown.name if shown else 'none'}): "
             "outputs/bench/imperfect_maps_observed.png "
             "and imperfect_maps_truth.png."]
    notes += [f"{best['variant']} at severity {k}: {v['done_share']:.3f} done, "
              f"{v['clean_share']:.3f} clean" for k, v in by_severity.items()]
    notes.append(f"{best['variant']} by the lateral room the truth leaves the bed's straight drive "
                 "(sideways shifts along its true axis that keep it clean there, in cells of the map; "
                 "bench_imperfect_maps.lateral_room): " + "; ".join(
                     f"{label}: {b['done']}/{b['possible']} done, {b['clean']}/{b['completed']} clean"
                     for label, b in rooms.items()))
    causes = ", ".join(f"{cause} {n}" for cause, n in best["undone_causes"].items()) or "none"
    notes.append(f"{best['variant']}: why the legs possible on the truth were not done (legs, by the "
                 f"planner's reason; each leg's reason in the JSON's rows): {causes}")
    if not maps:  # built maps only
        table, notes = [], [f"Robot {robot.length_m} x {robot.width_m} m, {robot.track_width_m} m tracks "
                                  "(the paper's profile); every bed numbered on both the built map and the "
                                  "truth, in order, entrance to exit."]
    title = "Planning on imperfect maps, judged on the true map"
    if args.out != "imperfect_maps":
        title += f" ({args.out})"
    built_shown = (variants[0].name, NO_FALLBACK, NO_PADDING, POLE_PADDING, ROW_FIT, BUILT_EXTRA,
                   "grid A*", "RRT")
    for folder in args.built:
        name = built_name(folder)
        mine = [r for r in built_rows if r["map"] == name]
        table += [{"measure": f"{name}, {r['variant']}: bed legs done / possible; clean",
                   "ours": r["done"] / r["possible"] if r["possible"] else float("nan"), "unit": "share",
                   "reference": r["clean"] / r["completed"] if r["completed"] else float("nan"),
                   "reference_name": "clean share",
                   "note": f"{r['done']}/{r['possible']} legs; {r['clean']}/{r['completed']} completed clean"
                           + _fallback_note(summarize([r], r["variant"]))}
                  for r in mine if r["variant"] in built_shown]
        meta = SemanticGridMap.load(Path(folder) / "grid_map.yaml").metadata or {}
        labels = f"{meta.get('source', '?')} {meta.get('bundle', '')}".strip()
        made = f"poses {meta.get('poses', '?')}, labels from {labels}"
        beds = built_beds[name]
        notes.append(f"{name}: {folder} (infer_rgbd.py: {made}), beds {beds[0]}-{beds[-1]} ({len(beds)}), "
                     f"its paths judged on the twin's truth in the truth's own frame and cells; pictures "
                     f"outputs/bench/{name}_{{observed,truth}}.png.")
    path = write_result(args.out, {"title": title, "table": table, "notes": notes, "summary": summary,
                                   "by_severity": by_severity, "by_room": rooms, "by_seed_set": split,
                                   "rows": rows,
                                   "built": built_rows})
    for r in summary:
        print(f"{r['variant']:32s} done {r['done_share']:.3f} "
              f"({r['bed_legs_done']}/{r['bed_legs_possible']}), clean {r['clean_share']:.3f}, "
              f"violations/leg {r['mean_violations_per_done_leg']:.2f}, "
              f"{r['mean_search_ms_per_leg']:.1f} ms/leg")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
