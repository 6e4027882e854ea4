"""Ray-cast rendering of colour, D455-like depth and labels with Open3D's RaycastingScene.

One ray per pixel; everything after the cast is vectorised NumPy on the hit arrays:
albedo from the hit triangle's colour and procedural textures, lighting per condition
(overcast sky light, direct sun with cast shadows and overexposure, wet soil with standing
water and moss), and the depth sensor model of ``DepthConfig``. Labels are the class of the
triangle each ray hits; plant pixels take the class of the ground under the hit point.
"""

from __future__ import annotations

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
from datasets.synthetic.textures import fractal_noise, uniform_field

_FINE = 512  # texels of the fine texture (4 mm each: 2.05 m tile)
_COARSE = 256  # texels of the coarse texture (10 cm each: 25.6 m tile)
_SKY_RGB = (0.88, 0.9, 0.92)
_WATER_RGB = np.array([0.30, 0.32, 0.33], np.float32)
_MOSS_RGB = np.array([0.26, 0.34, 0.15], np.float32)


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


def _sample(texture: np.ndarray, u: np.ndarray, v: np.ndarray, texels_per_m: float) -> np.ndarray:
    """Nearest-texel lookup of a square power-of-two tileable texture at metric coordinates."""
    mask = texture.shape[0] - 1
    return texture[(v * texels_per_m).astype(np.int32) & mask, (u * texels_per_m).astype(np.int32) & mask]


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
        self.fine = fractal_noise(rng, _FINE, 1.0, 2.0)
        self.coarse = fractal_noise(rng, _COARSE, 1.4)
        h, w = camera.height, camera.width
        K = intrinsics(camera)
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        # z = 1 in the camera frame, so the hit distance t is the depth z itself; a pixel's
        # direction in the world is ray_u * R[:, 0] + ray_v * R[:, 1] + R[:, 2]
        self.ray_u = ((np.arange(w) - K.cx) / K.fx).astype(np.float32)
        self.ray_v = ((np.arange(h) - K.cy) / K.fy).astype(np.float32)
        self._rays = np.empty((h, w, 6), np.float32)  # reused ray buffer (origin, direction)
        r2 = ((u - K.cx) / (w / 2)) ** 2 + ((v - K.cy) / (h / 2)) ** 2
        self.vignette = (1 - 0.12 * r2).reshape(-1, 1).astype(np.float32)
        # noise banks, cropped at a random offset per frame (drawing fresh noise costs more)
        self.colour_noise = rng.standard_normal((2 * h * w, 3)).astype(np.float32) * camera.sensor_noise / 255
        self.depth_noise = rng.standard_normal(2 * h * w).astype(np.float32)
        self.dropout = uniform_field(rng, (2 * h, 2 * w), 1.2)
        elevation, azimuth = np.radians(rng.uniform(40, 65)), rng.uniform(0, 2 * np.pi)
        self.sun = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                             np.sin(elevation)], np.float32)

    # ------------------------------------------------------------------ casting
    def cast(self, camera_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rays of a pose: ``(origins (3,), directions (N, 3), depth t (N,), triangle (N,), normals)``."""
        R = np.asarray(camera_to_world, np.float32)[:3, :3]
        origin = np.asarray(camera_to_world, np.float32)[:3, 3]
        rays = self._rays
        rays[:, :, :3] = origin
        for k in range(3):
            rays[:, :, 3 + k] = self.ray_u[None, :] * R[k, 0] + (self.ray_v[:, None] * R[k, 1] + R[k, 2])
        dirs = rays.reshape(-1, 6)[:, 3:]
        hit = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t = hit["t_hit"].numpy().reshape(-1)
        tri = np.minimum(hit["primitive_ids"].numpy().reshape(-1), self.n_triangles).astype(np.int64)
        return origin, dirs, t, tri, hit["primitive_normals"].numpy().reshape(-1, 3)

    def render(self, camera_to_world: np.ndarray,
               noise_seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(rgb uint8 HxWx3, depth_m float32 HxW with 0 = no reading, labels uint8 HxW,
        exact depth float32 HxW)``; the exact depth is the true z of every hit (0 = no hit)."""
        h, w = self.camera.height, self.camera.width
        rng = np.random.default_rng(noise_seed)
        origin, dirs, t, tri, normals = self.cast(camera_to_world)
        hit = tri < self.n_triangles
        t = np.where(hit, t, 0.0).astype(np.float32)
        points = origin + dirs * t[:, None]
        labels = self.labels[tri]
        plant = labels == PLANT
        if plant.any():
            if self.layout is None:
                raise ValueError("a mesh with plants needs the layout to label the ground under them")
            labels[plant] = self.layout.class_at(points[plant, 0], points[plant, 1])
        material = self.materials[tri]
        # normals facing the camera (triangle winding is not consistent across parts)
        facing = normals[:, 0] * dirs[:, 0] + normals[:, 1] * dirs[:, 1] + normals[:, 2] * dirs[:, 2]
        normals *= np.where(facing > 0, -1.0, 1.0).astype(np.float32)[:, None]
        albedo, water = self._albedo(points, normals, material, tri)
        rgb = self._shade(albedo, points, normals, water, hit, rng)
        depth = self._depth(t, albedo, water, hit, rng)
        return rgb.reshape(h, w, 3), depth.reshape(h, w), labels.reshape(h, w), t.reshape(h, w)

    # ------------------------------------------------------------------ appearance
    def _albedo(self, points: np.ndarray, normals: np.ndarray, material: np.ndarray, tri: np.ndarray,
                ) -> tuple[np.ndarray, np.ndarray]:
        """Base colour times texture, and the mask of standing water (wet condition only).

        Bed and furrow soil share one colour and texture: only geometry and context tell them
        apart (and, when wet, the water and moss that collect in furrows).
        """
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        flat = np.abs(normals[:, 2]) > 0.6
        u = np.where(flat, x, x + y)
        v = np.where(flat, y, z)
        fine = _sample(self.fine, u, v, 250.0)
        coarse = _sample(self.coarse, u, v, 10.0)
        factor = (1 + _FINE_CONTRAST[material] * (fine - 0.5)) * (
            1 + _COARSE_CONTRAST[material] * (coarse - 0.5))
        albedo = self.colours[tri] * factor[:, None]
        water = np.zeros(len(material), bool)
        if self.condition == "wet":
            low, top = material == SOIL_LOW, material == SOIL_TOP
            wetness = np.clip(coarse * 1.6 - 0.3, 0, 1)
            dark = np.where(low, 0.15 + 0.5 * wetness, np.where(top, 0.3 * np.clip(wetness - 0.4, 0, 1), 0))
            albedo *= (1 - dark)[:, None]
            water = low & (coarse > 0.66)
            moss = low & (coarse > 0.5) & ~water & (fine > 0.55)
            albedo[water] = _WATER_RGB * (0.8 + 0.4 * fine[water, None])
            albedo[moss] = _MOSS_RGB * factor[moss, None]
        return albedo, water

    def _shade(self, albedo: np.ndarray, points: np.ndarray, normals: np.ndarray, water: np.ndarray,
               hit: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Lighting, exposure, vignetting and sensor noise; uint8 (N, 3)."""
        sky = 0.5 + 0.5 * normals[:, 2]
        if self.condition == "sunny":
            lambert = np.clip(normals @ self.sun, 0, None)
            lit = hit & (lambert > 0)
            if lit.any():
                rays = np.empty((int(lit.sum()), 6), np.float32)
                rays[:, :3] = points[lit] + 0.01 * normals[lit]
                rays[:, 3:] = self.sun
                shadowed = self.scene.test_occlusions(o3d.core.Tensor(rays)).numpy()
                lambert[np.flatnonzero(lit)[shadowed]] = 0
            light = 0.3 + 0.3 * sky + 1.0 * lambert
            exposure = rng.uniform(1.3, 1.6)  # the auto-exposure of a shaded view burns sunlit soil
        else:
            light = 0.45 + 0.55 * sky
            exposure = rng.uniform(0.9, 1.1)
        light = np.where(hit, light, 1.0).astype(np.float32)
        light[water] += 0.1  # sky reflected in standing water
        n = len(albedo)
        offset = rng.integers(0, n)
        colour = albedo * (light * exposure)[:, None] * self.vignette + self.colour_noise[offset:offset + n]
        return (np.clip(colour, 0, 1) * 255 + 0.5).astype(np.uint8)

    def _depth(self, t: np.ndarray, albedo: np.ndarray, water: np.ndarray, hit: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
        """D455 model: noise std growing with z^2, range limits, holes at edges, dark and wet spots."""
        d, (h, w), n = self.depth, (self.camera.height, self.camera.width), len(t)
        z = t.copy()
        if d.noise:
            offset = rng.integers(0, n)
            z += self.depth_noise[offset:offset + n] * d.error_std(t)
        valid = hit & (z >= d.min_range) & (z <= d.max_range)
        if not d.noise:
            return np.where(valid, z, 0).astype(np.float32)
        img = t.reshape(h, w)
        jump = np.zeros((h, w), bool)
        rel_x = np.abs(np.diff(img, axis=1)) > d.edge_threshold * np.minimum(img[:, 1:], img[:, :-1])
        rel_y = np.abs(np.diff(img, axis=0)) > d.edge_threshold * np.minimum(img[1:], img[:-1])
        jump[:, 1:] |= rel_x
        jump[:, :-1] |= rel_x
        jump[1:] |= rel_y
        jump[:-1] |= rel_y
        lum = albedo @ np.array([0.299, 0.587, 0.114], np.float32)
        p = np.maximum(jump.ravel() * d.edge_dropout,
                       d.dark_dropout * np.clip((d.dark_level - lum) / d.dark_level, 0, 1))
        p = np.maximum(p, water * d.water_dropout)
        oy, ox = rng.integers(0, h), rng.integers(0, w)
        holes = self.dropout[oy:oy + h, ox:ox + w].ravel() < p
        return np.where(valid & ~holes, z, 0).astype(np.float32)
