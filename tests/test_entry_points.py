"""Every entry point's success path on tiny inputs: exit status 0, the files it promises and what
they hold (issue 15 item 1). Each command runs as a user runs it, in a subprocess, and writes
only into tmp_path (Hydra's run folder included)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from seg_data import TINY_TRAINING, write_folder_dataset

from core.classes import GREENHOUSE, UNKNOWN
from core.gridmap import SemanticGridMap
from tests.test_datasets_readers import _labelme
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
