"""Every entry point's success path on tiny inputs: exit status 0, the files it promises and what
they hold (issue 15 item 1). Each command runs as a user runs it, in a subprocess, and writes
only into tmp_path (Hydra's run folder included)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from seg_data import TINY_TRAINING, write_folder_dataset

from core.classes import GREENHOUSE, IGNORE_LABEL, UNKNOWN
from core.gridmap import SemanticGridMap
from core.tum import Intrinsics, read_file_list, read_trajectory, write_file_list
from datasets.colour_masks import class_table_yaml
from datasets.folder import read_class_file
from datasets.synthetic.survey import CASES
from mapping.vocabulary import check_vocabulary, read_vocabulary
from tests.test_colour_masks import FIELD, _field_set
from tests.test_datasets_readers import _labelme
from tests.test_mapping_pipeline import write_floor_sequence
from tests.test_planning import greenhouse_map

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
TINY_TWIN = [
    "sequence.greenhouse.hall_width=12",
    "sequence.greenhouse.hall_length=10",
    "sequence.greenhouse.pole_spacing=6",
    "sequence.camera.width=64",
    "sequence.camera.height=48",
]


def _run(*argv: str | Path) -> subprocess.CompletedProcess:
    done = subprocess.run([str(a) for a in argv], cwd=REPO, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> dict[str, Path]:
    """train.py (2 iterations at 32 x 32) -> evaluate.py -> export.py, and a 3-frame twin survey
    from ``python -m datasets.synthetic mode=sequence``: the inputs of the mapping tests."""
    root = tmp_path_factory.mktemp("chain")
    data = write_folder_dataset(root / "data", {"train": 2, "val": 1, "test": 2}, size=(32, 32))
    run = root / "run"
    _run(
        PY,
        "train.py",
        "dataset=folder",
        f"dataset.root={data}",
        *TINY_TRAINING,
        f"hydra.run.dir={run}",
    )
    _run(
        PY,
        "evaluate.py",
        f"checkpoints=[{run}]",
        f"output_dir={root / 'evaluate'}",
        "profile.input_size=[32,32]",
        "profile.fps=false",
        "profile.flops=false",
        "progress=false",
        f"hydra.run.dir={root / 'evaluate_hydra'}",
    )
    _run(
        PY,
        "export.py",
        f"run_dir={run}",
        f"output_dir={root / 'export'}",
        f"hydra.run.dir={root / 'export_hydra'}",
    )
    _run(
        PY,
        "-m",
        "datasets.synthetic",
        "mode=sequence",
        "sequence.frames=3",
        *TINY_TWIN,
        f"out_dir={root / 'sequences'}",
        f"hydra.run.dir={root / 'synthetic_hydra'}",
    )
    return {"root": root, "data": data, "run": run, "sequence": root / "sequences" / "greenhouse_56m"}


def test_train_py_writes_its_checkpoints_and_summary(chain) -> None:
    run = chain["run"]
    summary = _json(run / "summary.json")
    assert summary["iterations"] == 2 and 0 <= summary["best_miou"] <= 1
    for name in ("best", "last"):
        meta = _json(run / "checkpoints" / name / "greenhouse.json")
        assert meta["step"] == 2 and meta["input_size"] == [32, 32] and meta["model"] == "segformer_b0"
        assert (run / "checkpoints" / name / "model.safetensors").stat().st_size > 1e6
    assert (run / "checkpoints" / "last" / "training_state.pt").is_file()
    assert [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()][-1] == 2


def test_torchrun_trains_on_two_processes(chain, tmp_path) -> None:
    """``torchrun --nproc_per_node 2 train.py``: two CPU processes (gloo), the batch split between
    them, one run folder written by rank 0 with the same contract as a single process."""
    run = tmp_path / "run"
    torchrun = Path(PY).with_name("torchrun")
    _run(torchrun, "--standalone", "--nproc_per_node", "2", "train.py", "dataset=folder",
         f"dataset.root={chain['data']}", *TINY_TRAINING, f"hydra.run.dir={run}")
    summary = _json(run / "summary.json")
    assert summary["iterations"] == 2 and summary["processes"] == 2
    meta = _json(run / "checkpoints" / "last" / "greenhouse.json")
    assert meta["step"] == 2 and meta["input_size"] == [32, 32]
    assert [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()][-1] == 2


def test_evaluate_py_scores_the_test_split(chain) -> None:
    out = chain["root"] / "evaluate"
    files = {p.name for p in out.iterdir()}
    assert {"comparison.md", "comparison.csv", "comparison.json"} <= files, files
    comparison = _json(out / "comparison.json")
    rows = comparison["rows"] if isinstance(comparison, dict) and "rows" in comparison else comparison
    text = json.dumps(rows)
    assert "segformer_b0" in text and "miou" in text
    assert "segformer_b0" in (out / "comparison.md").read_text()


def test_export_py_writes_a_verified_bundle(chain) -> None:
    out = chain["root"] / "export"
    bundle = out / "bundle"
    assert {p.name for p in bundle.iterdir()} >= {
        "model.onnx",
        "weights.safetensors",
        "classifier.safetensors",
        "metadata.json",
    }
    meta = _json(bundle / "metadata.json")
    assert meta["input_size"] == [32, 32] and meta["classes"]["names"] == list(GREENHOUSE.names)
    assert max(meta["onnx_max_abs_diff"].values()) <= meta["onnx"]["tolerance"]
    assert (out / "model.torchscript.pt").is_file() and (out / "export.json").is_file()


def test_synthetic_sequence_is_a_tum_sequence_with_its_truth(chain) -> None:
    seq = chain["sequence"]
    assert len(list((seq / "rgb").iterdir())) == 3 and len(list((seq / "labels").iterdir())) == 3
    assert _json(seq / "intrinsics.json")["width"] == 64
    assert len((seq / "groundtruth.txt").read_text().split("\n# ")[-1].splitlines()) >= 3
    assert _json(seq / "scene.json")["hall"]["width"] == 12
    assert SemanticGridMap.load(seq / "gt_map.yaml").shape[1] == round(12 / 0.05)


@pytest.mark.parametrize(
    ("source", "extra"),
    [
        ("bundle", ["semantics.bundle={export}/bundle"]),
        ("checkpoint", ["semantics.checkpoint={run}/checkpoints/best", "poses.source=odometry"]),
    ],
)
def test_infer_rgbd_maps_the_survey_with_the_bundle_or_the_checkpoint(chain, source, extra) -> None:
    """infer_rgbd.py with its default config groups (rgbd=synthetic) on the twin's survey: the
    bundle on the given poses, the checkpoint on the built-in odometry."""
    out = chain["root"] / f"map_{source}"
    fill = {"export": chain["root"] / "export", "run": chain["run"]}
    done = _run(
        PY,
        "infer_rgbd.py",
        f"input.sequence={chain['sequence']}",
        f"semantics.source={source}",
        *(e.format(**fill) for e in extra),
        f"output.dir={out}",
        f"hydra.run.dir={out}_hydra",
    )
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    assert f"wrote {folder}" in done.stdout
    grid = SemanticGridMap.load(folder / "grid_map.yaml")
    assert grid.metadata["source"] == source and grid.metadata["poses"] == (
        "odometry" if extra[1:] else "given"
    )
    assert (grid.classes != UNKNOWN).sum() > 0
    for name in (
        "grid_map.csv",
        "grid_map_shares.npy",
        "map.png",
        "poses.txt",
        "metrics.json",
        "config.json",
    ):
        assert (folder / name).is_file(), name
    assert "miou" in json.dumps(_json(folder / "metrics.json"))  # the twin's survey is scored on its truth


def test_python_m_planning_does_the_paper_task_on_the_twin(tmp_path) -> None:
    done = _run(
        PY, "-m", "planning", f"output_dir={tmp_path / 'plan'}", f"hydra.run.dir={tmp_path / 'hydra'}"
    )
    plan = _json(tmp_path / "plan" / "plan.json")
    assert plan["planner"] == "sc_astar" and plan["metrics"]["legs_ok"] == plan["metrics"]["legs"] >= 4
    assert plan["metrics"]["violations"] == 0 and plan["map"] == "twin"
    rows = (tmp_path / "plan" / "plan.csv").read_text().splitlines()
    assert rows[0] == "x,y,heading,action,leg" and len(rows) == len(plan["waypoints"]) + 1
    assert {p.name for p in (tmp_path / "plan").iterdir()} >= {"plan.png", "comparison.md", "astar", "rrt"}
    assert "python -m planning: wrote" in done.stdout


def test_python_m_planning_cleanup_then_plan_on_the_cleaned_map(tmp_path) -> None:
    grid = greenhouse_map(beds=3)
    classes = grid.classes.copy()
    classes[13, 7] = UNKNOWN  # a one-cell seam the cleanup fills
    SemanticGridMap(classes, grid.resolution).save(tmp_path / "map.yaml")
    _run(PY, "-m", "planning.cleanup", f"map={tmp_path / 'map.yaml'}", f"hydra.run.dir={tmp_path / 'hydra'}")
    cleaned = tmp_path / "cleaned"
    assert SemanticGridMap.load(cleaned / "grid_map.yaml").classes[13, 7] != UNKNOWN
    layer = np.load(cleaned / "cleanup_layer.npy")
    assert layer.shape == grid.shape and layer[13, 7] != 0 and (layer != 0).sum() == 1
    (tmp_path / "task.yaml").write_text("goals:\n  - {bed: 2}\nend: exit\n")
    _run(
        PY,
        "-m",
        "planning",
        f"map={cleaned / 'grid_map.yaml'}",
        f"task={tmp_path / 'task.yaml'}",
        "planners=[sc_astar]",
        "robot.length_m=0.5",
        "robot.width_m=0.9",
        "robot.track_width_m=0.2",
        f"output_dir={tmp_path / 'plan'}",
        f"hydra.run.dir={tmp_path / 'hydra'}",
    )
    plan = _json(tmp_path / "plan" / "plan.json")
    assert plan["metrics"]["status"] == "ok" and plan["cleanup"] is not None


def test_python_m_datasets_synthetic_renders_a_segmentation_data_set(tmp_path) -> None:
    out = tmp_path / "segmentation"
    _run(
        PY,
        "-m",
        "datasets.synthetic",
        "dataset.greenhouses=1",
        "dataset.hall_widths=[12.0]",
        "dataset.hall_length=10",
        "dataset.greenhouse.pole_spacing=6",
        "dataset.growth_stages=[7,14,21]",
        "dataset.conditions=[overcast]",
        "dataset.views_per_condition=1",
        "dataset.camera.width=64",
        "dataset.camera.height=48",
        f"out_dir={out}",
        f"hydra.run.dir={tmp_path / 'hydra'}",
    )
    rows = (out / "splits.csv").read_text().splitlines()
    assert rows[0] == "name,split,greenhouse,growth_stage" and len(rows) == 4
    for row in rows[1:]:
        name = row.split(",")[0]
        image, label = (
            cv2.imread(str(out / "images" / f"{name}.png")),
            cv2.imread(str(out / "labels" / f"{name}.png"), cv2.IMREAD_UNCHANGED),
        )
        assert image.shape == (48, 64, 3) and label.shape == (48, 64) and label.max() < len(GREENHOUSE)
    assert _json(out / "dataset.json")["classes"]["names"] == list(GREENHOUSE.names)


def test_python_m_datasets_labelme_converts_a_folder(tmp_path) -> None:
    image = np.full((20, 30, 3), 90, np.uint8)
    shapes = [{"label": "furrow", "shape_type": "rectangle", "points": [[0, 0], [9, 19]]}]
    for group in ("gh1_d7", "gh2_d14", "gh3_d21"):
        (tmp_path / "src" / group).mkdir(parents=True)
        _labelme(tmp_path / "src" / group / "a.json", image, shapes, embed=True)
    done = _run(PY, "-m", "datasets.labelme", tmp_path / "src", tmp_path / "out")
    assert "splits.csv" in done.stdout
    label = cv2.imread(str(tmp_path / "out" / "labels" / "gh1_d7__a.png"), cv2.IMREAD_UNCHANGED)
    assert (label[:, :10] == GREENHOUSE.id("furrow")).all() and (
        label[:, 10:] == GREENHOUSE.id("background")
    ).all()
    assert len((tmp_path / "out" / "splits.csv").read_text().splitlines()) == 4


def test_python_m_engine_sweep_writes_the_table(tmp_path) -> None:
    for job, miou in enumerate((0.4, 0.6)):
        cfg = {
            "model": {"name": "segformer_b0"},
            "optimizer": {"name": "adamw", "lr": 1e-4 * (job + 1), "weight_decay": 0.01},
            "loss": {"alpha": 0.7, "class_weights": "inverse_frequency"},
        }
        summary = {
            "config": cfg,
            "best_miou": miou,
            "best_step": 10,
            "iterations": 20,
            "best_metrics": {"per_class": {"furrow": {"iou": miou / 2}}},
        }
        (tmp_path / str(job)).mkdir()
        (tmp_path / str(job) / "summary.json").write_text(json.dumps(summary))
    done = _run(PY, "-m", "engine.sweep", tmp_path)
    table = (tmp_path / "table.md").read_text().splitlines()
    assert "0.6000" in table[2] and "0.4000" in table[3] and "wrote" in done.stdout
    assert (tmp_path / "table.csv").read_text().count("\n") == 3


def test_python_m_demo_runs_every_stage_and_reports_them(tmp_path) -> None:
    """``python -m demo`` on a tiny set-up: a 2-iteration model from 4 rendered images, the survey
    at 1 frame/s mapped on its true poses (ORB-SLAM3 is the default; its vocabulary is too slow
    for a test). Such a model maps no furrows, so the planner may leave legs undone: the demo then
    exits 1 with one line that says which stage and why, after writing the whole report."""
    train = [*TINY_TRAINING, "+dataset.synthetic.greenhouses=4", "+dataset.synthetic.growth_stages=[21]",
             "+dataset.synthetic.conditions=[sunny]", "+dataset.synthetic.views_per_condition=1",
             "+dataset.synthetic.split_ratios=[0.5,0.25,0.25]"]
    quoted = ",".join(f"'{o}'" for o in train)
    argv = [PY, "-m", "demo", f"out_dir={tmp_path / 'out'}", f"data_dir={tmp_path / 'data'}", "survey_fps=1",
            "poses=given", "reference_map=false", f"train_overrides=[{quoted}]",
            "evaluate_overrides=['profile.repeats=1']", f"hydra.run.dir={tmp_path / 'hydra'}"]
    done = subprocess.run([str(a) for a in argv], cwd=REPO, capture_output=True, text=True, timeout=600)
    out = tmp_path / "out"
    stages = _json(out / "stages.json")
    assert list(stages["seconds"]) == ["data", "train", "evaluate", "export", "map", "cleanup", "plan",
                                       "plan_on_truth"]
    assert set(stages["failed"]) <= {"plan", "plan_on_truth"}  # a tiny model's map; nothing else fails
    last = done.stderr.strip().splitlines()[-1]
    if stages["failed"]:
        assert done.returncode == 1 and last.startswith("python -m demo: report written, but stage 'plan")
        assert "Traceback" not in done.stderr
    else:
        assert done.returncode == 0, done.stderr[-3000:]
    report = (out / "report.md").read_text()
    for section in ("## 1. Segmentation", "## 2. Semantic map", "## 3. The paper's task", "## 4. Timings"):
        assert section in report
    assert "the survey's TRUE poses" in report  # a figure on ground truth says so
    for promised in ("train/summary.json", "evaluate/comparison.json", "export/bundle/metadata.json",
                     "map/demo_survey_given/grid_map.yaml", "cleanup/cleanup.json", "plan/plan.json",
                     "plan_on_truth/plan.json", "map_vs_truth.png"):
        assert (out / promised).is_file(), promised
    # skip_existing: every stage's outputs are there, so nothing runs again and the report is rebuilt
    again = subprocess.run([*map(str, argv), "skip_existing=true"], cwd=REPO, capture_output=True, text=True,
                           timeout=120)
    assert (again.stdout + again.stderr).count("outputs exist, skipped") == len(stages["seconds"])

    def figures(text: str) -> list[str]:  # without the "Run <time> on <machine, load average>" line
        return [line for line in text.splitlines() if not line.startswith("Run ")]

    assert figures((out / "report.md").read_text()) == figures(report)


def test_python_m_benchmarks_renders_the_results_page(tmp_path) -> None:
    """``python -m benchmarks --render-only``: the page from the result files, sections of other
    machines' runs kept; an unknown benchmark is one line and exit status 2."""
    from core.machine import machine_info

    results = tmp_path / "bench"
    results.mkdir()
    (results / "planning.json").write_text(json.dumps({
        "part": "planning", "title": "SC-A* planning", "machine": machine_info(),
        "table": [{"measure": "time per leg", "ours": 0.0123, "reference": 1.5, "reference_name": "literal",
                   "ratio": 122.0, "unit": "s", "goal": "< 0.05 s"}],
    }))
    page = tmp_path / "RESULTS.md"
    page.write_text("# Benchmark results\n\n## Mapping (run elsewhere)\n\n| kept | row |\n")
    args = ["--render-only", "--results-dir", results, "--page", page]
    done = _run(PY, "-m", "benchmarks", *args)
    text = page.read_text()
    assert f"wrote {page}" in done.stdout
    assert "## SC-A* planning" in text and "| time per leg | 0.0123 | s | 1.50 | literal | 122.0 |" in text
    assert "## Mapping (run elsewhere)" in text and "| kept | row |" in text
    bad = subprocess.run([PY, "-m", "benchmarks", "nosuch", *map(str, args)], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "unknown benchmarks ['nosuch']" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr


# ----------------------------------------------------------------------------------------------
# Commands run from a temporary working folder, the repository on the path by PYTHONPATH (as a
# clean clone without an install needs): a relative default output lands in tmp_path.
def _run_in(folder: Path, *argv: str | Path, timeout: int = 300) -> subprocess.CompletedProcess:
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    done = subprocess.run([str(a) for a in argv], cwd=folder, env={**os.environ, "PYTHONPATH": path},
                          capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    return done


@pytest.fixture(scope="module")
def floor(tmp_path_factory) -> Path:
    """The mapping tests' floor sequence (TUM layout, true poses): 10 frames 5 cm apart."""
    return write_floor_sequence(tmp_path_factory.mktemp("floor") / "floor", np.arange(10) * 0.05)


def test_python_m_datasets_colour_masks_converts_a_folder(tmp_path) -> None:
    """RGB and palette masks of a 3-class table (--classes), suffixes cut, white declared 'not
    labelled' (--ignore-colour): the labels are the class ids, the images the source files."""
    images, masks, truth = _field_set(tmp_path / "src")
    rgb = np.asarray(FIELD.palette, np.uint8)[truth["002"]]
    rgb[:2, :4] = 255  # 8 white pixels in an RGB mask
    cv2.imwrite(str(masks / "002_annotation.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    (tmp_path / "field.yaml").write_text(class_table_yaml(FIELD))
    done = _run_in(tmp_path, PY, "-m", "datasets.colour_masks", images, masks, "out",
                   "--classes", "field.yaml", "--image-suffix", "_image", "--mask-suffix", "_annotation",
                   "--ratios", "0.5", "0.34", "0.16", "--ignore-colour", "255,255,255", "--no-progress")
    out = tmp_path / "out"
    assert done.stdout.startswith("wrote out: 3 train, 2 val, 1 test images;")
    assert "8 pixels ignored" in done.stdout
    assert "train with: python train.py dataset=folder dataset.root=out" in done.stdout
    truth["002"][:2, :4] = IGNORE_LABEL
    for name, ids in truth.items():
        label = cv2.imread(str(out / "labels" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(label, ids, err_msg=name)
        assert (out / "images" / f"{name}.png").read_bytes() == (images / f"{name}_image.png").read_bytes()
    rows = (out / "splits.csv").read_text().splitlines()
    assert rows[0] == "name,split,greenhouse,growth_stage"
    assert sorted(r.split(",")[0] for r in rows[1:]) == sorted(truth)
    assert read_class_file(out) == FIELD
    report = _json(out / "conversion.json")
    counts = np.bincount(np.concatenate([t.ravel() for t in truth.values()]), minlength=256)
    assert report["class_pixels"] == dict(zip(FIELD.names, counts[:3].tolist()))
    assert report["ignored_pixels"] == 8 and report["unknown_colours"] == {}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["field.yaml", "out", "src"]  # no leftovers


def _texture(rng: np.random.Generator) -> np.ndarray:
    """A 320 x 240 blocky random grey picture: ORB corners everywhere (the floor's are too few)."""
    return cv2.resize(rng.integers(0, 256, (30, 40), np.uint8), (320, 240), interpolation=cv2.INTER_NEAREST)


def _textured_sequence(folder: Path, frames: int, rng: np.random.Generator) -> Path:
    """A TUM folder of ``frames`` textured colour frames over a flat depth of 1 m."""
    for sub in ("rgb", "depth"):
        (folder / sub).mkdir(parents=True)
    names = [f"{k}.png" for k in range(frames)]
    for name in names:
        cv2.imwrite(str(folder / "rgb" / name), cv2.cvtColor(_texture(rng), cv2.COLOR_GRAY2BGR))
        cv2.imwrite(str(folder / "depth" / name), np.full((240, 320), 1000, np.uint16))
    stamps = np.arange(frames) / 10
    write_file_list(folder / "rgb.txt", stamps, [f"rgb/{n}" for n in names], "colour")
    write_file_list(folder / "depth.txt", stamps, [f"depth/{n}" for n in names], "depth")
    Intrinsics(300.0, 300.0, 160.0, 120.0, 320, 240).save(folder / "intrinsics.json")
    return folder


def test_python_m_mapping_vocabulary_builds_a_dbow2_text_vocabulary(tmp_path) -> None:
    """From a folder of 3 images and an RGB-D sequence of 4 frames: a k = 4, L = 3 tree in DBoW2's
    text format (header, parents before children, at most k children each, leaves no deeper than
    L, IDF weights ln((N + 1) / n_i) on the leaves only), which the run-time check accepts."""
    rng = np.random.default_rng(0)
    (tmp_path / "images").mkdir()
    for i in range(3):
        cv2.imwrite(str(tmp_path / "images" / f"{i}.png"), _texture(rng))
    _textured_sequence(tmp_path / "seq", 4, rng)
    done = _run_in(tmp_path, PY, "-m", "mapping.vocabulary", "images", "seq", "voc.txt", "--k", "4",
                   "--levels", "3", "--images", "7", "--features", "300")
    words, nodes, descriptors, images = (int(v) for v in re.match(
        r"wrote voc\.txt: (\d+) words, (\d+) nodes \(k=4, L=3\) from (\d+) descriptors of (\d+) images",
        done.stdout).groups())
    assert images == 7 and 7 * 100 <= descriptors <= 7 * 300
    text = (tmp_path / "voc.txt").read_text()
    assert text.split("\n")[0] == "4 3 0 0" and not text.endswith("\n")
    vocab = read_vocabulary(check_vocabulary(tmp_path / "voc.txt"))
    assert (vocab.k, vocab.levels, vocab.words, len(vocab.parents)) == (4, 3, words, nodes)
    assert words <= descriptors
    ids = np.arange(1, nodes + 1)
    assert (vocab.parents < ids).all() and np.bincount(vocab.parents).max() <= 4
    depth = np.zeros(nodes + 1, int)
    for node, parent in zip(ids, vocab.parents):
        depth[node] = depth[parent] + 1
    assert depth[1:][vocab.leaves].max() <= 3 and not set(ids[vocab.leaves]) & set(vocab.parents)
    assert (vocab.weights[~vocab.leaves] == 0).all()
    leaf_weights = vocab.weights[vocab.leaves]
    assert (leaf_weights > 0).all() and leaf_weights.max() <= np.log(images + 1) + 1e-6


def test_python_m_mapping_odometry_tracks_the_floor_sequence(tmp_path, floor) -> None:
    """--frames 6 of the 10: one JSON line with the run's figures, scored against the true poses
    of the sequence (0.25 m driven)."""
    done = _run_in(tmp_path, PY, "-m", "mapping.odometry", floor, "--frames", "6")
    (line,) = done.stdout.strip().splitlines()
    summary = json.loads(line)
    assert summary["sequence"] == str(floor) and summary["frames"] == 6 and summary["failures"] == 0
    assert 1 <= summary["keyframes"] <= 6 and summary["loops_kept"] == 0
    assert summary["ate_online_m"] < 0.05 and summary["ate_final_m"] < 0.05


# The command has no option for a smaller survey: each case is 201 frames at 640 x 480 (15-40 s
# on this machine). So the child process shortens the case survey (to 13 frames) and the camera
# before it calls main() as ``python -m`` would; argument parsing, rendering, the contact sheet and
# the summary are the command's own.
SHORT_CASES = """
import functools, sys
import datasets.synthetic.survey as survey
survey.CASE_SURVEY.update(end_x=1.5, fps=2.0)
survey.CameraConfig = functools.partial(survey.CameraConfig, width=64, height=48)
sys.exit(survey.main())
"""


def test_python_m_datasets_synthetic_survey_renders_the_geometry_cases(tmp_path) -> None:
    done = _run_in(tmp_path, PY, "-c", SHORT_CASES, "cases", "cases", "flat_beds", "sloped_floor")
    lines = done.stdout.strip().splitlines()
    assert [line.split(":")[0].strip() for line in lines] == ["flat_beds", "sloped_floor"]
    assert all(" 13 frames in " in line for line in lines)
    assert "below the lower bed 0.000 m (0.000..0.000); floor rise 0.00 m" in lines[0]
    # 3 degrees over the beds' 30 m
    assert re.search(r"below the lower bed 0\.1\d\d m .*floor rise 1\.\d\d m$", lines[1])
    for name in ("flat_beds", "sloped_floor"):
        seq = tmp_path / "cases" / name
        generator = _json(seq / "generator.json")
        assert generator["survey"]["greenhouse"] == CASES[name] and generator["survey"]["hall_width"] == 20
        for sub in ("rgb", "depth", "labels"):
            files = sorted((seq / sub).iterdir())
            assert len(files) == 13
            assert cv2.imread(str(files[-1]), cv2.IMREAD_UNCHANGED).shape[:2] == (48, 64)
        assert len(read_file_list(seq / "rgb.txt")[0]) == 13
        assert len(read_trajectory(seq / "groundtruth.txt")[1]) == 13
        assert _json(seq / "scene.json")["hall"]["width"] == 20
        assert SemanticGridMap.load(seq / "gt_map.yaml").shape[1] == round(20 / 0.05)
    sheet = cv2.imread(str(tmp_path / "cases" / "contact_sheet.jpg"))
    assert sheet.shape == (2 * 240, 3 * 320, 3)  # a row per case: colour | labels | depth
