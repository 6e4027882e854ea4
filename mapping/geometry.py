"""Back-projection of depth pixels to world points (paper equation 7), vectorized.

Poses are camera-to-world 4x4 matrices of the colour camera (OpenCV axes: x right, y down,
z forward), the inverse of the paper's ``T_f``. A depth pixel ``(u, v)`` with depth ``d`` becomes
``X_c = depth_to_color @ [d K_d^-1 [u, v, 1]^T; 1]`` in the colour camera and
``X_w = T_wc @ X_c`` in the world. When depth is registered to colour (identity extrinsic and
one intrinsic matrix, as the D455 and the twin deliver it) the colour and semantics of a point
are read at the same pixel; otherwise the point is projected into the colour image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from core.tum import Intrinsics


class PoseError(ValueError):
    """A pose is not a rigid transform (rotation part not orthonormal, or a bad last row)."""


def check_pose(T: np.ndarray, what: str = "pose", tol: float = 1e-3) -> np.ndarray:
    """Return ``T`` as float64 4x4 if it is a proper rigid transform, else raise ``PoseError``."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise PoseError(f"{what}: expected a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol or np.linalg.det(R) < 0:
        raise PoseError(
            f"{what}: rotation part is not a rotation (|R^T R - I| = {err:.2e}, det {np.linalg.det(R):.3f})"
        )
    if np.abs(T[3] - [0, 0, 0, 1]).max() > tol:
        raise PoseError(f"{what}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    return T


def orthonormalized(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation replaced by the nearest rotation matrix (SVD), for poses that are
    rotations up to rounding (7-Scenes' KinectFusion poses are off by about 1e-4)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = U @ Vt
    return out


@njit(cache=True, nogil=True)
def _backproject_kernel(
    depth, stride, k_depth, rot, trans, extr, k_colour, colour_hw, registered, min_depth, max_depth
):
    """One pass over the strided pixels: valid depth -> world point and colour pixel."""
    h, w = depth.shape
    n_max = ((h + stride - 1) // stride) * ((w + stride - 1) // stride)
    points = np.empty((n_max, 3), np.float32)
    pixels = np.empty(n_max, np.int64)
    depths = np.empty(n_max, np.float32)
    fx, fy, cx, cy = k_depth
    gx, gy, gcx, gcy = k_colour
    n = 0
    for v in range(0, h, stride):
        for u in range(0, w, stride):
            d = depth[v, u]
            if not (d > min_depth and d <= max_depth):  # also rejects NaN
                continue
            x = (u - cx) / fx * d
            y = (v - cy) / fy * d
            r, c = v, u
            if not registered:
                xc = extr[0, 0] * x + extr[0, 1] * y + extr[0, 2] * d + extr[0, 3]
                yc = extr[1, 0] * x + extr[1, 1] * y + extr[1, 2] * d + extr[1, 3]
                zc = extr[2, 0] * x + extr[2, 1] * y + extr[2, 2] * d + extr[2, 3]
                if zc <= 0:
                    continue
                c = int(np.rint(gx * xc / zc + gcx))
                r = int(np.rint(gy * yc / zc + gcy))
                if c < 0 or c >= colour_hw[1] or r < 0 or r >= colour_hw[0]:
                    continue
            for k in range(3):
                points[n, k] = rot[k, 0] * x + rot[k, 1] * y + rot[k, 2] * d + trans[k]
            pixels[n] = r * colour_hw[1] + c
            depths[n] = d
            n += 1
    return points[:n], pixels[:n], depths[:n]


@dataclass
class BackProjection:
    """World points of one frame and, for each, the colour-image pixel that gives its attributes."""

    points: np.ndarray  # (N, 3) float32 world coordinates
    pixels: np.ndarray  # (N,) int64 flat colour-image index (row * width + column) of each point
    depths: np.ndarray  # (N,) float32 measured depth (m), for the noise model
    width: int  # colour image width

    @property
    def rows(self) -> np.ndarray:
        return self.pixels // self.width

    @property
    def cols(self) -> np.ndarray:
        return self.pixels % self.width


def backproject(
    depth_m: np.ndarray,
    intrinsics: Intrinsics,
    camera_to_world: np.ndarray,
    stride: int = 1,
    min_depth: float = 0.1,
    max_depth: float = 10.0,
    depth_intrinsics: Intrinsics | None = None,
) -> BackProjection:
    """Equation (7) for every ``stride``-th pixel with depth in ``(min_depth, max_depth]`` metres.

    ``depth_intrinsics`` is the depth camera's pinhole model when depth is not registered to
    colour (default: the colour camera's). Points that project outside the colour image are
    dropped.
    """
    dk = depth_intrinsics or intrinsics
    if depth_m.shape != (dk.height, dk.width):
        raise ValueError(
            f"depth image is {depth_m.shape[1]}x{depth_m.shape[0]}, intrinsics say {dk.width}x{dk.height}"
        )
    # The pose is the colour camera's, so depth-frame points go through the extrinsic first.
    T = check_pose(camera_to_world) @ intrinsics.depth_to_color
    registered = depth_intrinsics is None and np.allclose(intrinsics.depth_to_color, np.eye(4))
    points, pixels, depths = _backproject_kernel(
        np.ascontiguousarray(depth_m, dtype=np.float32),
        int(stride),
        np.array([dk.fx, dk.fy, dk.cx, dk.cy]),
        T[:3, :3].copy(),
        T[:3, 3].copy(),
        intrinsics.depth_to_color.copy(),
        np.array([intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy]),
        np.array([intrinsics.height, intrinsics.width]),
        registered,
        float(min_depth),
        float(max_depth),
    )
    return BackProjection(points, pixels, depths, intrinsics.width)
