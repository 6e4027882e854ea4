"""The global semantic point cloud (paper equation 8): keyframe fusion, outliers, voxels, PLY.

The cloud is kept as one chunk per keyframe (positions, camera colours, class scores and,
for the paper's rasterization, the 256-d features as float16), so fusing a frame costs only
its own points, never a copy of the whole map (the paper's way, concatenating clouds, grows
with the map). ``scores`` are the classifier's logits per point (see mapping.semantics).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.classes import GREENHOUSE, ClassTable
from core.io import atomic_path
from mapping.geometry import BackProjection
from mapping.semantics import PixelSemantics


@dataclass
class CloudChunk:
    """Points of one keyframe."""

    points: np.ndarray  # (N, 3) float32
    colours: np.ndarray  # (N, 3) uint8
    scores: np.ndarray  # (N, K) float32
    features: np.ndarray | None = None  # (N, C) float16
    keyframe: int = -1
    weights: np.ndarray | None = None  # (N,) float32 rasterization weights (None = 1 each)
    depths: np.ndarray | None = None  # (N,) float32 measured depth, for the noise model

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, keep: np.ndarray) -> CloudChunk:
        feats = None if self.features is None else self.features[keep]
        weights = None if self.weights is None else self.weights[keep]
        depths = None if self.depths is None else self.depths[keep]
        return CloudChunk(
            self.points[keep], self.colours[keep], self.scores[keep], feats, self.keyframe, weights, depths
        )


@dataclass
class SemanticCloud:
    """A fused cloud as a list of per-keyframe chunks."""

    chunks: list[CloudChunk] = field(default_factory=list)

    def __len__(self) -> int:
        return sum(len(c) for c in self.chunks)

    def add_frame(
        self,
        bp: BackProjection,
        rgb: np.ndarray,
        semantics: PixelSemantics,
        keyframe: int,
        with_features: bool = False,
    ) -> int:
        """Fuse one keyframe's back-projected points; returns the number of points added."""
        pixels, points, depths = bp.pixels, bp.points, bp.depths
        if semantics.valid is not None:
            keep = semantics.valid.reshape(-1).take(pixels)
            if not keep.all():
                pixels, points, depths = pixels[keep], points[keep], depths[keep]
        if len(points) == 0:
            return 0
        scores, feats = semantics.sample(pixels, with_features)
        self.chunks.append(
            CloudChunk(
                points,
                rgb.reshape(-1, 3).take(pixels, axis=0),
                scores.astype(np.float32, copy=False),
                None if feats is None else feats.astype(np.float16),
                keyframe,
                None,
                depths,
            )
        )
        return len(points)

    def points(self) -> np.ndarray:
        return _cat([c.points for c in self.chunks], (0, 3), np.float32)

    def colours(self) -> np.ndarray:
        return _cat([c.colours for c in self.chunks], (0, 3), np.uint8)

    def scores(self) -> np.ndarray:
        k = self.chunks[0].scores.shape[1] if self.chunks else 0
        return _cat([c.scores for c in self.chunks], (0, k), np.float32)

    def split(self, keep: np.ndarray) -> SemanticCloud:
        """The cloud with only the points where the global mask ``keep`` is True."""
        out, start = [], 0
        for c in self.chunks:
            part = keep[start : start + len(c)]
            start += len(c)
            if part.any():
                out.append(c.subset(part))
        return SemanticCloud(out)

    def transformed(self, T: np.ndarray) -> SemanticCloud:
        R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        return SemanticCloud(
            [
                CloudChunk(
                    c.points @ R.T + t, c.colours, c.scores, c.features, c.keyframe, c.weights, c.depths
                )
                for c in self.chunks
            ]
        )


def _cat(parts: list[np.ndarray], empty_shape: tuple[int, int], dtype) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(empty_shape, dtype)


def _voxel_keys(points: np.ndarray, size: float) -> np.ndarray:
    """One int64 key per point for the voxel of side ``size`` containing it (21 bits per axis)."""
    v = np.floor(points / size).astype(np.int64) + (1 << 20)
    if v.min(initial=0) < 0 or v.max(initial=0) >= (1 << 21):
        raise ValueError(f"cloud spans more than {(1 << 21) * size:.0f} m at voxel size {size} m")
    return (v[:, 0] << 42) | (v[:, 1] << 21) | v[:, 2]


def radius_outlier_mask(points: np.ndarray, radius: float, rho: int) -> np.ndarray:
    """Keep points with at least ``rho`` other points nearby (paper: neighbour threshold rho).

    "Nearby" is the 3x3x3 block of voxels of side ``radius`` around a point's voxel: an
    exact-count, grid-based neighbourhood that runs in O(N log N) on tens of millions of points
    (a KD-tree radius search, ``method=open3d``, is slower by orders of magnitude there).
    """
    if len(points) == 0:
        return np.zeros(0, bool)
    keys = _voxel_keys(points, radius)
    uniq, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    total = np.zeros(len(uniq), np.int64)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                nb = uniq + ((dx << 42) + (dy << 21) + dz)
                pos = np.clip(np.searchsorted(uniq, nb), 0, len(uniq) - 1)
                total += np.where(uniq[pos] == nb, counts[pos], 0)
    return (total - 1)[inverse] >= rho


def radius_outlier_mask_open3d(points: np.ndarray, radius: float, rho: int) -> np.ndarray:
    """Open3D's KD-tree radius outlier removal (the same rule with a true ball)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    _, kept = pcd.remove_radius_outlier(nb_points=rho + 1, radius=radius)  # Open3D counts the point itself
    mask = np.zeros(len(points), bool)
    mask[np.asarray(kept, np.int64)] = True
    return mask


def voxel_downsample(cloud: SemanticCloud, size: float) -> SemanticCloud:
    """Weighted means of positions, colours, scores and features per voxel of side ``size``
    (one chunk whose weights are the voxels' total weights)."""
    if len(cloud) == 0:
        return cloud
    points = cloud.points()
    keys = _voxel_keys(points, size)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    weighted = all(c.weights is not None for c in cloud.chunks)
    w = np.concatenate([c.weights for c in cloud.chunks]) if weighted else np.ones(len(points), np.float32)
    w_sorted = w[order]
    totals = np.add.reduceat(w_sorted, starts)

    def mean(values: np.ndarray, dtype) -> np.ndarray:
        sums = np.add.reduceat(values[order].astype(np.float32) * w_sorted[:, None], starts, axis=0)
        return (sums / totals[:, None]).astype(dtype)

    feats = None
    if all(c.features is not None for c in cloud.chunks):
        feats = mean(np.concatenate([c.features for c in cloud.chunks]), np.float16)
    colours = np.rint(mean(cloud.colours(), np.float32)).astype(np.uint8)
    # A voxel stands for all its points: it carries their total weight (their count if unweighted).
    chunk = CloudChunk(mean(points, np.float32), colours, mean(cloud.scores(), np.float32), feats, -1, totals)
    return SemanticCloud([chunk])


def softmax_confidence(scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Class (argmax) and confidence (its softmax probability) of per-point scores."""
    if scores.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    z = scores - scores.max(axis=1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(axis=1, keepdims=True)
    cls = p.argmax(axis=1)
    return cls, p[np.arange(len(p)), cls].astype(np.float32)


def write_ply(
    path: str | os.PathLike,
    points: np.ndarray,
    colours: np.ndarray,
    classes: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
) -> Path:
    """Binary little-endian PLY: x y z (float), red green blue (uchar), optional class (uchar)
    and confidence (float) properties; atomic."""
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if classes is not None:
        fields.append(("class", "u1"))
    if confidence is not None:
        fields.append(("confidence", "<f4"))
    data = np.empty(len(points), dtype=fields)
    data["x"], data["y"], data["z"] = points[:, 0], points[:, 1], points[:, 2]
    data["red"], data["green"], data["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    if classes is not None:
        data["class"] = classes
    if confidence is not None:
        data["confidence"] = confidence
    ply_types = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    header += [f"property {ply_types[t]} {n}" for n, t in fields] + ["end_header"]
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(("\n".join(header) + "\n").encode("ascii"))
            f.write(data.tobytes())
    return path


def read_ply(path: str | os.PathLike) -> np.ndarray:
    """Read a binary PLY written by ``write_ply`` as a structured array."""
    raw = Path(path).read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    types = {"float": "<f4", "uchar": "u1"}
    fields = [(ln.split()[2], types[ln.split()[1]]) for ln in header if ln.startswith("property")]
    return np.frombuffer(raw[end:], dtype=fields)


def write_clouds(folder: Path, cloud: SemanticCloud, table: ClassTable = GREENHOUSE) -> dict[str, str]:
    """The semantic cloud (palette colour, class, confidence) and the RGB cloud, as PLY files."""
    points, scores = cloud.points(), cloud.scores()
    cls, conf = softmax_confidence(scores)
    palette = table.colorize(cls)
    sem = write_ply(folder / "semantic_cloud.ply", points, palette, cls.astype(np.uint8), conf)
    rgb = write_ply(folder / "rgb_cloud.ply", points, cloud.colours())
    return {"semantic_cloud": str(sem), "rgb_cloud": str(rgb)}
