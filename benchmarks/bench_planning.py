"""SC-A* speed: compiled search on precomputed Theta vs the literal pure-Python Algorithm 2.

    .venv/bin/python -m benchmarks.bench_planning [--quick | --campus]

1. The twin's 56 m x 33 m greenhouse at 0.05 m, the paper's robot (80 cm long, 10 cm tracks,
   1.35 m wide: conf/robot/paper.yaml): every leg of the paper's task (entrance, beds 5 and 15, exit)
   planned by our SC-A* (the pipeline's search defaults; median of 5) and by
   benchmarks/literal_sc_astar.py (once); the costs must agree.
2. A 200 m x 200 m campus of ten such greenhouses joined by paved roads (issue 17), in a process
   of its own so that its peak memory is its own: precompute time, memory and the search time of
   a leg inside one greenhouse and of a leg across the campus, for our SC-A* and for the same
   search with the Euclidean heuristic alone (``landmarks=0``), which must find the same costs.

``--quick`` runs part 1 without the literal reference, ``--campus`` only part 2. Writes
outputs/bench/planning.json and planning_campus.json; ``python -m benchmarks --render-only``
renders them into benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import gc
import os
import resource
import subprocess
import sys
import time

import numpy as np

from benchmarks.common import write_result
from benchmarks.literal_sc_astar import LiteralSCAStar
from core.classes import GREENHOUSE
from core.gridmap import SemanticGridMap
from core.machine import machine_line
from planning.config import SearchConfig, robot_profile
from planning.greenhouse import detect_layout
from planning.primitives import Costs
from planning.robot import Robot, heading_index
from planning.sc_astar import SCAStar
from planning.task import Leg, parse_task, task_legs
from planning.types import GoalRegion, Pose

BEDS = [5, 15]  # the paper's system test (section 3.4)
TURN_ZONE = ["paved_path"]
LANDMARKS = SearchConfig().landmarks
CAMPUS_REPEATS = 5


def rss_mib() -> float:
    """Peak resident memory of this process (MiB) since it started or since ``reset_peak_rss``."""
    try:
        for line in open("/proc/self/status").read().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def reset_peak_rss() -> None:
    """Start the peak over from the memory held now (Linux ``/proc/self/clear_refs``; elsewhere the
    peak stays the process' own)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def twin_map(hall_width: float = 56.0, seed: int = 0) -> tuple[SemanticGridMap, dict]:
    from datasets.synthetic import build_greenhouse
    from datasets.synthetic.config import GreenhouseConfig

    gh = build_greenhouse(GreenhouseConfig(seed=seed, hall_width=hall_width))
    return gh.true_raster(0.05), gh.scene_dict()


def campus(house: SemanticGridMap, scene: dict, size_m: float = 200.0) -> tuple[SemanticGridMap, list]:
    """Ten copies of ``house`` on a ``size_m`` square: rows of three joined along their paved paths,
    the path bands extended to a paved road along the campus' right edge; returns the offsets."""
    res = house.resolution
    n = int(round(size_m / res))
    classes = np.full((n, n), GREENHOUSE.id("background"), np.int8)
    hy, hx = house.shape
    gap_x, gap_y = int(round(10 / res)), int(round(17 / res))
    p0, p1 = (int(round(v / res)) for v in (scene["path"]["y_min"], scene["path"]["y_max"]))
    offsets = [(r * (hy + gap_y), c * (hx + gap_x)) for r in range(4) for c in range(3)][:10]
    road_x0 = n - int(round(8 / res))
    for oy, ox in offsets:
        classes[oy : oy + hy, ox : ox + hx] = house.classes
        classes[oy + p0 : oy + p1, ox + hx : road_x0] = GREENHOUSE.id(
            "paved_path"
        )  # to the next house / road
    classes[offsets[0][0] + p0 : offsets[-1][0] + p1, road_x0 : n - int(round(2 / res))] = GREENHOUSE.id(
        "paved_path"
    )
    return SemanticGridMap(classes, res), offsets


def literal_state(grid: SemanticGridMap, pose) -> tuple[int, int, int]:
    iy, ix = grid.world_to_cell(pose.x, pose.y)
    return int(ix), int(iy), heading_index(pose.theta)


def pose_legs(planner: SCAStar, legs: list[Leg]) -> list[Leg]:
    """The legs with each goal region (working a bed) replaced by the state SC-A* reaches in it."""
    out, here = [], legs[0].start
    for leg in legs:
        goal = leg.goal
        if isinstance(goal, GoalRegion):
            end = planner.plan(here, goal).waypoints[-1]
            goal = Pose(end.x, end.y, end.theta)
        out.append(Leg(leg.name, here, goal))
        here = goal
    return out


def time_legs(
    planner: SCAStar, plain: SCAStar, legs: list[Leg], literal: LiteralSCAStar | None, repeats: int
) -> list[dict]:
    """Per leg: our SC-A* (dead-end pruning), the same without pruning, the literal reference.

    A goal region (working a bed) is replaced by the state SC-A* reaches in it, so that every
    planner, the literal Algorithm 2 with its one goal state included, solves the same search.
    """
    rows = []
    for leg in pose_legs(planner, legs):
        here, goal = leg.start, leg.goal
        unpruned = [plain.plan(here, goal) for _ in range(repeats)]
        times = []
        for _ in range(repeats):
            result = planner.plan(here, goal)
            times.append(result.time_s)
        row = {
            "leg": leg.name,
            "status": result.status,
            "cost": result.cost,
            "expansions": result.expansions,
            "sc_astar_ms": 1000 * float(np.median(times)),
            "sc_astar_min_ms": 1000 * float(min(times)),
            "unpruned_ms": 1000 * float(np.median([r.time_s for r in unpruned])),
            "unpruned_expansions": unpruned[0].expansions,
            "unpruned_same_cost": bool(abs(unpruned[0].cost - result.cost) < 1e-6),
            "goal": [goal.x, goal.y, goal.theta],
        }
        if literal is not None:
            start = time.perf_counter()
            path, cost, expansions = literal.search(
                literal_state(planner.grid, here), literal_state(planner.grid, goal)
            )
            row.update(
                literal_ms=1000 * (time.perf_counter() - start),
                literal_cost=cost,
                literal_expansions=expansions,
                same_cost=bool(abs(cost - result.cost) < 1e-6),
            )
            row["speedup"] = row["literal_ms"] / row["sc_astar_ms"]
        rows.append(row)
        print(
            "  " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items())
        )
    return rows


def twin_case() -> tuple[SemanticGridMap, dict, Robot, Costs, list[Leg], object]:
    """The twin greenhouse, the paper's robot and costs, the task's legs and the layout."""
    grid, scene = twin_map()
    layout = detect_layout(grid)
    profile = robot_profile("paper")  # the paper's robot, not fitted to the map it plans on
    robot = Robot(profile.length_m, float(profile.width_m), profile.track_width_m)
    costs = Costs()
    task = parse_task(
        {
            "goals": [{"bed": b} for b in BEDS],
            "end": "exit",
            "entrance": scene["entrance"],
            "exit": scene["exit"],
        }
    )
    planner = SCAStar(grid, robot, costs, check_turn_sweep=True, turn_zone=TURN_ZONE)
    legs = task_legs(task, planner.tables, grid=grid, layout=layout, bed_motion="lattice")
    return grid, scene, robot, costs, legs, planner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the literal reference and the campus")
    parser.add_argument("--campus", action="store_true", help="only the campus (part 2)")
    args = parser.parse_args()
    if args.campus:
        grid, scene, robot, costs, legs, planner = twin_case()
        summary = bench_campus(grid, scene, robot, costs, pose_legs(planner, legs))
        summary.update(campus_report(summary))
        # only now: the machine's description may import torch (GPU name), which the peak should not hold
        print(f"machine: {machine_line()}")
        print(f"wrote {write_result('planning_campus', summary)}")
        return
    print(f"machine: {machine_line()}")
    start = time.perf_counter()
    grid, scene, robot, costs, legs, _ = twin_case()
    planner = SCAStar(grid, robot, costs, check_turn_sweep=True, turn_zone=TURN_ZONE, landmarks=LANDMARKS)
    precompute = time.perf_counter() - start
    print(
        f"greenhouse {grid.shape} cells at {grid.resolution} m, robot {robot}, precompute "
        f"{planner.precompute_s:.2f} s (set-up {precompute:.2f} s incl. the twin and JIT load)"
    )
    plain = SCAStar(grid, robot, costs, check_turn_sweep=True, turn_zone=TURN_ZONE, prune_dead_ends=False)
    literal = None if args.quick else LiteralSCAStar(grid, robot, costs, check_turn_sweep=True,
                                                     turn_zone=TURN_ZONE)
    rows = time_legs(planner, plain, legs, literal, repeats=5)
    search_ms = [r["sc_astar_ms"] for r in rows]
    summary = {
        "map_cells": list(grid.shape),
        "resolution": grid.resolution,
        "robot": robot.__dict__,
        "beds": BEDS,
        "landmarks": LANDMARKS,
        "precompute_s": planner.precompute_s,
        "legs": rows,
        "sc_astar_mean_ms_per_leg": float(np.mean(search_ms)),
        "sc_astar_max_ms_per_leg": float(max(search_ms)),
    }
    if literal is not None:
        lit = sum(r["literal_ms"] for r in rows)
        summary.update(
            literal_total_ms=lit,
            speedup_search=lit / sum(search_ms),
            speedup_with_precompute=lit / (sum(search_ms) + 1000 * planner.precompute_s),
            all_same_cost=all(r["same_cost"] for r in rows),
        )
        print(
            f"  search speed-up {summary['speedup_search']:.0f}x, with the precompute "
            f"{summary['speedup_with_precompute']:.1f}x, same cost: {summary['all_same_cost']}"
        )
    summary.update(report(summary, grid))
    print(f"wrote {write_result('planning', summary)}")
    if not args.quick:
        del planner, plain, literal
        subprocess.run([sys.executable, "-m", "benchmarks.bench_planning", "--campus"], check=True)


def _load() -> str:
    return ", ".join(f"{v:.1f}" for v in os.getloadavg())


def _inside_leg_name(beds: list[int]) -> str:
    """The leg timed on both maps: from the first bed's entry to the second bed's far end."""
    return f"leg bed {beds[0]} -> bed {beds[1]} far end"


def report(summary: dict, grid: SemanticGridMap) -> dict:
    """The title, table, scaling and notes that benchmarks/results.py renders into RESULTS.md."""
    table = []
    for row in summary["legs"]:
        table.append(
            {
                "measure": f"SC-A* search, leg '{row['leg']}'",
                "ours": row["sc_astar_ms"],
                "unit": "ms",
                "reference": row.get("literal_ms"),
                "reference_name": "literal Algorithm 2 (pure Python)",
                "ratio": row.get("speedup"),
                "goal": "< 50 ms, >= 50x",
                "note": f"{row['expansions']:,} expansions (literal {row.get('literal_expansions', 0):,}), "
                f"same cost: {row.get('same_cost', '-')}, fastest of 5 {row['sc_astar_min_ms']:.1f} ms; "
                f"no pruning {row['unpruned_ms']:.1f} ms",
            }
        )
    table.append(
        {
            "measure": (
                f"precompute once per map: Theta, 8 turn sweeps, dead ends, {summary['landmarks']} landmarks"
            ),
            "ours": summary["precompute_s"] * 1000,
            "unit": "ms",
            "note": f"{grid.shape[1]} x {grid.shape[0]} cells",
        }
    )
    if "literal_total_ms" in summary:
        search = sum(r["sc_astar_ms"] for r in summary["legs"])
        table.append(
            {
                "measure": "whole task, search only",
                "ours": search,
                "unit": "ms",
                "reference": summary["literal_total_ms"],
                "reference_name": "literal Algorithm 2",
                "ratio": summary["speedup_search"],
                "goal": ">= 50x",
            }
        )
        table.append(
            {
                "measure": "whole task incl. the Theta precompute",
                "ours": search + 1000 * summary["precompute_s"],
                "unit": "ms",
                "reference": summary["literal_total_ms"],
                "reference_name": "literal Algorithm 2",
                "ratio": summary["speedup_with_precompute"],
                "goal": ">= 50x",
            }
        )
    scaling = [
        {
            "work": f"56 m x 33 m ({grid.shape[1]} x {grid.shape[0]} cells)",
            "measure": "precompute (Theta, dead ends, landmarks)",
            "value": summary["precompute_s"],
            "unit": "s",
        },
        {
            "work": "56 m x 33 m",
            "measure": _inside_leg_name(summary["beds"]),
            "value": summary["legs"][2]["sc_astar_ms"],
            "unit": "ms",
        },
    ]
    notes = [
        f"Twin greenhouse (seed 0, 56 m), robot {summary['robot']['length_m']} m x "
        f"{summary['robot']['width_m']:.2f} m with {summary['robot']['track_width_m']} m tracks "
        f"(conf/robot/paper.yaml; beds {summary['beds']}), turn sweep checked, turns only on the paved path; "
        f"SC-A* with the pipeline's defaults (dead-end pruning, {summary['landmarks']} landmarks).",
        f"SC-A* times are medians of 5 runs, the literal version runs once; load average at the end "
        f"{_load()} (2 shared cores).",
        "The literal reference shares only the footprint rasterization. Without dead-end pruning and "
        "landmarks ('no pruning') our search expands exactly the states the literal one expands; with them "
        "(exact) fewer, same cost. The 200 m campus: section 'SC-A* at campus scale (issue 17)'.",
    ]
    return {"title": "SC-A* planning (issue 6)", "table": table, "scaling": scaling, "notes": notes}


def bench_campus(
    house: SemanticGridMap, scene: dict, robot: Robot, costs: Costs, house_legs: list[Leg]
) -> dict:
    """Our SC-A* (the pipeline's landmarks) and the Euclidean heuristic alone on the campus: ours is
    built and run first (its peak memory), then the reference, then both timed in turns."""
    big, offsets = campus(house, scene)
    # the same leg as in the single greenhouse (first house at the origin), and one across the campus
    inside = house_legs[2]
    oy, ox = offsets[-1]
    res = big.resolution
    far = Pose(inside.goal.x + ox * res, inside.goal.y + oy * res, inside.goal.theta)
    legs = {
        "inside one greenhouse": (house_legs[1].goal, inside.goal),
        "across the campus": (house_legs[0].start, far),
    }
    gc.collect()
    reset_peak_rss()  # the twin's synthetic scene peaked above what planning holds
    out: dict = {"map_cells": list(big.shape), "greenhouses": len(offsets), "landmarks": LANDMARKS,
                 "peak_rss_mib_before": rss_mib()}
    planners, results = {}, {}
    for name, landmarks in (("ours", LANDMARKS), ("euclidean", 0)):
        planner = SCAStar(big, robot, costs, check_turn_sweep=True, turn_zone=TURN_ZONE, landmarks=landmarks)
        results[name] = {leg: planner.plan(a, b) for leg, (a, b) in legs.items()}  # grows the search's pool
        out[name] = {"precompute_s": planner.precompute_s, "state_arrays_mib": planner.memory_bytes() / 2**20}
        if name == "ours":  # the reference is built after: the peak so far is ours alone
            out["peak_rss_mib_after"] = rss_mib()
        planners[name] = planner
        print(f"  campus {name}: precompute {planner.precompute_s:.1f} s, "
              f"arrays {out[name]['state_arrays_mib']:.0f} MiB")
    times: dict = {(name, leg): [] for name in planners for leg in legs}
    for _ in range(CAMPUS_REPEATS):
        for leg, (a, b) in legs.items():
            for name, planner in planners.items():
                times[name, leg].append(planner.plan(a, b).time_s)
    for name in planners:
        for leg in legs:
            result, t = results[name][leg], times[name, leg]
            out[name][leg] = {
                "status": result.status,
                "reason": result.reason,
                "expansions": result.expansions,
                "ms": 1000 * float(np.median(t)),
                "min_ms": 1000 * float(min(t)),
                "cost": result.cost,
            }
            print(f"  campus {name} {leg}: {out[name][leg]}")
    out["same_cost"] = all(
        abs(out["ours"][leg]["cost"] - out["euclidean"][leg]["cost"]) < 1e-6 for leg in legs
    )
    print(f"  campus peak RSS {out['peak_rss_mib_before']:.0f} -> {out['peak_rss_mib_after']:.0f} MiB, "
          f"same cost {out['same_cost']}")
    return out


def campus_report(c: dict) -> dict:
    """Title, table, scaling and notes of the campus section (benchmarks/results.py)."""
    ours, ref = c["ours"], c["euclidean"]
    n = c["map_cells"]
    ref_name = "same search, Euclidean heuristic only"
    table = []
    for leg, goal in (("across the campus", "<= 1000 ms"), ("inside one greenhouse", "-")):
        a, b = ours[leg], ref[leg]
        table.append({
            "measure": f"SC-A* search, leg {leg}",
            "ours": a["ms"],
            "unit": "ms",
            "reference": b["ms"],
            "reference_name": ref_name,
            "ratio": b["ms"] / a["ms"],
            "goal": goal,
            "note": f"{a['expansions']:,} expansions (reference {b['expansions']:,}); fastest of "
            f"{CAMPUS_REPEATS} {a['min_ms']:.0f} ms (reference {b['min_ms']:.0f} ms); cost {a['cost']:.3f}, "
            f"same: {c['same_cost']}",
        })
    table += [
        {
            "measure": "peak RSS of the campus process (before the planner -> after its searches)",
            "ours": c["peak_rss_mib_after"],
            "unit": "MiB",
            "goal": "<= 2048 MiB",
            "note": f"before {c['peak_rss_mib_before']:.0f} MiB (interpreter, twin, campus map)",
        },
        {
            "measure": "arrays held for the map (tables, dead ends, landmarks, search tiles)",
            "ours": ours["state_arrays_mib"],
            "unit": "MiB",
            "reference": ref["state_arrays_mib"],
            "reference_name": ref_name,
        },
        {
            "measure": f"precompute once per map (Theta, turn sweeps, dead ends, {c['landmarks']} landmarks)",
            "ours": ours["precompute_s"],
            "unit": "s",
            "reference": ref["precompute_s"],
            "reference_name": "without landmarks",
        },
    ]
    work = f"200 m x 200 m, {c['greenhouses']} greenhouses ({n[1]} x {n[0]} cells)"
    scaling = [
        {"work": work, "measure": "precompute (Theta, dead ends, landmarks)", "value": ours["precompute_s"],
         "unit": "s"},
        {"work": "200 m x 200 m", "measure": "arrays held for the map", "value": ours["state_arrays_mib"],
         "unit": "MiB"},
        {"work": "200 m x 200 m", "measure": "peak RSS", "value": c["peak_rss_mib_after"], "unit": "MiB"},
        {"work": "200 m x 200 m", "measure": "same " + _inside_leg_name(BEDS),
         "value": ours["inside one greenhouse"]["ms"], "unit": "ms"},
        {"work": "200 m x 200 m",
         "measure": f"leg across the campus ({ours['across the campus']['expansions']:,} expansions)",
         "value": ours["across the campus"]["ms"], "unit": "ms"},
    ]
    notes = [
        "Ten twin greenhouses (seed 0) on a 200 m square at 0.05 m, joined along their paved paths to a "
        "paved road; the paper's robot and costs, turn sweep checked, turns only on the paved path. "
        "Across the campus: the first house's entrance to the far end of bed 15 of the tenth.",
        f"Our SC-A*: the pipeline's defaults ({c['landmarks']} landmarks, dead-end pruning, search records "
        "in tiles allocated as the search reaches them). Times are medians of "
        f"{CAMPUS_REPEATS} plans, ours and the reference in turns; load average at the end {_load()} (2 "
        "shared cores: timings grow with the load of other jobs, the expansions do not).",
        "The campus runs in a process of its own; its peak RSS (VmHWM) is taken from just before our planner "
        "is built (the process then holds the interpreter, the twin and the campus map) to after its first "
        "searches, before the reference planner is built.",
    ]
    return {"title": "SC-A* at campus scale (issue 17)", "table": table, "scaling": scaling, "notes": notes}


if __name__ == "__main__":
    main()
