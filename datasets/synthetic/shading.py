"""Per-pixel shading and the depth sensor model as fused, parallel Numba kernels.

The renderer casts one ray per pixel with Open3D; these kernels turn the hits into a surface
description, a colour image and a D455-like depth image in one pass each over the pixels,
without the dozens of full-frame temporaries the same arithmetic costs in NumPy.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

# OpenMP first: this machine's TBB is too old for Numba and would only warn at every start
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

# material ids (datasets.synthetic.mesh) used by the wet-soil branch
_SOIL_TOP, _SOIL_LOW = 1, 2


@njit(parallel=True, cache=True, fastmath=True)
def rays_kernel(origin, R, ray_u, ray_v, rays):  # noqa: ANN001, ANN201
    """Fill the (H, W, 6) ray buffer: the camera origin and ``R @ (ray_u, ray_v, 1)`` per pixel."""
    for r in prange(rays.shape[0]):
        for c in range(rays.shape[1]):
            for k in range(3):
                rays[r, c, k] = origin[k]
                rays[r, c, 3 + k] = ray_u[c] * R[k, 0] + ray_v[r] * R[k, 1] + R[k, 2]


@njit(parallel=True, cache=True, fastmath=True)
def surface_kernel(origin, R, ray_u, ray_v, t, tri, normals, n_tri, materials, colours,  # noqa: ANN001
                   fine, coarse, fine_scale, coarse_scale, fine_contrast, coarse_contrast,
                   wet, water_rgb, moss_rgb, exact, points, albedo, water):
    """Hit point, camera-facing normal (in place), textured albedo and standing water per pixel.

    ``exact`` receives the true depth (0 where the ray hit nothing).
    """
    width = ray_u.shape[0]
    fine_mask, coarse_mask = fine.shape[0] - 1, coarse.shape[0] - 1
    for i in prange(t.shape[0]):
        r = i // width
        c = i - r * width
        dx = ray_u[c] * R[0, 0] + ray_v[r] * R[0, 1] + R[0, 2]
        dy = ray_u[c] * R[1, 0] + ray_v[r] * R[1, 1] + R[1, 2]
        dz = ray_u[c] * R[2, 0] + ray_v[r] * R[2, 1] + R[2, 2]
        k = tri[i]
        tt = t[i] if k < n_tri else 0.0
        exact[i] = tt
        px, py, pz = origin[0] + dx * tt, origin[1] + dy * tt, origin[2] + dz * tt
        points[i, 0], points[i, 1], points[i, 2] = px, py, pz
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        if nx * dx + ny * dy + nz * dz > 0:  # triangle winding is not consistent across parts
            nx, ny, nz = -nx, -ny, -nz
            normals[i, 0], normals[i, 1], normals[i, 2] = nx, ny, nz
        m = materials[k]
        if abs(nz) > 0.6:  # ground-like: texture in plan view, else on the vertical faces
            u, v = px, py
        else:
            u, v = px + py, pz
        f = fine[int(v * fine_scale) & fine_mask, int(u * fine_scale) & fine_mask]
        g = coarse[int(v * coarse_scale) & coarse_mask, int(u * coarse_scale) & coarse_mask]
        factor = (1 + fine_contrast[m] * (f - 0.5)) * (1 + coarse_contrast[m] * (g - 0.5))
        water[i] = False
        for ch in range(3):
            albedo[i, ch] = colours[k, ch] * factor
        if wet and (m == _SOIL_LOW or m == _SOIL_TOP):
            wetness = min(max(g * 1.6 - 0.3, 0.0), 1.0)
            if m == _SOIL_LOW:
                dark = 0.15 + 0.5 * wetness
            else:
                dark = 0.3 * max(wetness - 0.4, 0.0)
            for ch in range(3):
                albedo[i, ch] *= 1 - dark
            if m == _SOIL_LOW and g > 0.66:
                water[i] = True
                for ch in range(3):
                    albedo[i, ch] = water_rgb[ch] * (0.8 + 0.4 * f)
            elif m == _SOIL_LOW and g > 0.5 and f > 0.55:
                for ch in range(3):
                    albedo[i, ch] = moss_rgb[ch] * factor


@njit(parallel=True, cache=True, fastmath=True)
def colour_kernel(albedo, normals, water, exact, lambert, ambient, sky_weight, sun_weight,  # noqa: ANN001
                  exposure, vignette, noise, out):
    """Sky light from above plus (shadowed) sun, exposure, vignetting and sensor noise -> uint8."""
    for i in prange(albedo.shape[0]):
        if exact[i] > 0:
            light = ambient + sky_weight * (0.5 + 0.5 * normals[i, 2]) + sun_weight * lambert[i]
        else:
            light = 1.0
        if water[i]:
            light += 0.1  # sky reflected in standing water
        gain = light * exposure * vignette[i]
        for ch in range(3):
            value = albedo[i, ch] * gain + noise[i, ch]
            out[i, ch] = np.uint8(min(max(value, 0.0), 1.0) * 255 + 0.5)


@njit(inline="always", cache=True)
def _jump(z0, zn, limit, threshold):  # noqa: ANN001, ANN202
    """Relative depth jump between neighbours: |z0 - zn| > threshold * min(z0, zn)."""
    return abs(z0 - zn) > (limit if zn >= z0 else threshold * zn)


@njit(parallel=True, cache=True, fastmath=True)
def depth_kernel(exact, albedo, water, width, noise, error_k, use_noise, min_range, max_range,  # noqa: ANN001
                 edge_threshold, edge_dropout, dark_dropout, dark_level, water_dropout, field, out):
    """D455 model: error std ``error_k * z^2``, range limits, clumped holes at depth edges,
    on dark surfaces and on standing water (a hole where ``field`` falls below the probability)."""
    n = exact.shape[0]
    height = n // width
    for i in prange(n):
        z0 = exact[i]
        z = z0 + noise[i] * error_k * z0 * z0 if use_noise else z0
        valid = z0 > 0 and z >= min_range and z <= max_range
        if valid and use_noise:
            r = i // width
            c = i - r * width
            limit = edge_threshold * z0  # a neighbour nearer by more than this, or farther: an edge
            jump = ((c > 0 and _jump(z0, exact[i - 1], limit, edge_threshold))
                    or (c < width - 1 and _jump(z0, exact[i + 1], limit, edge_threshold))
                    or (r > 0 and _jump(z0, exact[i - width], limit, edge_threshold))
                    or (r < height - 1 and _jump(z0, exact[i + width], limit, edge_threshold)))
            p = edge_dropout if jump else 0.0
            lum = 0.299 * albedo[i, 0] + 0.587 * albedo[i, 1] + 0.114 * albedo[i, 2]
            p = max(p, dark_dropout * min(max((dark_level - lum) / dark_level, 0.0), 1.0))
            if water[i]:
                p = max(p, water_dropout)
            if field[r, c] < p:
                valid = False
        out[i] = z if valid else 0.0
