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
from numba import njit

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
        ends = np.cumsum([len(c) for c in self.chunks])
        return self.filtered(np.split(keep, ends[:-1]))

    def filtered(self, masks: list[np.ndarray]) -> SemanticCloud:
        """The cloud with only the points where each chunk's mask is True (a chunk kept whole is
        shared, not copied)."""
        out = []
        for c, part in zip(self.chunks, masks):
            if part.all():
                out.append(c)
            elif part.any():
                out.append(c.subset(part))
        return SemanticCloud(out)

    def sample(self, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Positions and scores of ``n`` points drawn uniformly (with replacement) from the
        whole cloud, without concatenating it; all points when there are at most ``n``."""
        if len(self) <= n:
            return self.points(), self.scores()
        ends = np.cumsum([len(c) for c in self.chunks])
        picks = np.sort(np.random.default_rng(seed).integers(0, ends[-1], n))
        bounds = np.searchsorted(picks, ends)
        starts = np.r_[0, ends[:-1]]
        points, scores = [], []
        for c, lo, hi, first in zip(self.chunks, np.r_[0, bounds[:-1]], bounds, starts):
            idx = picks[lo:hi] - first
            points.append(c.points[idx])
            scores.append(c.scores[idx])
        return np.concatenate(points), np.concatenate(scores)

    def transformed(self, T: np.ndarray) -> SemanticCloud:
        """The cloud moved by the 4x4 rigid transform ``T`` (new positions, other fields shared)."""
        R, t = T[:3, :3].astype(np.float64), T[:3, 3].astype(np.float64)
        return SemanticCloud(
            [
                CloudChunk(
                    _transform(c.points, R, t),
                    c.colours,
                    c.scores,
                    c.features,
                    c.keyframe,
                    c.weights,
                    c.depths,
                )
                for c in self.chunks
            ]
        )

    def band_bounds(self, h0: float) -> np.ndarray | None:
        """``[[x_min, y_min], [x_max, y_max]]`` of the points with ``|z| < h0``; None if there are none."""
        lo, hi = [], []
        for c in self.chunks:
            xy = c.points[np.abs(c.points[:, 2]) < h0, :2]
            if len(xy):
                lo.append(xy.min(axis=0))
                hi.append(xy.max(axis=0))
        return np.array([np.min(lo, axis=0), np.max(hi, axis=0)]) if lo else None


@njit(cache=True, nogil=True)
def _transform(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``points @ R.T + t`` in one pass (float64 arithmetic, float32 result)."""
    out = np.empty(points.shape, np.float32)
    for i in range(points.shape[0]):
        x, y, z = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        for k in range(3):
            out[i, k] = R[k, 0] * x + R[k, 1] * y + R[k, 2] * z + t[k]
    return out


def _cat(parts: list[np.ndarray], empty_shape: tuple[int, int], dtype) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(empty_shape, dtype)


def _voxel_keys(points: np.ndarray, size: float) -> np.ndarray:
    """One int64 key per point for the voxel of side ``size`` containing it (21 bits per axis)."""
    v = np.floor(points / size).astype(np.int64) + (1 << 20)
    if v.min(initial=0) < 0 or v.max(initial=0) >= (1 << 21):
        raise ValueError(f"cloud spans more than {(1 << 21) * size:.0f} m at voxel size {size} m")
    return (v[:, 0] << 42) | (v[:, 1] << 21) | v[:, 2]


_HASH_MUL = 0x5851F42D4C957F2D  # odd 63-bit multiplier (Fibonacci-style hashing of voxel keys)
_BITS = 21  # bits per axis in a voxel key


@njit(cache=True, nogil=True)
def _point_key(p: np.ndarray, inv: float) -> int:
    """The voxel key of one point (21 bits per axis, offset so neighbours never underflow)."""
    vx = int(np.floor(p[0] * inv)) + (1 << 20)
    vy = int(np.floor(p[1] * inv)) + (1 << 20)
    vz = int(np.floor(p[2] * inv)) + (1 << 20)
    if min(vx, vy, vz) < 1 or max(vx, vy, vz) >= (1 << _BITS) - 1:
        raise ValueError("the cloud spans more than 2^21 voxels along an axis")
    return (vx << 42) | (vy << 21) | vz


@njit(cache=True, nogil=True)
def _slot(keys: np.ndarray, key: int) -> int:
    """Slot of ``key`` in the open-addressing table ``keys`` (-1 = empty), or the empty slot for it."""
    mask = len(keys) - 1
    h = key * _HASH_MUL
    i = (h ^ (h >> 29)) & mask
    while keys[i] != -1 and keys[i] != key:
        i = (i + 1) & mask
    return i


@njit(cache=True, nogil=True)
def _count_points(points: np.ndarray, inv: float, keys: np.ndarray, counts: np.ndarray, used: int) -> int:
    """Add every point to its voxel's count; returns the number of occupied slots."""
    for n in range(len(points)):
        key = _point_key(points[n], inv)
        i = _slot(keys, key)
        if keys[i] == -1:
            keys[i] = key
            used += 1
        counts[i] += 1
    return used


@njit(cache=True, nogil=True)
def _rehash(keys: np.ndarray, counts: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    new_keys = np.full(size, -1, np.int64)
    new_counts = np.zeros(size, np.int64)
    for i in range(len(keys)):
        if keys[i] != -1:
            j = _slot(new_keys, keys[i])
            new_keys[j] = keys[i]
            new_counts[j] = counts[i]
    return new_keys, new_counts


@njit(cache=True, nogil=True)
def _block_totals(keys: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Per occupied voxel: the number of points in the 3x3x3 block of voxels around it."""
    totals = np.zeros(len(keys), np.int64)
    for i in range(len(keys)):
        if keys[i] == -1:
            continue
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    j = _slot(keys, keys[i] + (dx << 42) + (dy << 21) + dz)
                    if keys[j] != -1:
                        totals[i] += counts[j]
    return totals


@njit(cache=True, nogil=True)
def _keep_mask(points: np.ndarray, inv: float, keys: np.ndarray, totals: np.ndarray, rho: int) -> np.ndarray:
    keep = np.empty(len(points), np.bool_)
    for n in range(len(points)):
        keep[n] = totals[_slot(keys, _point_key(points[n], inv))] - 1 >= rho
    return keep


def radius_outlier_masks(chunks: list[np.ndarray], radius: float, rho: int) -> list[np.ndarray]:
    """Keep points with at least ``rho`` other points nearby (paper: neighbour threshold rho),
    one mask per chunk of points (a cloud need not be concatenated).

    "Nearby" is the 3x3x3 block of voxels of side ``radius`` around a point's voxel: exact
    counts on a voxel hash table (linear time, two compiled passes over the points, memory in
    proportion to the occupied voxels), where a KD-tree ball search (``method=open3d``) is slower
    by orders of magnitude on tens of millions of points. The block holds the ball of ``radius``.
    """
    inv = 1.0 / radius
    size, used = 1 << 16, 0
    keys, counts = np.full(size, -1, np.int64), np.zeros(size, np.int64)
    for pts in chunks:
        while 2 * (used + len(pts)) > size:  # load factor at most 1/2 even if every point is new
            size *= 2
        if size != len(keys):
            keys, counts = _rehash(keys, counts, size)
        used = _count_points(pts, inv, keys, counts, used)
    totals = _block_totals(keys, counts)
    return [_keep_mask(pts, inv, keys, totals, rho) for pts in chunks]


def radius_outlier_mask(points: np.ndarray, radius: float, rho: int) -> np.ndarray:
    """``radius_outlier_masks`` of one array of points."""
    return radius_outlier_masks([points], radius, rho)[0]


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
