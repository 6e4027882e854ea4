"""Online mapper benchmark (issue 17): time per keyframe, memory over a long drive, the map.

    python -m benchmarks.bench_online_mapper

40 rendered 640x480 frames of the survey's return leg (0.1 m apart, facing the beds, true
labels as semantics, true poses), with ``infer_rgbd.py``'s defaults (stride 2, rho 4,
across-bed weights, geometry with free space):

1. ``OnlineMapper.add`` per keyframe once the map frame is fixed: back-projection and the
   score and class-share sums (the goal's scope: ``raster.geometry=false``, ``fusion.rho=0``);
   with the terrain sums and free-space rays (``rho=0``); with the defaults (the keyframe's
   noise filter too); the three and the reference in turns, keyframe by keyframe. References:
   the batch's fusion of the same keyframe into a ``SemanticCloud`` (back-projection and the
   cloud's chunk, nothing summed), and the batch's whole work per keyframe on the 40 (fusion,
   then noise filter, alignment, raster, shares, geometry).
2. Memory after 1 000 and 10 000 keyframes (defaults) driving the same 4 m back and forth: the
   mapper's sums and the process's resident memory, against the batch cloud's bytes per keyframe.
3. The map of one pass: mIoU against the twin's true raster, online (rho per keyframe) and batch
   (rho over the whole cloud), and, with rho = 0 and the batch's map frame, whether the two
   maps are equal cell for cell.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np

from benchmarks.common import print_goal_rows, write_result
from core.config import to_typed
from mapping.cloud import SemanticCloud
from mapping.config import InferRGBDConfig
from mapping.geometry import backproject
from mapping.measure import map_accuracy
from mapping.online import OnlineMapper
from mapping.pipeline import Timer, Trajectory, alignment, map_cloud, remove_noise
from mapping.readers import Frame
from mapping.semantics import LabelSource

FRAMES = 40
LONG = (1000, 10000)
SHORT = 1000  # keyframes of the three configurations in turns


def return_leg(n: int):
    """``n`` frames 0.1 m apart from the middle of the survey's return leg (the camera facing the
    beds), its intrinsics and the greenhouse's true raster."""
    from datasets.synthetic import CameraConfig, GreenhouseConfig, build_greenhouse
    from datasets.synthetic.survey import SurveyConfig, survey_poses

    camera = CameraConfig()
    greenhouse = build_greenhouse(GreenhouseConfig(), camera)
    poses = survey_poses(SurveyConfig(), greenhouse, camera)
    facing = np.flatnonzero(poses[:, 1, 2] > 0.8)  # optical axis towards +y, where the beds are
    picked = facing[len(facing) // 2 :: 2][:n]  # every other pose: 0.1 m apart at 0.5 m/s, 10 frames/s
    frames = []
    for k, T in enumerate(poses[picked]):
        rgb, depth, labels = greenhouse.render(T)
        frames.append(Frame(k, k / 10, rgb, depth, f"{k}", labels, T))
    return frames, greenhouse.intrinsics, greenhouse.true_raster(0.05)


def rss_bytes() -> int:
    """The process's resident memory now (not its peak)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def chunk_bytes(cloud: SemanticCloud) -> int:
    return sum(
        a.nbytes for c in cloud.chunks for a in (c.points, c.colours, c.scores, c.depths) if a is not None
    )


def batch_map(frames, sems, K, cfg: InferRGBDConfig, source) -> dict:
    """The batch run's steps on the frames: its grid (classes, spec, map frame), ms per keyframe
    of the fusion and of all the steps, and the cloud's bytes."""
    f, timer, cloud = cfg.fusion, Timer(), SemanticCloud()
    start = time.perf_counter()
    for frame, sem in zip(frames, sems):
        bp = backproject(frame.depth, K, frame.pose, f.stride, f.min_depth, f.max_depth)
        cloud.add_frame(bp, frame.rgb, sem, frame.index)
    fusion = time.perf_counter() - start
    size = chunk_bytes(cloud)
    ids = [fr.index for fr in frames]
    traj = Trajectory(ids, [fr.timestamp for fr in frames], [fr.pose for fr in frames], ids)
    cloud = remove_noise(cloud, cfg, timer)
    T, info = alignment(cloud, traj, source, cfg=cfg, timer=timer)
    _, classes, spec, _, _ = map_cloud(cloud, traj, T, info, source=source, cfg=cfg, timer=timer)
    total = time.perf_counter() - start
    n = len(frames)
    return {
        "classes": classes,
        "spec": spec,
        "T": T,
        "bytes": size,
        "fusion_ms": 1000 * fusion / n,
        "total_ms": 1000 * total / n,
    }


def online_pass(frames, sems, K, cfg: InferRGBDConfig, source) -> OnlineMapper:
    mapper = OnlineMapper(K, source, cfg)
    for frame, sem in zip(frames, sems):
        mapper.add(frame, frame.pose, sem)
    return mapper


def miou(classes: np.ndarray, spec, T: np.ndarray, truth, table) -> float:
    grid = spec.to_map(classes, table)
    return map_accuracy(grid, truth, np.linalg.inv(T))["miou"]


def drive(frames, sems, K, cfgs: dict[str, InferRGBDConfig], source, keyframes: int, marks=()) -> dict:
    """``keyframes`` keyframes over the frames back and forth (a later timestamp each), into one
    mapper per config in turns, and the batch's fusion of each into a cloud of its own (the
    reference) in the same turns, so that the load of the machine falls on all alike: per-add
    wall and CPU time once the frame is fixed, bytes held after each of ``marks`` keyframes."""
    mappers = {name: OnlineMapper(K, source, cfg) for name, cfg in cfgs.items()}
    f = next(iter(cfgs.values())).fusion
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))
    wall = {name: [] for name in [*cfgs, "batch"]}
    cpu = {name: [] for name in wall}
    memory = {name: {} for name in cfgs}

    def batch_fusion(frame: Frame, sem) -> None:
        bp = backproject(frame.depth, K, frame.pose, f.stride, f.min_depth, f.max_depth)
        SemanticCloud().add_frame(bp, frame.rgb, sem, frame.index)

    def timed(name: str, fn, *args) -> None:
        t0, c0 = time.perf_counter(), time.process_time()
        fn(*args)
        wall[name].append(time.perf_counter() - t0)
        cpu[name].append(time.process_time() - c0)

    for n in range(keyframes):
        k = order[n % len(order)]
        frame = replace(frames[k], index=n, timestamp=0.1 * n)
        for name, mapper in mappers.items():
            if mapper.fixed_after is None:  # the keyframes before and the one fixing the frame
                mapper.add(frame, frame.pose, sems[k])
            else:
                timed(name, mapper.add, frame, frame.pose, sems[k])
            if n + 1 in marks:
                memory[name][n + 1] = {"sums_bytes": mapper.nbytes, "rss_bytes": rss_bytes()}
        timed("batch", batch_fusion, frame, sems[k])
    out = {}
    for name in wall:
        out[name] = {
            "ms_median": 1000 * float(np.median(wall[name])),
            "ms_mean": 1000 * float(np.mean(wall[name])),
            "cpu_ms_median": 1000 * float(np.median(cpu[name])),
            "timed": len(wall[name]),
        }
    for name, mapper in mappers.items():
        start = time.perf_counter()
        grid = mapper.grid()
        out[name].update(
            grid_ms=1000 * (time.perf_counter() - start),
            cells=int(grid.classes.size),
            skipped=sum(mapper.skipped.values()),
            memory=memory[name],
            fixed_after_m=mapper.fixed_after,
        )
    return out


def main() -> None:
    load = os.getloadavg()
    frames, K, truth = return_leg(FRAMES)
    source = LabelSource()
    sems = [source.predict(f) for f in frames]
    cfg = InferRGBDConfig()
    online = {"align_distance": 100.0, "align_max_distance": 100.0}  # the frame fixed on every keyframe
    exact = to_typed({"fusion": {"rho": 0}, "online": online}, InferRGBDConfig)
    online_pass(frames[:2], sems[:2], K, cfg, source).grid()  # compile the kernels outside the timing
    batch = batch_map(frames, sems, K, cfg, source)
    live = online_pass(frames, sems, K, cfg, source).render()
    batch0 = batch_map(frames, sems, K, exact, source)
    live0 = online_pass(frames, sems, K, exact, source).render()
    equal = (
        live0.spec == batch0["spec"]
        and np.array_equal(live0.classes, batch0["classes"])
        and np.array_equal(live0.map_from_input, batch0["T"])
    )
    table_ = source.class_table
    miou_batch = miou(batch["classes"], batch["spec"], batch["T"], truth, table_)
    miou_live = miou(live.classes, live.spec, live.map_from_input, truth, table_)
    configs = {
        "sums": to_typed({"fusion": {"rho": 0}, "raster": {"geometry": False}}, InferRGBDConfig),
        "terrain": to_typed({"fusion": {"rho": 0}}, InferRGBDConfig),
        "defaults": cfg,
    }
    turns = drive(frames, sems, K, configs, source, SHORT)
    long = drive(frames, sems, K, {"defaults": cfg}, source, LONG[-1], LONG)["defaults"]
    per_keyframe = batch["bytes"] / len(frames)
    m1, m2 = (long["memory"][n] for n in LONG)
    ref = {
        "reference": turns["batch"]["ms_median"],
        "reference_name": "batch fusion: back-projection + SemanticCloud chunk, in the same turns",
    }
    whole = f"; the batch's whole work: {batch['total_ms']:.1f} ms per keyframe (fusion, end-of-run steps)"

    def timing(measure: str, d: dict, goal: str, what: str) -> dict:
        return {
            "measure": measure,
            "ours": d["ms_median"],
            "unit": "ms",
            **ref,
            "ratio": ref["reference"] / d["ms_median"],
            "goal": goal,
            "note": f"median of {d['timed']:,} keyframes (mean {d['ms_mean']:.1f} ms, "
            f"CPU {d['cpu_ms_median']:.1f} ms); " + what + whole,
        }

    table = [
        timing(
            "online: fusion + score and class-share sums per 640x480 keyframe",
            turns["sums"],
            "<= 10 ms",
            "raster.geometry=false, fusion.rho=0",
        ),
        timing(
            "online: the same + terrain sums and free-space rays",
            turns["terrain"],
            "-",
            "fusion.rho=0; the rays (raster.free_space) are most of the difference",
        ),
        timing(
            "online: infer_rgbd.py defaults (+ the keyframe's noise filter, rho 4)",
            turns["defaults"],
            "-",
            f"{long['ms_median']:.1f} ms over the {LONG[-1]:,}-keyframe drive below",
        ),
        {
            "measure": f"online: per-cell sums after {LONG[1]:,} / {LONG[0]:,} keyframes of the same 4 m",
            "ours": m2["sums_bytes"] / m1["sums_bytes"],
            "unit": "x",
            "reference": LONG[1] / LONG[0],
            "reference_name": "batch SemanticCloud (bytes grow with the keyframes)",
            "ratio": None,
            "goal": "<= 1.10",
            "note": f"{m1['sums_bytes'] / 2**20:.1f} MiB -> {m2['sums_bytes'] / 2**20:.1f} MiB "
            f"({long['cells']:,} cells in the map); the batch cloud holds {per_keyframe / 2**20:.2f} MiB "
            f"per keyframe: {LONG[0] * per_keyframe / 2**30:.1f} GiB at {LONG[0]:,}, "
            f"{LONG[1] * per_keyframe / 2**30:.1f} GiB at {LONG[1]:,} (measured on {FRAMES})",
        },
        {
            "measure": f"online: process resident memory after {LONG[1]:,} / {LONG[0]:,} keyframes",
            "ours": m2["rss_bytes"] / m1["rss_bytes"],
            "unit": "x",
            "reference": None,
            "reference_name": "-",
            "ratio": None,
            "goal": "<= 1.10",
            "note": f"{m1['rss_bytes'] / 2**20:.0f} MiB -> {m2['rss_bytes'] / 2**20:.0f} MiB (the {FRAMES} "
            "frames, their labels and this benchmark's batch maps included)",
        },
        {
            "measure": "online: grid() from the sums (argmax, shares, geometry)",
            "ours": long["grid_ms"],
            "unit": "ms",
            "reference": None,
            "reference_name": "-",
            "ratio": None,
            "goal": "-",
            "note": f"{long['cells']:,} cells; the map at any moment",
        },
        {
            "measure": f"map mIoU vs the true raster, one pass of the {FRAMES} keyframes",
            "ours": miou_live,
            "unit": "",
            "reference": miou_batch,
            "reference_name": "batch (rho over the whole cloud)",
            "ratio": None,
            "goal": "as batch",
            "note": f"online: rho per keyframe, frame fixed after {long['fixed_after_m']:.1f} m; with rho 0 "
            "and the frame fixed on every keyframe the two maps are equal cell for cell: "
            + ("yes" if equal else "NO"),
        },
    ]
    notes = [
        f"Load average at the start: {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} (shared 2-core machine; run "
        "with nice). Times are wall clock per call; the CPU figures move less under load.",
        "Keyframes after the map frame is fixed only (the keyframe that fixes it also aligns and sums the "
        "buffered first metres, once); semantics (the network) excluded: the labels are precomputed.",
        f"Skipped keyframes in the long drive: {long['skipped']} (the back-and-forth never jumps).",
    ]
    path = write_result(
        "online_mapper",
        {
            "title": "Online mapper (issue 17)",
            "table": table,
            "notes": notes,
            "scaling": [
                {
                    "work": f"{LONG[0]:,} -> {LONG[1]:,} keyframes",
                    "measure": "online mapper sums",
                    "value": m2["sums_bytes"] / m1["sums_bytes"],
                    "unit": "x bytes",
                }
            ],
            "drives": {"turns": turns, "long": long},
            "batch": {k: batch[k] for k in ("fusion_ms", "total_ms", "bytes")},
            "miou": {"online": miou_live, "batch": miou_batch},
            "equal_at_rho0": bool(equal),
        },
    )
    print_goal_rows(table, path)


if __name__ == "__main__":
    main()
