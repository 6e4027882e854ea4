"""Per-pixel shading, labelling and the depth sensor model as one fused, parallel Numba kernel.

The renderer casts one ray per pixel with Open3D; ``frame_kernel`` then turns each hit into
its label, colour, exact depth and sensor depth in a single pass over the pixels, reading
Open3D's hit buffers in place: no full-frame temporaries, one thread fork/join per frame.
Only the sunny condition needs a second pass (``lit_kernel`` and ``shadow_rays_kernel``
prepare the shadow rays the colour pass then reads).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from datasets.synthetic.layout import ground_class
from datasets.synthetic.mesh import PLANT, SOIL_LOW, SOIL_TOP

# OpenMP first: this machine's TBB is too old for Numba and would only warn at every start
numba.config.THREADING_LAYER_PRIORITY = ["workqueue", "omp", "tbb"]

#: indices into the ``light`` parameter array of ``frame_kernel``
AMBIENT, SKY_WEIGHT, SUN_WEIGHT, EXPOSURE = range(4)
#: indices into the ``sensor`` parameter array (DepthConfig values)
(ERROR_K, MIN_RANGE, MAX_RANGE, EDGE_THRESHOLD, EDGE_DROPOUT, DARK_DROPOUT, DARK_LEVEL,
 WATER_DROPOUT) = range(8)
#: scale of the speck tile's second, turned read (1 / sqrt(2): incommensurate with the first)
SPECK_SCALE = 0.7071067811865476
SPECK_LOD = -0.5  # log2(SPECK_SCALE): its texels are larger, so a pixel covers fewer of them


@njit(parallel=True, cache=True, fastmath=True)
def rays_kernel(origin, R, ray_u, ray_v, rays):  # noqa: ANN001, ANN201
    """Fill the (H, W, 6) ray buffer: the camera origin and ``R @ (ray_u, ray_v, 1)`` per pixel."""
    for r in prange(rays.shape[0]):
        for c in range(rays.shape[1]):
            for k in range(3):
                rays[r, c, k] = origin[k]
                rays[r, c, 3 + k] = ray_u[c] * R[k, 0] + ray_v[r] * R[k, 1] + R[k, 2]


@njit(inline="always", cache=True)
def _direction(i, width, R, ray_u, ray_v):  # noqa: ANN001, ANN202
    r = i // width
    c = i - r * width
    return (r, c, ray_u[c] * R[0, 0] + ray_v[r] * R[0, 1] + R[0, 2],
            ray_u[c] * R[1, 0] + ray_v[r] * R[1, 1] + R[1, 2],
            ray_u[c] * R[2, 0] + ray_v[r] * R[2, 1] + R[2, 2])


@njit(inline="always", cache=True)
def _facing(normals, i, dx, dy, dz):  # noqa: ANN001, ANN202
    """The hit normal turned towards the camera (triangle winding differs between parts)."""
    nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
    if nx * dx + ny * dy + nz * dz > 0:
        return -nx, -ny, -nz
    return nx, ny, nz


@njit(inline="always", cache=True)
def _exact(t, prim, n_tri, i):  # noqa: ANN001, ANN202
    """True depth of pixel ``i`` (the hit distance along a z = 1 ray), 0 where nothing was hit."""
    return t[i] if prim[i] < n_tri else 0.0


@njit(inline="always", cache=True)
def _mip_texel(pyramid, side, level, iy, ix):  # noqa: ANN001, ANN202
    """Texel ``(iy, ix)`` of level 0 read at ``level`` of a ``mip_pyramid`` of a ``side`` x ``side`` tile."""
    offset, s = 0, side
    for _ in range(level):
        offset += s * s
        s >>= 1
    return pyramid[offset + (iy >> level) * s + (ix >> level)]


@njit(inline="always", cache=True)
def _mip(pyramid, side, levels, level, u, v, scale):  # noqa: ANN001, ANN202
    """Texel of a ``mip_pyramid`` at world ``(u, v)``, ``scale`` texels per metre, blended between the
    two levels around ``level`` (log2 of the texels one pixel covers)."""
    top = levels - 1
    level = min(max(level, 0.0), top)
    l0 = min(int(level), top - 1)
    w = level - l0
    mask = side - 1
    iy, ix = int(v * scale) & mask, int(u * scale) & mask
    return (1 - w) * _mip_texel(pyramid, side, l0, iy, ix) + w * _mip_texel(pyramid, side, l0 + 1, iy, ix)


@njit(inline="always", cache=True)
def _albedo(k, px, py, pz, nz, lod, materials, colours, fine, coarse, specks, tile_side,  # noqa: ANN001, ANN202
            mip_levels, fine_scale, coarse_scale, fine_contrast, coarse_contrast, speck_contrast, wet,
            water_rgb, moss_rgb):
    """Textured base colour ``(r, g, b, standing water)`` of triangle ``k`` at the hit point.

    ``fine`` and ``specks`` are mip pyramids (``textures.mip_pyramid``) of ``tile_side``-texel
    tiles, read at ``lod`` (log2 of the fine texels under the pixel), so that texture finer than a
    pixel is averaged as a lens does, not aliased into flicker that moves with the camera; the
    coarse texture never gets that fine.
    """
    m = materials[k]
    if abs(nz) > 0.6:  # ground-like: texture in plan view, else on the vertical faces
        u, v = px, py
    else:
        u, v = px + py, pz
    coarse_mask = coarse.shape[0] - 1
    f = _mip(fine, tile_side, mip_levels, lod, u, v, fine_scale)
    g = coarse[int(v * coarse_scale) & coarse_mask, int(u * coarse_scale) & coarse_mask]
    # two reads of the speck tile, the second turned and scaled by irrational factors: their sum
    # never repeats, so no place looks like the one a tile (2 m) further on
    ru, rv = (0.6 * u - 0.8 * v) * SPECK_SCALE, (0.8 * u + 0.6 * v) * SPECK_SCALE
    s = (_mip(specks, tile_side, mip_levels, lod, u, v, fine_scale)
         + _mip(specks, tile_side, mip_levels, lod + SPECK_LOD, ru, rv, fine_scale))
    factor = ((1 + fine_contrast[m] * (f - 0.5)) * (1 + coarse_contrast[m] * (g - 0.5))
              * (1 + speck_contrast[m] * s))
    a0, a1, a2 = colours[k, 0] * factor, colours[k, 1] * factor, colours[k, 2] * factor
    if wet and (m == SOIL_LOW or m == SOIL_TOP):
        wetness = min(max(g * 1.6 - 0.3, 0.0), 1.0)
        dark = 0.15 + 0.5 * wetness if m == SOIL_LOW else 0.3 * max(wetness - 0.4, 0.0)
        a0, a1, a2 = a0 * (1 - dark), a1 * (1 - dark), a2 * (1 - dark)
        if m == SOIL_LOW and g > 0.66:
            shade = 0.8 + 0.4 * f
            return water_rgb[0] * shade, water_rgb[1] * shade, water_rgb[2] * shade, True
        if m == SOIL_LOW and g > 0.5 and f > 0.55:
            return moss_rgb[0] * factor, moss_rgb[1] * factor, moss_rgb[2] * factor, False
    return a0, a1, a2, False


@njit(inline="always", cache=True)
def _jump(z0, zn, limit, threshold):  # noqa: ANN001, ANN202
    """Relative depth jump between neighbours: |z0 - zn| > threshold * min(z0, zn)."""
    return abs(z0 - zn) > (limit if zn >= z0 else threshold * zn)


@njit(inline="always", cache=True)
def sensor_z(z0, zl, zr, zu, zd, lum, water, noise, field, sensor, use_noise):  # noqa: ANN001, ANN201
    """D455 reading of a pixel with exact depth ``z0`` and neighbours ``zl, zr, zu, zd`` (0 = none).

    Error std ``error_k * z^2``, range limits, and a hole where ``field`` falls below the
    hole probability of a depth edge, a dark surface (luminance ``lum``) or standing water.
    """
    z = z0 + noise * sensor[ERROR_K] * z0 * z0 if use_noise else z0
    if not (z0 > 0 and sensor[MIN_RANGE] <= z <= sensor[MAX_RANGE]):
        return 0.0
    if not use_noise:
        return z
    threshold = sensor[EDGE_THRESHOLD]
    limit = threshold * z0  # a neighbour nearer by more than this, or farther: an edge
    jump = (_jump(z0, zl, limit, threshold) or _jump(z0, zr, limit, threshold)
            or _jump(z0, zu, limit, threshold) or _jump(z0, zd, limit, threshold))
    p = sensor[EDGE_DROPOUT] if jump else 0.0
    dark = sensor[DARK_LEVEL]
    p = max(p, sensor[DARK_DROPOUT] * min(max((dark - lum) / dark, 0.0), 1.0))
    if water:
        p = max(p, sensor[WATER_DROPOUT])
    return 0.0 if field < p else z


@njit(inline="always", cache=True)
def _luminance(a0, a1, a2):  # noqa: ANN001, ANN202
    return 0.299 * a0 + 0.587 * a1 + 0.114 * a2


@njit(parallel=True, cache=True, fastmath=True)
def frame_kernel(origin, R, ray_u, ray_v, t, prim, normals, n_tri, tri_labels, materials,  # noqa: ANN001, ANN201
                 colours, fine, coarse, specks, tile_side, mip_levels, fine_scale, coarse_scale,
                 fine_contrast, coarse_contrast, speck_contrast, wet, water_rgb, moss_rgb, has_layout, frame,
                 rows_y, edges, mean, dev, window, light, sun, shadowed, vignette, colour_noise,
                 colour_offset, depth_noise, depth_offset, smooth, sy, sx, dropout, oy, ox, mix, sensor,
                 use_noise, exact, labels, rgb, depth):
    """Everything after the primary cast, one pixel at a time.

    ``t``, ``prim``, ``normals``: Open3D's hit distance, primitive id (``>= n_tri`` = miss) and
    normal per pixel. Per-triangle tables (one extra entry for misses) give class, material
    and colour; a plant pixel takes the ground class under its hit point (``ground_class`` on
    the layout arrays) when ``has_layout``. The albedo is the triangle's colour times the fine
    grain, the coarse blotches and the specks, each with its per-material contrast. ``light``:
    ambient, sky and sun weights and the exposure; ``shadowed[i]`` is true where the shadow ray
    of pixel ``i`` was blocked (read only when the sun weight is positive). Colour noise is
    ``colour_noise`` from ``colour_offset``; depth noise ``mix[0] * depth_noise[depth_offset + i] + mix[1] *
    smooth[sy + r, sx + c]`` and holes where ``dropout[oy + r, ox + c]`` is below the hole
    probability. Writes ``exact``, ``labels``, ``rgb`` (N, 3) and ``depth`` (N,).
    """
    width, height = ray_u.shape[0], ray_v.shape[0]
    sun_weight = light[SUN_WEIGHT]
    inv_f = ray_u[1] - ray_u[0]  # 1 / fx: the rays are spaced by one pixel at z = 1
    for i in prange(t.shape[0]):
        r, c, dx, dy, dz = _direction(i, width, R, ray_u, ray_v)
        k = min(prim[i], n_tri)
        z0 = _exact(t, prim, n_tri, i)
        exact[i] = z0
        px, py, pz = origin[0] + dx * z0, origin[1] + dy * z0, origin[2] + dz * z0
        nx, ny, nz = _facing(normals, i, dx, dy, dz)
        # the pixel's footprint: z / f on a surface facing the camera, stretched by the incidence
        # along one axis (the geometric mean of the two axes: blur neither too much nor too little)
        cos_inc = abs(nx * dx + ny * dy + nz * dz) / np.sqrt(dx * dx + dy * dy + dz * dz)
        footprint = z0 * inv_f / np.sqrt(max(cos_inc, 0.05))
        lod = np.log2(max(footprint * fine_scale, 1e-6))
        a0, a1, a2, water = _albedo(k, px, py, pz, nz, lod, materials, colours, fine, coarse, specks,
                                    tile_side, mip_levels, fine_scale, coarse_scale, fine_contrast,
                                    coarse_contrast, speck_contrast, wet, water_rgb, moss_rgb)
        label = tri_labels[k]
        if label == PLANT and has_layout:
            label = ground_class(px, py, frame, rows_y, edges, mean, dev, window)
        labels[i] = label
        # colour: sky light from above plus the (shadowed) sun, exposure, vignetting, sensor noise
        if z0 > 0:
            lit = 0.0
            if sun_weight > 0 and not shadowed[i]:
                lit = max(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0)
            gain = light[AMBIENT] + light[SKY_WEIGHT] * (0.5 + 0.5 * nz) + sun_weight * lit
        else:
            gain = 1.0
        if water:
            gain += 0.1  # sky reflected in standing water
        gain *= light[EXPOSURE] * vignette[i]
        noise = colour_noise[colour_offset + i]
        rgb[i, 0] = np.uint8(min(max(a0 * gain + noise[0], 0.0), 1.0) * 255 + 0.5)
        rgb[i, 1] = np.uint8(min(max(a1 * gain + noise[1], 0.0), 1.0) * 255 + 0.5)
        rgb[i, 2] = np.uint8(min(max(a2 * gain + noise[2], 0.0), 1.0) * 255 + 0.5)
        # depth: the neighbours' exact depth straight from the hit buffers (the image edge: none)
        zl = _exact(t, prim, n_tri, i - 1) if c > 0 else z0
        zr = _exact(t, prim, n_tri, i + 1) if c < width - 1 else z0
        zu = _exact(t, prim, n_tri, i - width) if r > 0 else z0
        zd = _exact(t, prim, n_tri, i + width) if r < height - 1 else z0
        e = mix[0] * depth_noise[depth_offset + i] + mix[1] * smooth[sy + r, sx + c]
        depth[i] = sensor_z(z0, zl, zr, zu, zd, _luminance(a0, a1, a2), water, e, dropout[oy + r, ox + c],
                            sensor, use_noise)


@njit(parallel=True, cache=True, fastmath=True)
def depth_kernel(exact, albedo, water, width, depth_noise, depth_offset, smooth, sy, sx,  # noqa: ANN001, ANN201
                 dropout, oy, ox, mix, sensor, use_noise, out):
    """The sensor model of ``frame_kernel`` on given exact depth, albedo and water images."""
    height = exact.shape[0] // width
    for i in prange(exact.shape[0]):
        r = i // width
        c = i - r * width
        z0 = exact[i]
        zl = exact[i - 1] if c > 0 else z0
        zr = exact[i + 1] if c < width - 1 else z0
        zu = exact[i - width] if r > 0 else z0
        zd = exact[i + width] if r < height - 1 else z0
        e = mix[0] * depth_noise[depth_offset + i] + mix[1] * smooth[sy + r, sx + c]
        out[i] = sensor_z(z0, zl, zr, zu, zd, _luminance(albedo[i, 0], albedo[i, 1], albedo[i, 2]), water[i],
                          e, dropout[oy + r, ox + c], sensor, use_noise)


@njit(parallel=True, cache=True, fastmath=True)
def lit_kernel(R, ray_u, ray_v, t, prim, normals, n_tri, sun, lit):  # noqa: ANN001, ANN201
    """Pixels whose hit faces the sun (they need a shadow ray)."""
    width = ray_u.shape[0]
    for i in prange(t.shape[0]):
        _, _, dx, dy, dz = _direction(i, width, R, ray_u, ray_v)
        nx, ny, nz = _facing(normals, i, dx, dy, dz)
        lit[i] = prim[i] < n_tri and nx * sun[0] + ny * sun[1] + nz * sun[2] > 0


@njit(parallel=True, cache=True, fastmath=True)
def shadow_rays_kernel(origin, R, ray_u, ray_v, t, normals, sun, pixels, rays):  # noqa: ANN001, ANN201
    """Rays towards the sun from 1 cm above the hit points of ``pixels``."""
    width = ray_u.shape[0]
    for q in prange(pixels.shape[0]):
        i = pixels[q]
        _, _, dx, dy, dz = _direction(i, width, R, ray_u, ray_v)
        nx, ny, nz = _facing(normals, i, dx, dy, dz)
        rays[q, 0] = origin[0] + dx * t[i] + 0.01 * nx
        rays[q, 1] = origin[1] + dy * t[i] + 0.01 * ny
        rays[q, 2] = origin[2] + dz * t[i] + 0.01 * nz
        rays[q, 3], rays[q, 4], rays[q, 5] = sun[0], sun[1], sun[2]
