"""``build_greenhouse``: layout + meshes + renderer of one seeded greenhouse, and camera poses."""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from core.gridmap import SemanticGridMap
from core.tum import Intrinsics
from datasets.synthetic.config import CameraConfig, DepthConfig, GreenhouseConfig
from datasets.synthetic.layout import Layout, build_layout
from datasets.synthetic.mesh import SOIL_TOP, Mesh, greenhouse_palette, ground_mesh, on_floor, structure_mesh
from datasets.synthetic.plants import plant_mesh
from datasets.synthetic.render import Renderer, intrinsics


@dataclass
class Greenhouse:
    """One generated greenhouse: true geometry, true raster, scene description and a renderer."""

    cfg: GreenhouseConfig
    layout: Layout
    mesh: Mesh
    ground: Mesh  # beds, furrows, path, kerb, walls and poles without plants
    renderer: Renderer

    @property
    def intrinsics(self) -> Intrinsics:
        return intrinsics(self.renderer.camera)

    def true_raster(self, resolution: float = 0.05) -> SemanticGridMap:
        """Top-down truth in the world frame, origin (0, 0), covering the whole hall."""
        if not resolution > 0:
            raise ValueError(f"raster resolution must be positive, got {resolution}")
        meta = {"source": "synthetic digital twin", "seed": self.cfg.seed,
                "growth_stage": self.cfg.growth_stage, "condition": self.cfg.condition}
        return SemanticGridMap(self.layout.raster(resolution), resolution, (0.0, 0.0), metadata=meta)

    def scene_dict(self) -> dict:
        """The scene.json content (docs/design.md, "Formats: scene.json")."""
        return self.layout.scene_dict()

    def robot_pose(self, x: float, y: float, yaw_deg: float, ground_z: float = 0.0, roll_deg: float = 0.0,
                   pitch_deg: float = 0.0) -> np.ndarray:
        """``camera_pose`` of the robot standing at (x, y), ``ground_z`` above the floor plane there,
        its chassis tilted with the floor (``floor_slope_deg``); on a level floor exactly ``camera_pose``."""
        return camera_pose(x, y, yaw_deg, self.renderer.camera, ground_z + self.layout.floor_z(y), roll_deg,
                           pitch_deg, self.cfg.floor_slope_deg)

    def set_condition(self, condition: str) -> None:
        """Switch the lighting/soil condition; the geometry stays as it is."""
        self.cfg.condition = condition
        self.cfg.__post_init__()
        self.renderer.condition = condition

    def render(self, camera_to_world: np.ndarray, noise_seed: int | None = None,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rgb uint8 HxWx3, depth_m float32 HxW, 0 = no reading, labels uint8 HxW)``.

        Sensor noise is seeded from the greenhouse seed and the pose unless ``noise_seed`` is
        given, so the same pose always renders the same bytes.
        """
        return self.render_with_truth(camera_to_world, noise_seed)[:3]

    def render_with_truth(self, camera_to_world: np.ndarray, noise_seed: int | None = None,
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``render`` plus the exact depth (true z of every ray's hit, 0 = no hit)."""
        T = np.asarray(camera_to_world, np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"camera_to_world must be a 4x4 matrix, got shape {T.shape}")
        if noise_seed is None:
            noise_seed = zlib.crc32(np.round(T, 9).tobytes()) ^ (self.cfg.seed * 2654435761 % 2**32)
        return self.renderer.render(T, noise_seed)


def build_greenhouse(cfg: GreenhouseConfig | None = None, camera: CameraConfig | None = None,
                     depth: DepthConfig | None = None) -> Greenhouse:
    """Generate the greenhouse of ``cfg`` (deterministic in ``cfg.seed``) ready to render."""
    cfg = cfg or GreenhouseConfig()
    camera = camera or CameraConfig()
    depth = depth or DepthConfig()
    layout = build_layout(cfg)
    palette = greenhouse_palette(np.random.default_rng([cfg.seed, 4]))
    soil = ground_mesh(layout, np.random.default_rng([cfg.seed, 2]), palette[SOIL_TOP])
    ground = on_floor(Mesh.concat([soil, structure_mesh(layout, palette)]), layout)
    plants = on_floor(plant_mesh(layout, np.random.default_rng([cfg.seed, 3, cfg.growth_stage])), layout)
    mesh = Mesh.concat([ground, plants]) if len(plants.faces) else ground
    renderer = Renderer(mesh, layout, camera, depth, cfg.condition, cfg.seed)
    return Greenhouse(cfg, layout, mesh, ground, renderer)


def camera_pose(x: float, y: float, yaw_deg: float, camera: CameraConfig, ground_z: float = 0.0,
                roll_deg: float = 0.0, pitch_deg: float = 0.0, floor_slope_deg: float = 0.0) -> np.ndarray:
    """Camera-to-world (OpenCV axes) of the mounted camera at (x, y) looking along ``yaw_deg``.

    ``yaw_deg`` 0 looks along +x (down the paved path), 90 along +y (at the beds); the camera
    sits ``camera.height_above_ground`` above ``ground_z``, tilted ``camera.tilt_deg`` down, with
    optional chassis roll and pitch wobble. ``floor_slope_deg`` tilts the chassis about the
    x axis through the ground point (x, y, ground_z), as on a floor rising along +y.
    """
    yaw = np.radians(yaw_deg)
    tilt = np.radians(camera.tilt_deg + pitch_deg)
    forward = np.array([np.cos(tilt) * np.cos(yaw), np.cos(tilt) * np.sin(yaw), -np.sin(tilt)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(forward, right)
    R = np.stack([right, down, forward], axis=1)
    if roll_deg:
        a = np.radians(roll_deg)
        R = R @ np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (x, y, ground_z + camera.height_above_ground)
    if floor_slope_deg:
        T = _floor_tilt(floor_slope_deg, (x, y, ground_z)) @ T
    return T


def _floor_tilt(slope_deg: float, pivot: tuple[float, float, float]) -> np.ndarray:
    """4x4 rotation about the x axis through ``pivot`` by ``slope_deg`` (+y rises for positive slopes)."""
    a = np.radians(slope_deg)
    A = np.eye(4)
    A[1:3, 1:3] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    A[:3, 3] = np.asarray(pivot) - A[:3, :3] @ np.asarray(pivot)
    return A
