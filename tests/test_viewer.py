"""viewer=rerun: what a mapping run and a planning run log, read back from the recording."""

from __future__ import annotations

import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from test_mapping_pipeline import _config, write_floor_sequence

from core.classes import GREENHOUSE, UNKNOWN, UNKNOWN_COLOUR
from core.config import ConfigError
from core.viewer import UNSEEN, RerunConfig, merge_recordings, open_viewer
from mapping.pipeline import run

pytest.importorskip("rerun")

REPO = Path(__file__).resolve().parents[1]


def read_recording(path: Path) -> dict[str, list[dict]]:
    """Every logged row of the recording by entity path: ``frame`` (None when static) and the
    values of its components (``Archetype:field``), in the order they were logged per entity."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[tuple]] = defaultdict(list)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        frames = batch.column("frame").to_pylist() if "frame" in names else [None] * batch.num_rows
        ids = batch.column("rerun.controls.RowId").to_pylist()  # time-ordered: the logging order
        columns = {n: batch.column(n).to_pylist() for n in names if ":" in n}
        for i, frame in enumerate(frames):
            row = {"frame": frame, **{n: c[i] for n, c in columns.items()}}
            rows[chunk.entity_path.lstrip("/") or "/"].append((ids[i], row))
    return {entity: [row for _, row in sorted(found, key=lambda r: r[0])] for entity, found in rows.items()}


def _image(row: dict, archetype: str = "SegmentationImage") -> np.ndarray:
    fmt = row[f"{archetype}:format"][0]
    return np.array(row[f"{archetype}:buffer"][0], np.uint8).reshape(fmt["height"], fmt["width"])


@pytest.fixture(scope="module")
def mapped(tmp_path_factory) -> tuple:
    """One floor sequence (11 keyframes) mapped with viewer=none and with viewer=rerun."""
    tmp = tmp_path_factory.mktemp("viewer")
    seq = write_floor_sequence(tmp / "floor", np.arange(0.0, 2.01, 0.2))
    plain = run(_config(tmp / "none", seq))
    options = {"rerun.grid_every": 4, "rerun.cloud_points": 300, "rerun.image_scale": 2}
    cfg = _config(tmp / "rerun", seq, **options)
    cfg.viewer = "rerun"
    return seq, plain, run(cfg)


def test_viewer_none_writes_no_recording_and_the_view_does_not_change_the_map(mapped) -> None:
    _, plain, live = mapped
    assert not (plain.out_dir / "live.rrd").exists() and "viewer" not in plain.timings
    np.testing.assert_array_equal(plain.grid.classes, live.grid.classes)
    assert live.timings["viewer"] > 0


def test_the_recording_holds_every_keyframe_and_the_final_map(mapped) -> None:
    seq, _, live = mapped
    rows = read_recording(live.out_dir / "live.rrd")
    keyframes = live.trajectory.keyframes
    assert len(keyframes) == 11
    # one camera pose, image and label image per keyframe, at the keyframe's frame
    for entity in ("world/input/camera/image", "world/input/camera/labels"):
        assert [r["frame"] for r in rows[entity]] == keyframes, entity
    import cv2

    first = cv2.imread(str(seq / "labels" / "0.000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(_image(rows["world/input/camera/labels"][0]), first[::2, ::2])
    camera = [r for r in rows["world/input/camera"] if r.get("Transform3D:translation")]
    np.testing.assert_allclose(
        camera[3]["Transform3D:translation"][0], live.trajectory.poses[3][:3, 3], atol=1e-6
    )
    # each keyframe's cloud: its subsample with the class ids of its points, cleared at the end
    for k in keyframes:
        logged, cleared = rows[f"world/input/cloud/{k:06d}"]
        assert len(logged["Points3D:positions"]) == 300 and set(logged["Points3D:class_ids"]) <= {0, 1, 2, 3}
        assert cleared["Clear:is_recursive"] == [False] and cleared["frame"] == keyframes[-1]
    # the trajectory grows in pieces of grid_every keyframes, each starting where the last ended,
    # cleared at the end for the final poses
    pieces = [rows[f"world/input/trajectory/{p:05d}"] for p in range(3)]
    assert [[len(r["LineStrips3D:strips"][0]) for r in p[:-1]] for p in pieces] == [
        [1, 2, 3, 4],
        [2, 3, 4, 5],
        [2, 3, 4],
    ]
    assert all(p[-1]["Clear:is_recursive"] == [False] for p in pieces)
    joined = np.concatenate([p[-2]["LineStrips3D:strips"][0][k > 0 :] for k, p in enumerate(pieces)])
    (final,) = rows["world/input/trajectory"]
    np.testing.assert_allclose(joined, final["LineStrips3D:strips"][0], atol=1e-6)
    np.testing.assert_allclose(joined, [P[:3, 3] for P in live.trajectory.poses], atol=1e-5)
    # the growing grid: after keyframes 4 and 8, then the map itself (unknown as UNSEEN, top row = largest y)
    grids = rows["map/grid"]
    assert [r["frame"] for r in grids] == [keyframes[3], keyframes[7], keyframes[-1]]
    classes = live.grid.classes.astype(np.int64)
    expected = np.where(classes == UNKNOWN, UNSEEN, classes)[::-1]
    np.testing.assert_array_equal(_image(grids[-1]), expected)
    assert len(rows["map/grid/trajectory"]) == 3
    final = rows["world/map/cloud"]
    assert len(final) == 1 and len(final[0]["Points3D:positions"]) == 11 * 300
    context = [e["class_description"]["info"] for e in rows["/"][0]["AnnotationContext:context"][0]]
    table = {k: (n, c) for k, (n, c) in enumerate(zip(GREENHOUSE.names, GREENHOUSE.palette))}
    table[UNSEEN] = ("unknown", UNKNOWN_COLOUR)
    rgba = {k: (n, (r << 24) | (g << 16) | (b << 8) | 255) for k, (n, (r, g, b)) in table.items()}
    assert {c["id"]: (c["label"], c["color"]) for c in context} == rgba


def test_the_online_mapper_logs_cameras_and_trajectory_and_its_map_at_the_end(mapped, tmp_path) -> None:
    seq, _, _ = mapped
    cfg = _config(tmp_path, seq, **{"online.enabled": True, "online.align_distance": 0.5})
    cfg.viewer = "rerun"
    result = run(cfg)
    rows = read_recording(result.out_dir / "live.rrd")
    assert len(rows["world/input/camera/labels"]) == len(result.trajectory.keyframes) == 11
    assert not [
        e for e in rows if e.startswith("world/input/cloud") or e == "world/map/cloud"
    ]  # it keeps no cloud
    classes = result.grid.classes.astype(np.int64)
    np.testing.assert_array_equal(_image(rows["map/grid"][-1]), np.where(classes < 0, UNSEEN, classes)[::-1])


def test_label_images_are_the_scores_argmax_at_the_logged_size() -> None:
    from mapping.live_view import label_image
    from mapping.semantics import PixelSemantics

    scores = np.zeros((4, 2, 3), np.float32)  # a 1/4 grid of an 8 x 12 frame: class = column
    for col in range(3):
        scores[col, :, col] = 1.0
    valid = np.ones((8, 12), bool)
    valid[:4, :6] = False
    labels = label_image(PixelSemantics(scores, None, (8, 12), valid), 2)
    expected = np.repeat(np.array([[0, 1, 2]]), 2, axis=1).repeat(4, axis=0)  # each grid cell: 2 x 2 logged
    expected[:2, :3] = UNSEEN
    np.testing.assert_array_equal(labels, expected)


def test_the_views_cloud_sample_is_thinned_to_its_cap() -> None:
    from mapping.cloud import CloudChunk, SemanticCloud
    from mapping.live_view import thin

    chunks = [
        CloudChunk(
            np.full((n, 3), k, np.float32),
            np.zeros((n, 3), np.uint8),
            np.zeros((n, 4), np.float32),
            keyframe=k,
        )
        for k, n in enumerate((100, 300, 40))
    ]
    thinned = thin(SemanticCloud(chunks), 200)
    assert [len(c) for c in thinned.chunks] == [25, 75, 10] and [c.keyframe for c in thinned.chunks] == [
        0,
        1,
        2,
    ]
    assert all((c.points == k).all() for k, c in enumerate(thinned.chunks))
    kept = thin(SemanticCloud(chunks), 440).chunks  # within the cap: as it was
    assert len(kept) == 3 and all(a is b for a, b in zip(kept, chunks))


def test_an_unwritable_recording_is_one_error_naming_the_key(tmp_path) -> None:
    (tmp_path / "file").write_text("")
    cfg = RerunConfig(recording=str(tmp_path / "file" / "live.rrd"))
    with pytest.raises(
        ValueError, match=r"rerun.recording: cannot write .*file/live.rrd \(Not a directory\)"
    ):
        open_viewer("rerun", cfg, tmp_path / "unused.rrd", GREENHOUSE)
    with pytest.raises(ValueError, match="rerun.connect: invalid endpoint"):
        open_viewer("rerun", RerunConfig(connect="http://127.0.0.1:9876"), tmp_path / "x.rrd", GREENHOUSE)
    with pytest.raises(ConfigError, match="viewer"):
        open_viewer("matplotlib", RerunConfig(), tmp_path / "x.rrd", GREENHOUSE)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_merged_recordings_hold_both(tmp_path) -> None:
    for name, entity in (("a", "world/a"), ("b", "world/b")):
        viewer = open_viewer("rerun", RerunConfig(), tmp_path / f"{name}.rrd", GREENHOUSE)
        viewer.time(None)
        viewer.points(entity, np.zeros((5, 3)), np.ones(5, int))
        viewer.close()
    rows = read_recording(merge_recordings([tmp_path / "a.rrd", tmp_path / "b.rrd"], tmp_path / "ab.rrd"))
    assert len(rows["world/a"][0]["Points3D:positions"]) == 5 and rows["world/b"][0]["frame"] is None


def test_rerun_is_imported_only_for_viewer_rerun() -> None:
    code = "import sys, mapping.pipeline, planning.pipeline, demo.pipeline; print('rerun' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_planning_run_logs_the_map_and_every_planners_path(tmp_path) -> None:
    from test_planning import greenhouse_map

    from core.config import to_typed
    from planning.config import PlanConfig
    from planning.pipeline import run as plan

    grid = greenhouse_map()
    grid.save(tmp_path / "map.yaml")
    (tmp_path / "task.yaml").write_text("start: entrance\ngoals:\n  - {bed: 2}\nend: exit\n")
    cfg = {
        "map": str(tmp_path / "map.yaml"),
        "task": str(tmp_path / "task.yaml"),
        "robot": {"length_m": 0.5, "width_m": 0.9, "track_width_m": 0.2},
        "output_dir": str(tmp_path / "out"),
        "planners": ["sc_astar", "astar"],
        "viewer": "rerun",
    }
    result = plan(to_typed(cfg, PlanConfig))
    rows = read_recording(tmp_path / "out" / "live.rrd")
    assert [r["frame"] for r in rows["plan/grid"]] == [None]  # static: shown at every time
    classes = grid.classes.astype(np.int64)
    np.testing.assert_array_equal(_image(rows["plan/grid"][0]), np.where(classes < 0, UNSEEN, classes)[::-1])
    for outcome in result.outcomes:
        xy = np.array([(w.x, w.y) for _, w in outcome.waypoints])
        assert len(xy) > 20
        ground = np.array(rows[f"world/plan/{outcome.planner}"][0]["LineStrips3D:strips"][0])
        np.testing.assert_allclose(ground, np.column_stack([xy, np.zeros(len(xy))]), atol=1e-4)
        pixels = np.array(rows[f"plan/grid/{outcome.planner}"][0]["LineStrips2D:strips"][0])
        iy, ix = grid.world_to_cell(xy[:, 0], xy[:, 1])  # each waypoint in its cell's pixel
        np.testing.assert_array_equal(
            np.floor(pixels).astype(int), np.column_stack([ix, grid.shape[0] - 1 - iy])
        )
