"""The whole mapping run behind ``infer_rgbd.py`` (paper Algorithm 1 plus equations 9-12).

For each frame, in order: pose (given trajectory or built-in odometry), keyframe decision,
and for keyframes: semantics, back-projection and fusion. Then the noise filter (rho), optional
voxels, ground alignment and bed yaw, rasterization, and the outputs: grid map (YAML/PNG/NPY),
the authors' CSV, a map picture, the PLY clouds, the poses used, timings and metrics (trajectory
error, map accuracy and section-3.2 measurements whenever ground truth exists).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from core.classes import ClassTable
from core.config import to_plain
from core.gridmap import SemanticGridMap
from core.io import atomic_path, read_json, write_json, write_text
from core.tum import write_trajectory
from mapping.cloud import (
    CloudChunk,
    SemanticCloud,
    radius_outlier_mask_open3d,
    radius_outlier_masks,
    voxel_downsample,
    write_clouds,
)
from mapping.config import DEFAULT_SEQUENCE, InferRGBDConfig
from mapping.geometry import backproject
from mapping.ground import (
    LEVEL_BAND_M,
    bed_direction,
    bed_yaw,
    ground_transform,
    level_transform,
    path_plane,
    ransac_plane,
    yaw_matrix,
)
from mapping.live_view import MapView, open_map_view
from mapping.odometry import KeyframeSelector, RGBDOdometry, trajectory_errors, unclosed_revisit
from mapping.raster import (
    GridSpec,
    across_bed_weights,
    rasterize_features,
    rasterize_majority,
    rasterize_scores,
)
from mapping.readers import RGBDSequence, open_sequence
from mapping.semantics import SemanticSource, make_source
from mapping.terrain import TerrainGrid, fuse_terrain, network_log_posterior

if TYPE_CHECKING:  # mapping.online builds on this module
    from mapping.online import OnlineMapper

log = logging.getLogger(__name__)


@dataclass
class Timer:
    """Wall-clock seconds per named stage."""

    seconds: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def __call__(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


@dataclass
class Trajectory:
    """Poses used for every tracked frame and which of them were keyframes."""

    indices: list[int] = field(default_factory=list)
    timestamps: list[float] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    keyframes: list[int] = field(default_factory=list)  # frame indices


@dataclass
class MappingResult:
    grid: SemanticGridMap
    cloud: SemanticCloud
    trajectory: Trajectory
    map_from_input: np.ndarray
    metrics: dict
    timings: dict
    out_dir: Path


#: Gives the default input's folder, rendering it first when missing: the twin's survey, which
#: ``infer_rgbd.py`` passes in (``datasets.synthetic.survey.ensure_default_sequence``).
DefaultSequence = Callable[[Path], Path]


def resolve_sequence(cfg: InferRGBDConfig, default_sequence: DefaultSequence | None = None) -> RGBDSequence:
    """Open the configured sequence; without ``input.sequence``, the default one
    (``DEFAULT_SEQUENCE``, through ``default_sequence`` when it is given)."""
    path = cfg.input.sequence
    if not path:
        path = str(default_sequence(Path(DEFAULT_SEQUENCE)) if default_sequence else DEFAULT_SEQUENCE)
    topics = {k: getattr(cfg.input, k) for k in ("rgb_topic", "depth_topic", "info_topic", "pose_topic")}
    topics = {k: v for k, v in topics.items() if v}
    return open_sequence(path, cfg.input.trajectory, cfg.input.max_dt, **topics)


def _frame_indices(cfg: InferRGBDConfig, n: int) -> list[int]:
    last = n - 1 if cfg.input.last < 0 else min(cfg.input.last, n - 1)
    return list(range(cfg.input.first, last + 1, cfg.input.step))


def pose_source(cfg: InferRGBDConfig, seq: RGBDSequence) -> str:
    """``given``, ``odometry`` or ``orbslam3``: where this run's poses come from."""
    source = cfg.poses.source
    if source == "auto":
        return "given" if seq.poses is not None else "odometry"
    if source == "given" and seq.poses is None:
        raise ValueError(
            f"poses.source=given but {seq.path} has no trajectory; "
            "set input.trajectory or poses.source=odometry (or orbslam3)"
        )
    return source


def make_tracker(seq: RGBDSequence, cfg: InferRGBDConfig, mode: str, work_dir: Path):
    """The pose estimator of ``mode`` (None for given poses): ``step(frame)`` gives
    ``(pose, is_keyframe)`` or None for a frame without a pose."""
    p = cfg.poses
    if mode == "odometry":
        return RGBDOdometry(
            seq.intrinsics,
            p.keyframe_translation,
            p.keyframe_rotation,
            max_depth=p.odometry_max_depth,
            depth_diff_max=p.odometry_depth_diff,
            scale=p.odometry_scale,
            term=p.odometry_term,
            max_jump=p.odometry_max_jump,
            max_jump_rotation=p.odometry_max_jump_rotation,
            loop_closure=p.odometry_loop_closure,
            loop_radius=p.odometry_loop_radius,
            loop_max_candidates=p.odometry_loop_max_candidates,
            loop_place_candidates=p.odometry_loop_place_candidates,
            loop_max_drift=p.odometry_loop_max_drift,
        )
    if mode == "orbslam3":
        # optional (GPL-3.0): imported only when asked for; in its own process (ORBSLAM3Process)
        from mapping.orbslam import ORBSLAM3Process

        return ORBSLAM3Process.for_sequence(
            seq,
            p.vocabulary,
            p.orbslam_settings,
            keyframe_translation=p.keyframe_translation,
            keyframe_rotation=p.keyframe_rotation,
            loop_closing=p.loop_closing,
            work_dir=work_dir / "orbslam3",
        )
    return None


def fuse_sequence(
    seq: RGBDSequence,
    source: SemanticSource,
    cfg: InferRGBDConfig,
    *,
    timer: Timer,
    mode: str,
    with_features: bool,
    work_dir: Path,
    mapper: OnlineMapper | None = None,
    view: MapView | None = None,
) -> tuple[SemanticCloud, Trajectory, dict]:
    """Stream the frames: pose, keyframe decision, semantics, back-projection, fusion; then, for
    ORB-SLAM3, move every fused keyframe to its final (loop-closed, bundle-adjusted) pose.
    With ``mapper`` the keyframes go into its running sums instead (the cloud stays empty; what
    it summed keeps the online poses)."""
    tracker = make_tracker(seq, cfg, mode, work_dir)
    try:
        cloud, traj, skipped = _fuse_frames(seq, source, cfg, timer, tracker, with_features, mapper, view)
        if mapper is not None:
            skipped.update(mapper.skipped)
        info = {"skipped": skipped, "odometry_failures": getattr(tracker, "failures", 0)}
        if hasattr(tracker, "finish"):  # a tracker that optimizes its poses after the run
            with timer("poses"):
                info["tracking"] = replace_with_final_poses(cloud, traj, tracker.finish(), work_dir)
    except BaseException:
        if hasattr(tracker, "close"):
            tracker.close()
        raise
    if not traj.keyframes:
        raise ValueError(f"{seq.path}: no keyframe produced any point (skipped: {skipped})")
    return cloud, traj, info


def make_mapper(
    cfg: InferRGBDConfig, seq: RGBDSequence, source: SemanticSource, timer: Timer
) -> OnlineMapper | None:
    """A fresh ``OnlineMapper`` when ``online.enabled``, else None (the batch job fuses a cloud)."""
    if not cfg.online.enabled:
        return None
    from mapping.online import OnlineMapper  # it builds on this module's steps

    return OnlineMapper(seq.intrinsics, source, cfg, depth_intrinsics=seq.depth_intrinsics, timer=timer)


def track_and_fuse(
    seq: RGBDSequence,
    source: SemanticSource,
    cfg: InferRGBDConfig,
    *,
    timer: Timer,
    mode: str,
    with_features: bool,
    work_dir: Path,
    view: MapView | None = None,
) -> tuple[SemanticCloud, Trajectory, dict, OnlineMapper | None]:
    """``fuse_sequence`` (into a fresh ``make_mapper``), run again up to ``poses.orbslam_retries``
    times while ORB-SLAM3 closed no loop on a drive that came back (``tracking.unclosed_revisit``).

    ORB-SLAM3's threads race, so the same frames tracked again often close the loop one run
    missed; the built-in odometry is deterministic and runs once. The last attempt is kept. Its
    stage times go to ``timer``, the earlier attempts' wall time to ``discarded_attempts``; only
    the first attempt is shown live in ``view`` (its ``finish`` shows the kept one's map)."""
    retries = cfg.poses.orbslam_retries if mode == "orbslam3" else 0
    missed: list[dict] = []
    for attempt in range(retries + 1):
        attempt_timer, started = Timer(), time.perf_counter()
        mapper = make_mapper(cfg, seq, source, attempt_timer)
        cloud, traj, info = fuse_sequence(
            seq, source, cfg, timer=attempt_timer, mode=mode, with_features=with_features,
            work_dir=work_dir, mapper=mapper, view=view if attempt == 0 else None,
        )
        revisit = info.get("tracking", {}).get("unclosed_revisit")
        if revisit is None or attempt == retries:
            break
        missed.append(revisit)
        timer.seconds["discarded_attempts"] = (
            timer.seconds.get("discarded_attempts", 0.0) + time.perf_counter() - started
        )
        log.warning("no loop closed between frames %d and %d: tracking the sequence again (retry %d of %d, "
                    "poses.orbslam_retries)", *revisit["frames"], attempt + 1, retries)
    for stage, seconds in attempt_timer.seconds.items():
        timer.seconds[stage] = timer.seconds.get(stage, 0.0) + seconds
    if "tracking" in info:
        info["tracking"]["attempts"] = attempt + 1
        if missed:
            info["tracking"]["unclosed_in_discarded_attempts"] = missed
    return cloud, traj, info, mapper


def _fuse_frames(
    seq: RGBDSequence,
    source: SemanticSource,
    cfg: InferRGBDConfig,
    timer: Timer,
    tracker,
    with_features: bool,
    mapper: OnlineMapper | None,
    view: MapView | None = None,
) -> tuple[SemanticCloud, Trajectory, dict]:
    """The frame loop: a frame without depth or without a pose is never fused."""
    p, f = cfg.poses, cfg.fusion
    is_keyframe = KeyframeSelector(p.keyframe_translation, p.keyframe_rotation)
    cloud, traj = SemanticCloud(), Trajectory()
    skipped = {"no_pose": 0, "empty_depth": 0, "no_points": 0}
    indices = _frame_indices(cfg, len(seq))
    for frame in tqdm(seq.frames(indices), total=len(indices), desc="mapping", unit="frame"):
        if not (frame.depth > 0).any():
            log.warning("frame %s: depth image is empty (no valid reading), skipped", frame.name)
            skipped["empty_depth"] += 1
            continue
        with timer("poses"):
            if tracker is not None:
                tracked = tracker.step(frame)
                if tracked is None:
                    skipped["no_pose"] += 1
                    continue
                pose, key = tracked
            else:
                pose = frame.pose
                if pose is None or not np.isfinite(pose).all():
                    log.warning("frame %s: no pose in the trajectory, skipped", frame.name)
                    skipped["no_pose"] += 1
                    continue
                key = is_keyframe(pose)
        traj.indices.append(frame.index)
        traj.timestamps.append(frame.timestamp)
        traj.poses.append(pose)
        if not key:
            continue
        with timer("semantics"):
            sem = source.predict(frame, with_features)
        if mapper is not None:
            added = mapper.add(frame, pose, sem)  # times its fusion (this timer) and counts its skips
        else:
            with timer("fusion"):
                K, depth_K = seq.intrinsics, seq.depth_intrinsics
                bp = backproject(frame.depth, K, pose, f.stride, f.min_depth, f.max_depth, depth_K)
                added = cloud.add_frame(bp, frame.rgb, sem, frame.index, with_features)
            skipped["no_points"] += int(added == 0)
        if added == 0:
            continue
        traj.keyframes.append(frame.index)
        if view is not None:
            view.keyframe(frame, pose, sem, cloud, traj)
    return cloud, traj, skipped


def replace_with_final_poses(cloud: SemanticCloud, traj: Trajectory, final, work_dir: Path) -> dict:
    """Move each fused keyframe's points and each frame's pose to the tracker's final pose.

    ``final``: what the tracker's ``finish()`` returns (``mapping.orbslam.ORBSLAM3Trajectory``
    or the like): ``indices``/``poses`` of the final trajectory, ``correction(index, online)``
    and, optionally, per-frame ``states`` and counters. A frame without a final pose keeps its
    online one. Writes the per-frame states when there are any; returns what was done.
    """
    online = dict(zip(traj.indices, traj.poses))
    moved, shifts = 0, []
    for chunk in cloud.chunks:
        correction = final.correction(chunk.keyframe, online[chunk.keyframe])
        if correction is None:
            continue
        R, t = correction[:3, :3].astype(np.float32), correction[:3, 3].astype(np.float32)
        chunk.points = chunk.points @ R.T + t
        moved += 1
        shifts.append(float(np.linalg.norm(correction[:3, 3])))
    finals = {int(i): P for i, P in zip(final.indices, final.poses)}
    traj.poses = [finals.get(int(i), P) for i, P in zip(traj.indices, traj.poses)]
    states = getattr(final, "states", [])
    if states:
        work_dir.mkdir(parents=True, exist_ok=True)
        write_text(
            work_dir / "tracking_states.csv",
            "frame,timestamp,state\n" + "".join(f"{i},{t:.6f},{state}\n" for i, t, state in states),
        )
    counters = ("state_counts", "map_resets", "loop_events", "jumps", "excursions_repaired")
    out = {
        **{k: getattr(final, k) for k in counters if hasattr(final, k)},
        "keyframes_moved_to_final_pose": moved,
        "largest_keyframe_shift_m": round(max(shifts, default=0.0), 4),
    }
    revisit = unclosed_revisit(np.asarray(final.poses)) if getattr(final, "loop_events", 1) == 0 else None
    if revisit is not None:
        i, j, gap, travelled = revisit
        first, again = int(final.indices[i]), int(final.indices[j])
        log.warning("the drive came back to frame %d's place at frame %d (%.2f m apart, %.0f m driven "
                    "between) and no loop was closed: the map may be warped along the way between them",
                    first, again, gap, travelled)
        out["unclosed_revisit"] = {"frames": [first, again], "distance_m": round(gap, 3),
                                   "travelled_m": round(travelled, 1)}
    return out


def remove_noise(cloud: SemanticCloud, cfg: InferRGBDConfig, timer: Timer) -> SemanticCloud:
    """The paper's noise filter: drop points with fewer than rho neighbours."""
    f = cfg.fusion
    if f.rho == 0:
        return cloud
    with timer("outliers"):
        if f.outlier_method == "voxel":
            kept = cloud.filtered(
                radius_outlier_masks([c.points for c in cloud.chunks], f.outlier_radius, f.rho)
            )
        else:
            kept = cloud.split(radius_outlier_mask_open3d(cloud.points(), f.outlier_radius, f.rho))
        log.info(
            "noise filter (rho=%d, r=%.3f m) keeps %d of %d points",
            f.rho,
            f.outlier_radius,
            len(kept),
            len(cloud),
        )
        return kept


def weigh_points(
    cloud: SemanticCloud,
    cameras: dict[int, np.ndarray],
    *,
    cfg: InferRGBDConfig,
    beds_aligned: bool,
) -> None:
    """Set per-point rasterization weights (raster.weighting) on the map-frame cloud, whose
    keyframes' map-frame camera centres ``cameras`` holds."""
    r = cfg.raster
    if r.weighting == "none":
        return
    if not beds_aligned:
        log.info("raster.weighting=across_beds needs the bed direction; no beds found, every point counts 1")
        return
    for c in cloud.chunks:
        c.weights = across_bed_weights(c.points, c.depths, cameras[c.keyframe], r.depth_noise, r.noise_floor)


def camera_centres(traj: Trajectory, map_from_input: np.ndarray) -> dict[int, np.ndarray]:
    """Map-frame camera centre of every tracked frame, by frame index."""
    return {i: (map_from_input @ P)[:3, 3] for i, P in zip(traj.indices, traj.poses)}


def path_class(table: ClassTable) -> int | None:
    """The paved path's class id, None for a class table without one (nothing to level on)."""
    return table.id("paved_path") if "paved_path" in table.names else None


def keyframe_path_plane(
    chunk: CloudChunk, camera: np.ndarray, path: int | None, radius: float, T: np.ndarray | None = None
) -> np.ndarray | None:
    """The plane of one keyframe's paved-path points (``mapping.ground.path_plane``) in the map
    frame: the chunk's points moved by ``T`` first when given. None without path points."""
    if path is None or chunk.scores.shape[1] == 0:
        return None
    on_path = chunk.scores.argmax(axis=1) == path
    points = chunk.points[on_path]
    if T is not None:
        points = points @ T[:3, :3].T + T[:3, 3]
    return path_plane(points, np.ones(len(points), bool), camera, radius)


REFERENCE_KEYFRAMES = 100  # the median of this many planes is as good as of all, at a fraction of the cost


def reference_path_plane(
    cloud: SemanticCloud,
    traj: Trajectory,
    T: np.ndarray,
    table: ClassTable,
    radius: float,
    max_tilt_deg: float,
) -> tuple[list[float] | None, float | None]:
    """The median of the keyframes' path planes in the map frame ``T`` (``align.level_keyframes``):
    the drive's one paved path, against which each keyframe is levelled, and the median's tilt
    against the map's ground in degrees. Every k-th keyframe, ``REFERENCE_KEYFRAMES`` at most,
    gives a plane. ``(None, None)`` without any.

    A median tilted more than ``max_tilt_deg`` (``align.level_max_path_tilt_deg``) is taken for a
    pose error, not the path's slope: it is laid flat, at its height, so that the keyframes are
    levelled onto the ground's orientation."""
    path = path_class(table)
    poses = dict(zip(traj.indices, traj.poses))
    chunks = [c for c in cloud.chunks if c.keyframe in poses]
    planes = [
        keyframe_path_plane(c, (T @ poses[c.keyframe])[:3, 3], path, radius, T)
        for c in chunks[:: len(chunks) // REFERENCE_KEYFRAMES + 1]
    ]
    planes = [p for p in planes if p is not None]
    if not planes:
        return None, None
    a, b, d = np.median(np.array(planes), axis=0).tolist()
    tilt = float(np.degrees(np.arctan(np.hypot(a, b))))
    if tilt > max_tilt_deg:
        log.warning("the keyframes' paved path tilts %.2f deg against the map's ground (more than "
                    "align.level_max_path_tilt_deg=%.2f): taken for a pose error, keyframes levelled "
                    "onto the ground's orientation", tilt, max_tilt_deg)
        return [0.0, 0.0, d], tilt
    return [a, b, d], tilt


def level_keyframe(
    chunk: CloudChunk,
    camera: np.ndarray,
    reference: list[float] | None,
    path: int | None,
    cfg: InferRGBDConfig,
) -> np.ndarray | None:
    """Lay one map-frame keyframe chunk onto the ``reference`` path plane, in place
    (``mapping.ground.level_transform``); returns its moved camera centre, None when it stays."""
    a = cfg.align
    if not a.level_keyframes or reference is None:
        return None
    plane = keyframe_path_plane(chunk, camera, path, a.level_radius)
    if plane is None:
        return None
    C = level_transform(plane, np.asarray(reference), camera, a.level_max_tilt_deg, a.level_max_offset_m)
    if C is None:
        return None
    chunk.points = (chunk.points @ C[:3, :3].T + C[:3, 3]).astype(np.float32)
    return C[:3, :3] @ camera + C[:3, 3]


HEADING_MIN_BEDS = 0.5  # a stretch with fewer bed points than this share of the median stretch's is left out


def stretch_headings(
    cloud: SemanticCloud, cameras: dict[int, np.ndarray], table: ClassTable, cfg: InferRGBDConfig
) -> tuple[np.ndarray, np.ndarray, set[int]]:
    """``(keyframes, degrees, covered)``: the bed direction (``mapping.ground.bed_direction``) of
    each stretch of ``align.heading_keyframes`` consecutive map-frame keyframes (half
    overlapping), from their ground points within ``align.level_radius`` of their cameras,
    against the median stretch's, at the stretch's median keyframe; and the keyframes of those
    stretches. Stretches without beds, with fewer than ``HEADING_MIN_BEDS`` of the median
    stretch's bed points, or turned more than ``align.heading_max_deg`` from the median, are left
    out."""
    a = cfg.align
    chunks = [c for c in cloud.chunks if c.keyframe in cameras]
    near = []
    for c in chunks:
        camera, p = cameras[c.keyframe], c.points
        keep = np.abs(p[:, 2]) < LEVEL_BAND_M
        keep &= np.hypot(p[:, 0] - camera[0], p[:, 1] - camera[1]) < a.level_radius
        near.append((p[keep, :2], c.scores[keep].argmax(axis=1)))
    bed = table.id("planting_bed")
    step, stretches = max(a.heading_keyframes // 2, 1), []
    for start in range(0, len(chunks), step):
        part = range(start, min(start + a.heading_keyframes, len(chunks)))
        if len(part) < step:
            break
        xy = np.concatenate([near[i][0] for i in part])
        classes = np.concatenate([near[i][1] for i in part])
        phi = bed_direction(xy, classes, table, cfg.raster.resolution) if len(xy) else None
        if phi is not None:
            stretches.append((part, float(np.degrees(phi)), int(np.sum(classes == bed))))
    # a stretch that glimpses a few beds at the drive's ends reads them 1-1.5 deg off on true poses
    seen = np.median([n for *_, n in stretches]) if stretches else 0
    stretches = [s for s in stretches if s[2] >= HEADING_MIN_BEDS * seen]
    # the drive's own bed axis: the bed yaw of the whole cloud sits up to 0.5 deg off it on true poses
    axis = float(np.median([d for _, d, _ in stretches])) if stretches else 0.0
    stretches = [s for s in stretches if abs(s[1] - axis) <= a.heading_max_deg]
    keyframes = np.array([np.median([chunks[i].keyframe for i in part]) for part, _, _ in stretches])
    degrees = np.array([d - axis for _, d, _ in stretches])
    covered = {chunks[i].keyframe for part, _, _ in stretches for i in part}
    return keyframes, degrees, covered


def level_headings(
    cloud: SemanticCloud, cameras: dict[int, np.ndarray], table: ClassTable, cfg: InferRGBDConfig
) -> dict:
    """Turn each map-frame keyframe chunk about the vertical through its camera, in place, so that
    the beds its stretch of the drive sees run along the drive's bed axis (``align.level_headings``).

    ORB-SLAM3's heading wanders by 0.3-0.7 deg RMS along the twin's survey, slowly, and a heading
    error moves a point 3 m off by 5 cm a degree: about a cell across the furrows. The beds are
    parallel, so a stretch's bed direction against the median stretch's is its heading error.
    Each keyframe of a stretch that saw beds takes the stretches' directions interpolated at it,
    less ``align.heading_deadband_deg``; one whose stretches saw none keeps its heading
    (docs/experiments/2026-12-25-heading-errors.md)."""
    a = cfg.align
    keyframes, degrees, covered = stretch_headings(cloud, cameras, table, cfg)
    info = {"stretches": int(len(keyframes)), "keyframes_turned": 0, "largest_turn_deg": 0.0,
            "rms_turn_deg": 0.0}
    if not len(keyframes):
        return info
    turns = []
    for c in cloud.chunks:
        if c.keyframe not in covered:
            continue
        phi = float(np.interp(c.keyframe, keyframes, degrees))
        turn = np.sign(phi) * max(abs(phi) - a.heading_deadband_deg, 0.0)
        if turn == 0.0:
            continue
        camera = cameras[c.keyframe]
        R = yaw_matrix(np.radians(-turn))[:2, :2].astype(np.float32)
        centre = camera[:2].astype(np.float32)
        c.points[:, :2] = (c.points[:, :2] - centre) @ R.T + centre
        turns.append(abs(turn))
    if turns:
        info["keyframes_turned"] = len(turns)
        info["largest_turn_deg"] = round(max(turns), 3)
        info["rms_turn_deg"] = round(float(np.sqrt(np.mean(np.square(turns)))), 3)
    return info


def alignment(
    cloud: SemanticCloud, traj: Trajectory, source: SemanticSource, *, cfg: InferRGBDConfig, timer: Timer
) -> tuple[np.ndarray, dict]:
    """``map_from_input``: RANSAC ground (eq. 9-10) then the bed yaw; and what was found."""
    info: dict = {}
    T = np.eye(4)
    centres = np.array([P[:3, 3] for P in traj.poses])
    with timer("align"):
        points, scores = cloud.sample(cfg.align.sample_points)
        if cfg.align.ground:
            plane = ransac_plane(points, cfg.align.ransac_threshold, cfg.align.ransac_iterations)
            T = ground_transform(plane, centres)
            info["plane"] = {
                "normal": plane.normal.tolist(),
                "offset": plane.offset,
                "inliers": plane.inliers,
            }
        if cfg.align.yaw:
            pts = points @ T[:3, :3].T.astype(np.float32) + T[:3, 3].astype(np.float32)
            band = np.abs(pts[:, 2]) < cfg.raster.h0
            cls = scores[band].argmax(axis=1)
            theta = bed_yaw(pts[band, :2], cls, source.class_table, cfg.raster.resolution)
            info["yaw_rad"] = theta
            if theta is None:
                log.info("no planting beds in the cloud: the map keeps the input's heading")
            else:
                T = yaw_matrix(theta) @ T
        if cfg.align.level_keyframes:
            radius = cfg.align.level_radius
            info["path_plane"], tilt = reference_path_plane(
                cloud, traj, T, source.class_table, radius, cfg.align.level_max_path_tilt_deg
            )
            if tilt is not None:
                info["path_plane_tilt_deg"] = round(tilt, 3)
                info["path_plane_laid_flat"] = tilt > cfg.align.level_max_path_tilt_deg
    return T, info


def rasterize(
    cloud: SemanticCloud, source: SemanticSource, cfg: InferRGBDConfig, timer: Timer
) -> tuple[np.ndarray, GridSpec, np.ndarray | None]:
    """Classes per cell, the grid, and the mean point scores per cell (None for majority)."""
    r = cfg.raster
    bounds = cloud.band_bounds(r.h0)
    spec = GridSpec.covering(np.zeros((0, 2)) if bounds is None else bounds, r.resolution)
    k = len(source.class_table)
    mean = None
    with timer("raster"):
        if r.method == "scores":
            grid = rasterize_scores(((c.points, c.scores, c.weights) for c in cloud.chunks), spec, k, r.h0)
            classes, mean = grid.classes(), grid.mean_scores()
        elif r.method == "features":
            W, b = source.classifier()
            classes, mean = rasterize_features(
                ((c.points, c.features, c.weights) for c in cloud.chunks), spec, W, b, r.h0
            )
        else:
            classes = rasterize_majority(
                ((c.points, c.scores.argmax(axis=1)) for c in cloud.chunks), spec, k, r.h0
            )
    return classes, spec, mean


def apply_geometry(
    cloud: SemanticCloud | None,
    spec: GridSpec,
    classes: np.ndarray,
    *,
    mean_scores: np.ndarray | None,
    shares: np.ndarray,
    source: SemanticSource,
    cfg: InferRGBDConfig,
    timer: Timer,
    beds_aligned: bool,
    cameras: dict[int, np.ndarray],
    terrain: TerrainGrid | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """raster.geometry: the classes and shares corrected by the ground's shape, and a record.
    ``cameras``: each keyframe's map-frame camera centre, for the free space its rays crossed
    (``raster.free_space``; empty: none). ``terrain``: the ground's sums on ``spec`` when they
    were kept as the frames came (mapping.online); else they are summed from ``cloud``."""
    r = cfg.raster
    why = None
    if mean_scores is None or source.score_kind == "none":
        why = "raster.method=majority" if mean_scores is None else "semantics.source=none"
        why += " has no per-cell posterior to correct"
    elif not beds_aligned:
        why = "no bed yaw was found, so the map's x axis need not run across the beds"
    if why is not None:
        log.info("raster.geometry skipped: %s", why)
        return classes, shares, {"applied": False, "reason": why}
    if terrain is None:  # the batch job sums the kept cloud here; the online mapper as frames came
        with timer("terrain_sums"):
            terrain = TerrainGrid(spec, r.h0, r.stand_height)
            for c in cloud.chunks:
                terrain.add(c.points, cameras.get(c.keyframe))
    with timer("geometry"):
        result = fuse_terrain(
            network_log_posterior(mean_scores, source.score_kind == "logits"),
            shares,
            terrain,
            source.class_table,
            r.furrow_window,
            r.pole_points,
            glimpse_share=r.glimpse_share,
        )
    info = result.info
    log.info(
        "geometry: furrow depth %.3f m over bed roughness %.3f m; %d cells turned furrow, %d left it; "
        "%d pole cells, %d stray background cells relabelled",
        info["furrow_depth_m"],
        info["roughness_m"],
        info["cells_changed_to_furrow"],
        info["cells_changed_from_furrow"],
        info["pole_cells"],
        info["stray_background_cells"],
    )
    return result.classes, result.shares, {"applied": True, **info}


def map_cloud(
    cloud: SemanticCloud,
    traj: Trajectory,
    map_from_input: np.ndarray,
    align_info: dict,
    *,
    source: SemanticSource,
    cfg: InferRGBDConfig,
    timer: Timer,
) -> tuple[SemanticCloud, np.ndarray, GridSpec, np.ndarray, dict]:
    """The input-frame cloud moved to the map frame (weighted, optionally voxelized), and its
    classes, grid, class shares and geometry record."""
    cloud = cloud.transformed(map_from_input)
    cameras = camera_centres(traj, map_from_input)
    path, levelled = path_class(source.class_table), 0
    with timer("level"):
        for c in cloud.chunks:
            moved = level_keyframe(c, cameras[c.keyframe], align_info.get("path_plane"), path, cfg)
            if moved is not None:
                cameras[c.keyframe], levelled = moved, levelled + 1
    align_info["keyframes_levelled"] = levelled
    if cfg.align.level_headings and align_info.get("yaw_rad") is not None:
        with timer("headings"):
            align_info["headings"] = level_headings(cloud, cameras, source.class_table, cfg)
    weigh_points(cloud, cameras, cfg=cfg, beds_aligned=align_info.get("yaw_rad") is not None)
    if cfg.fusion.voxel_size > 0:
        with timer("voxels"):
            cloud = voxel_downsample(cloud, cfg.fusion.voxel_size)
    classes, spec, mean_scores = rasterize(cloud, source, cfg, timer)
    with timer("shares"):
        shares = class_shares(cloud, spec, num_classes=len(source.class_table), h0=cfg.raster.h0)
    geometry = {"applied": False, "reason": "raster.geometry=false"}
    if cfg.raster.geometry:
        beds_aligned = not cfg.align.yaw or align_info.get("yaw_rad") is not None
        classes, shares, geometry = apply_geometry(
            cloud, spec, classes, mean_scores=mean_scores, shares=shares, source=source, cfg=cfg, timer=timer,
            beds_aligned=beds_aligned, cameras=cameras if cfg.raster.free_space else {},
        )
    return cloud, classes, spec, shares, geometry


def class_shares(cloud: SemanticCloud, spec: GridSpec, *, num_classes: int, h0: float) -> np.ndarray:
    """``(K, ny, nx)`` (weighted) fraction of each cell's points whose own class is k: the
    sub-cell information the width measurements use (a running score grid over one-hot votes)."""
    eye = np.eye(num_classes, dtype=np.float32)
    chunks = ((c.points, eye[c.scores.argmax(axis=1)], c.weights) for c in cloud.chunks)
    return rasterize_scores(chunks, spec, num_classes, h0).mean_scores()


def evaluate(
    seq: RGBDSequence,
    traj: Trajectory,
    grid: SemanticGridMap,
    *,
    map_from_input: np.ndarray,
    estimated: bool,
    shares: np.ndarray | None = None,
) -> dict:
    """Trajectory error (estimated vs the sequence's poses) and map scores vs the twin's truth."""
    # here, not at the top: the scores import torch (core.metrics), which the online mapper on a
    # robot (mapping.online builds on this module) must not need
    from mapping.measure import map_accuracy, measure_map

    metrics: dict = {}
    world_from_input = np.eye(4) if not estimated else None
    if estimated and seq.poses is not None:
        truth = seq.poses[np.asarray(traj.indices)]
        fps = 1.0 / np.median(np.diff(traj.timestamps)) if len(traj.timestamps) > 1 else None
        err = trajectory_errors(np.stack(traj.poses), truth, fps)
        metrics["trajectory"] = err
        world_from_input = np.asarray(err["frame_alignment"])
        log.info("estimated poses: ATE RMSE %.4f m over %d frames", err["ate_rmse_m"], err["frames"])
    if seq.scene_dir is not None and world_from_input is not None:
        world_from_map = world_from_input @ np.linalg.inv(map_from_input)
        truth_map = SemanticGridMap.load(seq.scene_dir / "gt_map.yaml")
        scene = read_json(seq.scene_dir / "scene.json")
        metrics["map"] = map_accuracy(grid, truth_map, world_from_map)
        metrics["measurements"] = measure_map(grid, scene, world_from_map, shares)
    return metrics


def save_npy(path: Path, array: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, array)


def save_picture(path: Path, grid: SemanticGridMap, traj: Trajectory, map_from_input: np.ndarray) -> None:
    """Map picture with axes in metres, a class legend and the keyframe positions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    x0, x1, y0, y1 = grid.extent
    fig, ax = plt.subplots(figsize=(10, 10 * (y1 - y0) / max(x1 - x0, 1e-6) + 1))
    ax.imshow(grid.to_rgb(), extent=(x0, x1, y0, y1), interpolation="nearest")
    key = set(traj.keyframes)
    centres = np.array([(map_from_input @ P)[:3, 3] for i, P in zip(traj.indices, traj.poses) if i in key])
    if len(centres):
        ax.plot(centres[:, 0], centres[:, 1], "w.", ms=2, label="keyframes")
    table = grid.class_table
    handles = [Patch(color=np.array(c) / 255, label=n) for n, c in zip(table.names, table.palette)]
    handles.append(Patch(color=(0.5, 0.5, 0.5), label="unknown"))
    ax.legend(handles=handles, loc="upper right", fontsize=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"semantic grid map, d0 = {grid.resolution} m")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150, bbox_inches="tight", format="png")
    plt.close(fig)


def run(cfg: InferRGBDConfig, *, default_sequence: DefaultSequence | None = None) -> MappingResult:
    """Map one sequence end to end and write every output; returns what was built.

    ``default_sequence`` renders the default input when ``input.sequence`` is empty and it is
    missing (``infer_rgbd.py`` passes the twin's survey)."""
    timer = Timer()
    start = time.perf_counter()
    seq = resolve_sequence(cfg, default_sequence)
    mode = pose_source(cfg, seq)
    estimated = mode != "given"
    name = Path(seq.path).name or "sequence"
    out_dir = Path(cfg.output.dir) / f"{name}_{mode}"
    sem = cfg.semantics
    source = make_source(
        sem.source, checkpoint=sem.checkpoint, bundle=sem.bundle, has_labels=seq.has_labels,
        run_dir=sem.run_dir, device=sem.device, precision=sem.precision,
    )
    log.info(
        "sequence %s (%s, %d frames), poses from %s, semantics from %s",
        seq.path,
        seq.kind,
        len(seq),
        mode if estimated else "the given trajectory",
        source.name,
    )
    view = open_map_view(cfg, out_dir, seq, source, timer)  # a bad recording path stops here
    with_features = cfg.raster.method == "features"
    cloud, traj, info, mapper = track_and_fuse(
        seq, source, cfg, timer=timer, mode=mode, with_features=with_features, work_dir=out_dir, view=view
    )
    if mapper is not None:
        online = mapper.render()
        classes, spec, shares, geometry = online.classes, online.spec, online.shares, online.geometry
        map_from_input, align_info = online.map_from_input, online.alignment
        fused_points = kept_points = mapper.points_fused
        info["online"] = {"frame_fixed_after_m": mapper.fixed_after, "bytes_held": mapper.nbytes}
    else:
        fused_points = len(cloud)
        cloud = remove_noise(cloud, cfg, timer)
        map_from_input, align_info = alignment(cloud, traj, source, cfg=cfg, timer=timer)
        cloud, classes, spec, shares, geometry = map_cloud(
            cloud, traj, map_from_input, align_info, source=source, cfg=cfg, timer=timer
        )
        kept_points = len(cloud)
    grid = spec.to_map(
        classes,
        source.class_table,
        {
            "sequence": str(seq.path),
            "poses": mode,
            **source.describe(),
            "raster_method": cfg.raster.method,
            "raster_geometry": bool(geometry["applied"]),
            "h0": cfg.raster.h0,
            "map_from_input": map_from_input.tolist(),
            "online": cfg.online.enabled,
        },
    )
    view.finish(grid, cloud, traj, map_from_input)
    with timer("evaluate"):
        metrics = evaluate(seq, traj, grid, map_from_input=map_from_input, estimated=estimated, shares=shares)
    metrics.update(
        {
            "frames_tracked": len(traj.poses),
            "keyframes": len(traj.keyframes),
            "points_fused": fused_points,
            "points_kept": kept_points,
            "geometry": geometry,
            **info,
            "alignment": align_info,
        }
    )
    with timer("write"):
        write_outputs(
            out_dir, grid, cloud, traj=traj, map_from_input=map_from_input, cfg=cfg, metrics=metrics,
            source=source,
        )
        save_npy(out_dir / "grid_map_shares.npy", shares.astype(np.float16))
    timings = {k: round(v, 4) for k, v in timer.seconds.items()}
    timings["total"] = round(time.perf_counter() - start, 3)
    kf = max(len(traj.keyframes), 1)
    timings["fusion_ms_per_keyframe"] = round(1000 * timer.seconds.get("fusion", 0.0) / kf, 3)
    timings["semantics_ms_per_keyframe"] = round(1000 * timer.seconds.get("semantics", 0.0) / kf, 3)
    write_json(out_dir / "timings.json", timings)
    log.info("map %s written to %s (%.1f s)", grid.shape, out_dir, timings["total"])
    return MappingResult(grid, cloud, traj, map_from_input, metrics, timings, out_dir)


def write_outputs(
    out_dir: Path,
    grid: SemanticGridMap,
    cloud: SemanticCloud,
    *,
    traj: Trajectory,
    map_from_input: np.ndarray,
    cfg: InferRGBDConfig,
    metrics: dict,
    source: SemanticSource,
) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    grid.save(out_dir / "grid_map.yaml")
    grid.save_csv(out_dir / "grid_map.csv")
    save_picture(out_dir / "map.png", grid, traj, map_from_input)
    if cfg.output.clouds and cfg.online.enabled:
        log.info("output.clouds: the online mapper keeps no cloud, none written")
    elif cfg.output.clouds:
        write_clouds(out_dir, cloud, source.class_table)
    stamps = np.asarray(traj.timestamps)
    write_trajectory(out_dir / "poses.txt", stamps, np.stack(traj.poses))
    key = set(traj.keyframes)
    kf = [k for k, i in enumerate(traj.indices) if i in key]
    write_trajectory(out_dir / "keyframes.txt", stamps[kf], np.stack(traj.poses)[kf])
    write_json(
        out_dir / "alignment.json", {"map_from_input": map_from_input.tolist(), **metrics["alignment"]}
    )
    write_json(out_dir / "metrics.json", metrics)
    write_json(out_dir / "config.json", to_plain(cfg))
