import numpy as np
import pytest

from core.classes import GREENHOUSE, UNKNOWN
from core.gridmap import SemanticGridMap, read_authors_csv
from core.io import atomic_path, read_json, write_json
from core.tum import Intrinsics, associate, read_trajectory, write_trajectory


def test_class_lookup_by_name():
    assert GREENHOUSE.id("furrow") == 2
    assert GREENHOUSE.id("paved_path") == 3
    with pytest.raises(KeyError, match="unknown class"):
        GREENHOUSE.id("road")


def test_gridmap_round_trip_yaml_png_npy(tmp_path):
    rng = np.random.default_rng(0)
    classes = rng.integers(-1, 4, size=(7, 11)).astype(np.int8)
    m = SemanticGridMap(classes, 0.05, (1.0, -2.0), metadata={"source": "test"})
    header = m.save(tmp_path / "map")
    back = SemanticGridMap.load(header)
    np.testing.assert_array_equal(back.classes, classes)
    assert back.resolution == 0.05 and back.origin == (1.0, -2.0)
    assert back.metadata == {"source": "test"}
    # Without the .npy the PNG alone restores the map (top row of the PNG is largest y).
    (tmp_path / "map.npy").unlink()
    np.testing.assert_array_equal(SemanticGridMap.load(header).classes, classes)


def test_gridmap_world_cell_conversions():
    m = SemanticGridMap(np.zeros((4, 6), np.int8), 0.5, (-1.0, 2.0))
    iy, ix = m.world_to_cell(np.array([-0.9, 1.9]), np.array([2.1, 3.9]))
    assert iy.tolist() == [0, 3] and ix.tolist() == [0, 5]
    x, y = m.cell_to_world(3, 5)
    assert (x, y) == (1.75, 3.75)


def test_authors_csv_round_trip_unsorted_with_holes(tmp_path):
    classes = np.full((3, 4), UNKNOWN, np.int8)
    classes[0, :] = [0, 1, 2, 3]
    classes[2, 1] = 2
    m = SemanticGridMap(classes, 0.03)
    m.save_csv(tmp_path / "m.csv")
    lines = (tmp_path / "m.csv").read_text().splitlines()
    (tmp_path / "shuffled.csv").write_text("\n".join([lines[0], *reversed(lines[1:])]) + "\n")
    back = read_authors_csv(tmp_path / "shuffled.csv")
    assert back.resolution == pytest.approx(0.03)
    np.testing.assert_array_equal(back.classes, classes)


def test_authors_csv_bad_colour_names_line(tmp_path):
    (tmp_path / "bad.csv").write_text("x,y,R,G,B\n0.015,0.015,0,0,0\n0.045,0.015,1,2,3\n")
    with pytest.raises(ValueError, match=r"bad.csv:3: colour"):
        read_authors_csv(tmp_path / "bad.csv")


def test_real_authors_map(shared_data):
    m = read_authors_csv(shared_data / "paper_grid_maps" / "grid_map_small.csv")
    assert m.resolution == pytest.approx(0.03)
    assert m.shape == (67, 157)
    assert set(np.unique(m.classes)) <= {UNKNOWN, 0, 1, 2, 3}


def test_atomic_path_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "out.json"
    write_json(target, {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("{half")
            raise RuntimeError("killed")
    assert read_json(target) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_trajectory_round_trip(tmp_path):
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("xyz", [[0, 0, 0], [0.1, 0.2, 0.3], [1, -1, 2]]).as_matrix()
    poses[:, :3, 3] = [[0, 0, 0], [1, 2, 3], [-1, 0.5, 2]]
    write_trajectory(tmp_path / "t.txt", np.array([0.0, 0.1, 0.2]), poses)
    t, back = read_trajectory(tmp_path / "t.txt")
    np.testing.assert_allclose(t, [0, 0.1, 0.2])
    np.testing.assert_allclose(back, poses, atol=1e-8)


def test_trajectory_rejects_non_rotation(tmp_path):
    (tmp_path / "t.txt").write_text("0 0 0 0 0 0 0 2\n")
    with pytest.raises(ValueError, match="not a rotation"):
        read_trajectory(tmp_path / "t.txt")


def test_associate_one_to_one_within_tolerance():
    rgb = np.array([0.00, 0.033, 0.066, 0.5])
    depth = np.array([0.001, 0.030, 0.031, 0.070])
    assert associate(rgb, depth, 0.02) == [(0, 0), (1, 2), (2, 3)]


def test_intrinsics_round_trip(tmp_path):
    k = Intrinsics(380.0, 380.0, 320.0, 240.0, 640, 480)
    k.save(tmp_path / "intrinsics.json")
    back = Intrinsics.load(tmp_path / "intrinsics.json")
    np.testing.assert_allclose(back.K, k.K)
    np.testing.assert_allclose(back.depth_to_color, np.eye(4))


def test_calls_timed_in_turns_alternate_and_keep_their_figures() -> None:
    """Warm-up calls first, then one call of each per turn; each keeps its own figures."""
    from core.machine import time_call, time_calls_in_turns

    calls: list[str] = []
    timings = time_calls_in_turns({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")},
                                  repeats=3, warmup=1)
    assert calls == ["a", "b"] * 4
    assert set(timings) == {"a", "b"}
    for t in timings.values():
        assert t["repeats"] == 3 and 0 <= t["min_s"] <= t["median_s"] <= t["max_s"]
    single: list[int] = []
    assert time_call(lambda: single.append(1), repeats=2, warmup=2)["repeats"] == 2 and len(single) == 4
