"""ORB-SLAM3 poses (mapping/orbslam.py) and the DBoW2 vocabulary builder (mapping/vocabulary.py).

Tests that run ORB-SLAM3 skip with the reason when pyorbslam3 or its Debian libraries are
missing; the 7-Scenes test skips without ../shared/data. The vocabulary, lookup and settings
tests need neither.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.tum import Intrinsics
from mapping.odometry import KeyframeSelector, trajectory_errors
from mapping.orbslam import (
    REQUIRED_KEYS,
    ORBSLAM3Tracker,
    depth_for_orbslam,
    read_settings,
    repair_excursions,
    write_settings,
)
from mapping.readers import Frame, open_sequence
from mapping.vocabulary import (
    build_tree,
    build_vocabulary,
    check_vocabulary,
    find_vocabulary,
    main,
    read_vocabulary,
)

K7 = Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480, depth_scale=1000.0)  # 7-Scenes


@pytest.fixture(scope="module")
def orbslam3():
    try:
        import pyorbslam3
    except ImportError as err:  # the package, or one of its Debian libraries
        pytest.skip(f"pyorbslam3 unavailable: {err}")
    return pyorbslam3


def textured_images(folder, n=6, size=(480, 640), seed=0):
    """Noise with random rectangles and circles: plenty of ORB corners."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        img = rng.integers(0, 60, size, dtype=np.uint8)
        for _ in range(60):
            x, y = int(rng.integers(0, size[1])), int(rng.integers(0, size[0]))
            c = int(rng.integers(80, 255))
            if rng.random() < 0.5:
                w, h = (int(v) for v in rng.integers(8, 60, 2))
                cv2.rectangle(img, (x, y), (x + w, y + h), c, -1)
            else:
                cv2.circle(img, (x, y), int(rng.integers(4, 30)), c, -1)
        paths.append(folder / f"{i:03d}.png")
        cv2.imwrite(str(paths[-1]), img)
    return paths


@pytest.fixture(scope="module")
def small_vocab(tmp_path_factory):
    """k=4, L=3 vocabulary from six synthetic images."""
    root = tmp_path_factory.mktemp("vocab")
    textured_images(root / "images")
    path, summary = build_vocabulary([root / "images"], root / "voc.txt", k=4, levels=3, progress=False)
    return path, summary


# --------------------------------------------------------------------------- vocabulary
def test_vocabulary_file_round_trip(small_vocab):
    path, summary = small_vocab
    text = path.read_text()
    assert text.splitlines()[0] == "4 3 0 0"  # k L L1-scoring TF-IDF
    assert not text.endswith("\n")  # the loader would read an empty last line as a node
    voc = read_vocabulary(path)
    full = (4 ** (3 + 1) - 1) // (4 - 1) - 1  # a full tree without its root
    assert len(voc.parents) == summary["nodes"] == full
    assert voc.words == summary["words"] == 4**3
    ids = np.arange(1, len(voc.parents) + 1)
    assert (voc.parents < ids).all()  # parents precede children
    depth = np.zeros(len(ids) + 1, int)
    for i, p in zip(ids, voc.parents):
        depth[i] = depth[p] + 1
    assert (depth[1:][voc.leaves] == 3).all()
    assert (voc.weights[voc.leaves] > 0).all() and (voc.weights[~voc.leaves] == 0).all()
    assert set(np.unique(voc.parents[voc.leaves])).isdisjoint(ids[voc.leaves])  # leaves have no children
    assert voc.descriptors.shape == (full, 32)
    assert read_vocabulary(path).to_text() == voc.to_text()


def test_tree_trivial_nodes_and_weights():
    rng = np.random.default_rng(1)
    desc = rng.integers(0, 256, (5, 32), dtype=np.uint8)
    voc = build_tree(desc, np.array([0, 1, 0, 0, 1]), k=5, levels=2, progress=False)
    # Five descriptors <= k: one leaf each, directly under the root (DBoW2's trivial node).
    assert len(voc.parents) == 5 and voc.leaves.all() and (voc.parents == 0).all()
    np.testing.assert_array_equal(voc.descriptors, desc)
    # Two clusters; the first is in both images: its weight stays positive (DBoW2's ln(N / n) = 0).
    zeros, ones = np.zeros((3, 32), np.uint8), np.full((3, 32), 255, np.uint8)
    voc = build_tree(np.vstack([zeros, ones]), np.array([0, 1, 1, 0, 0, 0]), k=2, levels=1, progress=False)
    weights = {bytes(d[:1]): w for d, w in zip(voc.descriptors, voc.weights)}
    assert np.isclose(weights[b"\x00"], math.log(3 / 2)) and np.isclose(weights[b"\xff"], math.log(3 / 1))


def test_kmedians_separates_clusters():
    rng = np.random.default_rng(2)
    centres = rng.integers(0, 256, (3, 32), dtype=np.uint8)
    bits = np.unpackbits(centres, axis=1)
    members = []
    for c in bits:
        flip = rng.random((40, 256)) < 0.05
        members.append(np.packbits(c ^ flip, axis=1))
    desc = np.vstack(members)
    voc = build_tree(desc, np.zeros(len(desc), int), k=3, levels=1, progress=False)
    assert voc.words == 3
    # Majority-bit centres recover the true centres (5 % noise on 40 members).
    found = {bytes(d) for d in voc.descriptors}
    assert found == {bytes(c) for c in centres}


@pytest.mark.parametrize(
    "content, why",
    [
        ("hello world", "first line"),
        ("10 6 0 0\n0 0 1 2 3", "fields"),
        ("99 6 0 0\n" + "0 1 " + " ".join(["7"] * 32) + " 0.5", "out of range"),
        ("4 3 0 0", "no node"),
        ("4 3 0 0\n0 1 " + " ".join(["300"] * 32) + " 0.5", "descriptor byte"),
    ],
)
def test_wrong_vocabulary_is_refused(tmp_path, content, why):
    path = tmp_path / "voc.txt"
    path.write_text(content)
    with pytest.raises(ValueError, match=why) as err:
        check_vocabulary(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    binary = tmp_path / "voc.bin"
    binary.write_bytes(b"\x89\xff\x00\x10" * 50)
    with pytest.raises(ValueError, match="binary"):
        check_vocabulary(binary)


def test_builder_errors_name_the_problem(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not a png")
    images = textured_images(tmp_path / "img", n=1)
    for argv, expected in (
        ([str(empty)], f"{empty}: no images"),
        ([str(broken)], f"{broken}: unreadable image"),
        ([str(images[0]), "--k", "20", "--features", "10"], "too few for k=20"),
        ([str(tmp_path / "missing")], "missing: not found"),
    ):
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_info:
            main([*argv[:1], str(tmp_path / "v.txt"), *argv[1:]])
        last = capsys.readouterr().err.splitlines()[-1]  # after tqdm's progress (\r-separated)
        assert exit_info.value.code == 2, last
        assert last.startswith("python -m mapping.vocabulary: ") and expected in last
    assert not (tmp_path / "v.txt").exists()


def test_vocabulary_lookup_order(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("PYORBSLAM3_CACHE", str(cache))
    monkeypatch.delenv("PYORBSLAM3_VOCAB", raising=False)
    configured, env = tmp_path / "mine.txt", tmp_path / "env.txt"
    with pytest.raises(FileNotFoundError) as err:
        find_vocabulary(configured)
    msg = str(err.value)
    assert "\n" not in msg
    builder = "python -m mapping.vocabulary"
    for part in (configured, "$PYORBSLAM3_VOCAB: not set", cache / "ORBvoc.txt", builder):
        assert str(part) in msg
    cache.mkdir()
    (cache / "ORBvoc.txt").write_text("x")
    assert find_vocabulary(configured) == cache / "ORBvoc.txt"
    env.write_text("x")
    monkeypatch.setenv("PYORBSLAM3_VOCAB", str(env))
    assert find_vocabulary(None) == env
    configured.write_text("x")
    assert find_vocabulary(configured) == configured


# --------------------------------------------------------------------------- settings
def test_settings_from_intrinsics(tmp_path):
    intr = Intrinsics(376.7245, 376.7245, 319.5, 239.5, 640, 480, depth_scale=5000.0)
    path = write_settings(tmp_path / "s.yaml", intr, fps=5.0, features=1200)
    s = read_settings(path)
    assert (s.fx, s.fy, s.cx, s.cy, s.width, s.height) == (376.7245, 376.7245, 319.5, 239.5, 640, 480)
    assert s.depth_map_factor == 5000.0
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("Camera.fps").isInt() and fs.getNode("Camera.fps").real() == 5
    assert fs.getNode("ORBextractor.nFeatures").real() == 1200
    assert fs.getNode("RGBD.DepthMapFactor").isReal() and fs.getNode("Camera1.cx").isReal()
    fs.release()
    assert set(REQUIRED_KEYS) <= {ln.split(":")[0] for ln in path.read_text().splitlines()}


def test_depth_in_the_settings_units():
    depth = np.array([[0.0, 1.234, 65.535], [np.nan, -1.0, 2.0]], np.float32)
    raw = depth_for_orbslam(depth, 1000.0, depth_scale=1000.0)
    assert raw.dtype == np.float32
    np.testing.assert_allclose(raw, [[0, 1234, 0], [0, 0, 2000]], atol=1e-3)
    np.testing.assert_allclose(depth_for_orbslam(depth, 5000.0)[0, 1], 6170, atol=1e-2)


def _drive(n: int = 12, step: float = 0.05, yaw_deg: float = 2.0) -> np.ndarray:
    """A turning drive: ``step`` metres along x and ``yaw_deg`` about z per frame."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        a = math.radians(yaw_deg * k)
        poses[k, :2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
        poses[k, 0, 3] = step * k
    return poses


def test_an_excursion_is_put_back_between_its_neighbours():
    truth = _drive()
    off = truth.copy()
    off[5, :3, 3] += [1.2, -0.4, 0.3]  # a frame placed 1.3 m off, as after a loop correction
    off[8, :2, :2] = [[0.0, -1.0], [1.0, 0.0]]  # a frame turned by about 74 degrees, in place
    stamps = 0.1 * np.arange(len(truth))
    fixed, repaired = repair_excursions(stamps, off, 0.3, 20.0)
    assert repaired == [5, 8]
    np.testing.assert_allclose(fixed, truth, atol=1e-9)  # midway on a steady drive: the true pose
    assert off[5, 0, 3] == pytest.approx(1.45)  # the input is not changed


def test_excursions_longer_than_allowed_or_without_return_are_kept():
    truth = _drive()
    stamps = 0.1 * np.arange(len(truth))
    two = truth.copy()
    two[4:6, 1, 3] += 0.8
    fixed, repaired = repair_excursions(stamps, two, 0.3, 20.0, longest=2)
    assert repaired == [4, 5]
    np.testing.assert_allclose(fixed, truth, atol=1e-9)
    assert repair_excursions(stamps, two, 0.3, 20.0, longest=1)[1] == []
    moved = truth.copy()
    moved[6:, 1, 3] += 1.0  # the map jumps and stays: a new map, not an excursion
    fixed, repaired = repair_excursions(stamps, moved, 0.3, 20.0)
    assert repaired == [] and np.array_equal(fixed, moved)
    last = truth.copy()
    last[-1, 1, 3] += 1.0  # no frame after it to tell
    assert repair_excursions(stamps, last, 0.3, 20.0)[1] == []


@pytest.mark.parametrize("key", ["Stereo.b", "Camera1.fx", "RGBD.DepthMapFactor", "Viewer.ViewpointF"])
def test_settings_missing_key_refused(tmp_path, key):
    path = write_settings(tmp_path / "s.yaml", K7)
    path.write_text("\n".join(ln for ln in path.read_text().splitlines() if not ln.startswith(key + ":")))
    with pytest.raises(ValueError) as err:
        read_settings(path)
    assert str(err.value) == f"{path}: ORB-SLAM3 settings key {key} is missing"


def test_settings_wrong_type_or_version_refused(tmp_path):
    path = write_settings(tmp_path / "s.yaml", K7)
    text = path.read_text()
    path.write_text(text.replace("Camera.fps: 30", "Camera.fps: 30.0"))
    with pytest.raises(ValueError, match="Camera.fps must be an integer"):
        read_settings(path)
    path.write_text(text.replace("Camera1.fx: 585.0", "Camera1.fx: 585"))
    with pytest.raises(ValueError, match="Camera1.fx must be a real number"):
        read_settings(path)
    path.write_text(text.replace('File.version: "1.0"\n', ""))
    with pytest.raises(ValueError, match="File.version is missing"):
        read_settings(path)


# --------------------------------------------------------------------------- ORB-SLAM3
def test_tracker_refuses_bad_inputs(orbslam3, tmp_path, small_vocab):
    bad_vocab = tmp_path / "voc.txt"
    bad_vocab.write_text("not a vocabulary")
    with pytest.raises(ValueError, match="not a DBoW2 text vocabulary"):
        ORBSLAM3Tracker(K7, bad_vocab)
    settings = write_settings(tmp_path / "s.yaml", K7)
    settings.write_text(settings.read_text().replace("Stereo.ThDepth: 40.0\n", ""))
    with pytest.raises(ValueError, match="Stereo.ThDepth is missing"):
        ORBSLAM3Tracker(K7, small_vocab[0], settings)
    other = write_settings(tmp_path / "o.yaml", Intrinsics(585.0, 585.0, 320.0, 240.0, 320, 240))
    with pytest.raises(ValueError, match="differ from the images"):
        ORBSLAM3Tracker(K7, small_vocab[0], other)


def test_tracking_that_never_initializes_is_one_error(orbslam3, small_vocab):
    tracker = ORBSLAM3Tracker(K7, small_vocab[0], name="blank_sequence")
    grey = np.full((480, 640, 3), 128, np.uint8)
    depth = np.full((480, 640), 1.5, np.float32)
    for i in range(5):
        assert tracker.step(Frame(i, i / 30, grey, depth, f"{i}.png")) is None
    with pytest.raises(ValueError) as err:
        tracker.finish()
    msg = str(err.value)
    assert msg.startswith("blank_sequence: ORB-SLAM3 never initialized tracking over 5 frames")
    assert "\n" not in msg


def test_orbslam3_tracks_sevenscenes(orbslam3, shared_data, tmp_path):
    # Vocabulary from another recording (Open3D's 5 Redwood frames), k=4, L=3.
    vocab, _ = build_vocabulary(
        [shared_data / "open3d_redwood" / "RGBD"], tmp_path / "voc.txt", k=4, levels=3, progress=False
    )
    seq = open_sequence(shared_data / "sevenscenes_redkitchen")
    indices = list(range(80))
    tracker = ORBSLAM3Tracker.for_sequence(seq, vocab, work_dir=tmp_path / "orbslam3")
    online = tracker.run(seq.frames(indices))
    final = tracker.finish()

    assert final.state_counts.get("OK", 0) >= 75 and final.map_resets == 0
    np.testing.assert_allclose(online.poses[0], np.eye(4), atol=1e-6)  # first camera's frame
    truth = seq.poses[online.indices]
    err = trajectory_errors(online.poses, truth, fps=30)
    # Camera-to-world as the dataset's poses: the per-frame motion agrees to millimetres.
    assert err["ate_rmse_m"] < 0.03 and err["rpe_trans_rmse_m_per_frame"] < 0.01
    # Fused keyframes: the project's rule on the tracked poses.
    rule = KeyframeSelector(0.1, 10.0)
    assert [i for i, T in enumerate(online.poses) if rule(T)] == list(online.keyframes)
    assert len(online.keyframes) >= 3

    # Final (bundle-adjusted) poses for every tracked frame, in the same frame as the online ones.
    assert set(final.indices) == set(online.indices)
    final_err = trajectory_errors(final.poses, seq.poses[final.indices])
    assert final_err["ate_rmse_m"] < 0.03
    moved = [np.linalg.norm(final.pose(i)[:3, 3] - T[:3, 3]) for i, T in zip(online.indices, online.poses)]
    assert max(moved) < 0.05
    i0 = int(online.indices[online.keyframes[-1]])
    T0 = online.poses[online.keyframes[-1]]
    np.testing.assert_allclose(final.correction(i0, T0) @ T0, final.pose(i0), atol=1e-9)
    assert len(final.keyframe_indices) >= 3 and set(final.keyframe_indices) <= set(final.indices)
    assert (tmp_path / "orbslam3" / "orbslam3_CameraTrajectory.txt").is_file()
    assert len(final.states) == 80


def test_a_second_camera_in_one_process_is_refused(orbslam3, small_vocab):
    ORBSLAM3Tracker(K7, small_vocab[0]).close()
    other = Intrinsics(376.7, 376.7, 319.5, 239.5, 640, 480)
    with pytest.raises(RuntimeError, match="needs a new process"):
        ORBSLAM3Tracker(other, small_vocab[0], name="twin")


def test_infer_rgbd_maps_on_orbslam3_final_poses(orbslam3, shared_data, tmp_path):
    """poses.source=orbslam3 in the mapping run: frames tracked, keyframes moved to the final
    poses, ATE against the dataset's poses, the states written; nothing fused without a pose."""
    from core.config import to_typed
    from mapping.config import InferRGBDConfig
    from mapping.pipeline import run

    vocab, _ = build_vocabulary(
        [shared_data / "open3d_redwood" / "RGBD"], tmp_path / "voc.txt", k=4, levels=3, progress=False
    )
    cfg = to_typed(
        {
            "input": {"sequence": str(shared_data / "sevenscenes_redkitchen"), "last": 79},
            "poses": {"source": "orbslam3", "vocabulary": str(vocab)},
            "semantics": {"source": "none"},
            "output": {"dir": str(tmp_path / "out"), "clouds": False},
        },
        InferRGBDConfig,
    )
    result = run(cfg)
    m = result.metrics
    assert result.out_dir.name == "sevenscenes_redkitchen_orbslam3"
    assert m["tracking"]["state_counts"].get("OK", 0) >= 75
    assert m["frames_tracked"] + m["skipped"]["no_pose"] + m["skipped"]["empty_depth"] == 80
    assert 3 <= m["tracking"]["keyframes_moved_to_final_pose"] <= m["keyframes"]
    assert m["trajectory"]["ate_rmse_m"] < 0.03
    states = (result.out_dir / "tracking_states.csv").read_text().splitlines()
    assert states[0] == "frame,timestamp,state" and len(states) == 81
    assert (result.out_dir / "orbslam3" / "orbslam3_CameraTrajectory.txt").is_file()
