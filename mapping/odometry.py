"""Poses when no trajectory is given: Open3D RGB-D odometry, frame to keyframe; keyframe
selection by motion thresholds; trajectory errors (ATE after rigid alignment, RPE).

Each frame is registered to the current keyframe, starting from a constant-velocity guess
(the previous frame's pose advanced by the last frame-to-frame motion); a frame whose motion
from the keyframe exceeds ``keyframe_translation`` metres or ``keyframe_rotation`` degrees
becomes the next keyframe. Registering to a keyframe rather than to the previous frame keeps
the drift per keyframe, not per frame. A registration that fails, or that departs from the
guess by more than ``max_jump`` metres / ``max_jump_rotation`` degrees in one frame, is replaced
by the guess (the motion prior) with a logged warning. The default bounds (0.1 m, 5 degrees per
frame) are far beyond what a greenhouse robot or a hand-held camera changes in one frame at
10-30 Hz (typical deviations are a few mm and a tenth of a degree), yet catch the registrations
that lock onto the neighbouring bed of the periodic rows: on the twin's survey one such frame
turned 12 instead of 3 degrees and, let through by a 20 degree bound, bent the whole map.

Loop closure (``loop_closure=True``, off by default; figures in
docs/experiments/2026-12-16-odometry-loops.md): every keyframe is a node of an Open3D pose graph,
joined to the previous keyframe by its odometry edge with the registration's information matrix
(a registration replaced by the guess gets an identity information: next to no weight). Each new
keyframe looks for earlier keyframes (not the last ``loop_min_gap``) whose estimated camera
centres lie within ``loop_radius`` metres, whose optical axes differ by less than
``loop_max_angle`` degrees and into whose image at least ``loop_min_overlap`` of its points
project (estimated poses, no occlusion); ``loop_max_candidates`` of them, spread from the oldest
to the newest, are registered to it by Open3D's RGB-D odometry (the tracking term) on small
stored images (``loop_scale``), starting from the estimated relative pose. Drift beyond
``loop_radius`` hides a place seen again from that search, so each keyframe also tries the
``loop_place_candidates`` earlier keyframes beyond the radius that look most like it
(``mapping.places``: thumbnail ranking, then ORB features with depth posed by PnP RANSAC); the
PnP pose is the registration's start, and a loop claiming more drift than ``loop_max_drift``
metres per metre driven between the two keyframes is refused as a look-alike place (a repeated
texture, an identical bed). A registration that converges, puts at least ``loop_min_fitness``
of the keyframe's pixels on target pixels of the same depth and grey level, and moves its start
by no more than the search bounds becomes an uncertain loop edge. ``finish()`` optimizes the
graph (Levenberg-Marquardt with Open3D's line process: a loop edge the rest of the graph
contradicts is pruned; ``loop_preference`` 5, the value Open3D's reconstruction system uses
between fragments: at 1 the line process pruned every loop of the twin survey's revisit, which
corrects 2 m of drift) and returns the final trajectory, every frame placed on its keyframe's
final pose (``OdometryTrajectory``). Loops need views that overlap: a place seen again with
another heading (the twin survey's way back) is not found.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from scipy.spatial import cKDTree

from core.tum import Intrinsics
from mapping.places import PlaceFeatures, PlaceRecognizer
from mapping.readers import Frame

log = logging.getLogger(__name__)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) in radians of rotation matrices ``(..., 3, 3)``."""
    tr = np.trace(R, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0))


def motion_exceeds(T_rel: np.ndarray, translation: float, rotation_deg: float) -> bool:
    return bool(
        np.linalg.norm(T_rel[:3, 3]) > translation or np.degrees(rotation_angle(T_rel[:3, :3])) > rotation_deg
    )


class KeyframeSelector:
    """Online keyframe rule: the first pose, then every pose that moved more than
    ``translation`` metres or ``rotation_deg`` degrees from the last keyframe."""

    def __init__(self, translation: float, rotation_deg: float) -> None:
        self.translation, self.rotation_deg = translation, rotation_deg
        self.last: np.ndarray | None = None

    def __call__(self, pose: np.ndarray) -> bool:
        if not np.isfinite(pose).all():
            return False
        if self.last is None or motion_exceeds(
            np.linalg.inv(self.last) @ pose, self.translation, self.rotation_deg
        ):
            self.last = pose
            return True
        return False


def select_keyframes(poses: np.ndarray, translation: float, rotation_deg: float) -> np.ndarray:
    """Indices of the keyframes of a pose list under ``KeyframeSelector``'s rule."""
    rule = KeyframeSelector(translation, rotation_deg)
    return np.asarray([i for i, T in enumerate(poses) if rule(T)], np.int64)


@dataclass
class OdometryResult:
    """Estimated camera-to-world poses (first frame = identity) and odometry keyframes."""

    indices: np.ndarray  # frame indices that were tracked
    timestamps: np.ndarray
    poses: np.ndarray  # (N, 4, 4)
    keyframes: np.ndarray  # positions in ``indices`` that were tracking keyframes
    failures: int


class PoseTracker(Protocol):
    """What ``track_frames`` runs: ``RGBDOdometry`` or ``ORBSLAM3Tracker``."""

    failures: int

    def step(self, frame: Frame) -> tuple[np.ndarray, bool] | None: ...


def track_frames(tracker: PoseTracker, frames: Iterable[Frame]) -> OdometryResult | None:
    """``tracker``'s online poses over ``frames`` (``step`` gives (pose, is keyframe), or None for a
    frame it skips) and its keyframes and failures; None when no frame was tracked."""
    indices, stamps, poses, keyframes = [], [], [], []
    for frame in frames:
        tracked = tracker.step(frame)
        if tracked is None:
            continue
        if tracked[1]:
            keyframes.append(len(poses))
        indices.append(frame.index)
        stamps.append(frame.timestamp)
        poses.append(tracked[0])
    if not poses:
        return None
    return OdometryResult(
        np.asarray(indices), np.asarray(stamps), np.stack(poses), np.asarray(keyframes), tracker.failures
    )


@dataclass
class OdometryTrajectory:
    """``RGBDOdometry.finish()``: the final camera-to-world poses, in the frame of the online ones.

    ``indices``/``timestamps``/``poses``: every tracked frame, placed on its keyframe's final pose
    (``final_kf @ inv(online_kf) @ online_frame``); ``online_poses``: what ``step`` returned;
    ``keyframe_indices``/``keyframe_poses``: the pose graph's nodes. ``loop_events``: loop edges
    kept by the optimization; ``loops_verified``: loop edges added (candidates that passed the
    registration check), ``loops_pruned`` of them pruned by the line process; ``loop_candidates``:
    registrations tried. ``states`` is empty (the interface of ``ORBSLAM3Trajectory``).
    """

    indices: np.ndarray
    timestamps: np.ndarray
    poses: np.ndarray  # (N, 4, 4)
    online_poses: np.ndarray
    keyframe_indices: np.ndarray
    keyframe_poses: np.ndarray
    loop_events: int = 0
    loops_verified: int = 0
    loops_pruned: int = 0
    loop_candidates: int = 0
    states: list[tuple[int, float, str]] = field(default_factory=list)

    def pose(self, index: int) -> np.ndarray | None:
        """Final pose of frame ``index`` (None when it was not tracked)."""
        hit = np.flatnonzero(self.indices == index)
        return self.poses[hit[0]] if len(hit) else None

    def correction(self, index: int, online_pose: np.ndarray) -> np.ndarray | None:
        """``final @ inv(online)``: moves points fused with ``online_pose`` to their final place;
        None when the frame was not tracked or its final pose is the online one (nothing to move)."""
        final = self.pose(index)
        if final is None or np.array_equal(final, online_pose):
            return None
        return final @ np.linalg.inv(online_pose)


@dataclass
class _Keyframe:
    """A pose-graph node; ``gray``/``depth``/``points`` only with loop closure on."""

    index: int
    pose: np.ndarray  # online camera-to-world
    gray: np.ndarray | None = None  # (h, w) uint8 at ``loop_scale``
    depth: np.ndarray | None = None  # (h, w) uint16 millimetres at ``loop_scale``
    points: np.ndarray | None = None  # (n, 3) float32 camera-frame sample, for the overlap test
    valid: int = 0  # pixels of ``depth`` inside the depth range
    place: PlaceFeatures | None = None  # appearance, for loops beyond ``loop_radius``
    travelled: float = 0.0  # m between the estimated camera centres of the keyframes up to this one


# a loop registration's correspondence agrees in grey level within this share of the mean grey
LOOP_GREY_TOLERANCE = 0.1

JACOBIANS = {"color": "RGBDOdometryJacobianFromColorTerm", "hybrid": "RGBDOdometryJacobianFromHybridTerm"}


class RGBDOdometry:
    """Frame-to-keyframe Open3D RGB-D odometry with a constant-velocity prior; ``term`` picks
    Open3D's photometric (``color``) or photometric + geometric (``hybrid``) Jacobian.

    ``loop_closure``: detect loops between keyframes and optimize them in a pose graph at
    ``finish()`` (module docstring); the online poses of ``step`` are the same either way.
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        keyframe_translation: float = 0.1,
        keyframe_rotation: float = 10.0,
        min_depth: float = 0.1,
        max_depth: float = 4.0,
        depth_diff_max: float = 0.07,
        iterations: tuple[int, ...] = (20, 10, 5),
        scale: int = 2,
        term: str = "hybrid",
        max_jump: float = 0.1,
        max_jump_rotation: float = 5.0,
        *,
        loop_closure: bool = False,
        loop_radius: float = 1.5,
        loop_max_angle: float = 45.0,
        loop_min_gap: int = 3,
        loop_min_overlap: float = 0.3,
        loop_max_candidates: int = 3,
        loop_min_fitness: float = 0.2,
        loop_scale: int = 2,
        loop_iterations: tuple[int, ...] = (20, 10),
        loop_preference: float = 5.0,
        loop_prune: float = 0.25,
        loop_place_candidates: int = 2,
        loop_max_drift: float = 0.25,
    ) -> None:
        import open3d as o3d

        self.o3d = o3d
        self.scale = scale
        # Tracking on images shrunk by ``scale`` is about scale^2 times faster (see docs/mapping.md).
        self.camera = self._pinhole(intrinsics, scale)
        self.min_depth, self.max_depth, self.depth_diff_max = min_depth, max_depth, depth_diff_max
        self.option = self._option(iterations)
        if term not in JACOBIANS:
            raise ValueError(f"odometry term must be one of {sorted(JACOBIANS)}, got {term!r}")
        self.jacobian = getattr(o3d.pipelines.odometry, JACOBIANS[term])()
        self.kf_t, self.kf_r = keyframe_translation, keyframe_rotation
        self.max_jump, self.max_jump_rotation = max_jump, max_jump_rotation
        self.failures = 0
        self._kf_image = self._kf_pose = None
        self._rel = np.eye(4)  # last frame relative to the keyframe
        self._velocity = np.eye(4)  # last frame-to-frame motion (previous camera -> current camera)
        self.last_information: np.ndarray | None = None  # of the last registration (``register``)
        # pose graph: keyframes, edges (source node, target node, T_target_source, information,
        # uncertain), per tracked frame (index, timestamp, online pose, its keyframe node)
        self.loop_closure = bool(loop_closure)
        self.loop_radius, self.loop_max_angle = loop_radius, loop_max_angle
        self.loop_min_gap, self.loop_max_candidates = max(2, int(loop_min_gap)), int(loop_max_candidates)
        self.loop_min_overlap, self.loop_min_fitness = loop_min_overlap, loop_min_fitness
        self.loop_preference, self.loop_prune = loop_preference, loop_prune
        self.loop_scale = loop_scale
        self.loop_camera = self._pinhole(intrinsics, loop_scale)
        # two pyramid levels: on the twin's images a third (40x30 px at loop_scale 4, 80x60 at 2)
        # sends registrations of keyframes 0.5-1.5 m apart astray (docs/experiments)
        self.loop_option = self._option(loop_iterations)
        self.loop_place_candidates, self.loop_max_drift = int(loop_place_candidates), loop_max_drift
        fx, fy = self.loop_camera.get_focal_length()
        cx, cy = self.loop_camera.get_principal_point()
        self.places = PlaceRecognizer(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]))
        self.keyframes: list[_Keyframe] = []
        self.edges: list[tuple[int, int, np.ndarray, np.ndarray, bool]] = []
        self.loop_candidates = 0
        self.loop_log: deque[dict] = deque(maxlen=1000)  # the last loop registrations tried
        self._tracked: list[tuple[int, float, np.ndarray, int]] = []

    def _option(self, iterations: tuple[int, ...]):
        """Open3D's registration options: ``iterations`` per pyramid level, this tracker's depths."""
        return self.o3d.pipelines.odometry.OdometryOption(
            iteration_number_per_pyramid_level=self.o3d.utility.IntVector(list(iterations)),
            depth_diff_max=self.depth_diff_max,
            depth_min=self.min_depth,
            depth_max=self.max_depth,
        )

    def _pinhole(self, intrinsics: Intrinsics, scale: int):
        s = 1.0 / scale
        return self.o3d.camera.PinholeCameraIntrinsic(
            intrinsics.width // scale,
            intrinsics.height // scale,
            intrinsics.fx * s,
            intrinsics.fy * s,
            (intrinsics.cx + 0.5) * s - 0.5,
            (intrinsics.cy + 0.5) * s - 0.5,
        )

    def _rgbd(self, frame: Frame):
        o3d = self.o3d
        rgb, depth = frame.rgb, frame.depth
        if self.scale > 1:
            size = (self.camera.width, self.camera.height)
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(rgb)),
            o3d.geometry.Image(np.ascontiguousarray(depth)),
            depth_scale=1.0,
            depth_trunc=self.max_depth,
            convert_rgb_to_intensity=True,
        )

    def register(self, source, target, init: np.ndarray) -> tuple[bool, np.ndarray]:
        """``T_target_source`` (source camera -> target camera) and whether Open3D converged;
        the registration's information matrix is left in ``last_information``."""
        ok, T, info = self.o3d.pipelines.odometry.compute_rgbd_odometry(
            source, target, self.camera, init, self.jacobian, self.option
        )
        self.last_information = np.asarray(info)
        return bool(ok), np.asarray(T)

    def step(self, frame: Frame) -> tuple[np.ndarray, bool] | None:
        """Track one frame: ``(camera-to-world pose, is_keyframe)``; None for a frame without depth."""
        if not (frame.depth > 0).any():
            log.warning("odometry: frame %s has no valid depth, skipped", frame.name)
            return None
        image = self._rgbd(frame)
        if self._kf_image is None:
            self._kf_image, self._kf_pose, self._rel = image, np.eye(4), np.eye(4)
            self._add_keyframe(frame, np.eye(4), None, None)
            return np.eye(4), True
        guess = self._rel @ self._velocity  # constant velocity
        self.last_information = None
        ok, T = self.register(image, self._kf_image, guess)
        if not ok:
            ok, T = self.register(image, self._kf_image, np.eye(4))
        if ok and motion_exceeds(np.linalg.inv(guess) @ T, self.max_jump, self.max_jump_rotation):
            ok = False
            log.warning("odometry: implausible jump at frame %s", frame.name)
        if not ok:
            self.failures += 1
            log.warning("odometry lost at frame %s: the constant-velocity guess is used", frame.name)
            T = guess
        self._velocity = np.linalg.inv(self._rel) @ T
        pose = self._kf_pose @ T
        self._rel = T
        if not ok or motion_exceeds(T, self.kf_t, self.kf_r):
            self._kf_image, self._kf_pose, self._rel = image, pose, np.eye(4)
            self._add_keyframe(frame, pose, T, self.last_information if ok else None)
            return pose, True
        self._tracked.append((frame.index, frame.timestamp, pose, len(self.keyframes) - 1))
        return pose, False

    def run(self, frames: Iterable[Frame]) -> OdometryResult:
        """Track a whole sequence (online poses; ``finish`` gives the loop-closed ones)."""
        result = track_frames(self, frames)
        if result is None:
            raise ValueError("odometry: no frame with valid depth")
        return result

    # ----------------------------------------------------------------------- pose graph
    def _add_keyframe(
        self, frame: Frame, pose: np.ndarray, T: np.ndarray | None, info: np.ndarray | None
    ) -> None:
        """A new node; its odometry edge to the previous keyframe (``T`` = T_previous_new; a
        registration replaced by the guess gets an identity information, next to nothing); loops."""
        node = len(self.keyframes)
        kf = _Keyframe(int(frame.index), pose)
        if self.keyframes:
            previous = self.keyframes[-1]
            kf.travelled = previous.travelled + float(np.linalg.norm(pose[:3, 3] - previous.pose[:3, 3]))
        if self.loop_closure:
            self._store_images(kf, frame)
        self.keyframes.append(kf)
        self._tracked.append((frame.index, frame.timestamp, pose, node))
        if T is not None:
            information = np.eye(6) if info is None or not np.isfinite(info).all() else info
            self.edges.append((node, node - 1, T, information, False))
        if self.loop_closure and node >= self.loop_min_gap:
            self._close_loops(node)

    def _store_images(self, kf: _Keyframe, frame: Frame) -> None:
        """Grey and depth (mm) at ``loop_scale``: 3 bytes a pixel, 230 kB for 640x480 at 2."""
        size = (self.loop_camera.width, self.loop_camera.height)
        gray = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2GRAY)
        kf.gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        depth = cv2.resize(frame.depth, size, interpolation=cv2.INTER_NEAREST)
        depth = np.where((depth >= self.min_depth) & (depth <= self.max_depth), depth, 0)
        kf.depth = np.round(depth * 1000).astype(np.uint16)
        kf.valid = int((kf.depth > 0).sum())
        kf.place = self.places.describe(kf.gray, kf.depth / 1000.0)
        self.places.add(kf.place)
        v, u = np.nonzero(kf.depth)
        if len(v) == 0:
            kf.points = np.zeros((0, 3), np.float32)
            return
        pick = np.linspace(0, len(v) - 1, min(256, len(v))).astype(np.int64)
        v, u = v[pick], u[pick]
        z = kf.depth[v, u] / 1000.0
        fx, fy = self.loop_camera.get_focal_length()
        cx, cy = self.loop_camera.get_principal_point()
        kf.points = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1).astype(np.float32)

    def _loop_image(self, kf: _Keyframe):
        o3d = self.o3d
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(kf.gray),
            o3d.geometry.Image(kf.depth),
            depth_scale=1000.0,
            depth_trunc=self.max_depth,
            convert_rgb_to_intensity=True,
        )

    def _overlap(self, points: np.ndarray, T: np.ndarray) -> float:
        """Share of ``points`` (camera frame) that ``T`` (to another camera) puts inside that
        camera's image and depth range."""
        if len(points) == 0:
            return 0.0
        q = points @ T[:3, :3].T.astype(np.float32) + T[:3, 3].astype(np.float32)
        z = q[:, 2]
        front = (z > self.min_depth) & (z < self.max_depth)
        fx, fy = self.loop_camera.get_focal_length()
        cx, cy = self.loop_camera.get_principal_point()
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = q[:, 0] / z * fx + cx, q[:, 1] / z * fy + cy
        inside = (
            front
            & (u >= 0)
            & (u <= self.loop_camera.width - 1)
            & (v >= 0)
            & (v <= self.loop_camera.height - 1)
        )
        return float(inside.mean())

    def loop_candidates_of(self, node: int) -> list[int]:
        """Earlier keyframes that may see what keyframe ``node`` sees (estimated poses: centres
        within ``loop_radius``, axes within ``loop_max_angle``, ``loop_min_overlap`` of its
        points in view), at most ``loop_max_candidates`` spread evenly from the oldest to the
        newest (one: the middle one); on the twin's survey spreading them beat the oldest ones,
        which lie at the radius and fail to register more often (docs/experiments)."""
        last = node - self.loop_min_gap
        if last < 0 or self.loop_max_candidates <= 0:
            return []
        kf = self.keyframes[node]
        poses = np.stack([k.pose for k in self.keyframes[: last + 1]])
        near = np.linalg.norm(poses[:, :3, 3] - kf.pose[:3, 3], axis=1) <= self.loop_radius
        cos = np.clip(poses[:, :3, 2] @ kf.pose[:3, 2], -1.0, 1.0)
        near &= np.degrees(np.arccos(cos)) <= self.loop_max_angle
        seen = [
            int(j)
            for j in np.flatnonzero(near)
            if self._overlap(kf.points, np.linalg.inv(self.keyframes[j].pose) @ kf.pose)
            >= self.loop_min_overlap
        ]
        n = self.loop_max_candidates
        if len(seen) <= n:
            return seen
        pick = np.round(np.linspace(0, len(seen) - 1, n)).astype(int) if n > 1 else [len(seen) // 2]
        return [seen[i] for i in pick]

    def consistency(self, source: int, target: int, T: np.ndarray) -> tuple[float, float]:
        """Shares of keyframe ``source``'s valid pixels that ``T`` (source camera -> target camera)
        puts on a target pixel of the same depth (within ``depth_diff_max``), and of those whose
        grey levels also agree (within ``LOOP_GREY_TOLERANCE`` of the mean, each image normalised
        by its mean over the correspondences, as Open3D does; bilinear in the target)."""
        src, tgt = self.keyframes[source], self.keyframes[target]
        cam = self.loop_camera
        fx, fy = cam.get_focal_length()
        cx, cy = cam.get_principal_point()
        v, u = np.nonzero(src.depth)
        if len(v) == 0:
            return 0.0, 0.0
        z = src.depth[v, u] / 1000.0
        q = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1) @ T[:3, :3].T + T[:3, 3]
        front = q[:, 2] > self.min_depth
        zq = np.where(front, q[:, 2], 1.0)
        uf, vf = q[:, 0] / zq * fx + cx, q[:, 1] / zq * fy + cy
        ok = front & (uf >= 0) & (uf <= cam.width - 1) & (vf >= 0) & (vf <= cam.height - 1)
        ui = np.clip(np.round(uf).astype(np.int64), 0, cam.width - 1)
        vi = np.clip(np.round(vf).astype(np.int64), 0, cam.height - 1)
        d = tgt.depth[vi, ui] / 1000.0
        ok &= (d > 0) & (np.abs(d - q[:, 2]) < self.depth_diff_max)
        if ok.sum() < 10:
            return float(ok.mean()), 0.0
        u0 = np.clip(np.floor(uf[ok]).astype(np.int64), 0, cam.width - 2)
        v0 = np.clip(np.floor(vf[ok]).astype(np.int64), 0, cam.height - 2)
        a, b = (uf[ok] - u0).astype(np.float32), (vf[ok] - v0).astype(np.float32)
        g = tgt.gray.astype(np.float32)
        grey_t = (g[v0, u0] * (1 - a) + g[v0, u0 + 1] * a) * (1 - b) + (
            g[v0 + 1, u0] * (1 - a) + g[v0 + 1, u0 + 1] * a
        ) * b
        grey_s = src.gray[v[ok], u[ok]].astype(np.float32)
        grey_s /= max(float(grey_s.mean()), 1e-6)
        grey_t /= max(float(grey_t.mean()), 1e-6)
        agree = np.abs(grey_s - grey_t) < LOOP_GREY_TOLERANCE
        return float(ok.mean()), float(agree.sum() / len(v))

    def verify_loop(self, source: int, target: int, init: np.ndarray | None = None):
        """Register keyframe ``source`` to keyframe ``target`` (RGB-D odometry on the stored
        images) from ``init`` (default: the estimated relative pose). Returns ``(accepted,
        T_target_source, information, record)``; accepted when Open3D converged, at least
        ``loop_min_fitness`` of the source's valid pixels land on a target pixel of the same
        depth and grey level (``consistency``: depth alone lets a registration slide along a
        plane), and the result lies within the search bounds (``loop_radius``,
        ``loop_max_angle``) of ``init``."""
        src, tgt = self.keyframes[source], self.keyframes[target]
        if init is None:
            init = np.linalg.inv(tgt.pose) @ src.pose
        ok, T, info = self.o3d.pipelines.odometry.compute_rgbd_odometry(
            self._loop_image(src),
            self._loop_image(tgt),
            self.loop_camera,
            init,
            self.jacobian,
            self.loop_option,
        )
        T, info = np.asarray(T), np.asarray(info)
        ok = bool(ok) and np.isfinite(T).all() and np.isfinite(info).all()
        overlap, fitness, shift, turn = 0.0, 0.0, np.inf, np.inf
        if ok:
            overlap, fitness = self.consistency(source, target, T)
            change = np.linalg.inv(init) @ T
            shift, turn = (
                float(np.linalg.norm(change[:3, 3])),
                float(np.degrees(rotation_angle(change[:3, :3]))),
            )
        accepted = ok and fitness >= self.loop_min_fitness and shift <= self.loop_radius
        accepted = bool(accepted and turn <= self.loop_max_angle)
        record = {
            "source": source,
            "target": target,
            "converged": ok,
            "overlap": round(overlap, 4),
            "fitness": round(fitness, 4),
            "shift_m": round(shift, 4),
            "turn_deg": round(turn, 3),
            "accepted": accepted,
        }
        return accepted, T, info, record

    def place_candidates_of(self, node: int) -> list[int]:
        """Earlier keyframes (not the last ``loop_min_gap``) whose estimated centres lie beyond
        ``loop_radius``, where ``loop_candidates_of`` does not look, and that look most like
        keyframe ``node``: at most ``loop_place_candidates``, most alike first. Besides the
        places seen again after a loop of the drive, these are often the keyframes a little
        beyond the radius on the same drive; their edges, where the views still overlap, are
        longer-range ties that straighten the drive (docs/experiments)."""
        last = node - self.loop_min_gap
        if last < 0 or self.loop_place_candidates <= 0:
            return []
        kf = self.keyframes[node]
        centres = np.stack([k.pose[:3, 3] for k in self.keyframes[: last + 1]])
        far = np.flatnonzero(np.linalg.norm(centres - kf.pose[:3, 3], axis=1) > self.loop_radius)
        return self.places.similar(kf.place, far, self.loop_place_candidates)

    def _drift(self, node: int, target: int, T: np.ndarray) -> float:
        """How far keyframe ``node``'s estimated centre lies from where loop ``T`` (node camera ->
        ``target`` camera) puts it: the drift the loop claims."""
        claimed = self.keyframes[target].pose @ T
        return float(np.linalg.norm(claimed[:3, 3] - self.keyframes[node].pose[:3, 3]))

    def _close_loops(self, node: int) -> None:
        """Register keyframe ``node`` to its loop candidates: the near ones from the estimated
        relative pose, the far ones from the pose their ORB features give (``PlaceRecognizer``),
        unless that pose claims more drift than ``loop_max_drift`` per metre driven between the
        two (a look-alike place elsewhere: a repeated texture, an identical bed); every accepted
        registration becomes an uncertain loop edge."""
        tries = [(j, None) for j in self.loop_candidates_of(node)]
        kf = self.keyframes[node]
        for j in self.place_candidates_of(node):
            init, inliers = self.places.relative_pose(kf.place, self.keyframes[j].place)
            drift = np.inf if init is None else self._drift(node, j, init)
            driven = kf.travelled - self.keyframes[j].travelled
            if drift > max(self.loop_radius, self.loop_max_drift * driven):
                self.loop_log.append(
                    {"source": node, "target": j, "place_inliers": inliers, "drift_m": round(drift, 3),
                     "accepted": False}
                )
                continue
            tries.append((j, init))
        for j, init in tries:
            self.loop_candidates += 1
            accepted, T, info, record = self.verify_loop(node, j, init)
            self.loop_log.append(record)
            if accepted:
                self.edges.append((node, j, T, info, True))

    def optimize(self) -> tuple[np.ndarray, int, int]:
        """Keyframe poses after the pose-graph optimization (node 0 held fixed), the loop edges
        kept and the ones pruned. Without loop edges: the online poses."""
        online = np.stack([k.pose for k in self.keyframes])
        loops = sum(1 for e in self.edges if e[4])
        if loops == 0:
            return online, 0, 0
        reg = self.o3d.pipelines.registration
        graph = reg.PoseGraph()
        for k in self.keyframes:
            graph.nodes.append(reg.PoseGraphNode(k.pose))
        for s, t, T, info, uncertain in self.edges:
            graph.edges.append(reg.PoseGraphEdge(s, t, T, info, uncertain=uncertain))
        option = reg.GlobalOptimizationOption(
            max_correspondence_distance=self.depth_diff_max,
            edge_prune_threshold=self.loop_prune,
            preference_loop_closure=self.loop_preference,
            reference_node=0,
        )
        with self.o3d.utility.VerbosityContextManager(self.o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(
                graph,
                reg.GlobalOptimizationLevenbergMarquardt(),
                reg.GlobalOptimizationConvergenceCriteria(),
                option,
            )
        final = np.stack([np.asarray(n.pose) for n in graph.nodes])
        kept = sum(1 for e in graph.edges if e.uncertain)
        return final, kept, loops - kept

    def finish(self) -> OdometryTrajectory:
        """The final trajectory (loop-closed when ``loop_closure``; else the online poses). Each
        frame follows its keyframe: ``final_kf @ inv(online_kf) @ online_frame``."""
        if not self.keyframes:
            raise ValueError("odometry: finish() before any tracked frame")
        final, kept, pruned = self.optimize()
        online_kf = np.stack([k.pose for k in self.keyframes])
        index = np.asarray([t[0] for t in self._tracked], np.int64)
        stamps = np.asarray([t[1] for t in self._tracked], np.float64)
        online = np.stack([t[2] for t in self._tracked])
        node = np.asarray([t[3] for t in self._tracked], np.int64)
        moved = np.asarray([not np.array_equal(a, b) for a, b in zip(final, online_kf)], bool)
        poses = online.copy()
        for i in np.flatnonzero(moved[node]):
            n = node[i]
            poses[i] = final[n] @ np.linalg.inv(online_kf[n]) @ online[i]
        return OdometryTrajectory(
            indices=index,
            timestamps=stamps,
            poses=poses,
            online_poses=online,
            keyframe_indices=np.asarray([k.index for k in self.keyframes], np.int64),
            keyframe_poses=final,
            loop_events=kept,
            loops_verified=kept + pruned,
            loops_pruned=pruned,
            loop_candidates=self.loop_candidates,
        )


# --------------------------------------------------------------------------- errors
def umeyama(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rigid 4x4 ``T`` minimising ``|target - T source|^2`` over points ``(N, 3)`` (no scale)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    H = (source - mu_s).T @ (target - mu_t)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mu_t - R @ mu_s
    return T


def unclosed_revisit(
    poses: np.ndarray, radius_m: float = 1.0, min_travel_m: float = 20.0
) -> tuple[int, int, float, float] | None:
    """The first place a trajectory comes back to after driving ``min_travel_m`` or more:
    ``(i, j, distance, travelled)``, pose ``j`` within ``radius_m`` of the earlier pose ``i``,
    or None. A tracker that closed no loop there has let the whole way between them drift (the
    demo's survey: 2-3 cm ATE with its loop closed, 9.7 cm in the run seen without)."""
    centres = np.asarray(poses, np.float64)[:, :3, 3]
    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centres, axis=0), axis=1))])
    # poses driven min_travel_m before pose j: the prefix [0, ends[j]) (travel only grows)
    ends = np.searchsorted(travel, travel - min_travel_m, side="right")
    near = cKDTree(centres).query_ball_point(centres, radius_m)  # a search per pose, not all pairs
    for j in np.flatnonzero(ends > 0):
        earlier = np.array(sorted(i for i in near[j] if i < ends[j]), int)
        if len(earlier):
            gaps = np.linalg.norm(centres[earlier] - centres[j], axis=1)
            i = int(earlier[np.argmin(gaps)])
            return i, int(j), float(gaps.min()), float(travel[j] - travel[i])
    return None


def frame_points(poses: np.ndarray, arm: float = 1.0) -> np.ndarray:
    """``(4N, 3)``: each camera centre and the tips of its three axes at ``arm`` metres."""
    centres = poses[:, :3, 3]
    tips = centres[:, None, :] + arm * np.swapaxes(poses[:, :3, :3], 1, 2)  # rows: the axes
    return np.concatenate([centres, tips.reshape(-1, 3)])


def trajectory_errors(estimate: np.ndarray, truth: np.ndarray, fps: float | None = None) -> dict:
    """ATE (RMSE of positions after the best rigid alignment) and RPE per frame (and per second
    when ``fps`` is known) between two pose lists of equal length; NaN truth poses are left out.

    ``alignment`` is the ATE's fit of positions alone. Along a straight drive that fit leaves
    the roll about the drive free, so ``frame_alignment`` also fits the camera axes
    (``frame_points``): the transform to carry a map built on ``estimate`` into the truth."""
    ok = np.isfinite(truth).all(axis=(1, 2)) & np.isfinite(estimate).all(axis=(1, 2))
    est, gt = estimate[ok], truth[ok]
    if len(est) < 2:
        raise ValueError("trajectory error needs at least two poses with ground truth")
    align = umeyama(est[:, :3, 3], gt[:, :3, 3])
    moved = (align[:3, :3] @ est[:, :3, 3].T).T + align[:3, 3]
    err = np.linalg.norm(moved - gt[:, :3, 3], axis=1)
    out = {
        "frames": int(len(est)),
        "ate_rmse_m": float(np.sqrt(np.mean(err**2))),
        "ate_mean_m": float(err.mean()),
        "ate_max_m": float(err.max()),
        "alignment": align.tolist(),
        "frame_alignment": umeyama(frame_points(est), frame_points(gt)).tolist(),
        "path_length_m": float(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()),
    }
    deltas = {"frame": 1}
    if fps:
        deltas["second"] = max(1, int(round(fps)))
    for name, d in deltas.items():
        if len(est) <= d:
            continue
        rel_e = np.linalg.inv(est[:-d]) @ est[d:]
        rel_g = np.linalg.inv(gt[:-d]) @ gt[d:]
        e = np.linalg.inv(rel_g) @ rel_e
        out[f"rpe_trans_rmse_m_per_{name}"] = float(np.sqrt(np.mean(np.sum(e[:, :3, 3] ** 2, axis=1))))
        out[f"rpe_rot_mean_deg_per_{name}"] = float(np.degrees(rotation_angle(e[:, :3, :3])).mean())
    return out


# --------------------------------------------------------------------------- command line
def track_sequence(path: str, frames: int | None = None, **options) -> dict:
    """Track a sequence (its first ``frames`` frames) with ``RGBDOdometry(**options)`` and score
    the online and the final poses against the sequence's own."""
    import time

    from mapping.readers import open_sequence

    seq = open_sequence(path)
    indices = list(range(len(seq) if frames is None else min(frames, len(seq))))
    odo = RGBDOdometry(seq.intrinsics, **options)
    t0, c0 = time.perf_counter(), time.process_time()
    online = odo.run(seq.frames(indices))
    t1 = time.perf_counter()
    final = odo.finish()
    t2, c2 = time.perf_counter(), time.process_time()
    out = {
        "sequence": str(path),
        "frames": int(len(online.indices)),
        "keyframes": len(odo.keyframes),
        "failures": odo.failures,
        "loop_candidates": final.loop_candidates,
        "loops_verified": final.loops_verified,
        "loops_kept": final.loop_events,
        "tracking_s": round(t1 - t0, 2),
        "optimization_s": round(t2 - t1, 3),
        "frames_per_s": round(len(online.indices) / (t2 - t0), 2),
        "cpu_s": round(c2 - c0, 1),  # all threads (Open3D runs on both cores)
    }
    if seq.poses is not None:
        truth = seq.poses[online.indices]
        out["ate_online_m"] = round(trajectory_errors(online.poses, truth)["ate_rmse_m"], 4)
        out["ate_final_m"] = round(trajectory_errors(final.poses, truth)["ate_rmse_m"], 4)
    return out


def main(argv: list[str] | None = None) -> None:
    import json

    from core.cli import ArgumentParser, one_line_errors

    parser = ArgumentParser(prog="python -m mapping.odometry",
                            description="Track an RGB-D sequence with the built-in RGB-D odometry.")
    parser.add_argument("sequence", help="any sequence mapping.readers.open_sequence opens")
    parser.add_argument("--frames", type=int, help="track only the first N frames")
    parser.add_argument("--term", default="hybrid", choices=sorted(JACOBIANS))
    parser.add_argument("--loop-closure", action="store_true")
    parser.add_argument("--loop-radius", type=float, help="m (default: RGBDOdometry's)")
    parser.add_argument("--loop-max-candidates", type=int, help="per keyframe (default: RGBDOdometry's)")
    parser.add_argument("--loop-place-candidates", type=int,
                        help="look-alike keyframes tried per keyframe beyond the radius")
    parser.add_argument("--max-jump-rotation", type=float, help="degrees per frame (default: RGBDOdometry's)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    given = {
        "max_jump_rotation": args.max_jump_rotation,
        "loop_radius": args.loop_radius,
        "loop_max_candidates": args.loop_max_candidates,
        "loop_place_candidates": args.loop_place_candidates,
    }
    options = {k: v for k, v in given.items() if v is not None}
    with one_line_errors(parser.prog):
        summary = track_sequence(args.sequence, args.frames, term=args.term, loop_closure=args.loop_closure,
                                 **options)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
