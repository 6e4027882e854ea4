"""Heading levelling (align.level_headings): each stretch of keyframes turned about its cameras so
that the beds it sees run along the map's bed axis; a known turn undone, limits, and the switch."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.classes import GREENHOUSE
from mapping.cloud import CloudChunk, SemanticCloud
from mapping.config import AlignConfig, InferRGBDConfig
from mapping.ground import bed_direction, yaw_matrix
from mapping.pipeline import level_headings, stretch_headings

BED, FURROW, PATH = (GREENHOUSE.id(n) for n in ("planting_bed", "furrow", "paved_path"))
KEYFRAMES = 100


def _ground(camera: np.ndarray, spacing: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Ground points within 4 m of a camera: the paved path below y = 1.5 m, beds 1 m wide along y
    beyond it, 0.5 m furrows between them (one every 1.5 m of x)."""
    x, y = np.meshgrid(np.arange(-4, 4, spacing), np.arange(-4, 4, spacing))
    x, y = x.ravel() + camera[0], y.ravel() + camera[1]
    keep = (np.hypot(x - camera[0], y - camera[1]) < 4.0) & (y > -1.0)
    x, y = x[keep], y[keep]
    classes = np.where(y < 1.5, PATH, np.where(np.mod(x, 1.5) < 1.0, BED, FURROW))
    return np.column_stack([x, y, np.zeros_like(x)]).astype(np.float32), classes


def _cloud(
    turned: range, turn_deg: float, bare: range = range(0)
) -> tuple[SemanticCloud, dict[int, np.ndarray]]:
    """A drive along x at y = 0.5 m, a keyframe every 0.2 m; the keyframes in ``turned`` see their
    ground turned by ``turn_deg`` about their camera (a heading error of their poses), those in
    ``bare`` see only paved path."""
    chunks, cameras = [], {}
    for k in range(KEYFRAMES):
        camera = np.array([0.2 * k, 0.5, 1.2])
        points, classes = _ground(camera)
        if k in bare:
            classes[:] = PATH
        if k in turned:
            R = yaw_matrix(np.radians(turn_deg))[:2, :2].astype(np.float32)
            centre = camera[:2].astype(np.float32)
            points[:, :2] = (points[:, :2] - centre) @ R.T + centre
        scores = np.eye(len(GREENHOUSE), dtype=np.float32)[classes]
        chunks.append(CloudChunk(points, np.zeros((len(points), 3), np.uint8), scores, keyframe=k))
        cameras[k] = camera
    return SemanticCloud(chunks), cameras


def _cfg(**align) -> InferRGBDConfig:
    cfg = InferRGBDConfig()
    return replace(cfg, align=replace(cfg.align, heading_keyframes=20, **align))


def _turn_of(chunk: CloudChunk) -> float:
    """The chunk's bed direction in degrees (0: along the axes)."""
    return np.degrees(bed_direction(chunk.points[:, :2], chunk.scores.argmax(axis=1), GREENHOUSE))


def test_bed_direction_reads_a_known_turn() -> None:
    points, classes = _ground(np.array([3.0, 0.5, 1.2]))
    assert abs(np.degrees(bed_direction(points[:, :2], classes, GREENHOUSE))) < 0.05
    turned = points[:, :2] @ yaw_matrix(np.radians(1.5))[:2, :2].T
    assert np.degrees(bed_direction(turned, classes, GREENHOUSE)) == pytest.approx(1.5, abs=0.1)
    assert bed_direction(points[:, :2], np.full(len(points), PATH), GREENHOUSE) is None  # no beds


def test_a_turned_stretch_is_turned_back_less_the_deadband() -> None:
    cloud, cameras = _cloud(range(40, 60), 1.0)
    keyframes, degrees, _ = stretch_headings(cloud, cameras, GREENHOUSE, _cfg())
    assert degrees[np.argmin(np.abs(keyframes - 49.5))] == pytest.approx(1.0, abs=0.1)  # the turned stretch
    assert abs(degrees[0]) < 0.05 and abs(degrees[-1]) < 0.05  # the straight ones
    info = level_headings(cloud, cameras, GREENHOUSE, _cfg())
    middle = next(c for c in cloud.chunks if c.keyframe == 50)
    assert _turn_of(middle) == pytest.approx(0.2, abs=0.1)  # 1 deg less 0.8 deg turned back
    assert 0.6 < info["largest_turn_deg"] <= 0.8 and info["keyframes_turned"] < KEYFRAMES
    first = next(c for c in cloud.chunks if c.keyframe == 0)
    untouched = _cloud(range(0), 0.0)[0].chunks[0].points
    np.testing.assert_array_equal(first.points, untouched)  # its stretch is within the deadband


def test_the_reference_is_the_drive_not_the_map_axis() -> None:
    cloud, cameras = _cloud(range(KEYFRAMES), 1.0)  # every keyframe 1 deg off: a turn of the whole map
    keyframes, degrees, _ = stretch_headings(cloud, cameras, GREENHOUSE, _cfg())
    assert len(keyframes) >= 9 and np.abs(degrees).max() < 0.05
    assert level_headings(cloud, cameras, GREENHOUSE, _cfg())["keyframes_turned"] == 0


def test_keyframes_whose_stretches_saw_no_beds_keep_their_heading() -> None:
    cloud, cameras = _cloud(range(70, 90), 1.0, bare=range(0, 40))
    before = {c.keyframe: c.points.copy() for c in cloud.chunks}
    level_headings(cloud, cameras, GREENHOUSE, _cfg())
    moved = {c.keyframe for c in cloud.chunks if not np.array_equal(before[c.keyframe], c.points)}
    assert moved and min(moved) >= 30  # keyframes 0-29: no stretch of theirs saw enough beds
    assert set(range(75, 85)) <= moved


def test_stretches_turned_beyond_the_limit_are_left_out() -> None:
    cloud, cameras = _cloud(range(40, 60), 3.0)
    keyframes, degrees, _ = stretch_headings(cloud, cameras, GREENHOUSE, _cfg())
    assert 49.5 not in keyframes and np.abs(degrees).max() <= 2.0  # 3 deg: not a pose error it mends
    assert 39.5 in keyframes  # half of it turned: 1.4 deg
    before = [c.points.copy() for c in cloud.chunks]
    info = level_headings(cloud, cameras, GREENHOUSE, _cfg(heading_deadband_deg=5.0))
    assert info["keyframes_turned"] == 0
    assert all(np.array_equal(a, c.points) for a, c in zip(before, cloud.chunks))


@pytest.mark.parametrize("key, value", [("heading_keyframes", 1), ("heading_deadband_deg", -0.1),
                                        ("heading_max_deg", 0.0)])
def test_heading_settings_are_validated(key: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"align.{key}"):
        AlignConfig(**{key: value})
