"""Mapping core: back-projection, rasterization (a) == (b), majority, noise filter, ground, yaw, PLY."""

from __future__ import annotations

import numpy as np
import pytest

from core.classes import GREENHOUSE, UNKNOWN
from core.tum import Intrinsics
from mapping.cloud import (
    SemanticCloud,
    radius_outlier_mask,
    radius_outlier_mask_open3d,
    read_ply,
    voxel_downsample,
    write_ply,
)
from mapping.geometry import PoseError, backproject, check_pose
from mapping.ground import bed_yaw, ground_transform, ransac_plane, rotation_to_z, yaw_matrix
from mapping.raster import GridSpec, ScoreGrid, rasterize_features, rasterize_majority, rasterize_scores
from mapping.semantics import LabelSource, PixelSemantics

BED, FURROW, PATH = (GREENHOUSE.id(n) for n in ("planting_bed", "furrow", "paved_path"))


def _pose(yaw_deg: float, t: tuple[float, float, float]) -> np.ndarray:
    T = yaw_matrix(np.radians(yaw_deg))
    T[:3, 3] = t
    return T


# ------------------------------------------------------------------ back-projection (eq. 7)
def test_backprojection_matches_hand_computed_points() -> None:
    K = Intrinsics(fx=2.0, fy=4.0, cx=1.0, cy=0.5, width=3, height=2)
    depth = np.array([[1.0, 2.0, 0.0], [20.0, 3.0, 0.05]], np.float32)  # 0: none, 20: too far, 0.05: too near
    T = _pose(90.0, (10.0, 20.0, 30.0))  # camera x -> world y, camera y -> world -x
    bp = backproject(depth, K, T, min_depth=0.1, max_depth=10.0)
    # pixel (u=0, v=0, d=1): camera ((0-1)/2*1, (0-0.5)/4*1, 1) = (-0.5, -0.125, 1)
    # pixel (u=1, v=0, d=2): (0, -0.25, 2); pixel (u=1, v=1, d=3): (0, 0.375, 3)
    cam = np.array([[-0.5, -0.125, 1.0], [0.0, -0.25, 2.0], [0.0, 0.375, 3.0]])
    world = np.stack([10 - cam[:, 1], 20 + cam[:, 0], 30 + cam[:, 2]], axis=1)
    np.testing.assert_allclose(bp.points, world, atol=1e-5)
    assert bp.rows.tolist() == [0, 0, 1] and bp.cols.tolist() == [0, 1, 1]
    np.testing.assert_allclose(bp.depths, [1.0, 2.0, 3.0])


def test_backprojection_stride_and_depth_to_colour_extrinsic() -> None:
    K = Intrinsics(fx=10.0, fy=10.0, cx=2.0, cy=2.0, width=5, height=5)
    depth = np.full((5, 5), 2.0, np.float32)
    strided = backproject(depth, K, np.eye(4), stride=2)
    assert strided.rows.tolist() == [0, 0, 0, 2, 2, 2, 4, 4, 4]
    # Depth camera 0.1 m to the left of the colour camera: a point straight ahead of the depth
    # camera is at x = -0.1 in the colour camera and projects 10 * -0.1 / 2 = -0.5 px off centre.
    E = np.eye(4)
    E[0, 3] = -0.1
    K2 = Intrinsics(fx=10.0, fy=10.0, cx=2.0, cy=2.0, width=5, height=5, depth_to_color=E)
    bp = backproject(depth, K2, np.eye(4))
    centre = np.flatnonzero((np.abs(bp.points[:, 0] + 0.1) < 1e-6) & (np.abs(bp.points[:, 1]) < 1e-6))
    assert len(centre) == 1
    assert (bp.rows[centre[0]], bp.cols[centre[0]]) == (2, 2)  # rint(2 - 0.5) = 2 (round half to even)
    np.testing.assert_allclose(bp.points[centre[0]], [-0.1, 0.0, 2.0], atol=1e-6)


def test_backprojection_rejects_bad_pose_and_size() -> None:
    K = Intrinsics(1, 1, 0, 0, 4, 3)
    depth = np.ones((3, 4), np.float32)
    sheared = np.eye(4)
    sheared[0, 1] = 0.2
    with pytest.raises(PoseError, match="not a rotation"):
        backproject(depth, K, sheared)
    with pytest.raises(PoseError, match="not a rotation"):
        check_pose(np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    with pytest.raises(ValueError, match="intrinsics say 4x3"):
        backproject(np.ones((4, 4), np.float32), K, np.eye(4))


# ------------------------------------------------------------------ rasterization (eq. 11-12)
def _random_cloud(rng: np.random.Generator, n: int = 4000, C: int = 16, K: int = 4):
    points = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 0.6, n), rng.uniform(-0.7, 0.7, n)])
    features = rng.normal(size=(n, C)).astype(np.float16).astype(np.float32)
    W, b = rng.normal(size=(K, C)).astype(np.float32), rng.normal(size=K).astype(np.float32)
    return points.astype(np.float32), features, W, b


@pytest.mark.parametrize("weighted", [False, True])
def test_running_score_sums_equal_paper_feature_means(weighted: bool) -> None:
    """(a) mean feature -> classifier == (b) running sums of per-point scores, frame by frame."""
    rng = np.random.default_rng(0)
    points, features, W, b = _random_cloud(rng)
    weights = rng.uniform(0.1, 5.0, len(points)).astype(np.float32) if weighted else None
    spec = GridSpec.covering(points[:, :2], 0.05)
    parts = np.array_split(np.arange(len(points)), 7)  # seven "keyframes"

    def chunk(i, values):
        return points[i], values[i], None if weights is None else weights[i]

    cls_a, scores_a = rasterize_features((chunk(i, features) for i in parts), spec, W, b, h0=0.5)
    point_scores = features @ W.T + b
    grid = rasterize_scores((chunk(i, point_scores) for i in parts), spec, len(b), h0=0.5)
    np.testing.assert_array_equal(cls_a, grid.classes())
    np.testing.assert_allclose(scores_a, grid.mean_scores(), rtol=1e-4, atol=1e-4)
    in_band = np.abs(points[:, 2]) < 0.5
    assert grid.weights.sum() == pytest.approx(in_band.sum() if weights is None else weights[in_band].sum())
    np.testing.assert_array_equal(cls_a == UNKNOWN, grid.weights.reshape(spec.shape) == 0)


def test_majority_baseline_by_hand() -> None:
    spec = GridSpec((0.0, 0.0), 1.0, (1, 3))
    points = np.array(
        [
            [0.5, 0.5, 0],
            [0.2, 0.1, 0],
            [0.7, 0.9, 0.1],  # cell 0: bed, bed, furrow
            [1.5, 0.5, 0],
            [1.4, 0.4, 0],  # cell 1: tie path/furrow
            [2.5, 0.5, 0.9],
        ],
        np.float32,
    )  # cell 2: above the band
    labels = np.array([BED, BED, FURROW, PATH, FURROW])
    labels = np.append(labels, BED)
    classes = rasterize_majority([(points, labels)], spec, 4, h0=0.5)
    assert classes.tolist() == [[BED, FURROW, UNKNOWN]]  # tie -> smaller id (furrow 2 < path 3)
    onehot = np.eye(4, dtype=np.float32)[labels]
    assert rasterize_scores([(points, onehot, None)], spec, 4, 0.5).classes().tolist() == [
        [BED, FURROW, UNKNOWN]
    ]


def test_score_grid_ignores_points_outside_grid_and_band() -> None:
    spec = GridSpec((0.0, 0.0), 0.5, (2, 2))
    grid = ScoreGrid(spec, 2, h0=0.5)
    pts = np.array([[0.1, 0.1, 0.0], [5.0, 5.0, 0.0], [0.1, 0.1, -0.6]], np.float32)
    assert grid.add(pts, np.ones((3, 2), np.float32)) == 1


def test_label_source_gives_one_hot_and_drops_ignore() -> None:
    from mapping.readers import Frame

    labels = np.array([[0, 1], [255, 3]], np.uint8)
    frame = Frame(0, 0.0, np.zeros((2, 2, 3), np.uint8), np.ones((2, 2), np.float32), "f", labels)
    sem = LabelSource().predict(frame, with_features=True)
    assert sem.valid.tolist() == [[True, True], [False, True]]
    scores, feats = sem.sample(np.array([0 * 2 + 1, 1 * 2 + 1]), True)  # pixels (0, 1) and (1, 1)
    assert scores.argmax(axis=1).tolist() == [1, 3] and np.array_equal(scores, feats)
    frame.labels = np.array([[0, 9], [1, 1]], np.uint8)
    with pytest.raises(ValueError, match="outside 0..3"):
        LabelSource().predict(frame)


def test_bilinear_sampling_of_coarse_scores_is_affine() -> None:
    """Sampling features then classifying equals sampling the classified (score) grid."""
    rng = np.random.default_rng(1)
    feats = rng.normal(size=(8, 6, 5)).astype(np.float32)
    W, b = rng.normal(size=(4, 8)).astype(np.float32), rng.normal(size=4).astype(np.float32)
    scores = (W @ feats.reshape(8, -1) + b[:, None]).reshape(4, 6, 5)
    sem = PixelSemantics(scores, feats, (24, 20))
    rows, cols = rng.integers(0, 24, 50), rng.integers(0, 20, 50)
    s, f = sem.sample(rows * 20 + cols, True)
    np.testing.assert_allclose(s, f @ W.T + b, atol=1e-4)


# ------------------------------------------------------------------ cloud
def test_grid_noise_filter_matches_brute_force_and_open3d() -> None:
    rng = np.random.default_rng(2)
    dense = rng.normal(0, 0.05, size=(1500, 3))
    lonely = np.array([[5.0, 5.0, 5.0], [-4.0, 3.0, 1.0]])
    pts = np.vstack([dense, lonely]).astype(np.float32)
    r, rho = 0.05, 3
    keep = radius_outlier_mask(pts, r, rho)
    vox = np.floor(pts / r).astype(np.int64)
    brute = np.array([(np.abs(vox - v).max(axis=1) <= 1).sum() - 1 >= rho for v in vox])
    np.testing.assert_array_equal(keep, brute)
    assert not keep[-2:].any() and keep[:1500].mean() > 0.9
    ball = radius_outlier_mask_open3d(pts, r, rho)
    assert not ball[-2:].any() and (ball <= keep).all()  # a ball lies inside the 3x3x3 voxel block


def test_noise_filter_per_chunk_equals_whole_cloud_and_keeps_whole_chunks() -> None:
    """Counting on the voxel hash chunk by chunk (the table grows and rehashes on the way) gives
    the masks of the concatenated cloud; a chunk kept whole is shared, not copied."""
    from mapping.cloud import CloudChunk, radius_outlier_masks

    rng = np.random.default_rng(4)
    pts = np.vstack([rng.normal(0, 0.1, (40_000, 3)), rng.uniform(-20, 20, (300, 3))]).astype(np.float32)
    parts = np.array_split(pts, 9)
    whole = radius_outlier_mask(pts, 0.05, 4)
    np.testing.assert_array_equal(np.concatenate(radius_outlier_masks(parts, 0.05, 4)), whole)
    assert not whole[-300:].any() and whole[:-300].mean() > 0.95  # scattered points go, the blob stays
    chunks = [
        CloudChunk(p, np.zeros((len(p), 3), np.uint8), np.zeros((len(p), 2), np.float32)) for p in parts
    ]
    masks = [np.ones(len(p), bool) for p in parts]
    masks[3][:5] = False
    out = SemanticCloud(chunks).filtered(masks)
    assert out.chunks[0] is chunks[0] and len(out) == len(pts) - 5
    np.testing.assert_array_equal(out.chunks[3].points, parts[3][5:])


def test_cloud_sample_transform_and_band_bounds() -> None:
    from mapping.cloud import CloudChunk

    rng = np.random.default_rng(5)
    parts = [rng.normal(size=(n, 3)).astype(np.float32) for n in (100, 1, 250, 40)]
    chunks = [CloudChunk(p, np.zeros((len(p), 3), np.uint8), p[:, :2] * 2) for p in parts]
    cloud = SemanticCloud(chunks)
    points, scores = cloud.sample(150, seed=1)
    assert points.shape == (150, 3)
    np.testing.assert_array_equal(scores, points[:, :2] * 2)  # each drawn point keeps its own scores
    assert {tuple(p) for p in points} <= {tuple(p) for p in cloud.points()}
    assert len(cloud.sample(10_000)[0]) == len(cloud)  # small clouds: every point
    T = yaw_matrix(0.3)
    T[:3, 3] = [1.0, -2.0, 0.5]
    np.testing.assert_allclose(
        cloud.transformed(T).points(), cloud.points() @ T[:3, :3].T + T[:3, 3], atol=1e-5
    )
    all_xy = cloud.points()
    band = all_xy[np.abs(all_xy[:, 2]) < 0.5, :2]
    np.testing.assert_allclose(cloud.band_bounds(0.5), [band.min(axis=0), band.max(axis=0)])
    assert cloud.band_bounds(1e-9) is None


def test_voxel_downsample_weighted_means() -> None:
    from mapping.cloud import CloudChunk

    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.01, 0.01], [0.5, 0.5, 0.5]], np.float32)
    scores = np.array([[1, 0], [0, 1], [1, 1]], np.float32)
    cloud = SemanticCloud(
        [CloudChunk(pts, np.zeros((3, 3), np.uint8), scores, None, 0, np.array([1.0, 3.0, 2.0], np.float32))]
    )
    out = voxel_downsample(cloud, 0.1)
    assert len(out) == 2
    first = np.argmin(out.points()[:, 0])
    np.testing.assert_allclose(out.points()[first], [0.025, 0.01, 0.01], atol=1e-6)
    np.testing.assert_allclose(out.scores()[first], [0.25, 0.75])
    assert sorted(out.chunks[0].weights.tolist()) == [2.0, 4.0]


def test_ply_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(10, 3)).astype(np.float32)
    rgb = rng.integers(0, 255, (10, 3)).astype(np.uint8)
    cls = rng.integers(0, 4, 10).astype(np.uint8)
    conf = rng.uniform(size=10).astype(np.float32)
    data = read_ply(write_ply(tmp_path / "c.ply", pts, rgb, cls, conf))
    np.testing.assert_array_equal(np.column_stack([data["x"], data["y"], data["z"]]), pts)
    assert data["class"].tolist() == cls.tolist() and np.allclose(data["confidence"], conf)
    import open3d as o3d

    assert len(o3d.io.read_point_cloud(str(tmp_path / "c.ply")).points) == 10  # standard PLY


# ------------------------------------------------------------------ ground alignment (eq. 9-10)
def test_ransac_aligns_a_tilted_plane() -> None:
    rng = np.random.default_rng(4)
    n = 3000
    plane = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.normal(0, 0.005, n)])
    clutter = rng.uniform(-3, 3, size=(800, 3)) + [0, 0, 1.5]
    tilt = yaw_matrix(0.0)
    a = np.radians(12.0)
    tilt[:3, :3] = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    tilt[:3, 3] = [0.3, -0.2, 2.0]
    pts = np.vstack([plane, clutter]) @ tilt[:3, :3].T + tilt[:3, 3]
    cameras = (np.array([[0, 0, 1.0]]) @ tilt[:3, :3].T) + tilt[:3, 3]  # 1 m above the plane
    found = ransac_plane(pts, threshold=0.02, iterations=300)
    T = ground_transform(found, cameras)
    aligned = pts @ T[:3, :3].T + T[:3, 3]
    assert np.abs(aligned[:n, 2]).max() < 0.03 and abs(np.median(aligned[:n, 2])) < 2e-3
    assert (cameras @ T[:3, :3].T + T[:3, 3])[0, 2] == pytest.approx(1.0, abs=0.01)
    assert abs((T[:3, :3] @ found.normal)[2]) == pytest.approx(1.0, abs=1e-9)


def test_rotation_to_z() -> None:
    for n in ([0, 0, 1.0], [0, 0, -1.0], [1.0, 2.0, 3.0], [0.3, -1.0, 0.01]):
        R = rotation_to_z(np.asarray(n))
        np.testing.assert_allclose(R @ (np.asarray(n) / np.linalg.norm(n)), [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("turn_deg", [0.0, 25.0, 100.0, -160.0])
def test_bed_yaw_puts_beds_along_y_and_the_path_low(turn_deg: float) -> None:
    """Beds 1 m / furrows 0.3 m along y, path at small y; turned by ``turn_deg``: the yaw undoes it."""
    g = np.stack(np.meshgrid(np.arange(0, 8, 0.02), np.arange(-2, 6, 0.02)), -1).reshape(-1, 2)
    classes = np.where(np.mod(g[:, 0], 1.3) < 1.0, BED, FURROW)
    classes[g[:, 1] < 0] = PATH
    c, s = np.cos(np.radians(turn_deg)), np.sin(np.radians(turn_deg))
    turned = g @ np.array([[c, -s], [s, c]]).T
    theta = bed_yaw(turned, classes, GREENHOUSE)
    back = turned @ yaw_matrix(theta)[:2, :2].T
    # Undone up to a translation: x and y axes as before (turn + theta = 0 mod 360 degrees).
    assert np.degrees(np.angle(np.exp(1j * (theta + np.radians(turn_deg))))) == pytest.approx(0.0, abs=0.5)
    assert np.median(back[classes == PATH, 1]) < np.median(back[classes == BED, 1])
    assert bed_yaw(turned, np.zeros(len(g), int), GREENHOUSE) is None  # nothing to align to


# ------------------------------------------------------------------ network sources
@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A randomly initialised SegFormer-B0 saved as a train.py checkpoint (64x64 input)."""
    from engine.checkpoint import save_checkpoint
    from models.registry import build_model

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("run") / "checkpoints" / "best"
    meta = {
        "classes": GREENHOUSE.to_dict(),
        "mean": [0.485, 0.456, 0.406],
        "std": [0.229, 0.224, 0.225],
        "input_size": [64, 64],
    }
    save_checkpoint(folder, build_model("segformer_b0", len(GREENHOUSE)), meta)
    return folder


def test_checkpoint_source_scores_are_the_networks_logits(tiny_checkpoint) -> None:
    """Per-point scores from the stride-4 features + classifier equal SegFormer's upsampled logits."""
    import torch

    from core.preprocess import prepare
    from engine.checkpoint import load_checkpoint
    from mapping.readers import Frame
    from mapping.semantics import CheckpointSource, make_source

    rgb = np.random.default_rng(6).integers(0, 255, (64, 64, 3)).astype(np.uint8)
    frame = Frame(0, 0.0, rgb, np.ones((64, 64), np.float32), "f")
    run_dir = str(tiny_checkpoint.parents[1])
    source = make_source("auto", checkpoint=None, bundle=None, has_labels=False, run_dir=run_dir)
    assert isinstance(source, CheckpointSource)
    sem = source.predict(frame, with_features=True)
    assert sem.features.shape == (256, 16, 16) and sem.scores.shape == (4, 16, 16)
    scores, feats = sem.sample(np.arange(64 * 64), True)
    model, meta = load_checkpoint(tiny_checkpoint)
    with torch.inference_mode():
        logits = model(prepare(rgb, [64, 64], meta["mean"], meta["std"])).logits[0].numpy()
    np.testing.assert_allclose(scores, logits.reshape(4, -1).T, atol=1e-4)
    W, b = source.classifier()
    np.testing.assert_allclose(feats @ W.T + b, scores, atol=1e-4)


def test_bundle_source_matches_the_checkpoint(tiny_checkpoint, tmp_path) -> None:
    """The ONNX robot bundle (onnxruntime only) gives the checkpoint's features and scores."""
    from deploy.bundle import write_bundle
    from engine.checkpoint import load_checkpoint
    from mapping.readers import Frame
    from mapping.semantics import BundleSource, CheckpointSource

    model, meta = load_checkpoint(tiny_checkpoint)
    write_bundle(
        model, meta, tmp_path / "bundle", tiny_checkpoint, input_size=[64, 64], exporter="torchscript"
    )
    rgb = np.random.default_rng(7).integers(0, 255, (64, 64, 3)).astype(np.uint8)
    frame = Frame(0, 0.0, rgb, np.ones((64, 64), np.float32), "f")
    ours = BundleSource(tmp_path / "bundle").predict(frame, with_features=True)
    ref = CheckpointSource(tiny_checkpoint).predict(frame, with_features=True)
    np.testing.assert_allclose(ours.features, ref.features, atol=2e-3)
    np.testing.assert_allclose(ours.scores, ref.scores, atol=2e-3)


def test_bundle_source_runs_the_int8_model_when_asked(tiny_checkpoint, tmp_path) -> None:
    """semantics.precision=int8 maps with the bundle's model.int8.onnx: the INT8 runtime's own
    features, within a tenth of the float model's scale on images like its calibration's. A bundle
    without one, a precision that does not exist and int8 for another source are refused by name."""
    import cv2
    from seg_data import write_folder_dataset

    from core.config import ConfigError
    from deploy.bundle import write_bundle
    from deploy.quantize import Int8Config, Int8DataConfig, plan_int8
    from deploy.runtime import BundleSegmenter
    from engine.checkpoint import load_checkpoint
    from mapping.config import SemanticsConfig
    from mapping.readers import Frame
    from mapping.semantics import BundleSource, make_source

    model, meta = load_checkpoint(tiny_checkpoint)
    data = write_folder_dataset(tmp_path / "data", {"train": 3, "test": 1}, seed=5)
    plan = plan_int8(Int8Config(calibration_images=3, data=Int8DataConfig(root=str(data))), meta,
                     tiny_checkpoint)
    write_bundle(model, meta, tmp_path / "bundle", tiny_checkpoint, input_size=[64, 64], int8=plan)
    int8 = make_source("bundle", checkpoint=None, bundle=str(tmp_path / "bundle"), has_labels=False,
                       precision="int8")
    assert int8.describe()["precision"] == "int8" and int8.describe()["model"] == "model.int8.onnx"
    frames = [Frame(i, 0.0, cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB),
                    np.ones((64, 64), np.float32), path.stem)
              for i, path in enumerate(sorted((data / "images").glob("*.png")))]
    direct = BundleSegmenter(tmp_path / "bundle", precision="int8")
    ours = np.stack([int8.predict(f, with_features=True).features for f in frames])
    float32 = BundleSource(tmp_path / "bundle")
    ref = np.stack([float32.predict(f, with_features=True).features for f in frames])
    np.testing.assert_array_equal(ours, np.stack([direct.predict(f.rgb)[1][0] for f in frames]))
    assert np.abs(ours - ref).max() > 0  # not the float model
    assert np.sqrt(np.mean((ours - ref) ** 2)) < 0.1 * np.sqrt(np.mean(ref**2))

    write_bundle(model, meta, tmp_path / "float_only", tiny_checkpoint, input_size=[64, 64])
    with pytest.raises(ValueError, match="no int8 model"):
        BundleSource(tmp_path / "float_only", "int8")
    with pytest.raises(ConfigError, match="semantics.precision"):
        SemanticsConfig(source="checkpoint", precision="int8")
    with pytest.raises(ConfigError, match="semantics.precision"):
        SemanticsConfig(source="bundle", precision="fp16")
