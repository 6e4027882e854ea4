"""Mapping end to end on a hand-made RGB-D sequence, map measurement, configuration errors."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from core.classes import GREENHOUSE, UNKNOWN
from core.config import ConfigError, to_typed
from core.gridmap import SemanticGridMap, read_authors_csv
from core.tum import Intrinsics, write_file_list, write_trajectory
from mapping.config import InferRGBDConfig
from mapping.measure import detect_poles, map_accuracy, measure_map, truth_under_map
from mapping.pipeline import run

BG, BED, FURROW, PATH = (GREENHOUSE.id(n) for n in GREENHOUSE.names)
W, H, F = 80, 60, 50.0  # image size and focal length: a 1.6 m x 1.2 m footprint from 1 m


def pattern(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ground truth of the hand-made floor: beds 1.0 m and furrows 0.3 m along y, path at y < -0.4."""
    cls = np.where(np.mod(x, 1.3) < 1.0, BED, FURROW)
    return np.where(y < -0.4, PATH, cls)


def write_floor_sequence(folder, xs, empty=(), missing=(), furrow_depth=0.0):
    """A camera 1 m above a flat floor looking straight down, moving along x (TUM layout);
    with ``furrow_depth`` the furrow pixels read that much farther (a dip)."""
    for sub in ("rgb", "depth", "labels"):
        (folder / sub).mkdir(parents=True)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    poses, names = [], []
    for k, x0 in enumerate(xs):
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera x = world x, image down = world -y, forward = down
        T[:3, 3] = [x0, 0.0, 1.0]
        wx, wy = x0 + (u - W / 2) / F, -(v - H / 2) / F
        labels = pattern(wx, wy).astype(np.uint8)
        name = f"{k / 10:.6f}.png"
        cv2.imwrite(str(folder / "rgb" / name), GREENHOUSE.colorize(labels)[..., ::-1])
        cv2.imwrite(str(folder / "labels" / name), labels)
        # a ray that meets the furrow's bottom reads 1 + depth; one that enters the furrow but
        # meets its side wall reads half that dip (the wall's points are furrow too)
        s = 1.0 + furrow_depth
        bottom = pattern(x0 + (u - W / 2) / F * s, -(v - H / 2) / F * s) == FURROW
        dip = np.where(bottom, furrow_depth, np.where(labels == FURROW, furrow_depth / 2, 0.0))
        depth = np.zeros((H, W), np.uint16) if k in empty else (1000 * (1 + dip)).astype(np.uint16)
        if k not in missing:
            cv2.imwrite(str(folder / "depth" / name), depth)
        poses.append(T)
        names.append(name)
    stamps = np.arange(len(xs)) / 10
    write_file_list(folder / "rgb.txt", stamps, [f"rgb/{n}" for n in names], "colour")
    write_file_list(folder / "depth.txt", stamps, [f"depth/{n}" for n in names], "depth")
    write_trajectory(folder / "groundtruth.txt", stamps, np.stack(poses))
    Intrinsics(F, F, W / 2, H / 2, W, H).save(folder / "intrinsics.json")
    return folder


def _config(tmp_path, seq, **overrides) -> InferRGBDConfig:
    cfg = {
        "input": {"sequence": str(seq)},
        "semantics": {"source": "labels"},
        "output": {"dir": str(tmp_path / "out")},
        "fusion": {"rho": 2},
    }
    for key, value in overrides.items():
        group, name = key.split(".")
        cfg.setdefault(group, {})[name] = value
    return to_typed(cfg, InferRGBDConfig)


def _accuracy_vs_pattern(grid: SemanticGridMap) -> float:
    T = np.linalg.inv(np.asarray(grid.metadata["map_from_input"]))
    iy, ix = np.nonzero(grid.classes != UNKNOWN)
    x, y = grid.cell_to_world(iy, ix)
    w = T @ np.stack([x, y, np.zeros_like(x), np.ones_like(x)])
    return float((pattern(w[0], w[1]) == grid.classes[iy, ix]).mean())


def test_floor_sequence_end_to_end(tmp_path, caplog) -> None:
    seq = write_floor_sequence(tmp_path / "floor", np.arange(0.0, 2.01, 0.2), empty=(3,), missing=(5,))
    with caplog.at_level(logging.WARNING):
        result = run(_config(tmp_path, seq))
    assert "depth image is empty" in caplog.text and "is missing or unreadable" in caplog.text
    assert result.metrics["skipped"]["empty_depth"] == 1
    assert result.metrics["keyframes"] == 9  # 11 frames, one empty, one without depth
    assert _accuracy_vs_pattern(result.grid) > 0.97
    np.testing.assert_allclose(
        result.map_from_input[:3, :3], np.eye(3), atol=1e-3
    )  # already level, beds on y
    out = result.out_dir
    for name in (
        "grid_map.yaml",
        "grid_map.png",
        "grid_map.npy",
        "grid_map.csv",
        "map.png",
        "semantic_cloud.ply",
        "rgb_cloud.ply",
        "poses.txt",
        "keyframes.txt",
        "timings.json",
        "metrics.json",
        "alignment.json",
    ):
        assert (out / name).is_file(), name
    loaded = SemanticGridMap.load(out / "grid_map.yaml")
    np.testing.assert_array_equal(loaded.classes, result.grid.classes)
    csv = read_authors_csv(out / "grid_map.csv")
    assert (csv.classes != UNKNOWN).sum() == (loaded.classes != UNKNOWN).sum()


def test_the_three_rasterizations_agree_on_labels(tmp_path) -> None:
    seq = write_floor_sequence(tmp_path / "floor", np.arange(0.0, 0.81, 0.2))

    def grid(method: str, weighting: str) -> np.ndarray:
        over = {"raster.method": method, "raster.weighting": weighting, "output.clouds": False}
        over["raster.geometry"] = False  # majority has no posterior for it to correct
        return run(_config(tmp_path / method / weighting, seq, **over)).grid.classes

    plain = [grid(m, "none") for m in ("scores", "features", "majority")]
    np.testing.assert_array_equal(plain[0], plain[1])
    np.testing.assert_array_equal(plain[0], plain[2])
    np.testing.assert_array_equal(grid("scores", "across_beds"), grid("features", "across_beds"))


def test_geometry_is_recorded_and_leaves_true_labels_as_they_are(tmp_path) -> None:
    """On true labels the ground's shape has little to correct: flat floor or 0.15 m furrows, the
    map is as accurate as without geometry (only cells split between classes may change); the
    furrows' depth is found; majority skips it."""
    for depth in (0.0, 0.15):
        seq = write_floor_sequence(tmp_path / f"floor{depth}", np.arange(0.0, 1.61, 0.2), furrow_depth=depth)
        on = run(_config(tmp_path / f"on{depth}", seq, **{"output.clouds": False}))
        off = run(
            _config(tmp_path / f"off{depth}", seq, **{"output.clouds": False, "raster.geometry": False})
        )
        assert on.metrics["geometry"]["applied"] and on.grid.metadata["raster_geometry"]
        assert not off.metrics["geometry"]["applied"] and not off.grid.metadata["raster_geometry"]
        changed = on.grid.classes != off.grid.classes
        assert changed.mean() < 0.05 and (changed.any() or depth == 0.0)
        # 0.01, issue 14's map-mIoU tolerance where geometry must not mislead (8 of the floor's
        # ~800 cells): this floor's point labels are not exact at the furrow walls
        assert _accuracy_vs_pattern(on.grid) >= _accuracy_vs_pattern(off.grid) - 0.01
        assert abs(on.metrics["geometry"]["furrow_depth_m"] - depth) < 0.02
    majority = run(
        _config(tmp_path / "majority", seq, **{"output.clouds": False, "raster.method": "majority"})
    )
    assert (
        not majority.metrics["geometry"]["applied"] and "majority" in majority.metrics["geometry"]["reason"]
    )


def test_tilted_and_turned_input_is_levelled(tmp_path) -> None:
    """The same floor seen through a trajectory tilted 8 degrees and turned 30: the map still matches."""
    seq = write_floor_sequence(tmp_path / "floor", np.arange(0.0, 1.21, 0.2))
    from core.tum import read_trajectory

    t, poses = read_trajectory(seq / "groundtruth.txt")
    a, b = np.radians(8.0), np.radians(30.0)
    tilt = np.array(
        [[1, 0, 0, 0], [0, np.cos(a), -np.sin(a), 0], [0, np.sin(a), np.cos(a), 0.3], [0, 0, 0, 1]]
    )
    turn = np.array(
        [[np.cos(b), -np.sin(b), 0, 2], [np.sin(b), np.cos(b), 0, -1], [0, 0, 1, 0], [0, 0, 0, 1]]
    )
    write_trajectory(seq / "other.txt", t, turn @ tilt @ poses)
    result = run(_config(tmp_path, seq, **{"input.trajectory": str(seq / "other.txt")}))
    map_from_floor = result.map_from_input @ turn @ tilt  # should be a pure translation
    np.testing.assert_allclose(map_from_floor[2, :3], [0, 0, 1], atol=1e-4)  # tilt removed
    assert np.degrees(np.arctan2(map_from_floor[1, 0], map_from_floor[0, 0])) == pytest.approx(0, abs=0.3)
    # Back in the floor frame the classes are the pattern's, but for cells that straddle a bed edge
    # (the map grid is no longer aligned with the edges: 2 of every 26 cells).
    result.grid.metadata["map_from_input"] = map_from_floor.tolist()
    assert _accuracy_vs_pattern(result.grid) > 0.9


def test_bad_config_names_the_key() -> None:
    with pytest.raises(ConfigError, match="raster.method"):
        to_typed({"raster": {"method": "mode"}}, InferRGBDConfig)
    with pytest.raises(ConfigError, match="fusion.stride"):
        to_typed({"fusion": {"stride": 0}}, InferRGBDConfig)
    with pytest.raises(ConfigError, match="poses.odometry_max_jump_rotation"):
        to_typed({"poses": {"odometry_max_jump_rotation": 0}}, InferRGBDConfig)


def test_missing_poses_in_given_mode_is_an_error(tmp_path) -> None:
    seq = write_floor_sequence(tmp_path / "floor", [0.0, 0.2])
    (seq / "groundtruth.txt").unlink()
    with pytest.raises(ValueError, match="has no trajectory"):
        run(_config(tmp_path, seq, **{"poses.source": "given"}))



def test_the_default_input_comes_from_the_renderer_passed_in(tmp_path) -> None:
    """mapping never imports the twin: without input.sequence the default survey is whatever the
    caller's renderer gives for DEFAULT_SEQUENCE (infer_rgbd.py passes the twin's)."""
    from pathlib import Path

    from mapping.config import DEFAULT_SEQUENCE
    from mapping.pipeline import resolve_sequence

    seq = write_floor_sequence(tmp_path / "floor", [0.0, 0.2])
    asked = []
    cfg = _config(tmp_path, seq, **{"input.sequence": ""})
    opened = resolve_sequence(cfg, lambda path: (asked.append(path), seq)[1])
    assert asked == [Path(DEFAULT_SEQUENCE)] and Path(opened.path) == seq

# ------------------------------------------------------------------ measuring the map
def greenhouse_map() -> tuple[SemanticGridMap, dict]:
    """Path 2.0 m (40 cells), then beds 1.1 m / furrows 0.3 m along y, poles 2x2 cells in furrows."""
    res, ny = 0.05, 200
    classes = np.full((ny, 300), FURROW, np.int8)
    classes[:10] = BG  # kerb
    classes[10:50] = PATH
    beds, furrows = [], []
    x = 10
    while x + 22 + 6 <= 290:
        classes[50:, x : x + 22] = BED
        beds.append({"x_min": x * res, "x_max": (x + 22) * res, "width": 1.1})
        furrows.append({"x_min": (x + 22) * res, "x_max": (x + 28) * res, "width": 0.3})
        x += 28
    poles = []
    for fx in (furrows[1], furrows[6]):
        for py in (4.5, 6.5):
            ix, iy = int(round(fx["x_min"] / res)) + 2, int(round(py / res))
            classes[iy : iy + 2, ix : ix + 2] = BG
            poles.append((ix + 1) * res)
    scene = {
        "beds": beds,
        "furrows": furrows,
        "path": {"width": 2.0},
        "pole_spacing": 5 * 1.4,
        "pole_spacing_y": 2.0,
    }
    return SemanticGridMap(classes, res, (0.0, 0.0)), scene


def test_measurements_of_a_drawn_map() -> None:
    grid, scene = greenhouse_map()
    result = measure_map(grid, scene, np.eye(4))
    errors = result["errors"]
    assert errors["path_width"]["mae"] < 1e-9
    assert errors["bed_width"]["count"] >= 3 * 8 and errors["bed_width"]["mae"] < 1e-9
    assert errors["furrow_width"]["count"] >= 3 * 8 and errors["furrow_width"]["mae"] < 1e-9
    assert result["poles"]["poles"] == 4
    assert errors["pole_spacing"]["mae"] < 1e-9 and errors["pole_spacing_y"]["mae"] < 1e-9


def test_map_accuracy_counts_the_cells_that_differ_in_the_world_frame() -> None:
    truth, _ = greenhouse_map()
    built = truth.classes.copy()
    wrong = np.zeros(truth.shape, bool)
    wrong[100:110, 10:20] = True  # 100 bed cells mapped as furrow
    built[wrong] = FURROW
    built[150:, :] = UNKNOWN  # unobserved cells are not compared
    compared = built != UNKNOWN
    result = map_accuracy(SemanticGridMap(built, truth.resolution), truth, np.eye(4))
    t, b = truth.classes[compared], built[compared]
    assert result["compared_cells"] == compared.sum()
    assert result["overall_accuracy"] == pytest.approx(1 - wrong.sum() / compared.sum())
    bed, furrow = ((t == k) & (b == k) for k in (BED, FURROW))
    assert result["per_class"]["planting_bed"]["iou"] == pytest.approx(bed.sum() / (t == BED).sum())
    assert result["per_class"]["furrow"]["iou"] == pytest.approx(furrow.sum() / (b == FURROW).sum())
    assert result["per_class"]["paved_path"]["iou"] == 1.0 and result["miou"] < 1.0
    # a map whose cell 0 is the world's cell 3: right when T_world_map says so, wrong without
    shifted = SemanticGridMap(truth.classes[:, 3:], truth.resolution, (0.0, 0.0))
    T = np.eye(4)
    T[0, 3] = 3 * truth.resolution
    assert map_accuracy(shifted, truth, T)["miou"] == 1.0
    assert map_accuracy(shifted, truth, np.eye(4))["miou"] < 0.9


def test_the_truth_under_a_turned_map_keeps_its_own_cells() -> None:
    truth, _ = greenhouse_map()
    res = truth.resolution
    pole = (120, 40)
    classes = truth.classes.copy()
    classes[pole] = 0  # one background cell: a pole
    truth = SemanticGridMap(classes, res, truth.origin, truth.class_table)
    # a map over the truth's cells 20..79 x 100..159 (rows, columns): in the world frame it is the
    # truth's own sub-array, the rest of the truth cropped away
    m = SemanticGridMap(np.zeros((60, 60), np.int8), res, (100 * res, 20 * res))
    under = truth_under_map(m, truth, np.eye(4))
    assert under.origin == pytest.approx(m.origin) and under.resolution == res
    assert np.array_equal(under.classes, classes[20:80, 100:160])
    # the same map frame turned by 0.6 degrees about its corner: the truth keeps its cells (the
    # pole stays one cell where it is), cells outside the turned map are unknown
    m = SemanticGridMap(np.zeros((150, 80), np.int8), res, (0.0, 0.0))
    a = np.radians(0.6)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    under = truth_under_map(m, truth, T)
    c0, r0 = np.round((np.array(under.origin) - truth.origin) / res).astype(int)
    assert np.allclose(np.array(under.origin) - truth.origin, (c0 * res, r0 * res))  # on the truth's cells
    own = classes[r0 : r0 + under.shape[0], c0 : c0 + under.shape[1]]
    known = under.classes != UNKNOWN
    assert np.array_equal(under.classes[known], own[known])
    assert under.classes[pole[0] - r0, pole[1] - c0] == 0
    # the turned map's corners: the truth's cells beyond its edges are left unknown
    assert known[0, 0] and known[75, 40] and not known[0, -1] and not known[-1, 0]
    far = np.eye(4)
    far[0, 3] = 100.0
    with pytest.raises(ValueError, match="does not overlap"):
        truth_under_map(m, truth, far)


def test_pole_detection_needs_enclosed_small_blobs() -> None:
    grid, _ = greenhouse_map()
    res = grid.resolution
    drawn = {(round((ix + 1) * res, 3), round((iy + 1) * res, 3)) for ix in (62, 202) for iy in (90, 130)}
    found = {(round(x, 3), round(y, 3)) for x, y in detect_poles(grid)}
    assert found == drawn  # the four 2x2 blobs, at their centres
    classes = grid.classes.copy()
    classes[128:134, 204:206] = UNKNOWN  # the pole at cells (130, 202) touches unobserved cells
    classes[80:88, 150:158] = BG  # a 0.4 m blob inside a bed is no pole
    classes[70:72, 30:32] = BG  # a 2x2 blob inside a bed, all known around it, is one
    found = {(round(x, 3), round(y, 3)) for x, y in detect_poles(SemanticGridMap(classes, res))}
    assert found == (drawn - {(round(203 * res, 3), round(131 * res, 3))}) | {(1.55, 3.55)}


def test_voxel_downsampled_map_matches(tmp_path) -> None:
    seq = write_floor_sequence(tmp_path / "floor", np.arange(0.0, 0.81, 0.2))
    result = run(_config(tmp_path, seq, **{"fusion.voxel_size": 0.05, "output.clouds": False}))
    assert result.metrics["points_fused"] > 2 * len(result.cloud)  # overlapping keyframes merged
    assert _accuracy_vs_pattern(result.grid) > 0.97
