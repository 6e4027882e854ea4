"""Ray-cast rendering of colour, D455-like depth and labels with Open3D's RaycastingScene.

One ray per pixel; everything after the cast runs in fused Numba kernels (shading.py):
albedo from the hit triangle's colour and procedural textures, lighting per condition
(overcast sky light, direct sun with cast shadows and overexposure, wet soil with standing
water and moss), and the depth sensor model of ``DepthConfig``. Labels are the class of the
triangle each ray hits; plant pixels take the class of the ground under the hit point.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import open3d as o3d

from core.tum import Intrinsics
from datasets.synthetic.config import CameraConfig, DepthConfig
from datasets.synthetic.layout import BACKGROUND, Layout
from datasets.synthetic.mesh import (
    CONCRETE,
    KERB,
    LEAF,
    MATERIALS,
    PLANT,
    SKY,
    SOIL_LOW,
    SOIL_TOP,
    STEEL,
    WALL,
    Mesh,
)
from datasets.synthetic.shading import depth_kernel, frame_kernel, lit_kernel, rays_kernel, shadow_rays_kernel
from datasets.synthetic.textures import fractal_noise, mip_pyramid, speck_field, uniform_field

_FINE = 512  # texels of the fine texture (4 mm each: 2.05 m tile)
_COARSE = 256  # texels of the coarse texture (10 cm each: 25.6 m tile)
_MIP_LEVELS = 8  # of the fine textures: down to 128 texels (0.5 m) per mean, a pixel at ~190 m
_SKY_RGB = (0.88, 0.9, 0.92)
_WATER_RGB = np.array([0.30, 0.32, 0.33], np.float32)
_MOSS_RGB = np.array([0.26, 0.34, 0.15], np.float32)
#: ``Layout.classifier`` stand-in for meshes without plants (never read)
_NO_LAYOUT = (np.zeros(7), np.zeros(2), np.zeros((2, 2)), np.zeros(2), 0.0, 0)


def intrinsics(camera: CameraConfig) -> Intrinsics:
    """Pinhole intrinsics of the colour camera; depth is rendered aligned to colour."""
    return Intrinsics(fx=camera.fx, fy=camera.fy, cx=(camera.width - 1) / 2, cy=(camera.height - 1) / 2,
                      width=camera.width, height=camera.height, depth_scale=1000.0)


def _material_table(values: dict[int, float]) -> np.ndarray:
    table = np.zeros(len(MATERIALS), np.float32)
    for k, v in values.items():
        table[k] = v
    return table


# texture contrast per material (fine grain, coarse blotches)
_FINE_CONTRAST = _material_table({SOIL_TOP: 0.55, SOIL_LOW: 0.55, CONCRETE: 0.25, KERB: 0.3, WALL: 0.08,
                                  STEEL: 0.2, LEAF: 0.25})
_COARSE_CONTRAST = _material_table({SOIL_TOP: 0.35, SOIL_LOW: 0.35, CONCRETE: 0.2, KERB: 0.1, WALL: 0.1,
                                    STEEL: 0.05, LEAF: 0.1})
# specks on the fine texture's texels (stones and clods, aggregate, dirt on the film): the corners
# a feature tracker finds on real surfaces, which the smooth grain and blotches lack
_SPECK_CONTRAST = _material_table({SOIL_TOP: 0.2, SOIL_LOW: 0.2, CONCRETE: 0.25, KERB: 0.22, WALL: 0.15,
                                   STEEL: 0.08})
_SPECK_CYCLES = 48.0  # per fine tile (2.05 m): specks of about 1-2 cm
_SPECK_COVERAGE = 0.05  # per read of the tile (two reads: shading._albedo)


class Renderer:
    """Renders one greenhouse mesh; reusable for any number of camera poses.

    ``layout`` labels plant pixels by the ground under them; it may be None for meshes
    without plants (test scenes).
    """

    def __init__(self, mesh: Mesh, layout: Layout | None, camera: CameraConfig, depth: DepthConfig,
                 condition: str, seed: int) -> None:
        self.layout, self.camera, self.depth, self.condition = layout, camera, depth, condition
        self.scene = o3d.t.geometry.RaycastingScene()
        tmesh = o3d.t.geometry.TriangleMesh()
        tmesh.vertex.positions = o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32))
        tmesh.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(mesh.faces, np.uint32))
        self.scene.add_triangles(tmesh)
        # per-triangle tables with one extra entry for rays that hit nothing
        self.labels = np.append(mesh.labels, BACKGROUND).astype(np.uint8)
        self.materials = np.append(mesh.materials, SKY).astype(np.uint8)
        self.colours = np.concatenate([mesh.colours.astype(np.float32) / 255, [_SKY_RGB]]).astype(np.float32)
        self.n_triangles = len(mesh.faces)
        rng = np.random.default_rng([seed, 7])
        self.fine = mip_pyramid(fractal_noise(rng, _FINE, 1.0, 2.0), _MIP_LEVELS)
        self.coarse = fractal_noise(rng, _COARSE, 1.4)
        # a stream of its own, so that the other textures and noise banks do not depend on it
        specks = speck_field(np.random.default_rng([seed, 8]), _FINE, _SPECK_CYCLES, _SPECK_COVERAGE)
        self.specks = mip_pyramid(specks, _MIP_LEVELS)
        h, w = camera.height, camera.width
        K = intrinsics(camera)
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        # z = 1 in the camera frame, so the hit distance t is the depth z itself; a pixel's
        # direction in the world is ray_u * R[:, 0] + ray_v * R[:, 1] + R[:, 2]
        self.ray_u = ((np.arange(w) - K.cx) / K.fx).astype(np.float32)
        self.ray_v = ((np.arange(h) - K.cy) / K.fy).astype(np.float32)
        self._rays = np.empty((h, w, 6), np.float32)  # reused ray buffer (origin, direction)
        self._rays_tensor = o3d.core.Tensor.from_numpy(self._rays)  # a view: no copy per frame
        self.threads = len(os.sched_getaffinity(0))  # Embree on every core this process may use
        self._classifier = layout.classifier if layout is not None else _NO_LAYOUT
        # the order of shading.ERROR_K ... WATER_DROPOUT
        self._sensor = np.array([depth.relative_error_at_6m / 6.0, depth.min_range, depth.max_range,
                                 depth.edge_threshold, depth.edge_dropout, depth.dark_dropout,
                                 depth.dark_level, depth.water_dropout], np.float32)
        r2 = ((u - K.cx) / (w / 2)) ** 2 + ((v - K.cy) / (h / 2)) ** 2
        self.vignette = (1 - 0.12 * r2).reshape(-1).astype(np.float32)
        # noise banks, cropped at a random offset per frame (drawing fresh noise costs more)
        self.colour_noise = rng.standard_normal((2 * h * w, 3)).astype(np.float32) * camera.sensor_noise / 255
        self.depth_noise = rng.standard_normal(2 * h * w).astype(np.float32)
        # spatially correlated part of the depth error (blobs ~1/80 of the image width), unit std
        smooth = cv2.GaussianBlur(rng.standard_normal((2 * h, 2 * w)).astype(np.float32), (0, 0), w / 160)
        self.depth_smooth = smooth / smooth.std()
        self.dropout = uniform_field(rng, (2 * h, 2 * w), 1.2)
        elevation, azimuth = np.radians(rng.uniform(40, 65)), rng.uniform(0, 2 * np.pi)
        self.sun = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                             np.sin(elevation)], np.float32)

    # ------------------------------------------------------------------ casting
    def cast(self, camera_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One ray per pixel: ``(t (N,), primitive (N,) uint32, normals (N, 3))``, Open3D's buffers.

        ``t`` is the depth z of the hit (directions have z = 1 in the camera frame), inf for a
        miss; ``primitive`` is the hit triangle, ``>= n_triangles`` for a miss.
        """
        R = np.asarray(camera_to_world, np.float32)[:3, :3]
        origin = np.asarray(camera_to_world, np.float32)[:3, 3]
        rays_kernel(origin, R, self.ray_u, self.ray_v, self._rays)
        hit = self.scene.cast_rays(self._rays_tensor, nthreads=self.threads)
        return (hit["t_hit"].numpy().reshape(-1), hit["primitive_ids"].numpy().reshape(-1),
                hit["primitive_normals"].numpy().reshape(-1, 3))

    def render(self, camera_to_world: np.ndarray,
               noise_seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(rgb uint8 HxWx3, depth_m float32 HxW with 0 = no reading, labels uint8 HxW,
        exact depth float32 HxW)``; the exact depth is the true z of every hit (0 = no hit)."""
        h, w = self.camera.height, self.camera.width
        n = h * w
        rng = np.random.default_rng(noise_seed)
        T = np.asarray(camera_to_world, np.float32)
        R, origin = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
        t, prim, normals = self.cast(camera_to_world)
        light, shadowed = self._light(R, origin, t, prim, normals, rng)
        colour_offset = rng.integers(0, n)
        noise = self._depth_draws(rng)
        exact, depth = np.empty(n, np.float32), np.empty(n, np.float32)
        labels, rgb = np.empty(n, np.uint8), np.empty((n, 3), np.uint8)
        has_layout = self.layout is not None
        frame_kernel(origin, R, self.ray_u, self.ray_v, t, prim, normals, self.n_triangles, self.labels,
                     self.materials, self.colours, self.fine, self.coarse, self.specks, _FINE, _MIP_LEVELS,
                     250.0, 10.0, _FINE_CONTRAST, _COARSE_CONTRAST, _SPECK_CONTRAST, self.condition == "wet",
                     _WATER_RGB, _MOSS_RGB, has_layout,
                     *self._classifier, light, self.sun, shadowed, self.vignette, self.colour_noise,
                     colour_offset, *noise, exact, labels, rgb, depth)
        if not has_layout and (labels == PLANT).any():
            raise ValueError("a mesh with plants needs the layout to label the ground under them")
        return rgb.reshape(h, w, 3), depth.reshape(h, w), labels.reshape(h, w), exact.reshape(h, w)

    def _light(self, R: np.ndarray, origin: np.ndarray, t: np.ndarray, prim: np.ndarray, normals: np.ndarray,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Light weights of the condition (AMBIENT, SKY_WEIGHT, SUN_WEIGHT, EXPOSURE) and, in sun,
        the pixels whose shadow ray towards the sun is blocked."""
        if self.condition != "sunny":
            light = (0.45, 0.55, 0.0, rng.uniform(0.9, 1.1))
            return np.array(light, np.float32), np.zeros(1, np.bool_)
        lit = np.empty(len(t), np.bool_)
        lit_kernel(R, self.ray_u, self.ray_v, t, prim, normals, self.n_triangles, self.sun, lit)
        pixels = np.flatnonzero(lit)
        shadowed = np.zeros(len(t), np.bool_)
        if len(pixels):
            rays = np.empty((len(pixels), 6), np.float32)
            shadow_rays_kernel(origin, R, self.ray_u, self.ray_v, t, normals, self.sun, pixels, rays)
            blocked = self.scene.test_occlusions(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
            shadowed[pixels] = blocked.numpy()
        # the auto-exposure of a partly shaded view burns the sunlit soil and concrete
        return np.array((0.25, 0.25, 0.85, rng.uniform(1.1, 1.4)), np.float32), shadowed

    def _depth_draws(self, rng: np.random.Generator) -> tuple:
        """This frame's crops of the depth noise banks and the sensor parameters (``frame_kernel``'s
        arguments from ``depth_noise`` to ``use_noise``)."""
        d, (h, w) = self.depth, (self.camera.height, self.camera.width)
        offset, oy, ox = rng.integers(0, h * w), rng.integers(0, h), rng.integers(0, w)
        sy, sx = rng.integers(0, h), rng.integers(0, w)
        c = d.correlated_fraction
        mix = np.array([np.sqrt(1 - c), np.sqrt(c)], np.float32)
        return (self.depth_noise, offset, self.depth_smooth, sy, sx, self.dropout, oy, ox, mix,
                self._sensor, d.noise)

    def sensor_depth(self, exact: np.ndarray, albedo: np.ndarray, water: np.ndarray,
                     rng: np.random.Generator) -> np.ndarray:
        """The D455 model (DepthConfig; 0 = no reading) on given images of exact depth (N,),
        albedo (N, 3) and standing water (N,), drawing its noise as ``render`` does."""
        out = np.empty(len(exact), np.float32)
        depth_kernel(np.ascontiguousarray(exact, np.float32), np.ascontiguousarray(albedo, np.float32),
                     np.ascontiguousarray(water, np.bool_), self.camera.width, *self._depth_draws(rng), out)
        return out
