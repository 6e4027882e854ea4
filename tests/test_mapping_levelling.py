"""Keyframe levelling (align.level_keyframes): each keyframe's own paved path laid onto the drive's
median path plane; known planes, limits, and the batch map moving only the tilted keyframe."""

from __future__ import annotations

import numpy as np
import pytest

from core.classes import GREENHOUSE
from mapping.cloud import CloudChunk, SemanticCloud
from mapping.config import InferRGBDConfig
from mapping.ground import LEVEL_MIN_POINTS, level_transform, path_plane
from mapping.pipeline import Timer, Trajectory, level_keyframe, map_cloud, reference_path_plane
from mapping.semantics import LabelSource

PATH = GREENHOUSE.id("paved_path")


def _patch(camera, a: float, b: float, d: float, n: int = 2000, seed: int = 0) -> np.ndarray:
    """``n`` points of the plane z = a dx + b dy + d within 3 m of the camera, 2 mm noise, and a
    tenth of them 0.1 m above it (a kerb's top, labelled path)."""
    rng = np.random.default_rng(seed)
    dx, dy = rng.uniform(-3, 3, n), rng.uniform(-2, 2, n)
    z = a * dx + b * dy + d + rng.normal(0, 0.002, n)
    z[: n // 10] += 0.1
    return np.column_stack([camera[0] + dx, camera[1] + dy, z])


def test_path_plane_recovers_a_known_plane_past_outliers() -> None:
    camera = np.array([2.0, 1.0, 1.2])
    points = _patch(camera, 0.01, -0.005, 0.02)
    plane = path_plane(points, np.ones(len(points), bool), camera, radius=4.0)
    np.testing.assert_allclose(plane, [0.01, -0.005, 0.02], atol=5e-4)
    assert path_plane(points, np.arange(len(points)) < LEVEL_MIN_POINTS - 1, camera, 4.0) is None
    assert path_plane(points, np.ones(len(points), bool), camera, radius=0.1) is None  # too few near


def test_level_transform_lays_the_plane_onto_the_reference() -> None:
    camera = np.array([2.0, 1.0, 1.2])
    points = _patch(camera, 0.01, -0.005, 0.02)[200:]  # without the kerb
    reference = np.array([0.0, 0.002, -0.001])
    C = level_transform(np.array([0.01, -0.005, 0.02]), reference, camera, 2.0, 0.1)
    moved = points @ C[:3, :3].T + C[:3, 3]
    dx, dy = moved[:, 0] - camera[0], moved[:, 1] - camera[1]
    on_reference = reference[0] * dx + reference[1] * dy + reference[2]
    assert np.abs(moved[:, 2] - on_reference).max() < 0.01  # the 2 mm noise, nothing more
    assert np.abs(np.mean(moved[:, 2] - on_reference)) < 5e-4
    # the point of the plane under the camera lands on the reference under the camera
    pivot = C[:3, :3] @ [camera[0], camera[1], 0.02] + C[:3, 3]
    np.testing.assert_allclose(pivot, [camera[0], camera[1], -0.001], atol=1e-9)
    # a ramp (3 deg against the reference) or a 0.2 m step is not mended
    assert level_transform(np.array([0.05, 0.0, 0.0]), reference, camera, 2.0, 0.1) is None
    assert level_transform(np.array([0.0, 0.002, 0.2]), reference, camera, 2.0, 0.1) is None


def _keyframe(k: int, tilt_deg: float = 0.0) -> tuple[CloudChunk, np.ndarray]:
    """Keyframe ``k``: a camera 1.2 m above x = k, its flat path patch, tilted ``tilt_deg`` about
    the line under the camera along x (a roll error of its pose) and lifted 1 cm when tilted."""
    camera = np.array([float(k), 0.0, 1.2])
    points = _patch(camera, 0.0, 0.0, 0.0, seed=k)[200:]
    if tilt_deg:
        points = points.copy()
        t = np.radians(tilt_deg)
        y, z = points[:, 1].copy(), points[:, 2].copy()
        points[:, 1], points[:, 2] = np.cos(t) * y - np.sin(t) * z, np.sin(t) * y + np.cos(t) * z + 0.01
    scores = np.zeros((len(points), len(GREENHOUSE)), np.float32)
    scores[:, PATH] = 1.0
    chunk = CloudChunk(points.astype(np.float32), np.zeros((len(points), 3), np.uint8), scores, keyframe=k)
    pose = np.eye(4)
    pose[:3, 3] = camera
    return chunk, pose


def test_the_batch_map_levels_the_tilted_keyframe_onto_the_others() -> None:
    keyframes = [_keyframe(k, tilt_deg=1.0 if k == 2 else 0.0) for k in range(5)]
    cloud = SemanticCloud([c for c, _ in keyframes])
    traj = Trajectory(list(range(5)), [0.1 * k for k in range(5)], [p for _, p in keyframes], list(range(5)))
    reference, tilt = reference_path_plane(cloud, traj, np.eye(4), GREENHOUSE, 4.0, 0.75)
    np.testing.assert_allclose(reference, [0.0, 0.0, 0.0], atol=1e-3)  # the median: the flat ones
    assert tilt < 0.05
    info = {"yaw_rad": None, "path_plane": reference}
    cfg = InferRGBDConfig()
    cfg.raster.geometry = False
    moved, *_ = map_cloud(cloud, traj, np.eye(4), info, source=LabelSource(), cfg=cfg, timer=Timer())
    assert info["keyframes_levelled"] == 5
    tilted = moved.chunks[2].points
    assert np.abs(np.median(tilted[:, 2])) < 1e-3 and np.percentile(np.abs(tilted[:, 2]), 99) < 0.008
    assert np.abs(cloud.chunks[2].points[:, 2]).max() > 0.04  # the input, 4.5 cm off at 2 m, is kept
    cfg.align.level_keyframes = False
    off = {"yaw_rad": None, "path_plane": reference}
    kept, *_ = map_cloud(cloud, traj, np.eye(4), off, source=LabelSource(), cfg=cfg, timer=Timer())
    assert off["keyframes_levelled"] == 0
    np.testing.assert_array_equal(kept.chunks[2].points, cloud.chunks[2].points)


def test_a_drive_whose_path_tilts_too_much_is_levelled_onto_the_ground(caplog) -> None:
    """Every keyframe rolled 1 deg and lifted 1 cm: the median plane is z = tan(1 deg) y + 0.01.
    Within a 2 deg bound it is the reference; beyond a 0.75 deg bound it is a pose error, and the
    reference is the ground's orientation at the median's height."""
    keyframes = [_keyframe(k, tilt_deg=1.0) for k in range(5)]
    cloud = SemanticCloud([c for c, _ in keyframes])
    traj = Trajectory(list(range(5)), [0.1 * k for k in range(5)], [p for _, p in keyframes], list(range(5)))
    tilted, tilt = reference_path_plane(cloud, traj, np.eye(4), GREENHOUSE, 4.0, 2.0)
    np.testing.assert_allclose(tilted, [0.0, np.tan(np.radians(1.0)), 0.01], atol=1e-3)
    assert tilt == pytest.approx(1.0, abs=0.05)
    flat, same = reference_path_plane(cloud, traj, np.eye(4), GREENHOUSE, 4.0, 0.75)
    assert flat[:2] == [0.0, 0.0] and flat[2] == pytest.approx(tilted[2]) and same == tilt
    assert "tilts 1.00 deg against the map's ground" in caplog.text


def test_no_paved_path_nothing_to_level() -> None:
    chunk, pose = _keyframe(0, tilt_deg=1.0)
    chunk.scores[:] = 0.0
    chunk.scores[:, GREENHOUSE.id("planting_bed")] = 1.0
    before = chunk.points.copy()
    assert level_keyframe(chunk, pose[:3, 3], [0.0, 0.0, 0.0], PATH, InferRGBDConfig()) is None
    assert level_keyframe(chunk, pose[:3, 3], [0.0, 0.0, 0.0], None, InferRGBDConfig()) is None
    np.testing.assert_array_equal(chunk.points, before)


@pytest.mark.parametrize(
    "key", ["level_radius", "level_max_tilt_deg", "level_max_offset_m", "level_max_path_tilt_deg"]
)
def test_levelling_limits_must_be_positive(key: str) -> None:
    from core.config import ConfigError, to_typed

    with pytest.raises(ConfigError, match=f"align.{key}"):
        to_typed({"align": {key: 0.0}}, InferRGBDConfig)
