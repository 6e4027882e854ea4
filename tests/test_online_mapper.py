"""mapping.online.OnlineMapper: the batch map from running sums, a growing grid, bounded memory,
bad keyframes skipped with the map kept."""

from __future__ import annotations

import logging
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from core.config import ConfigError, to_typed
from mapping import online
from mapping.cloud import SemanticCloud
from mapping.config import InferRGBDConfig
from mapping.geometry import backproject
from mapping.online import OnlineMapper
from mapping.pipeline import Timer, Trajectory, map_cloud, run
from mapping.readers import open_sequence
from mapping.semantics import LabelSource
from tests.test_mapping_pipeline import PATH, _config, write_floor_sequence

XS = np.arange(0.0, 2.01, 0.2)  # 11 frames 0.2 m apart: every one a keyframe


@pytest.fixture(scope="module")
def floor(tmp_path_factory):
    """The hand-made floor with 0.15 m furrows (geometry has depth to find)."""
    return write_floor_sequence(tmp_path_factory.mktemp("online") / "floor", XS, furrow_depth=0.15)


def _mapper(seq, cfg: InferRGBDConfig) -> tuple[OnlineMapper, list]:
    """A mapper fed every frame of ``seq`` on its own poses, and the frames."""
    s = open_sequence(seq)
    mapper = OnlineMapper(s.intrinsics, LabelSource(), cfg)
    frames = list(s.frames())
    for f in frames:
        assert mapper.add(f, f.pose) > 0
    return mapper, frames


@pytest.mark.parametrize("weighting", ["across_beds", "none"])
def test_infer_rgbd_online_gives_the_batch_map(tmp_path, floor, weighting) -> None:
    """online.enabled=true: the same classes, grid, class shares and map frame as the batch run
    (rho=0, no heading levelling, the frame fixed on every keyframe as the batch fixes it),
    geometry applied in both."""
    over = {"fusion.rho": 0, "raster.weighting": weighting, "output.clouds": False,
            "align.level_headings": False}
    batch = run(_config(tmp_path / "batch", floor, **over))
    live = run(
        _config(tmp_path / "online", floor, **over, **{"online.enabled": True, "online.align_distance": 10.0})
    )
    assert live.grid.metadata["online"] and live.metrics["online"]["frame_fixed_after_m"] is None
    assert batch.metrics["geometry"]["applied"] and live.metrics["geometry"]["applied"]
    assert (batch.grid.origin, batch.grid.shape) == (live.grid.origin, live.grid.shape)
    np.testing.assert_array_equal(live.grid.classes, batch.grid.classes)
    np.testing.assert_array_equal(live.map_from_input, batch.map_from_input)
    shares = [np.load(r.out_dir / "grid_map_shares.npy") for r in (batch, live)]
    np.testing.assert_array_equal(*shares)
    assert live.metrics["points_fused"] == batch.metrics["points_fused"]
    assert not (live.out_dir / "semantic_cloud.ply").exists()


@pytest.mark.parametrize("backwards", [False, True], ids=["along_x", "back_along_x"])
def test_streamed_keyframes_on_a_growing_grid_give_the_batch_map_in_that_frame(
    tmp_path, floor, monkeypatch, backwards
) -> None:
    """The frame fixed after 0.4 m (3 keyframes), the other 8 streamed into a grid that grows by
    2 cells at a time (driving back along x it grows at its origin): classes and shares equal the
    batch rasterization of the same keyframes' cloud in that same map frame."""
    monkeypatch.setattr(online, "GROW_BLOCK", 2)
    cfg = _config(tmp_path, floor, **{"fusion.rho": 0, "online.align_distance": 0.4})
    s = open_sequence(floor)
    frames = list(s.frames())
    if backwards:
        frames = [replace(f, timestamp=t) for f, t in zip(frames[::-1], sorted(f.timestamp for f in frames))]
    mapper = OnlineMapper(s.intrinsics, LabelSource(), cfg)
    cloud, f, first = SemanticCloud(), cfg.fusion, None
    for frame in frames:
        assert mapper.add(frame, frame.pose) > 0
        if first is None and mapper.fixed_after is not None:  # the grid's first cell then
            first = mapper._sums.lo.copy()
        bp = backproject(frame.depth, s.intrinsics, frame.pose, f.stride, f.min_depth, f.max_depth)
        cloud.add_frame(bp, frame.rgb, LabelSource().predict(frame), frame.index)
    assert mapper.fixed_after == pytest.approx(0.4) and mapper.keyframes == len(XS)
    assert (mapper._sums.lo[0] < first[0]) == backwards  # grown at its origin, or at the far end
    m = mapper.render()
    ids = [fr.index for fr in frames]
    traj = Trajectory(ids, [fr.timestamp for fr in frames], [fr.pose for fr in frames], ids)
    _, classes, spec, shares, geometry = map_cloud(
        cloud, traj, m.map_from_input, m.alignment, source=mapper.source, cfg=cfg, timer=Timer()
    )
    assert geometry["applied"] and m.geometry["applied"]
    assert spec == m.spec
    np.testing.assert_array_equal(m.classes, classes)
    np.testing.assert_array_equal(m.shares, shares)
    grid = mapper.grid({"sequence": "floor"})
    assert grid.metadata["sequence"] == "floor" and (grid.classes == classes).all()


def test_memory_is_flat_when_the_same_ground_is_driven_again(tmp_path, floor) -> None:
    """Five more passes over the same frames (later timestamps): the sums cover the same cells,
    so the bytes held stay the same while the points fused grow fivefold."""
    cfg = _config(tmp_path, floor, **{"online.align_distance": 0.4})
    mapper, frames = _mapper(floor, cfg)
    held, fused = mapper.nbytes, mapper.points_fused
    shape = mapper.grid().shape
    for lap in range(1, 6):
        for f in frames:
            mapper.add(replace(f, timestamp=f.timestamp + 10 * lap), f.pose)
    assert mapper.points_fused == 6 * fused and sum(mapper.skipped.values()) == 0
    assert mapper.nbytes == held and mapper.grid().shape == shape


def test_bad_keyframes_are_skipped_and_the_map_kept(tmp_path, floor, caplog) -> None:
    cfg = _config(tmp_path, floor, **{"online.align_distance": 0.4})
    mapper, frames = _mapper(floor, cfg)
    before = mapper.grid().classes.copy()
    last = frames[-1]
    jump = last.pose.copy()
    jump[0, 3] += 3.0  # 3 m in 0.1 s
    sheared = last.pose.copy()
    sheared[0, 1] = 0.5
    bad = [
        ("out_of_order", frames[4], frames[4].pose),
        ("pose_jump", replace(last, timestamp=last.timestamp + 0.1), jump),
        ("bad_pose", replace(last, timestamp=last.timestamp + 0.1), sheared),
        ("bad_size", replace(last, timestamp=last.timestamp + 0.1, depth=last.depth[:-2]), last.pose),
        ("bad_size", replace(last, timestamp=last.timestamp + 0.1, rgb=last.rgb[:, :-4]), last.pose),
    ]
    with caplog.at_level(logging.WARNING, logger="mapping.online"):
        for _, frame, pose in bad:
            assert mapper.add(frame, pose) == 0
    assert mapper.skipped == {"out_of_order": 1, "pose_jump": 1, "bad_pose": 1, "bad_size": 2, "no_points": 0}
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == len(bad) and all("\n" not in line and "skipped" in line for line in lines)
    assert "not after the last fused" in lines[0] and "online.max_speed" in lines[1]
    assert "depth image 80x58, intrinsics 80x60" in lines[3]
    np.testing.assert_array_equal(mapper.grid().classes, before)
    assert mapper.keyframes == len(XS)


def test_the_map_frame_waits_for_beds(tmp_path, floor, caplog) -> None:
    """The first five keyframes see only path (labels all path): no bed yaw at 0.4 m, so the
    frame waits and is fixed at the next try with beds in view (1.2 m); with
    online.align_max_distance reached first it is fixed without the yaw (no geometry)."""
    s = open_sequence(floor)
    frames = list(s.frames())
    frames[:5] = [replace(f, labels=np.full_like(f.labels, PATH)) for f in frames[:5]]
    for most, fixed_after in ((10.0, 1.2), (0.4, 0.4)):
        over = {"online.align_distance": 0.4, "online.align_max_distance": most}
        mapper = OnlineMapper(s.intrinsics, LabelSource(), _config(tmp_path, floor, **over))
        with caplog.at_level(logging.INFO, logger="mapping.online"):
            for f in frames:
                mapper.add(f, f.pose)
        assert mapper.fixed_after == pytest.approx(fixed_after)
        m = mapper.render()
        assert (m.alignment["yaw_rad"] is not None) == (most > 1.2)
        assert m.geometry["applied"] == (most > 1.2)
    assert "no planting beds in the first 0.4 m: the map frame waits" in caplog.text
    with pytest.raises(ConfigError, match="online.align_max_distance"):
        to_typed({"online": {"align_max_distance": 1.0}}, InferRGBDConfig)


def test_a_grid_before_the_frame_is_fixed_leaves_it_open(tmp_path, floor) -> None:
    """grid() while the first metres are still buffered aligns them for that call only."""
    cfg = _config(tmp_path, floor, **{"online.align_distance": 100.0, "online.align_max_distance": 100.0})
    mapper, _ = _mapper(floor, cfg)
    assert mapper.grid().shape == mapper.grid().shape and mapper.fixed_after is None
    empty = OnlineMapper(open_sequence(floor).intrinsics, LabelSource(), cfg)
    with pytest.raises(ValueError, match="no keyframe fused yet"):
        empty.grid()


def test_online_options_are_checked() -> None:
    with pytest.raises(ConfigError, match="online.enabled: needs raster.method=scores"):
        to_typed({"online": {"enabled": True}, "raster": {"method": "features"}}, InferRGBDConfig)
    with pytest.raises(ConfigError, match="online.enabled: needs fusion.voxel_size=0"):
        to_typed({"online": {"enabled": True}, "fusion": {"voxel_size": 0.05}}, InferRGBDConfig)
    with pytest.raises(ConfigError, match="online.max_speed"):
        to_typed({"online": {"max_speed": 0}}, InferRGBDConfig)


def test_the_robots_mapper_needs_no_torch(floor) -> None:
    """The robot runs the bundle (onnxruntime) and this class: mapping a sequence with it, map
    included, never imports torch."""
    code = (
        "import sys; from mapping.online import OnlineMapper; from mapping.readers import open_sequence; "
        "from mapping.semantics import LabelSource; "
        f"s = open_sequence({str(floor)!r}); m = OnlineMapper(s.intrinsics, LabelSource()); "
        "[m.add(f, f.pose) for f in s.frames()]; assert m.grid().classes.max() >= 0; "
        "assert 'torch' not in sys.modules, 'torch was imported'"
    )
    subprocess.run(
        [sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], check=True, timeout=300
    )
