"""Digital twin: determinism, ground-truth consistency, depth model, splits, scene dimensions."""

from __future__ import annotations

import csv
import dataclasses
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from core.classes import GREENHOUSE, IGNORE_LABEL
from core.config import ConfigError
from core.gridmap import SemanticGridMap
from core.tum import Intrinsics, read_file_list, read_trajectory
from datasets.synthetic import (
    CameraConfig,
    DepthConfig,
    GreenhouseConfig,
    SegmentationDatasetConfig,
    SequenceConfig,
    build_greenhouse,
    camera_pose,
)
from datasets.synthetic.generate import (
    assign_splits,
    generate_preview,
    generate_segmentation_dataset,
    generate_sequence,
)
from datasets.synthetic.mesh import SOIL_LOW, SOIL_TOP, WALL, Mesh, box
from datasets.synthetic.render import Renderer

REPO = Path(__file__).resolve().parents[1]
SMALL = GreenhouseConfig(hall_width=12.0, hall_length=10.0, pole_spacing=6.0)
TINY_CAMERA = CameraConfig(width=96, height=72)
BED, FURROW, PATH = (GREENHOUSE.id(n) for n in ("planting_bed", "furrow", "paved_path"))


@pytest.fixture(scope="module")
def small() -> object:
    return build_greenhouse(dataclasses.replace(SMALL, growth_stage=28), TINY_CAMERA)


def _digest(greenhouse: object, pose: np.ndarray) -> tuple[bytes, ...]:
    rgb, depth, labels = greenhouse.render(pose)
    return rgb.tobytes(), depth.tobytes(), labels.tobytes()


# ---------------------------------------------------------------------- determinism
def test_same_seed_same_bytes_different_seed_different_scene() -> None:
    pose = camera_pose(4.0, 1.5, 80, TINY_CAMERA)
    a = build_greenhouse(SMALL, TINY_CAMERA)
    b = build_greenhouse(SMALL, TINY_CAMERA)
    assert _digest(a, pose) == _digest(b, pose)
    assert a.scene_dict() == b.scene_dict()
    assert np.array_equal(a.true_raster(0.05).classes, b.true_raster(0.05).classes)
    c = build_greenhouse(dataclasses.replace(SMALL, seed=1), TINY_CAMERA)
    assert c.scene_dict()["beds"] != a.scene_dict()["beds"]
    assert not np.array_equal(c.true_raster(0.05).classes, a.true_raster(0.05).classes)
    assert _digest(c, pose)[0] != _digest(a, pose)[0]


def test_growth_stage_keeps_layout_changes_plants() -> None:
    young = build_greenhouse(dataclasses.replace(SMALL, growth_stage=7), TINY_CAMERA)
    old = build_greenhouse(dataclasses.replace(SMALL, growth_stage=28), TINY_CAMERA)
    assert young.scene_dict()["beds"] == old.scene_dict()["beds"]
    assert len(old.mesh.faces) > len(young.mesh.faces)


def test_dataset_generation_is_byte_identical(tmp_path: Path) -> None:
    cfg = SegmentationDatasetConfig(greenhouses=1, growth_stages=[14], conditions=["sunny"],
                                    views_per_condition=2,
                                    hall_widths=[12.0], hall_length=10.0, camera=TINY_CAMERA,
                                    greenhouse=dataclasses.replace(SMALL))
    a = generate_segmentation_dataset(cfg, tmp_path / "a")
    b = generate_segmentation_dataset(cfg, tmp_path / "b")
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert all((a / f).read_bytes() == (b / f).read_bytes() for f in files)


# ---------------------------------------------------------------------- render contract
def test_render_shapes_types_and_pose_convention(small: object) -> None:
    pose = camera_pose(5.0, 1.5, 90, TINY_CAMERA)
    R = pose[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(R[:, 2], [0, np.cos(np.radians(30)), -0.5])  # forward: at the beds, 30 deg down
    assert np.isclose(pose[2, 3], 0.6)
    rgb, depth, labels = small.render(pose)
    assert rgb.shape == (72, 96, 3) and rgb.dtype == np.uint8
    assert depth.shape == (72, 96) and depth.dtype == np.float32
    assert labels.shape == (72, 96) and labels.dtype == np.uint8
    # looking at the beds from the path: path at the bottom of the image, beds and furrows above
    assert np.mean(labels[-5:] == PATH) > 0.9
    assert {BED, FURROW} <= set(np.unique(labels[: 72 // 2]))
    with pytest.raises(ValueError, match="4x4"):
        small.render(np.eye(3))


def test_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match="greenhouse.growth_stage"):
        GreenhouseConfig(growth_stage=8)
    with pytest.raises(ConfigError, match="greenhouse.condition"):
        GreenhouseConfig(condition="night")
    with pytest.raises(ConfigError, match="greenhouse.pole_furrow_width"):
        GreenhouseConfig(pole_furrow_width=0.2)  # no room for the pole and the side slopes
    with pytest.raises(ConfigError, match="sequence.frames"):
        SequenceConfig(frames=10_000, greenhouse=SMALL)


# ---------------------------------------------------------------------- ground-truth consistency
def _match_rate(folder: Path, depth_dir: str) -> tuple[float, float]:
    """Share of back-projected valid pixels whose raster cell has their label, and the valid share."""
    K = Intrinsics.load(folder / "intrinsics.json")
    grid = SemanticGridMap.load(folder / "gt_map.yaml")
    stamps, poses = read_trajectory(folder / "groundtruth.txt")
    depth_stamps, depth_files = read_file_list(folder / "depth.txt")
    assert np.allclose(stamps, depth_stamps) and len(poses) == len(depth_files)
    hits = total = 0
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    for T, name in zip(poses, depth_files):
        depth = cv2.imread(str(folder / depth_dir / Path(name).name), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16
        labels = cv2.imread(str(folder / "labels" / Path(name).name), cv2.IMREAD_UNCHANGED)
        z = depth / K.depth_scale
        ok = z > 0
        cam = np.stack([(u[ok] - K.cx) / K.fx * z[ok], (v[ok] - K.cy) / K.fy * z[ok], z[ok]], axis=1)
        world = cam @ T[:3, :3].T + T[:3, 3]
        iy, ix = grid.world_to_cell(world[:, 0], world[:, 1])
        inside = (iy >= 0) & (iy < grid.shape[0]) & (ix >= 0) & (ix < grid.shape[1])
        cell = np.full(len(world), -2)
        cell[inside] = grid.classes[iy[inside], ix[inside]]
        hits += int(np.sum(cell == labels[ok]))
        total += int(ok.sum())
    return hits / total, total / (len(poses) * K.width * K.height)


@pytest.mark.parametrize("stage", [7, 28])
def test_backprojected_labels_land_in_raster_cells_of_their_class(tmp_path: Path, stage: int) -> None:
    """Read a written sequence like a user would: depth PNG, intrinsics, poses, labels, gt_map."""
    cfg = SequenceConfig(name="s", frames=6, speed=1.5, fps=1.0, start_x=2.0,
                         camera=CameraConfig(width=160, height=120),
                         greenhouse=dataclasses.replace(SMALL, growth_stage=stage, condition="wet"))
    folder = generate_sequence(cfg, tmp_path)
    exact, valid_exact = _match_rate(folder, "depth_gt")
    assert valid_exact > 0.95
    assert exact >= 0.98, f"only {exact:.4f} of back-projected pixels match the raster"
    # the sensor depth (noise, holes) still lands almost everywhere in the right class
    sensor, valid_sensor = _match_rate(folder, "depth")
    assert 0.5 < valid_sensor < valid_exact and sensor >= 0.95, sensor


def test_true_raster_any_resolution(small: object) -> None:
    for res in (0.03, 0.05, 0.1):
        grid = small.true_raster(res)
        assert grid.resolution == res and grid.origin == (0.0, 0.0)
        assert grid.shape == (round(10.0 / res), round(12.0 / res))
        assert set(np.unique(grid.classes)) == {0, 1, 2, 3}
    # the area shares agree between resolutions (same geometry)
    fine, coarse = small.true_raster(0.02).classes, small.true_raster(0.1).classes
    assert abs(np.mean(fine == BED) - np.mean(coarse == BED)) < 0.02


# ---------------------------------------------------------------------- depth model
def _wall_at(distance: float, depth: DepthConfig, camera: CameraConfig) -> np.ndarray:
    """Depth image of a bright flat wall ``distance`` metres in front of a level camera."""
    v, f = box((-20, distance, -20), (20, distance + 0.1, 20))
    n = len(f)
    mesh = Mesh(v.astype(np.float32), f.astype(np.uint32), np.zeros(n, np.uint8), np.full(n, WALL, np.uint8),
                np.full((n, 3), 220, np.uint8))
    level = dataclasses.replace(camera, tilt_deg=0.0)
    renderer = Renderer(mesh, None, level, depth, "overcast", seed=3)
    return renderer.render(camera_pose(0.0, 0.0, 90, level), noise_seed=5)[1]


def test_depth_minimum_range_and_noise_model() -> None:
    depth = DepthConfig()
    camera = CameraConfig(width=200, height=150)
    assert np.all(_wall_at(0.5, depth, camera) == 0)  # under 0.58 m: no reading at all
    assert np.all(_wall_at(12.0, depth, camera) == 0)  # beyond max_range
    for distance in (2.0, 5.0):
        d = _wall_at(distance, depth, camera)
        # exact depth of each pixel of a wall parallel to the image plane is the distance itself
        valid = d > 0
        assert valid.mean() > 0.95  # a bright flat wall has almost no holes
        err = d[valid] - distance
        expected = depth.error_std(distance)
        assert 0.85 * expected < err.std() < 1.15 * expected, (distance, err.std(), expected)
        assert abs(err.mean()) < 0.1 * expected
    # half of the error variance is spatially smooth (blur sigma w / 160 = 1.25 px here): the
    # errors of horizontal neighbours correlate by 0.5 * exp(-1 / (4 sigma^2)) = 0.43
    for fraction, lo, hi in ((0.5, 0.33, 0.53), (0.0, -0.05, 0.05)):
        d = _wall_at(2.0, dataclasses.replace(depth, correlated_fraction=fraction), camera)
        pair = (d[:, 1:] > 0) & (d[:, :-1] > 0)
        corr = np.corrcoef(d[:, 1:][pair] - 2.0, d[:, :-1][pair] - 2.0)[0, 1]
        assert lo < corr < hi, (fraction, corr)
    exact = _wall_at(3.0, dataclasses.replace(depth, noise=False), camera)
    assert np.allclose(exact, 3.0, atol=1e-5)
    # 2 % at 6 m, as the D455 specifies
    assert np.isclose(depth.error_std(6.0) / 6.0, 0.02)


def test_depth_holes_at_edges_dark_and_wet_surfaces() -> None:
    """The dropout model on a crafted frame: a depth step, a dark patch and a puddle."""
    depth = DepthConfig()
    camera = CameraConfig(width=200, height=160)
    v, f = box((-1, 5, -1), (1, 6, 1))
    mesh = Mesh(v.astype(np.float32), f.astype(np.uint32), np.zeros(12, np.uint8),
                np.full(12, WALL, np.uint8), np.full((12, 3), 200, np.uint8))
    renderer = Renderer(mesh, None, camera, depth, "overcast", seed=0)
    h, w = 160, 200
    t = np.full((h, w), 2.0, np.float32)
    t[:, w // 2:] = 4.0  # a depth step between columns 99 and 100
    albedo = np.full((h, w, 3), 0.6, np.float32)
    albedo[h // 2:, : w // 4] = 0.01  # dark patch (luminance 0.01)
    water = np.zeros((h, w), bool)
    water[h // 2:, w // 2 + 20:] = True
    rates = {"edge": [], "dark": [], "water": [], "plain": []}
    for seed in range(20):
        d = renderer.sensor_depth(t.ravel(), albedo.reshape(-1, 3), water.ravel(),
                                  np.random.default_rng(seed)).reshape(h, w)
        holes = d == 0
        rates["edge"].append(holes[:, w // 2 - 1: w // 2 + 1].mean())
        rates["dark"].append(holes[h // 2:, : w // 4].mean())
        rates["water"].append(holes[water].mean())
        rates["plain"].append(holes[: h // 2, 10: w // 2 - 10].mean())
    mean = {k: float(np.mean(v)) for k, v in rates.items()}
    dark_p = depth.dark_dropout * (depth.dark_level - 0.01) / depth.dark_level
    assert mean["plain"] == 0.0
    assert abs(mean["edge"] - depth.edge_dropout) < 0.1, mean
    assert abs(mean["dark"] - dark_p) < 0.1, mean
    assert abs(mean["water"] - depth.water_dropout) < 0.1, mean


# ---------------------------------------------------------------------- appearance
def test_bed_and_furrow_soil_look_alike() -> None:
    """Colour alone must not separate bed soil from furrow soil (seedlings: mostly bare soil)."""
    camera = CameraConfig(width=160, height=120)
    gh = build_greenhouse(dataclasses.replace(SMALL, growth_stage=7), camera)
    bed_px, furrow_px = [], []
    for x in (3.0, 6.0, 9.0):
        pose = camera_pose(x, 1.5, 90, camera)
        rgb, _, labels = gh.render(pose)
        triangle = np.minimum(gh.renderer.cast(pose)[1], gh.renderer.n_triangles)
        material = gh.renderer.materials[triangle].reshape(labels.shape)
        soil = (material == SOIL_TOP) | (material == SOIL_LOW)
        lum = rgb.astype(float).mean(axis=2)
        bed_px.append(lum[soil & (labels == BED)])
        furrow_px.append(lum[soil & (labels == FURROW)])
    bed, furrow = np.concatenate(bed_px), np.concatenate(furrow_px)
    bins = np.linspace(0, 255, 33)
    hb = np.histogram(bed, bins)[0] / len(bed)
    hf = np.histogram(furrow, bins)[0] / len(furrow)
    overlap = np.sum(np.sqrt(hb * hf))  # Bhattacharyya coefficient: 1 = identical distributions
    assert overlap > 0.8, overlap


# ---------------------------------------------------------------------- splits and labels
def test_segmentation_dataset_splits_and_label_values(tmp_path: Path) -> None:
    cfg = SegmentationDatasetConfig(greenhouses=2, growth_stages=[7, 14, 28], conditions=["overcast", "wet"],
                                    views_per_condition=1, hall_widths=[12.0, 10.0], hall_length=10.0,
                                    camera=TINY_CAMERA, greenhouse=SMALL)
    out = generate_segmentation_dataset(cfg, tmp_path / "seg")
    with open(out / "splits.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["name", "split", "greenhouse", "growth_stage"]
    assert len(rows) == 2 * 3 * 2
    split_of_group: dict[tuple, set] = {}
    for r in rows:
        split_of_group.setdefault((r["greenhouse"], r["growth_stage"]), set()).add(r["split"])
        image = cv2.imread(str(out / "images" / f"{r['name']}.png"))
        labels = cv2.imread(str(out / "labels" / f"{r['name']}.png"), cv2.IMREAD_UNCHANGED)
        assert image.shape == (72, 96, 3) and labels.shape == (72, 96) and labels.dtype == np.uint8
        assert set(np.unique(labels)) <= {0, 1, 2, 3, IGNORE_LABEL}
    assert all(len(s) == 1 for s in split_of_group.values())
    assert {s for v in split_of_group.values() for s in v} == {"train", "val", "test"}
    assert len(list((out / "scenes").glob("*.json"))) == 6


def test_assign_splits_follows_ratios_with_whole_groups() -> None:
    groups = [(g, s) for g in range(5) for s in (7, 10, 14, 21, 28)]
    split = assign_splits(groups, [12] * 25, [0.7, 0.2, 0.1], seed=0)
    counts = {name: sum(v == name for v in split.values()) for name in ("train", "val", "test")}
    assert counts == {"train": 17, "val": 5, "test": 3} or counts == {"train": 18, "val": 5, "test": 2}
    assert split == assign_splits(groups, [12] * 25, [0.7, 0.2, 0.1], seed=0)


# ---------------------------------------------------------------------- scene.json vs geometry
def _ground_scene(greenhouse: object) -> tuple[o3d.t.geometry.RaycastingScene, np.ndarray]:
    scene = o3d.t.geometry.RaycastingScene()
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(greenhouse.ground.vertices)
    mesh.triangle.indices = o3d.core.Tensor(greenhouse.ground.faces)
    scene.add_triangles(mesh)
    return scene, greenhouse.ground.labels


def _cast(scene: o3d.t.geometry.RaycastingScene, origins: np.ndarray, direction: tuple) -> dict:
    rays = np.concatenate([origins, np.broadcast_to(direction, origins.shape)], axis=1).astype(np.float32)
    return {k: v.numpy() for k, v in scene.cast_rays(o3d.core.Tensor(rays)).items()}


def _runs(mask: np.ndarray, xs: np.ndarray) -> list[float]:
    """Lengths of the runs of True in ``mask`` sampled at ``xs``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    step = xs[1] - xs[0]
    return [(b - a) * step for a, b in zip(edges[::2], edges[1::2])]


def test_scene_json_matches_measured_geometry(small: object) -> None:
    scene_json = small.scene_dict()
    scene, labels = _ground_scene(small)
    step = 0.0005
    xs = np.arange(0.0, 12.0, step) + step / 2
    for station in ("1", "3", "5"):
        y = scene_json["path"]["y_max"] + float(station)
        hit = _cast(scene, np.stack([xs, np.full_like(xs, y), np.full_like(xs, 2.0)], 1), (0, 0, -1))
        cls = labels[hit["primitive_ids"]]
        bed_widths = _runs(cls == BED, xs)
        assert len(bed_widths) == scene_json["bed_count"]
        expected = [b["width_at"][station] for b in scene_json["beds"]]
        assert np.allclose(bed_widths, expected, atol=2 * step), (station, bed_widths, expected)
        inner_furrows = _runs(cls == FURROW, xs)
        expected = [f["width_at"][station] for f in scene_json["furrows"]]
        assert np.allclose(inner_furrows, expected, atol=2 * step)
    # path: a downward scan along y at mid-hall
    ys = np.arange(0.0, 5.0, step) + step / 2
    hit = _cast(scene, np.stack([np.full_like(ys, 6.0), ys, np.full_like(ys, 2.0)], 1), (0, 0, -1))
    path = _runs(labels[hit["primitive_ids"]] == PATH, ys)
    assert len(path) == 1 and abs(path[0] - scene_json["path"]["width"]) < 2 * step
    # bed surface heights and furrow depths at the bed and furrow centre lines (clods: 4 mm)
    y = np.linspace(scene_json["path"]["y_max"] + 0.5, 9.5, 50)
    for bed in scene_json["beds"]:
        centre = np.full_like(y, (bed["x_min"] + bed["x_max"]) / 2)
        hit = _cast(scene, np.stack([centre, y, np.full_like(y, 2)], 1), (0, 0, -1))
        surface = 2.0 - hit["t_hit"]
        assert abs(np.mean(surface) - 0.02 - bed["surface_height"]) < 0.01  # 2 cm crown at the centre
        assert abs(bed["surface_height"]) <= 0.10 + 1e-9
    for furrow in scene_json["furrows"]:
        wide = (0.45, 0.55) if furrow["pole_line"] else (0.2, 0.4)  # pole lines: 0.50 m furrows
        assert 0.12 < furrow["depth"] < 0.2 and wide[0] < furrow["width"] < wide[1]
    # the pole line x = 6 runs down the middle of its furrow, the one marked as a pole line
    (line,) = [f for f in scene_json["furrows"] if f["pole_line"]]
    assert line["x_min"] + 0.15 < 6.0 < line["x_max"] - 0.15
    # hall: horizontal rays from mid-hall hit the side walls at the wall thickness
    wall = scene_json["hall"]["wall_thickness"]
    origin = np.array([[5.0, 8.0, 1.5]])  # off the pole line at x = 6
    left = _cast(scene, origin, (-1, 0, 0))["t_hit"][0]
    right = _cast(scene, origin, (1, 0, 0))["t_hit"][0]
    assert np.isclose(left + right + 2 * wall, scene_json["hall"]["width"], atol=1e-4)
    far = _cast(scene, origin, (0, 1, 0))["t_hit"][0]
    assert np.isclose(8.0 + far + wall, scene_json["hall"]["length"], atol=1e-4)
    # poles: a horizontal ray at a pole's centre stops within its radius
    assert scene_json["poles"]
    for pole in scene_json["poles"]:
        t = _cast(scene, np.array([[pole["x"] - 1.0, pole["y"], 1.0]]), (1, 0, 0))["t_hit"][0]
        assert pole["radius"] * np.cos(np.pi / 8) - 1e-4 <= 1.0 - t <= pole["radius"] + 1e-4
    assert scene_json["pole_spacing"] == 6.0
    assert all(np.isclose(p["x"] % 6.0, 0.0) for p in scene_json["poles"])
    assert [b["index"] for b in scene_json["beds"]] == list(range(1, scene_json["bed_count"] + 1))
    assert all(a["x_max"] < b["x_min"] for a, b in zip(scene_json["beds"], scene_json["beds"][1:]))


def test_pole_line_leaves_room_for_a_track_on_each_side(small: object) -> None:
    """In the true raster at 0.05 m, beside the pole cells of the x = 6 m line, whole columns of
    furrow along the full bed length hold a 0.15 m track (3 cells) on either side."""
    res = 0.05
    grid = small.true_raster(res).classes
    y0, y1 = small.layout.beds_y
    rows = grid[int(np.ceil(y0 / res)) + 1: int(y1 / res) - 1]
    clear = (rows == FURROW).all(axis=0)
    pole = int(6.0 / res)  # the pole covers columns pole - 2 .. pole + 1 (cells touching it)
    assert not clear[pole - 2: pole + 2].any() and (rows[:, pole - 2: pole + 2] == 0).any()
    left, right = clear[pole - 5: pole - 2], clear[pole + 2: pole + 5]
    assert left.all() and right.all(), (clear[pole - 8: pole + 8])


def test_default_layout_follows_the_paper() -> None:
    for width in (56.0, 40.0):
        gh = build_greenhouse(GreenhouseConfig(hall_width=width, growth_stage=7), TINY_CAMERA)
        s = gh.scene_dict()
        assert s["hall"] == {"width": width, "length": 33.0, "wall_thickness": 0.2, "wall_height": 3.0}
        assert s["path"]["width"] == 2.0
        beds = np.array([b["width"] for b in s["beds"]])
        furrows = np.array([f["width"] for f in s["furrows"] if not f["pole_line"]])
        assert 0.95 < beds.mean() < 1.25 and 0.27 < furrows.mean() < 0.33
        assert np.all(np.abs(furrows - 0.30) <= 0.05 + 0.01)
        assert s["bed_count"] >= int(width / 1.6)
        # one wide furrow per pole line (every 8 m), the poles in its middle
        lines = [f for f in s["furrows"] if f["pole_line"]]
        assert [round(v, 4) for v in s["zone_boundaries"]] == list(np.arange(8.0, width - 1.2, 8.0))
        assert len(lines) == len(s["zone_boundaries"])
        for line, x in zip(lines, s["zone_boundaries"]):
            assert abs(line["width"] - 0.50) < 0.02 and line["x_min"] < x < line["x_max"]
            # a 0.15 m track and 5 cm clearance fit between each bed edge and the pole
            for gap in (x - 0.05 - line["x_min"], line["x_max"] - x - 0.05):
                assert gap >= 0.15 + 0.05 - 0.01, gap


def test_every_full_zone_holds_beds_of_one_width() -> None:
    # one machine gauge per hall: 7.5 m between pole-line furrows holds 6 beds of 1.0 m with
    # 0.3 m furrows; the entrance-wall zone (0.2 m shorter) holds 6 too, not 5 wider ones
    s = build_greenhouse(GreenhouseConfig(hall_width=56.0, seed=3), TINY_CAMERA).scene_dict()
    edges = [0.0, *s["zone_boundaries"]]
    means = []
    for lo, hi in zip(edges, edges[1:]):
        zone = [b["width"] for b in s["beds"] if lo < (b["x_min"] + b["x_max"]) / 2 < hi]
        assert len(zone) == 6, (lo, len(zone))
        means.append(np.mean(zone))
    assert np.ptp(means) < 0.06 and abs(np.mean(means) - 1.0) < 0.05, means


# ---------------------------------------------------------------------- CLI and packaging
def test_cli_writes_truth(tmp_path: Path) -> None:
    out = tmp_path / "truth"
    proc = subprocess.run([sys.executable, "-m", "datasets.synthetic", "mode=truth", f"out_dir={out}",
                           "truth.hall_width=12", "truth.hall_length=10", "truth.pole_spacing=6",
                           "truth_resolutions=[0.05,0.1]", f"hydra.run.dir={tmp_path / 'run'}"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    grid = SemanticGridMap.load(out / "gt_map_10cm.yaml")
    assert grid.shape == (100, 120)
    assert (out / "scene.json").is_file() and (out / "gt_map_5cm.npy").is_file()
    bad = subprocess.run([sys.executable, "-m", "datasets.synthetic", "mode=truth", "truth.growth_stage=8",
                          f"out_dir={tmp_path / 'bad'}", f"hydra.run.dir={tmp_path / 'hydra'}"],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and bad.stderr == (
        "python -m datasets.synthetic: truth.growth_stage: must be one of (7, 10, 14, 21, 28) (days)\n"
    )
    assert not (tmp_path / "bad").exists()


def test_transformers_imports_beside_the_datasets_package() -> None:
    code = "import datasets.synthetic, transformers; from transformers import SegformerConfig; print('ok')"
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr


def test_preview_contact_sheet(tmp_path: Path) -> None:
    out = generate_preview(SMALL, tmp_path / "preview.png", CameraConfig(width=64, height=48))
    sheet = cv2.imread(str(out))
    assert sheet.shape == (4 * 48, 3 * 64, 3)
    # the label column uses the class palette only (BGR on disk)
    palette = {tuple(c[::-1]) for c in GREENHOUSE.palette}
    assert {tuple(p) for p in sheet[:, 64:128].reshape(-1, 3)} <= palette


def test_path_views_look_at_the_beds_or_along_the_path() -> None:
    from datasets.synthetic.generate import _path_yaw

    rng = np.random.default_rng(0)
    at_beds = np.array([_path_yaw(0.0, rng) for _ in range(200)])
    assert ((at_beds >= 35) & (at_beds <= 145)).all()
    along = np.array([_path_yaw(1.0, rng) for _ in range(200)])
    assert (((along >= -60) & (along <= 0)) | ((along >= 180) & (along <= 240))).all()
    assert 0.3 < (along < 90).mean() < 0.7  # both directions along the path
    mixed = np.array([_path_yaw(0.2, rng) for _ in range(2000)])
    assert abs(((mixed < 35) | (mixed > 145)).mean() - 0.2) < 0.03


def test_specks_give_a_feature_tracker_corners_on_the_plain_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """Looking along the paved path at the kerb and the wall (the survey's outbound view), ORB finds
    the >= 300 keypoints a feature tracker needs only because of the specks (issue 12)."""
    import datasets.synthetic.render as render

    camera = CameraConfig()
    gh = build_greenhouse(dataclasses.replace(SMALL, growth_stage=7), camera)
    pose = gh.robot_pose(2.0, gh.layout.path_centre_y, -35.0)
    orb = cv2.ORB_create(1000)

    def keypoints() -> int:
        grey = cv2.cvtColor(gh.render(pose, noise_seed=0)[0], cv2.COLOR_RGB2GRAY)
        return len(orb.detect(grey, None))

    with_specks = keypoints()
    monkeypatch.setattr(render, "_SPECK_CONTRAST", np.zeros_like(render._SPECK_CONTRAST))
    without = keypoints()
    assert with_specks >= 300 > 3 * without, (with_specks, without)


def test_speck_field_is_sparse_signed_and_tiles() -> None:
    from datasets.synthetic.textures import speck_field

    s = speck_field(np.random.default_rng(0), 256, 24.0, 0.1)
    assert s.dtype == np.float32 and s.min() >= -1 and s.max() <= 1
    assert 0.08 < np.mean(s != 0) <= 0.1 + 1e-3  # the coverage, edges included
    assert (s > 0.5).mean() > 0.02 and (s < -0.5).mean() > 0.02  # light and dark specks
    # periodic: the seam between the last and first column is no rougher than any other column pair
    seam = np.abs(s[:, -1] - s[:, 0]).mean()
    inner = np.abs(np.diff(s, axis=1)).mean(axis=0)
    assert seam <= np.percentile(inner, 99)


def test_mip_pyramid_averages_blocks_and_keeps_the_mean() -> None:
    from datasets.synthetic.textures import mip_offset, mip_pyramid

    tile = np.random.default_rng(1).random((16, 16)).astype(np.float32)
    pyramid = mip_pyramid(tile, 3)
    assert pyramid.dtype == np.float32 and len(pyramid) == 256 + 64 + 16
    assert np.array_equal(pyramid[:256], tile.ravel()) and mip_offset(16, 2) == 320
    level2 = pyramid[320:].reshape(4, 4)
    assert np.isclose(level2[1, 2], tile[4:8, 8:12].mean())  # texel (5, 9) lies in block (1, 2)
    assert np.isclose(level2.mean(), tile.mean())
    with pytest.raises(ValueError, match="divisible by 4"):
        mip_pyramid(tile[:10, :10], 3)


def test_distant_texture_is_averaged_not_aliased() -> None:
    """Far floor seen at a grazing angle: two renders a few millimetres apart differ there no more
    than the sensor noise makes them (aliased texels would flicker from frame to frame)."""
    camera = CameraConfig(width=160, height=120)
    gh = build_greenhouse(dataclasses.replace(SMALL, growth_stage=7), camera)
    y = gh.layout.path_centre_y
    a = gh.render(gh.robot_pose(2.0, y, 0.0), noise_seed=0)[0].astype(float)
    b = gh.render(gh.robot_pose(2.003, y, 0.0), noise_seed=0)[0].astype(float)
    depth = gh.render(gh.robot_pose(2.0, y, 0.0), noise_seed=0)[1]
    far = (depth > 4.0) & (depth < 7.0)
    near = (depth > 0.5) & (depth < 1.2)
    assert far.sum() > 200 and near.sum() > 200
    assert np.abs(a - b)[far].mean() < 1.5, np.abs(a - b)[far].mean()  # 3.9 with level 0 only
