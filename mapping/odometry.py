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
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from core.tum import Intrinsics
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


JACOBIANS = {"color": "RGBDOdometryJacobianFromColorTerm", "hybrid": "RGBDOdometryJacobianFromHybridTerm"}


class RGBDOdometry:
    """Frame-to-keyframe Open3D RGB-D odometry with a constant-velocity prior; ``term`` picks
    Open3D's photometric (``color``) or photometric + geometric (``hybrid``) Jacobian."""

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
    ) -> None:
        import open3d as o3d

        self.o3d = o3d
        self.scale = scale
        # Tracking on images shrunk by ``scale`` is about scale^2 times faster (see docs/mapping.md).
        s = 1.0 / scale
        self.camera = o3d.camera.PinholeCameraIntrinsic(
            intrinsics.width // scale,
            intrinsics.height // scale,
            intrinsics.fx * s,
            intrinsics.fy * s,
            (intrinsics.cx + 0.5) * s - 0.5,
            (intrinsics.cy + 0.5) * s - 0.5,
        )
        self.option = o3d.pipelines.odometry.OdometryOption(
            iteration_number_per_pyramid_level=o3d.utility.IntVector(list(iterations)),
            depth_diff_max=depth_diff_max,
            depth_min=min_depth,
            depth_max=max_depth,
        )
        if term not in JACOBIANS:
            raise ValueError(f"odometry term must be one of {sorted(JACOBIANS)}, got {term!r}")
        self.jacobian = getattr(o3d.pipelines.odometry, JACOBIANS[term])()
        self.kf_t, self.kf_r = keyframe_translation, keyframe_rotation
        self.max_jump, self.max_jump_rotation = max_jump, max_jump_rotation
        self.max_depth = max_depth
        self.failures = 0
        self._kf_image = self._kf_pose = None
        self._rel = np.eye(4)  # last frame relative to the keyframe
        self._velocity = np.eye(4)  # last frame-to-frame motion (previous camera -> current camera)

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
        """``T_target_source`` (source camera -> target camera) and whether Open3D converged."""
        ok, T, _ = self.o3d.pipelines.odometry.compute_rgbd_odometry(
            source, target, self.camera, init, self.jacobian, self.option
        )
        return bool(ok), np.asarray(T)

    def step(self, frame: Frame) -> tuple[np.ndarray, bool] | None:
        """Track one frame: ``(camera-to-world pose, is_keyframe)``; None for a frame without depth."""
        if not (frame.depth > 0).any():
            log.warning("odometry: frame %s has no valid depth, skipped", frame.name)
            return None
        image = self._rgbd(frame)
        if self._kf_image is None:
            self._kf_image, self._kf_pose, self._rel = image, np.eye(4), np.eye(4)
            return np.eye(4), True
        guess = self._rel @ self._velocity  # constant velocity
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
            return pose, True
        return pose, False

    def run(self, frames: Iterable[Frame]) -> OdometryResult:
        """Track a whole sequence."""
        indices, stamps, poses, keyframes = [], [], [], []
        for frame in frames:
            tracked = self.step(frame)
            if tracked is None:
                continue
            if tracked[1]:
                keyframes.append(len(poses))
            indices.append(frame.index)
            stamps.append(frame.timestamp)
            poses.append(tracked[0])
        if not poses:
            raise ValueError("odometry: no frame with valid depth")
        return OdometryResult(
            np.asarray(indices), np.asarray(stamps), np.stack(poses), np.asarray(keyframes), self.failures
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
