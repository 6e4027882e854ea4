"""Readers of RGB-D sequences: the TUM layout (and the twin's), 7-Scenes, Open3D logs, rosbags.

Every reader is an ``RGBDSequence``: the colour intrinsics (and the depth camera's when depth is
not registered to colour), one timestamp per frame, the poses that came with the data (a TUM
trajectory, 7-Scenes' pose files, an Open3D ``.log``, a pose topic; ``None`` when there are
none) and ``frames()``, which loads the frames lazily in order. A frame whose depth file is
missing or unreadable is skipped with a warning; colour and depth of different sizes, or a
pose that is not a rotation, stop the run with an error naming the file.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from core.io import read_json
from core.tum import Intrinsics, associate, read_file_list, read_trajectory
from mapping.geometry import PoseError, check_pose, orthonormalized

log = logging.getLogger(__name__)

# 16-bit depth value that means "no reading" in 7-Scenes (and beyond any sensor's range elsewhere).
DEPTH_INVALID_U16 = 65535


@dataclass
class Frame:
    """One RGB-D frame: colour, metric depth (0 = no reading), optional labels and pose."""

    index: int
    timestamp: float
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres
    name: str
    labels: np.ndarray | None = None  # (H, W) uint8 class ids, 255 ignore
    pose: np.ndarray | None = None  # 4x4 camera-to-world given with the data


@dataclass
class RGBDSequence:
    """Base class: metadata of a sequence plus lazy, ordered frame loading."""

    path: Path
    intrinsics: Intrinsics
    timestamps: np.ndarray
    poses: np.ndarray | None = None  # (N, 4, 4) given camera-to-world, aligned with timestamps
    depth_intrinsics: Intrinsics | None = None
    kind: str = ""
    scene_dir: Path | None = None  # folder with scene.json / gt_map.yaml (synthetic twin)
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def has_labels(self) -> bool:
        return False

    def frames(self, indices: list[int] | None = None) -> Iterator[Frame]:  # pragma: no cover
        raise NotImplementedError


# --------------------------------------------------------------------------- image files
def read_rgb(path: Path) -> np.ndarray | None:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if image is None else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth(path: Path, depth_scale: float) -> np.ndarray | None:
    """16-bit depth PNG -> float32 metres; 0 and 65535 become 0 (no reading)."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        return None
    if raw.ndim != 2:
        raise ValueError(f"{path}: depth image must have one channel, got shape {raw.shape}")
    depth = raw.astype(np.float32) / depth_scale
    depth[(raw == 0) | (raw == DEPTH_INVALID_U16)] = 0.0
    return depth


def read_labels(path: Path) -> np.ndarray | None:
    labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if labels is not None and labels.ndim != 2:
        raise ValueError(f"{path}: label image must have one channel, got shape {labels.shape}")
    return labels


def _checked_frame(frame: Frame, rgb_path: Path, depth_path: Path) -> Frame:
    """Raise when colour, depth and labels of one frame disagree in size."""
    if frame.rgb.shape[:2] != frame.depth.shape:
        raise ValueError(
            f"{rgb_path} is {frame.rgb.shape[1]}x{frame.rgb.shape[0]} but {depth_path} is "
            f"{frame.depth.shape[1]}x{frame.depth.shape[0]}: colour and depth must have the same size"
        )
    if frame.labels is not None and frame.labels.shape != frame.depth.shape:
        raise ValueError(
            f"labels of {rgb_path} are {frame.labels.shape[::-1]}, image is {frame.depth.shape[::-1]}"
        )
    return frame


@dataclass
class FileSequence(RGBDSequence):
    """A sequence stored as image files: per frame a colour, a depth and maybe a label path."""

    rgb_files: list[Path] = field(default_factory=list)
    depth_files: list[Path] = field(default_factory=list)
    label_files: list[Path] | None = None

    @property
    def has_labels(self) -> bool:
        return self.label_files is not None

    def frames(self, indices: list[int] | None = None) -> Iterator[Frame]:
        for i in range(len(self)) if indices is None else indices:
            rgb_path, depth_path = self.rgb_files[i], self.depth_files[i]
            depth = read_depth(depth_path, self.intrinsics.depth_scale)
            if depth is None:
                log.warning("skipping frame %d: depth file %s is missing or unreadable", i, depth_path)
                continue
            rgb = read_rgb(rgb_path)
            if rgb is None:
                log.warning("skipping frame %d: colour file %s is missing or unreadable", i, rgb_path)
                continue
            labels = None
            if self.label_files is not None:
                labels = read_labels(self.label_files[i])
                if labels is None:
                    log.warning("skipping frame %d: label file %s is missing", i, self.label_files[i])
                    continue
            pose = None if self.poses is None else self.poses[i]
            yield _checked_frame(
                Frame(i, float(self.timestamps[i]), rgb, depth, rgb_path.name, labels, pose),
                rgb_path,
                depth_path,
            )


# --------------------------------------------------------------------------- poses
def interpolate_poses(
    stamps: np.ndarray, traj_stamps: np.ndarray, traj_poses: np.ndarray, max_gap: float
) -> np.ndarray:
    """Poses at ``stamps`` from a trajectory: slerp between the bracketing poses (NaN where the
    nearest trajectory sample is further than ``max_gap`` seconds)."""
    out = np.full((len(stamps), 4, 4), np.nan)
    if len(traj_stamps) == 0:
        return out
    order = np.argsort(traj_stamps)
    ts, Ts = traj_stamps[order], traj_poses[order]
    if len(ts) == 1:
        near = np.abs(stamps - ts[0]) <= max_gap
        out[near] = Ts[0]
        return out
    pos = np.clip(np.searchsorted(ts, stamps), 1, len(ts) - 1)
    t0, t1 = ts[pos - 1], ts[pos]
    gap = np.minimum(np.abs(stamps - t0), np.abs(stamps - t1))
    ok = (gap <= max_gap) | ((stamps >= t0) & (stamps <= t1) & (t1 - t0 <= 2 * max_gap))
    alpha = np.clip((stamps - t0) / np.maximum(t1 - t0, 1e-12), 0.0, 1.0)
    slerp = Slerp(ts, Rotation.from_matrix(Ts[:, :3, :3]))
    rot = slerp(np.clip(stamps, ts[0], ts[-1])).as_matrix()
    trans = (1 - alpha)[:, None] * Ts[pos - 1, :3, 3] + alpha[:, None] * Ts[pos, :3, 3]
    out[ok, :3, :3] = rot[ok]
    out[ok, :3, 3] = trans[ok]
    out[ok, 3] = [0, 0, 0, 1]
    return out


def read_open3d_log(path: str | os.PathLike) -> tuple[list[int], np.ndarray]:
    """Open3D's ``.log`` trajectory: per frame a line ``i j n`` then a 4x4 camera-to-world matrix."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: trajectory not found")
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) % 5:
        raise ValueError(
            f"{path}: expected blocks of 5 lines (i j n + 4 matrix rows), got {len(lines)} lines"
        )
    ids, poses = [], []
    for b in range(0, len(lines), 5):
        try:
            ids.append(int(lines[b][0]))
            T = np.array([[float(v) for v in row] for row in lines[b + 1 : b + 5]])
        except (ValueError, IndexError):
            raise ValueError(f"{path}:{b + 1}: malformed block") from None
        poses.append(_valid_pose(T, f"{path}:{b + 1} (frame {ids[-1]})"))
    return ids, np.stack(poses) if poses else np.zeros((0, 4, 4))


def _valid_pose(T: np.ndarray, what: str) -> np.ndarray:
    try:
        return orthonormalized(check_pose(T, what))
    except PoseError as err:
        raise PoseError(f"{err}; poses must be rigid camera-to-world transforms") from None


def read_matrix_file(path: Path) -> np.ndarray:
    try:
        return np.loadtxt(path, dtype=np.float64)
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: not a whitespace-separated matrix ({err})") from None


# --------------------------------------------------------------------------- TUM
def open_tum(folder: Path, max_dt: float = 0.02, trajectory: str | os.PathLike | None = None) -> FileSequence:
    """A TUM RGB-D folder (also the twin's): rgb.txt/depth.txt associated within ``max_dt`` s.

    Poses come from ``trajectory`` (a TUM file) if given, else from ``groundtruth.txt`` if present.
    Per-frame labels are read from ``labels/`` (same file names as ``rgb/``) when it exists.
    """
    intr_path = folder / "intrinsics.json"
    if not intr_path.is_file():
        raise FileNotFoundError(f"{intr_path}: a TUM sequence needs intrinsics.json (see core/tum.py)")
    intrinsics = Intrinsics.load(intr_path)
    rgb_t, rgb_names = read_file_list(folder / "rgb.txt")
    depth_t, depth_names = read_file_list(folder / "depth.txt")
    pairs = associate(rgb_t, depth_t, max_dt)
    if not pairs:
        raise ValueError(f"{folder}: no rgb/depth pairs within {max_dt} s")
    unmatched = len(rgb_t) - len(pairs)
    if unmatched:
        log.warning(
            "%s: %d colour frames have no depth within %.3f s and are left out", folder, unmatched, max_dt
        )
    stamps = np.array([rgb_t[i] for i, _ in pairs])
    rgb_files = [folder / rgb_names[i] for i, _ in pairs]
    depth_files = [folder / depth_names[j] for _, j in pairs]
    labels_dir = folder / "labels"
    label_files = [labels_dir / Path(rgb_names[i]).name for i, _ in pairs] if labels_dir.is_dir() else None
    traj = Path(trajectory) if trajectory else folder / "groundtruth.txt"
    poses = None
    if traj.is_file():
        poses = _poses_from_tum(traj, stamps, max_dt)
    elif trajectory:
        raise FileNotFoundError(f"{traj}: trajectory not found")
    return FileSequence(
        folder,
        intrinsics,
        stamps,
        poses,
        kind="tum",
        scene_dir=folder if (folder / "scene.json").is_file() else None,
        rgb_files=rgb_files,
        depth_files=depth_files,
        label_files=label_files,
    )


def _poses_from_tum(path: Path, stamps: np.ndarray, max_dt: float) -> np.ndarray:
    try:
        t, poses = read_trajectory(path)
    except ValueError as err:
        raise PoseError(str(err)) from None
    out = interpolate_poses(stamps, t, poses, max_dt)
    missing = int(np.isnan(out[:, 0, 0]).sum())
    if missing:
        log.warning("%s: %d of %d frames have no pose within %.3f s", path, missing, len(stamps), max_dt)
    return out


# --------------------------------------------------------------------------- 7-Scenes
def open_sevenscenes(folder: Path, fps: float = 30.0) -> FileSequence:
    """7-Scenes: frame-NNNNNN.{color.jpg,depth.png,pose.txt} and camera-intrinsics.txt.

    7-Scenes has no timestamps (frames at about 30 Hz) and its K is the depth camera's; colour
    is not registered to depth, so colour near edges is slightly off (documented by the data).
    """
    colour = sorted(folder.glob("frame-*.color.*"))
    if not colour:
        raise FileNotFoundError(f"{folder}: no frame-*.color.* files")
    K = read_matrix_file(folder / "camera-intrinsics.txt")
    if K.shape != (3, 3):
        raise ValueError(f"{folder / 'camera-intrinsics.txt'}: expected a 3x3 matrix")
    first = read_rgb(colour[0])
    if first is None:
        raise ValueError(f"{colour[0]}: unreadable colour image")
    h, w = first.shape[:2]
    intrinsics = Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h, depth_scale=1000.0)
    ids = [int(re.search(r"frame-(\d+)", p.name).group(1)) for p in colour]
    stem = [p.name.split(".")[0] for p in colour]
    depth_files = [folder / f"{s}.depth.png" for s in stem]
    pose_files = [folder / f"{s}.pose.txt" for s in stem]
    poses = None
    if all(p.is_file() for p in pose_files):
        poses = np.stack([_valid_pose(read_matrix_file(p), str(p)) for p in pose_files])
    return FileSequence(
        folder,
        intrinsics,
        np.asarray(ids, float) / fps,
        poses,
        kind="7scenes",
        rgb_files=colour,
        depth_files=depth_files,
    )


# --------------------------------------------------------------------------- Open3D
def read_open3d_intrinsics(path: Path, depth_scale: float = 1000.0) -> Intrinsics:
    """Open3D ``PinholeCameraIntrinsic`` JSON (matrix stored column-major)."""
    data = read_json(path)
    try:
        K = np.asarray(data["intrinsic_matrix"], float).reshape(3, 3).T
        return Intrinsics(
            K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(data["width"]), int(data["height"]), depth_scale
        )
    except (KeyError, ValueError) as err:
        raise ValueError(f"{path}: not an Open3D camera intrinsic JSON ({err})") from None


def open_open3d(
    folder: Path,
    trajectory: str | os.PathLike | None = None,
    intrinsics_file: str | os.PathLike | None = None,
) -> FileSequence:
    """Open3D's test-data layout: color/, depth/, rgbd.match (``depth colour`` per line) and a
    ``.log`` trajectory (``trajectory.log`` by default). Intrinsics: ``intrinsics_file`` or a
    ``camera*.json`` in the folder or its parent (PrimeSense defaults are not guessed)."""
    match = folder / "rgbd.match"
    if match.is_file():
        pairs = [ln.split() for ln in match.read_text().splitlines() if ln.strip()]
        depth_files = [folder / p[0] for p in pairs]
        rgb_files = [folder / p[1] for p in pairs]
    else:
        rgb_files = sorted((folder / "color").glob("*"))
        depth_files = [folder / "depth" / (p.stem + ".png") for p in rgb_files]
    if not rgb_files:
        raise FileNotFoundError(f"{folder}: no rgbd.match and no color/ images")
    if intrinsics_file:
        intr = Path(intrinsics_file)
    else:
        found = sorted(folder.glob("camera*.json")) + sorted(folder.parent.glob("camera*.json"))
        if not found:
            raise FileNotFoundError(f"{folder}: no camera*.json intrinsics here or in the parent; pass one")
        intr = found[0]
    intrinsics = (
        read_open3d_intrinsics(intr)
        if intr.suffix == ".json" and "intrinsic_matrix" in intr.read_text()
        else Intrinsics.load(intr)
    )
    poses = None
    traj = Path(trajectory) if trajectory else folder / "trajectory.log"
    if traj.is_file():
        ids, log_poses = read_open3d_log(traj)
        if len(ids) != len(rgb_files):
            raise ValueError(f"{traj}: {len(ids)} poses for {len(rgb_files)} frames")
        poses = log_poses
    elif trajectory:
        raise FileNotFoundError(f"{traj}: trajectory not found")
    return FileSequence(
        folder,
        intrinsics,
        np.arange(len(rgb_files), dtype=float) / 30.0,
        poses,
        kind="open3d",
        rgb_files=rgb_files,
        depth_files=depth_files,
    )


# --------------------------------------------------------------------------- detection
def open_sequence(
    path: str | os.PathLike,
    trajectory: str | os.PathLike | None = None,
    max_dt: float = 0.02,
    **rosbag_options,
) -> RGBDSequence:
    """Open any supported sequence, recognising its layout from the files it holds."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: sequence not found")
    if path.suffix == ".bag" or (path.is_dir() and (path / "metadata.yaml").is_file()):
        from mapping.rosbag import open_rosbag

        return open_rosbag(path, trajectory=trajectory, max_dt=max_dt, **rosbag_options)
    if (path / "rgb.txt").is_file():
        return open_tum(path, max_dt, trajectory)
    if any(path.glob("frame-*.color.*")):
        if trajectory:
            raise ValueError(
                "7-Scenes poses come from its pose files; a separate trajectory is not supported"
            )
        return open_sevenscenes(path)
    if (path / "rgbd.match").is_file() or (path / "color").is_dir():
        return open_open3d(path, trajectory)
    raise ValueError(
        f"{path}: not a TUM folder (rgb.txt), 7-Scenes folder (frame-*.color.*), Open3D folder "
        "(rgbd.match or color/), ROS 1 bag (.bag) or ROS 2 bag (metadata.yaml)"
    )
