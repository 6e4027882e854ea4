"""Ground alignment (paper equations 9-10) and the yaw that aligns the beds with the grid axes.

``T_M`` rotates the RANSAC dominant plane ``n^T x + b = 0`` onto ``z = 0`` (``R_M n = e_z``,
``t_M = (0, 0, b)``), with ``n`` pointing to the side of the cameras. A yaw about ``z`` then
turns the map so that bed edges run along the grid's y axis and the paved path lies at small
y (the digital twin's world convention, docs/design.md, "Formats: world frame"). Both form the
4x4 ``map_from_input`` saved with the map.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from core.classes import UNKNOWN, ClassTable
from core.gridmap import SemanticGridMap
from core.layout import path_band

log = logging.getLogger(__name__)


@dataclass
class Plane:
    """``normal . x + offset = 0`` with a unit normal; ``inliers`` counted at the RANSAC tolerance."""

    normal: np.ndarray
    offset: float
    inliers: int


def ransac_plane(
    points: np.ndarray,
    threshold: float = 0.03,
    iterations: int = 500,
    sample_size: int = 50_000,
    seed: int = 0,
) -> Plane:
    """Dominant plane by RANSAC (vectorized over hypotheses), refined by least squares on inliers."""
    if len(points) < 3:
        raise ValueError(f"ground alignment needs at least 3 points, got {len(points)}")
    rng = np.random.default_rng(seed)
    pts = (
        points if len(points) <= sample_size else points[rng.choice(len(points), sample_size, replace=False)]
    )
    pts = pts.astype(np.float64)
    tri = pts[rng.integers(0, len(pts), size=(iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        raise ValueError("ground alignment: all points are collinear")
    normals, tri = normals[ok] / norm[ok, None], tri[ok]
    offsets = -np.einsum("ij,ij->i", normals, tri[:, 0])
    best, best_count = 0, -1
    for start in range(0, len(normals), 50):  # bounded memory: 50 hypotheses x sample at a time
        dist = np.abs(pts @ normals[start : start + 50].T + offsets[start : start + 50])
        counts = (dist < threshold).sum(axis=0)
        k = int(counts.argmax())
        if counts[k] > best_count:
            best, best_count = start + k, int(counts[k])
    inl = pts[np.abs(pts @ normals[best] + offsets[best]) < threshold]
    centre = inl.mean(axis=0)
    normal = np.linalg.svd(inl - centre, full_matrices=False)[2][-1]
    offset = -float(normal @ centre)
    count = int((np.abs(pts @ normal + offset) < threshold).sum())
    return Plane(normal, offset, count)


def rotation_to_z(n: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the unit vector ``n`` onto ``[0, 0, 1]`` (Rodrigues)."""
    n = n / np.linalg.norm(n)
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(n, z), float(n @ z)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1 / (1 + c))


def ground_transform(plane: Plane, up_hint: np.ndarray | None = None) -> np.ndarray:
    """``T_M`` of equation (9): the plane becomes ``z = 0``; ``up_hint`` points (e.g. camera
    centres) end at positive z."""
    n, b = plane.normal.copy(), plane.offset
    if up_hint is not None and len(up_hint) and np.median(up_hint @ n + b) < 0:
        n, b = -n, -b
    T = np.eye(4)
    T[:3, :3] = rotation_to_z(n)
    T[2, 3] = b
    return T


def yaw_matrix(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def _edge_image(
    xy: np.ndarray, is_bed: np.ndarray, resolution: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sobel gradients of the bed fraction raster of the points (NaN-free), and its weights."""
    lo = xy.min(axis=0)
    ij = np.floor((xy - lo) / resolution).astype(np.int64)
    shape = ij.max(axis=0) + 1
    if shape[0] * shape[1] > 50_000_000:
        raise ValueError(f"yaw estimation: the cloud spans {shape * resolution} m, too large")
    flat = ij[:, 1] * shape[0] + ij[:, 0]
    count = np.bincount(flat, minlength=shape[0] * shape[1]).reshape(shape[1], shape[0])
    beds = np.bincount(flat, weights=is_bed, minlength=shape[0] * shape[1]).reshape(shape[1], shape[0])
    frac = np.where(count > 0, beds / np.maximum(count, 1), 0.0).astype(np.float32)
    frac = cv2.GaussianBlur(frac, (0, 0), 1.0)
    gx = cv2.Sobel(frac, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(frac, cv2.CV_32F, 0, 1, ksize=3)
    # Only where the whole Sobel window is observed: the edge of the seen area is not a bed edge.
    observed = cv2.erode((count > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    return gx * observed, gy * observed, np.hypot(gx, gy) * observed


def bed_direction(
    xy: np.ndarray, classes: np.ndarray, table: ClassTable, resolution: float = 0.05
) -> float | None:
    """The direction (rad, modulo 90 degrees, in (-45, 45] degrees) of the bed edges' normals:
    the circular mean of 4x the gradient angle of the points' bed raster, weighted by the
    gradient. 0 when the edges run along the x and y axes; None without beds and other ground."""
    bed = classes == table.id("planting_bed")
    if bed.sum() < 100 or (~bed).sum() < 100:
        return None
    gx, gy, mag = _edge_image(xy, bed.astype(np.float64), resolution)
    return float(np.angle((mag * np.exp(4j * np.arctan2(gy, gx))).sum()) / 4)


def bed_yaw(xy: np.ndarray, classes: np.ndarray, table: ClassTable, resolution: float = 0.05) -> float | None:
    """Yaw (rad) that makes bed edges run along y with the paved path at small y.

    The bed edges' direction modulo 90 degrees is ``bed_direction``; which of the four axis
    directions is right comes from the edges (along y) and from the beds' side of the paved path
    band (``core.layout.path_band`` on a raster of the points, the rule the measurements and the
    planner use). None when there are no beds to align to.
    """
    phi = bed_direction(xy, classes, table, resolution)
    if phi is None:
        return None
    bed = classes == table.id("planting_bed")
    theta = -phi
    rotated = xy @ yaw_matrix(theta)[:2, :2].T
    gx, gy, _ = _edge_image(rotated, bed.astype(np.float64), resolution)
    if np.abs(gy).sum() > np.abs(gx).sum():  # edge normals along y: beds run along x, turn 90 deg
        theta += np.pi / 2
        rotated = xy @ yaw_matrix(theta)[:2, :2].T
    band = path_band(_class_raster(rotated, classes, table, resolution))
    if band is not None and band.beds_towards_y < 0:  # the path at larger y than the beds: turn 180 deg
        theta += np.pi
    return float(np.arctan2(np.sin(theta), np.cos(theta)))


def _class_raster(
    xy: np.ndarray, classes: np.ndarray, table: ClassTable, resolution: float
) -> SemanticGridMap:
    """The points' most common class per cell (unknown where there are none), rows along y."""
    lo = xy.min(axis=0)
    ij = np.floor((xy - lo) / resolution).astype(np.int64)
    nx, ny = ij.max(axis=0) + 1
    k = len(table)
    counts = np.bincount((ij[:, 1] * nx + ij[:, 0]) * k + classes, minlength=nx * ny * k).reshape(ny, nx, k)
    cells = np.where(counts.any(axis=2), counts.argmax(axis=2), UNKNOWN).astype(np.int8)
    return SemanticGridMap(cells, resolution, (float(lo[0]), float(lo[1])), table)


LEVEL_MIN_POINTS = 300  # fewer paved-path points fit too loose a plane to correct a pose by
LEVEL_BAND_M = 0.3  # path points this far off z = 0 are not the floor (a kerb, a wrong label)
LEVEL_TRIM_M = 0.02  # points this far off the first fits are left out of the next
LEVEL_FIT_POINTS = 4000  # at most this many (every k-th) fit the plane: more refine it no further


def path_plane(
    points: np.ndarray, on_path: np.ndarray, camera: np.ndarray, radius: float
) -> np.ndarray | None:
    """``(a, b, d)`` of the plane ``z = a dx + b dy + d`` (``dx, dy`` from the camera) through one
    keyframe's map-frame paved-path points within ``radius`` of the camera (horizontally) and
    ``LEVEL_BAND_M`` of the ground (every k-th of them, ``LEVEL_FIT_POINTS`` at most); refitted
    twice without the points ``LEVEL_TRIM_M`` off it. None with fewer than ``LEVEL_MIN_POINTS``."""
    near = on_path & (np.abs(points[:, 2]) < LEVEL_BAND_M)
    near &= np.hypot(points[:, 0] - camera[0], points[:, 1] - camera[1]) < radius
    q = points[near].astype(np.float64)
    q = q[:: len(q) // LEVEL_FIT_POINTS + 1]
    A = np.column_stack([q[:, 0] - camera[0], q[:, 1] - camera[1], np.ones(len(q))])
    keep = np.ones(len(q), bool)
    coef = None
    for _ in range(3):
        if keep.sum() < LEVEL_MIN_POINTS:
            return None
        a = A[keep]
        coef = np.linalg.solve(a.T @ a, a.T @ q[keep, 2])  # the normal equations: 3 x 3
        keep = np.abs(A @ coef - q[:, 2]) < LEVEL_TRIM_M
    return coef


def level_transform(
    plane: np.ndarray, reference: np.ndarray, camera: np.ndarray, max_tilt_deg: float, max_offset_m: float
) -> np.ndarray | None:
    """The map-frame correction (4x4) that lays one keyframe's paved path (``plane``, from
    ``path_plane``) onto the ``reference`` plane of the whole drive.

    A pose estimated by visual SLAM is tilted by a few tenths of a degree and off in height by a
    centimetre or two (ORB-SLAM3 on the twin's survey: 0.5 deg roll, 0.3 deg pitch RMS), enough to
    lift a bed's far end by 4 cm at 5 m and blur the furrows' dips. The paved path under the
    camera is one flat surface over the drive, so each keyframe's own view of it says how its
    pose is tilted against the others'. The reference is the median keyframe plane, not the
    map's ground: a path may slope across its width (the twin's by 0.2 deg against the beds).
    The correction turns the keyframe's plane parallel to the reference about its point under
    the camera and moves that point onto the reference. None (the keyframe stays) when the
    tilt or the offset between the two exceeds the limits: a ramp, or a pose wrong by more than
    levelling can mend.
    """
    a, b, d = plane
    ra, rb, rd = reference
    if np.degrees(np.arctan(np.hypot(a - ra, b - rb))) > max_tilt_deg or abs(d - rd) > max_offset_m:
        return None
    R = rotation_to_z(np.array([-ra, -rb, 1.0])).T @ rotation_to_z(np.array([-a, -b, 1.0]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array([camera[0], camera[1], rd]) - R @ np.array([camera[0], camera[1], d])
    return T
