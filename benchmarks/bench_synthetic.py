"""Digital twin rendering speed: colour + depth + labels at 640x480 (goal: 20 frames/s).

Ours keeps one Open3D RaycastingScene per greenhouse (cast on every core) and turns the hits
into labels, colour and depth in one fused Numba kernel. The reference, measured in the same
run on the same poses, is the naive path that rebuilds the scene (and the renderer's textures
and noise banks) for every frame, as a script rendering frames independently would. The ray
cast alone is reported as the floor. Wall and CPU time (all threads) are both given: on the
shared machine the wall time mostly measures the other engineers' load.

Run: ``python -m benchmarks.bench_synthetic``; writes outputs/bench/synthetic.json.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time

import numpy as np

from benchmarks.common import write_result
from datasets.synthetic import CameraConfig, GreenhouseConfig, SegmentationDatasetConfig, SequenceConfig
from datasets.synthetic.generate import generate_segmentation_dataset, sequence_poses
from datasets.synthetic.greenhouse import build_greenhouse
from datasets.synthetic.render import Renderer

FRAMES = 20
SURVEY_STEP = 4  # every 4th survey frame (2 m of drive between 10 sampled frames)


def _per_frame(fn, poses: list[np.ndarray], cpu: list | None = None) -> float:  # noqa: ANN001
    """Median wall seconds per frame of ``fn(pose)`` over ``poses`` after one warm-up frame.

    ``cpu`` (if given) receives the median CPU seconds per frame of this process (all threads).
    """
    fn(poses[0])
    times, cpu_times = [], []
    for pose in poses:
        start, start_cpu = time.perf_counter(), time.process_time()
        fn(pose)
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - start_cpu)
    if cpu is not None:
        cpu.append(float(np.median(cpu_times)))
    return float(np.median(times))


def _poses(greenhouse: object, frames: int) -> list[np.ndarray]:
    cfg = SequenceConfig(frames=frames, fps=1.0, speed=1.0, start_x=5.0, greenhouse=greenhouse.cfg,
                         camera=greenhouse.renderer.camera)
    return list(sequence_poses(cfg, greenhouse))


def main() -> None:
    load = _load()  # before our own work starts
    camera = CameraConfig()
    base = GreenhouseConfig(growth_stage=21)
    start = time.perf_counter()
    greenhouse = build_greenhouse(base, camera)
    build_s = time.perf_counter() - start
    poses = _poses(greenhouse, FRAMES)
    cpu: list[float] = []
    ours = _per_frame(greenhouse.render, poses, cpu)
    cast = _per_frame(greenhouse.renderer.cast, poses, cpu)
    cores = len(os.sched_getaffinity(0))
    r = greenhouse.renderer

    def naive(pose: np.ndarray) -> None:
        Renderer(greenhouse.mesh, greenhouse.layout, camera, r.depth, r.condition, base.seed).render(pose)

    reference = _per_frame(naive, poses[:5])
    conditions = {}
    for condition in ("sunny", "wet"):
        greenhouse.set_condition(condition)
        conditions[condition] = _per_frame(greenhouse.render, poses)
    stages, sizes = [], []
    for stage in (7, 28):
        gh = build_greenhouse(dataclasses.replace(base, growth_stage=stage), camera)
        stage_cpu: list[float] = []
        _per_frame(gh.render, poses, stage_cpu)
        stages.append((stage, len(gh.mesh.faces), stage_cpu[0]))
    stages.insert(1, (21, len(greenhouse.mesh.faces), cpu[0]))
    for w, h in ((160, 120), (320, 240)):
        gh = build_greenhouse(base, dataclasses.replace(camera, width=w, height=h))
        size_cpu: list[float] = []
        _per_frame(gh.render, poses, size_cpu)
        sizes.append((w, h, size_cpu[0]))
    sizes.append((640, 480, cpu[0]))
    # one greenhouse x growth-stage group of the default data set: one build, 3 conditions x 4 views
    default = SegmentationDatasetConfig()
    groups = default.greenhouses * len(default.growth_stages)
    one_group = dataclasses.replace(default, greenhouses=1, growth_stages=[21])
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        generate_segmentation_dataset(one_group, tmp)
        per_group = time.perf_counter() - start
    images = len(default.conditions) * default.views_per_condition
    keypoints = _survey_keypoints(camera)

    table = [
        {"measure": "render 640x480 colour+depth+labels (overcast, 21 d)", "ours": 1 / ours,
         "unit": "frames/s", "reference": 1 / reference, "reference_name": "scene rebuilt per frame",
         "ratio": reference / ours, "goal": ">= 20 frames/s",
         "note": f"{len(greenhouse.mesh.faces):,} triangles, 56 m x 33 m hall"},
        {"measure": "ray cast alone (Open3D, floor)", "ours": 1 / cast, "unit": "frames/s",
         "note": f"{cast / ours:.0%} of our frame time"},
        {"measure": "CPU time per frame (all threads)", "ours": cpu[0] * 1000, "unit": "ms",
         "note": f"{cores} cores: at most {cores / cpu[0]:.0f} frames/s on an idle machine; "
                 f"ray cast alone {cpu[1] * 1000:.0f} ms CPU"},
        {"measure": "render, sunny (shadow rays)", "ours": 1 / conditions["sunny"], "unit": "frames/s"},
        {"measure": "render, wet furrows", "ours": 1 / conditions["wet"], "unit": "frames/s"},
        {"measure": "build 56 m greenhouse (layout, meshes, scene)", "ours": build_s, "unit": "s"},
        {"measure": f"segmentation data set: one group ({images} images, build + PNGs)", "ours": per_group,
         "unit": "s", "note": f"default {groups} groups ({groups * images} images): about "
                              f"{per_group * groups / 60:.1f} min"},
        {"measure": f"ORB keypoints per frame, default survey (every {SURVEY_STEP}th of its frames)",
         "ours": float(keypoints.min()), "unit": "keypoints (fewest)", "goal": ">= 300 on every frame",
         "note": f"OpenCV ORB, 1000 wanted; 10th percentile {np.percentile(keypoints, 10):.0f}, median "
                 f"{np.median(keypoints):.0f}, {int((keypoints < 300).sum())} of {len(keypoints)} frames "
                 "below 300"},
    ]
    # CPU time (all threads) per frame: less distorted by the other processes than wall time
    scaling = [{"work": f"{w}x{h} image", "measure": "render CPU time", "value": s * 1000, "unit": "ms"}
               for w, h, s in sizes]
    scaling += [{"work": f"growth stage {d} d ({n:,} triangles)", "measure": "render CPU time",
                 "value": s * 1000, "unit": "ms"} for d, n, s in stages]
    notes = [
        f"{load} at the start (the machine line above: the load when written).",
        "Under that load the Embree ray cast alone takes the share of the frame time given above; "
        "labels, shading and the depth model are one fused Numba kernel (workqueue threads, which "
        "sleep instead of spinning against Embree's threads).",
    ]
    path = write_result("synthetic", {"title": "Digital twin rendering (issue 2)", "table": table,
                                      "scaling": scaling, "notes": notes})
    for row in table:
        extra = f" (reference {row['reference']:.3g}, ratio {row['ratio']:.1f})" if "reference" in row else ""
        print(f"{row['measure']}: {row['ours']:.3g} {row['unit']}{extra}")
    print(f"wrote {path}")


def _survey_keypoints(camera: CameraConfig) -> np.ndarray:
    """ORB keypoints (OpenCV, 1000 wanted) on every ``SURVEY_STEP``th frame of the default survey: what a
    feature tracker such as ORB-SLAM3 has to work with (a real 7-Scenes frame gives about 750)."""
    import cv2

    from datasets.synthetic.survey import SurveyConfig, survey_poses

    cfg = SurveyConfig()
    greenhouse = build_greenhouse(cfg.greenhouse_config(), camera)
    orb = cv2.ORB_create(1000)
    counts = []
    for i, pose in enumerate(survey_poses(cfg, greenhouse, camera)[::SURVEY_STEP]):
        grey = cv2.cvtColor(greenhouse.render(pose, noise_seed=i)[0], cv2.COLOR_RGB2GRAY)
        counts.append(len(orb.detect(grey, None)))
    return np.array(counts)


def _load() -> str:
    try:
        return "load average " + " ".join(open("/proc/loadavg").read().split()[:3])
    except OSError:
        return "load unknown"


if __name__ == "__main__":
    main()
