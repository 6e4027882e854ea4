"""The RGB-D sequence contract (TUM layout; docs/design.md, "Formats: RGB-D sequence").

A sequence folder holds ``rgb/``, ``depth/`` (16-bit PNG, depth = value / depth_scale metres),
``rgb.txt`` and ``depth.txt`` (``timestamp path`` per line, ``#`` comments), optional
``groundtruth.txt`` and other trajectories in TUM format (``t tx ty tz qx qy qz qw``,
camera-to-world), and ``intrinsics.json``:

.. code-block:: json

    {"fx": 0, "fy": 0, "cx": 0, "cy": 0, "width": 640, "height": 480,
     "depth_scale": 1000.0, "depth_to_color": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}

``depth_to_color`` maps points in the depth camera frame to the colour camera frame
(identity for depth already aligned to colour, as the D455 delivers it). Camera frames are
OpenCV's: x right, y down, z forward.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from core.io import read_json, write_json, write_text


@dataclass
class Intrinsics:
    """Pinhole intrinsics of the colour camera plus the depth scale and extrinsic."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float = 1000.0
    depth_to_color: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        self.depth_to_color = np.asarray(self.depth_to_color, dtype=np.float64).reshape(4, 4)
        if min(self.fx, self.fy) <= 0 or min(self.width, self.height) <= 0 or self.depth_scale <= 0:
            raise ValueError(f"intrinsics must be positive: {self}")

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("fx", "fy", "cx", "cy", "width", "height", "depth_scale")}
        return {**d, "depth_to_color": self.depth_to_color.tolist()}

    def save(self, path: str | os.PathLike) -> None:
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> Intrinsics:
        data = read_json(path)
        try:
            return cls(**{k: data[k] for k in ("fx", "fy", "cx", "cy", "width", "height")},
                       depth_scale=data.get("depth_scale", 1000.0),
                       depth_to_color=data.get("depth_to_color", np.eye(4)))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: bad intrinsics ({err})") from None


def pose_to_tum(T: np.ndarray) -> np.ndarray:
    """4x4 camera-to-world -> ``tx ty tz qx qy qz qw``."""
    return np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_quat()])


def tum_to_pose(row: np.ndarray) -> np.ndarray:
    """``tx ty tz qx qy qz qw`` -> 4x4 camera-to-world."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(row[3:7]).as_matrix()
    T[:3, 3] = row[:3]
    return T


def read_trajectory(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory; returns ``(timestamps (N,), poses (N, 4, 4))``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: trajectory not found")
    rows = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        values = line.replace(",", " ").split()
        if len(values) != 8:
            raise ValueError(f"{path}:{line_no}: expected 't tx ty tz qx qy qz qw', got {line!r}")
        try:
            rows.append([float(v) for v in values])
        except ValueError:
            raise ValueError(f"{path}:{line_no}: not a number in {line!r}") from None
        if not np.isfinite(rows[-1]).all():  # a NaN pose would drop out of every comparison silently
            raise ValueError(f"{path}:{line_no}: not a finite pose: {line!r}")
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
    norms = np.linalg.norm(data[:, 4:8], axis=1)
    if np.any(np.abs(norms - 1) > 1e-3):
        bad = int(np.argmax(np.abs(norms - 1) > 1e-3))
        raise ValueError(f"{path}: pose {bad} has a quaternion of norm {norms[bad]:.4f}, not a rotation")
    poses = np.stack([tum_to_pose(r[1:]) for r in data]) if len(data) else np.zeros((0, 4, 4))
    return data[:, 0], poses


def write_trajectory(path: str | os.PathLike, timestamps: np.ndarray, poses: np.ndarray) -> None:
    """Write camera-to-world poses in TUM format."""
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, T in zip(timestamps, poses):
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in pose_to_tum(T)))
    write_text(path, "\n".join(lines) + "\n")


def read_file_list(path: str | os.PathLike) -> tuple[np.ndarray, list[str]]:
    """Read ``rgb.txt`` / ``depth.txt``: ``(timestamps, relative paths)``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file list not found")
    stamps, names = [], []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            stamps.append(float(parts[0]))
            names.append(parts[1])
        except (ValueError, IndexError):
            raise ValueError(f"{path}:{line_no}: expected 'timestamp path', got {line!r}") from None
    return np.asarray(stamps), names


def write_file_list(path: str | os.PathLike, timestamps: np.ndarray, names: list[str], what: str) -> None:
    lines = [f"# {what}", "# timestamp filename"]
    lines += [f"{t:.6f} {n}" for t, n in zip(timestamps, names)]
    write_text(path, "\n".join(lines) + "\n")


def associate(a: np.ndarray, b: np.ndarray, max_difference: float = 0.02) -> list[tuple[int, int]]:
    """Match timestamps one-to-one, closest pairs first, as TUM's ``associate.py`` does.

    Returns index pairs ``(i, j)`` sorted by ``i`` with ``|a[i] - b[j]| <= max_difference``.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) == 0 or len(b) == 0:
        return []
    order = np.argsort(b)
    b_sorted = b[order]
    # Candidate pairs: each a with its neighbours in b, then greedy by distance.
    pos = np.searchsorted(b_sorted, a)
    cand = []
    for off in (-1, 0):
        j = np.clip(pos + off, 0, len(b) - 1)
        cand.append(np.stack([np.arange(len(a)), order[j], np.abs(a - b_sorted[j])], axis=1))
    cand = np.concatenate(cand)
    cand = cand[cand[:, 2] <= max_difference]
    cand = cand[np.argsort(cand[:, 2], kind="stable")]
    used_a, used_b, pairs = set(), set(), []
    for i, j, _ in cand:
        i, j = int(i), int(j)
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)
