"""Planning on imperfect maps: plan on the degraded map, count the crop crushed on the true one.

For every map of ``benchmarks.imperfect_maps`` (the twin's beds with slanted rows as the truth,
and that truth degraded as a reconstruction is), the paper's robot (conf/robot/paper.yaml, not
fitted to any of these maps) works the task's beds:

1. on the true map, with SC-A*: which bed legs the robot can do at all (the reference);
2. on the observed map, after the cleanup stage (``mapping.cleanup`` with its defaults), with
   SC-A* and the grid A* / RRT baselines; every path is then checked cell by cell against the
   *true* map (``planning.evaluate.evaluate_path``): its violations there are crop crushed.

Reported per planner and per SC-A* variant (lateral shifts off / on, cleanup off / on): the
share of the bed legs possible on the truth that were completed on the observed map, the share
of completed bed legs with 0 violations against the truth, the mean violations per completed
leg, and the search time per leg. The SC-A* variants are the measurement behind
``search.lateral_shift_cells``.

    .venv/bin/python -m benchmarks.bench_imperfect_maps            # the 50-map set
    .venv/bin/python -m benchmarks.bench_imperfect_maps --quick    # 10 maps, SC-A* only
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from benchmarks.common import RESULTS_DIR, machine_line, write_result
from benchmarks.imperfect_maps import DEFAULT_SEEDS, DEFAULT_SEVERITIES, ImperfectMap, imperfect_maps
from core.gridmap import SemanticGridMap
from mapping.cleanup import CleanupConfig, clean_map
from planning.baselines import RRT, GridAStar
from planning.draw import draw_plans
from planning.evaluate import evaluate_path
from planning.greenhouse import detect_layout
from planning.robot import Robot
from planning.runner import LegOutcome, TaskOutcome, run_legs
from planning.sc_astar import SCAStar
from planning.task import TaskError, parse_task, task_legs

ROBOT = Robot(0.8, 1.4, 0.10)  # conf/robot/paper.yaml
BEDS = (3, 8, 13)
TURN_ZONE = ["paved_path"]


@dataclass(frozen=True)
class Variant:
    """One way of planning on the observed map."""

    name: str
    planner: str = "sc_astar"
    shift_cells: int = 0
    cleanup: bool = True


VARIANTS = (
    Variant("SC-A*, 8 headings", shift_cells=0),
    Variant("SC-A*, shifts K=4", shift_cells=4),
    Variant("SC-A*, shifts K=8", shift_cells=8),
    Variant("SC-A*, shifts K=12", shift_cells=12),
    Variant("SC-A*, shifts K=8, no cleanup", shift_cells=8, cleanup=False),
    Variant("grid A*", planner="astar"),
    Variant("RRT", planner="rrt"),
)


def _planner(variant: Variant, grid: SemanticGridMap) -> SCAStar | GridAStar | RRT:
    if variant.planner == "astar":
        return GridAStar(grid, ROBOT)
    if variant.planner == "rrt":
        return RRT(grid, ROBOT, seed=0)
    return SCAStar(grid, ROBOT, turn_zone=TURN_ZONE, lateral_shift_cells=variant.shift_cells)


def _task(m: ImperfectMap):
    return parse_task({"goals": [{"bed": b} for b in BEDS], "end": "exit",
                       "entrance": m.scene["entrance"], "exit": m.scene["exit"]})


def plan_task(grid: SemanticGridMap, m: ImperfectMap, variant: Variant) -> TaskOutcome | None:
    """The task planned on ``grid`` by the variant's planner (None when no legs can be placed)."""
    try:
        layout = detect_layout(grid)
    except ValueError:
        return None
    # goal states come from SC-A*'s tables, as in python -m planning, so every planner gets the same legs
    sc = SCAStar(grid, ROBOT, turn_zone=TURN_ZONE, lateral_shift_cells=variant.shift_cells)
    try:
        legs = task_legs(_task(m), sc.tables, grid, layout)
    except TaskError:
        return None
    planner = sc if variant.planner == "sc_astar" else _planner(variant, grid)
    return run_legs(planner, legs, grid, ROBOT, must_satisfy_theta=False)


def _bed_legs(outcome: TaskOutcome | None) -> dict[str, tuple[bool, list]]:
    """Per bed leg name: (completed, waypoints)."""
    if outcome is None:
        return {}
    return {leg.leg.name: (leg.result.found, leg.result.waypoints)
            for leg in outcome.legs if leg.leg.name.startswith("bed ")}


def judge(m: ImperfectMap, variant: Variant, possible: dict[str, bool]) -> dict:
    """Plan on the observed map; judge every completed bed leg on the true map."""
    observed = clean_map(m.observed, CleanupConfig()).grid if variant.cleanup else m.observed
    start = time.perf_counter()
    outcome = plan_task(observed, m, variant)
    elapsed = time.perf_counter() - start
    legs = _bed_legs(outcome)
    possible_names = [name for name, ok in possible.items() if ok]
    done, clean, violations, times = 0, 0, [], []
    for name in possible_names:
        found, waypoints = legs.get(name, (False, []))
        if not found:
            continue
        done += 1
        v = evaluate_path(m.truth, ROBOT, waypoints, check_turn_sweep=True)
        violations.append(v["violations"] + v["turn_violations"])
        clean += violations[-1] == 0
    if outcome is not None:
        times = [leg.result.time_s for leg in outcome.legs if leg.result.time_s]
    return {"map": m.name, "variant": variant.name, "possible": len(possible_names), "done": done,
            "clean": clean, "violations": violations, "search_ms": [1000 * t for t in times],
            "wall_s": elapsed}


def reference(m: ImperfectMap) -> dict[str, bool]:
    """The bed legs the robot can do on the true map (SC-A* with shifts, which can follow the rows)."""
    outcome = plan_task(m.truth, m, Variant("truth", shift_cells=8, cleanup=False))
    return {name: ok for name, (ok, _) in _bed_legs(outcome).items()}


def summarize(rows: list[dict], variant: str) -> dict:
    mine = [r for r in rows if r["variant"] == variant]
    possible = sum(r["possible"] for r in mine)
    done = sum(r["done"] for r in mine)
    clean = sum(r["clean"] for r in mine)
    violations = [v for r in mine for v in r["violations"]]
    search = [t for r in mine for t in r["search_ms"]]
    return {"variant": variant, "maps": len(mine), "bed_legs_possible": possible, "bed_legs_done": done,
            "done_share": done / possible if possible else float("nan"),
            "clean_share": clean / done if done else float("nan"),
            "mean_violations_per_done_leg": float(np.mean(violations)) if violations else float("nan"),
            "mean_search_ms_per_leg": float(np.mean(search)) if search else float("nan")}


def _picture(m: ImperfectMap, variant: Variant) -> None:
    """The SC-A* plan on one observed map, and the same path drawn on the true map."""
    observed = clean_map(m.observed, CleanupConfig()).grid
    outcome = plan_task(observed, m, variant)
    if outcome is None:
        return
    for grid, name in ((observed, "observed"), (m.truth, "truth")):
        legs = [LegOutcome(leg.leg, leg.result, evaluate_path(grid, ROBOT, leg.result.waypoints))
                if leg.result.found else leg for leg in outcome.legs]
        judged = TaskOutcome(outcome.planner, legs)
        draw_plans(grid, ROBOT, [judged], RESULTS_DIR / f"imperfect_maps_{name}.png",
                   title=f"{m.name}: {variant.name}, planned on the observed map, drawn on the {name} map")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 maps at 5 cm, SC-A* variants only")
    args = parser.parse_args()
    print(f"machine: {machine_line()}")
    seeds, resolutions = (DEFAULT_SEEDS[:2], (0.05,)) if args.quick else (DEFAULT_SEEDS, (0.05, 0.025))
    variants = [v for v in VARIANTS if v.planner == "sc_astar"] if args.quick else list(VARIANTS)
    maps = list(imperfect_maps(seeds, DEFAULT_SEVERITIES, resolutions))
    rows = []
    for m in tqdm(maps, desc="imperfect maps"):
        possible = reference(m)
        rows += [judge(m, v, possible) for v in variants]
    summary = [summarize(rows, v.name) for v in variants]
    by_severity = {f"{s:g}": summarize([r for r in rows if f"_sev{s:.2f}_" in r["map"]], "SC-A*, shifts K=8")
                   for s in DEFAULT_SEVERITIES}
    _picture(next(m for m in maps if m.severity == 1.0), VARIANTS[2])
    table = [{"measure": f"{s['variant']}: bed legs done / possible on the truth", "ours": s["done_share"],
              "unit": "share", "reference": s["bed_legs_possible"], "reference_name": "legs possible",
              "goal": ">= 0.95 (SC-A*)", "note": f"{s['maps']} maps"} for s in summary]
    table += [{"measure": f"{s['variant']}: done legs with 0 violations on the truth",
               "ours": s["clean_share"], "unit": "share",
               "reference": s["mean_violations_per_done_leg"], "reference_name": "mean violations per leg",
               "goal": ">= 0.95 (SC-A*)", "note": f"{s['mean_search_ms_per_leg']:.1f} ms per leg"}
              for s in summary]
    notes = [f"{len(maps)} maps ({len(seeds)} seeds x {len(DEFAULT_SEVERITIES)} severities x "
             f"{len(resolutions)} resolutions, 24 m x 7 m of beds); robot {ROBOT.length_m} x "
             f"{ROBOT.width_m} m, {ROBOT.track_width_m} m tracks (the paper's profile); beds {list(BEDS)}, "
             "entrance to exit.",
             "Planned on the observed (degraded) map after the cleanup stage; every path judged on the TRUE "
             "map (the twin's layout with slanted rows): its violations there are crop crushed.",
             "Pictures: outputs/bench/imperfect_maps_observed.png and imperfect_maps_truth.png."]
    notes += [f"SC-A* K=8 at severity {k}: {v['done_share']:.3f} done, {v['clean_share']:.3f} clean"
              for k, v in by_severity.items()]
    path = write_result("imperfect_maps", {"title": "Planning on imperfect maps (judged on the true map)",
                                           "table": table, "notes": notes, "summary": summary,
                                           "by_severity": by_severity, "rows": rows})
    for s in summary:
        print(f"{s['variant']:32s} done {s['done_share']:.3f} "
              f"({s['bed_legs_done']}/{s['bed_legs_possible']}), clean {s['clean_share']:.3f}, "
              f"violations/leg {s['mean_violations_per_done_leg']:.2f}, "
              f"{s['mean_search_ms_per_leg']:.1f} ms/leg")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
