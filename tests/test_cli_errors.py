"""Every command's contract for bad input (core/cli.py, docs/errors.md): one line, exit status 2."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from seg_data import TINY_TRAINING, write_folder_dataset

from core.classes import GREENHOUSE, UNKNOWN
from core.cli import BAD_INPUT, ArgumentParser, fail, message, one_line_errors
from core.config import ConfigError, to_plain, to_typed
from core.gridmap import SemanticGridMap
from engine.config import TrainConfig
from tests.test_datasets_readers import _labelme
from tests.test_mapping_pipeline import write_floor_sequence
from tests.test_planning import greenhouse_map

REPO = Path(__file__).resolve().parents[1]


def test_messages_are_one_line_and_name_the_file(capsys) -> None:
    assert message(FileNotFoundError(2, "No such file or directory", "/x/y.png")) == (
        "/x/y.png: No such file or directory"
    )
    assert message(ValueError("a.yaml: bad\n  header")) == "a.yaml: bad header"
    assert message(KeyError("bed 9 is not on the map")) == "bed 9 is not on the map"  # no quotes
    assert message(ValueError()) == "ValueError"
    with pytest.raises(SystemExit) as exit_info:
        fail("prog", "prog: already prefixed\nsecond line")
    assert exit_info.value.code == BAD_INPUT
    assert capsys.readouterr().err == "prog: already prefixed second line\n"


def test_expected_errors_become_one_line_and_others_keep_their_traceback(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info, one_line_errors("prog"):
        raise ConfigError("batch_size: must be positive, got 0")
    assert (
        exit_info.value.code == 2 and capsys.readouterr().err == "prog: batch_size: must be positive, got 0\n"
    )

    class Special(RuntimeError):
        pass

    with pytest.raises(SystemExit), one_line_errors("prog", Special):
        raise Special("named by the command")
    assert capsys.readouterr().err == "prog: named by the command\n"
    with pytest.raises(ZeroDivisionError), one_line_errors("prog"):  # a bug is not an input error
        _ = 1 / 0


def test_hydra_full_error_shows_the_traceback(monkeypatch) -> None:
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(ConfigError), one_line_errors("prog"):
        raise ConfigError("key: bad")


def test_argparse_usage_errors_are_one_line(capsys) -> None:
    parser = ArgumentParser(prog="python -m tool")
    parser.add_argument("folder")
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args([])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == (
        "python -m tool: error: the following arguments are required: folder (see --help)\n"
    )


def test_hydra_errors_of_composition_and_of_the_task_are_one_line(tmp_path) -> None:
    """Through a real Hydra program: an unknown key (Hydra's own error), a key outside the schema
    and a missing file (the task's) each give one line and exit 2; the empty run folder goes."""
    for override, expected in (
        ("foo=1", "python -m planning: Could not override 'foo'. To append to your config use +foo=1"),
        ("+foo=1", "python -m planning: foo: Key 'foo' not in 'PlanConfig'"),
        (f"map={tmp_path / 'none.yaml'}", "none.yaml: grid map header not found"),
    ):
        run_dir = tmp_path / "run"
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "planning",
                override,
                f"hydra.run.dir={run_dir}",
                f"output_dir={tmp_path / 'out'}",
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.count("\n") == 1 and expected in done.stderr, done.stderr
        assert not run_dir.exists() and not (tmp_path / "out").exists()


def test_a_sweep_stops_at_its_first_bad_job_and_keeps_the_jobs_done_before(tmp_path) -> None:
    """``python -m planning -m map=GOOD,MISSING,GOOD``: job 0 plans, job 1 ends the command in one
    line with exit status 2, job 2 never starts; job 0's results and the sweep's record stay."""
    greenhouse_map().save(tmp_path / "map.yaml")
    _write(tmp_path / "task.yaml", "goals:\n  - {bed: 2}\nend: exit\n")
    good, sweep = tmp_path / "map.yaml", tmp_path / "sweep"
    done = subprocess.run(
        [
            PY,
            "-m",
            "planning",
            "-m",
            f"map={good},{tmp_path / 'none.yaml'},{good}",
            f"task={tmp_path / 'task.yaml'}",
            "planners=[sc_astar]",
            "robot.length_m=0.5",
            "robot.width_m=0.9",
            "robot.track_width_m=0.2",
            "output_dir=${hydra:runtime.output_dir}",
            f"hydra.sweep.dir={sweep}",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr == f"python -m planning: {tmp_path / 'none.yaml'}: grid map header not found\n"
    assert sorted(p.name for p in sweep.iterdir()) == ["0", "multirun.yaml"]
    assert json.loads((sweep / "0" / "plan.json").read_text())  # the finished job's plan


def test_every_hydra_command_lists_the_callback_that_undoes_its_writes() -> None:
    """Each config a ``hydra_main`` command runs on lists ``core.cli.NoPartialOutput``
    (conf/hydra/callbacks/no_partial_output.yaml), so that a bad input leaves no run folder, log
    or ``multirun.yaml`` behind (docs/errors.md)."""
    found = re.compile(r'hydra_main\(\s*"[^"]+",\s*"(\w+)"')
    sources = [p for p in REPO.rglob("*.py") if not {".venv", "tests"} & set(p.parts) and p.name != "cli.py"]
    names = {name for p in sources for name in found.findall(p.read_text())}
    assert {"train", "evaluate", "export", "infer_rgbd", "plan", "cleanup", "demo", "synthetic"} <= names
    for name in sorted(names):
        defaults = yaml.safe_load((REPO / "conf" / f"{name}.yaml").read_text())["defaults"]
        assert {"override hydra/callbacks": "no_partial_output"} in defaults, name
    callback = yaml.safe_load((REPO / "conf" / "hydra" / "callbacks" / "no_partial_output.yaml").read_text())
    assert callback == {"no_partial_output": {"_target_": "core.cli.NoPartialOutput"}}


def test_the_snapshot_puts_hydras_files_back_and_removes_only_folders_it_did_not_see(tmp_path) -> None:
    """``core.cli._Tree``, as ``NoPartialOutput`` uses it: a file that appeared goes, a log that
    was appended to is cut back (bytes and time), a rewritten kept file gets its old bytes; a
    folder that appeared goes with its new empty parents, one that was there (even empty) stays."""
    from core.cli import _Tree

    root = tmp_path / "runs"
    (root / "empty").mkdir(parents=True)
    log = _write(root / "job.log", "an earlier run\n")
    record = _write(root / ".hydra" / "config.yaml", "lr: 0.1\n")
    os.utime(log, ns=(1, 10**18))
    before = _Tree.take(root, depth=2, keep=lambda parts: ".hydra" in parts[:-1])
    with log.open("a") as f:
        f.write("the failed run\n")
    record.write_text("lr: -1\n")
    new = _write(root / "new" / "deeper" / "x.log", "new")
    for path in (log, record, new, root / "empty" / "none.log"):
        before.put_back(path)
    assert log.read_text() == "an earlier run\n" and log.stat().st_mtime_ns == 10**18
    assert record.read_text() == "lr: 0.1\n" and not new.exists()
    before.remove_created_folders(new.parent)
    before.remove_created_folders(root / "empty")
    assert sorted(p.name for p in root.iterdir()) == [".hydra", "empty", "job.log"]
    fresh = _Tree.take(tmp_path / "a" / "b", depth=3, keep=lambda parts: False)
    (tmp_path / "a" / "b" / "0").mkdir(parents=True)
    fresh.remove_created_folders(tmp_path / "a" / "b" / "0")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]


# ---------------------------------------------------------------------------- the bad-input table
# Each row: a command given one bad input, the one line it must end with, its exit status. Every
# row runs in its own folder; the inputs and a previous output are written there first (Hydra's
# run or sweep folder in it too), and the folder must hold exactly the same folders and files
# with the same bytes afterwards (nothing damaged, no partial output, no Hydra leftovers).
# docs/errors.md lists the same rows (test_the_docs_list_every_row).

PY = sys.executable
PROGRESS = re.compile(r"\d+%\|")  # tqdm's progress lines on stderr, not messages


@dataclass(frozen=True)
class Row:
    id: str
    setup: Callable[[Path], list[str]]  # writes the inputs into the folder; returns the command line
    expected: str  # part of the one line on stderr, after the command's name
    status: int = BAD_INPUT
    env: dict[str, str] = field(default_factory=dict)


def _old_run(run: Path) -> Path:
    """What a previous training run left in ``run`` (must survive a failed new run)."""
    (run / "checkpoints" / "best").mkdir(parents=True)
    (run / "checkpoints" / "best" / "greenhouse.json").write_text('{"step": 40}')
    (run / "metrics.jsonl").write_text('{"step": 40}\n')
    return run


def _dataset(folder: Path, damage: Callable[[Path], object] | None = None) -> Path:
    root = write_folder_dataset(folder / "data", {"train": 2, "val": 1, "test": 1}, size=(32, 32))
    if damage is not None:
        damage(root)
    return root


def _train(folder: Path, damage: Callable[[Path], object] | None = None, *extra: str) -> list[str]:
    root = _dataset(folder, damage)
    run = _old_run(folder / "run")
    return [
        PY,
        "train.py",
        "dataset=folder",
        f"dataset.root={root}",
        *TINY_TRAINING,
        f"hydra.run.dir={run}",
        *extra,
    ]


def _resumable(folder: Path, *changed: str, state: bytes | None = b"not a zip") -> list[str]:
    """A run folder whose last/ was trained with the command's config (up to ``changed``)."""
    argv = _train(folder)
    overrides = [a for a in argv[2:] if not a.startswith("hydra.")] + [f"run_dir={folder / 'run'}"]
    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        cfg = to_typed(compose("train", overrides=overrides), TrainConfig)
    last = folder / "run" / "checkpoints" / "last"
    last.mkdir(parents=True)
    (last / "greenhouse.json").write_text(json.dumps({"step": 2, "config": to_plain(cfg)}))
    if state is not None:
        (last / "training_state.pt").write_bytes(state)
    return [*argv, "resume=true", *changed]


def _label(value: np.ndarray) -> Callable[[Path], object]:
    return lambda root: cv2.imwrite(str(root / "labels" / "train_000.png"), value)


def _sequence(folder: Path, damage: Callable[[Path], object] | None = None, **options) -> Path:
    seq = write_floor_sequence(folder / "seq", np.linspace(0.0, 0.6, 4), **options)
    if damage is not None:
        damage(seq)
    return seq


def _infer(folder: Path, seq: Path | str, *extra: str) -> list[str]:
    out = folder / "out"
    (out / "old_map").mkdir(parents=True)
    (out / "old_map" / "grid_map.yaml").write_text("resolution: 0.05\n")
    return [
        PY,
        "infer_rgbd.py",
        f"input.sequence={seq}",
        "semantics.source=labels",
        "fusion.rho=2",
        f"output.dir={out}",
        _hydra(folder),
        *extra,
    ]


def _plan(
    folder: Path,
    grid: SemanticGridMap | None = None,
    task: str | None = None,
    map_name: str = "map.yaml",
    *extra: str,
) -> list[str]:
    if grid is not None:
        grid.save(folder / "map.yaml")
    task_path = folder / "task.yaml"
    task_path.write_text(task if task is not None else "goals:\n  - {bed: 2}\nend: exit\n")
    out = folder / "out"
    out.mkdir()
    (out / "plan.json").write_text('{"old": true}')
    return [
        PY,
        "-m",
        "planning",
        f"map={folder / map_name}",
        f"task={task_path}",
        "planners=[sc_astar]",
        "robot.length_m=0.5",
        "robot.width_m=0.9",
        "robot.track_width_m=0.2",
        f"output_dir={out}",
        _hydra(folder),
        *extra,
    ]


def _npy(folder: Path, array: np.ndarray, header: str | None = None) -> None:
    np.save(folder / "map.npy", array)
    (folder / "map.yaml").write_text(header or "array: map.npy\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\n")


def _unwritable_recording(folder: Path) -> str:
    """A ``rerun.recording`` override below a file."""
    _write(folder / "notes.txt", "x")
    return f"rerun.recording={folder / 'notes.txt' / 'live.rrd'}"


def _write(path: Path, text: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def _hydra(folder: Path) -> str:
    """Hydra's run folder inside the row's folder, not there before: a failed run must not leave it."""
    return f"hydra.run.dir={folder / 'hydra'}"


def _multirun(argv: list[str], sweep_dir: Path, *sweeps: str, flag: str = "-m") -> list[str]:
    """``argv`` as a Hydra multirun (``-m`` after the script or module) into ``sweep_dir``."""
    at = 3 if argv[1] == "-m" else 2
    return [*argv[:at], flag, *argv[at:], *sweeps, f"hydra.sweep.dir={sweep_dir}"]


def _old_sweep(sweep: Path) -> Path:
    """What an earlier sweep left in ``sweep`` (its record and two finished jobs): must survive."""
    _write(sweep / "multirun.yaml", "hydra:\n  mode: MULTIRUN\n")
    for job in ("0", "1"):
        _old_run(sweep / job)
        _write(sweep / job / "summary.json", '{"best_miou": 0.5}')
    return sweep


def _export_int8(folder: Path, counts: dict[str, int], classes: dict | None = None) -> list[str]:
    """export.py on a checkpoint trained on ``folder/data`` (its greenhouse.json is all the INT8
    checks read), a tiny data set with ``counts`` images per split and, if given, its classes.yaml."""
    data = write_folder_dataset(folder / "data", counts, size=(32, 32))
    if classes is not None:
        _write(data / "classes.yaml", yaml.safe_dump(classes))
    meta = {
        "model": "segformer_b0",
        "classes": GREENHOUSE.to_dict(),
        "input_size": [32, 32],
        "config": {"dataset": {"root": str(data), "layout": "folder"}},
    }
    checkpoint = _write(folder / "run" / "checkpoints" / "best" / "greenhouse.json", json.dumps(meta)).parent
    return [PY, "export.py", f"checkpoint={checkpoint}", f"output_dir={folder / 'out'}", _hydra(folder)]


OTHER_CLASSES = {"names": ["soil", "weed"], "palette": [[0, 0, 0], [9, 9, 9]]}
PALETTE_LABEL = np.tile(np.array([0, 127, 0], np.uint8), (32, 32, 1))  # a colour picture, not ids

ROWS = [
    # train.py: the data set
    Row(
        "train-label-size",
        lambda f: _train(f, _label(np.zeros((16, 32), np.uint8))),
        "train.py: {f}/data/labels/train_000.png: label size (16, 32) differs from image",
    ),
    Row(
        "train-colour-label",
        lambda f: _train(f, _label(PALETTE_LABEL)),
        "labels/train_000.png: a label must be a single-channel image of class ids, not a colour picture",
    ),
    Row(
        "train-corrupt-label",
        lambda f: _train(f, lambda r: _write(r / "labels" / "train_000.png", b"\x89PNG\r\n")),
        "labels/train_000.png: cannot decode the image (corrupt or not an image file)",
    ),
    Row(
        "train-listed-file-missing",
        lambda f: _train(f, lambda r: (r / "images" / "train_001.png").unlink()),
        "data/splits.csv:3: no image images/train_001{.png,.jpg,.jpeg}",
    ),
    Row(
        "train-label-ids-out-of-range",
        lambda f: _train(f, _label(np.full((32, 32), 7, np.uint8))),
        "labels/train_000.png: label values [7] are outside 0..3 (and 255 = ignore)",
    ),
    Row(
        "train-splits-bad-header",
        lambda f: _train(f, lambda r: _write(r / "splits.csv", "name,split\n")),
        "data/splits.csv: missing columns ['greenhouse', 'growth_stage']",
    ),
    Row(
        "train-mistyped-root",
        lambda f: [
            PY,
            "train.py",
            f"dataset.root={f / 'segmentaton'}",
            *TINY_TRAINING,
            f"hydra.run.dir={_old_run(f / 'run')}",
        ],
        "segmentaton does not exist (the twin's data set is rendered on first use only into "
        "data/synthetic/segmentation; give dataset.generate_synthetic=true",
    ),
    # train.py: the config
    Row(
        "train-unknown-key",
        lambda f: _train(f, None, "optimiser.lr=0.1"),
        "train.py: Could not override 'optimiser.lr'. To append to your config use +optimiser.lr=0.1 "
        "(Key 'optimiser' is not in struct)",
    ),
    Row(
        "train-key-not-in-schema",
        lambda f: _train(f, None, "+optimizer.momentun=0.9"),
        "train.py: optimizer.momentun: Key 'momentun' not in 'OptimizerConfig'",
    ),
    Row(
        "train-wrong-type",
        lambda f: _train(f, None, "batch_size=eight"),
        "train.py: batch_size: Value 'eight' of type 'str' could not be converted to Integer",
    ),
    Row(
        "train-negative-lr",
        lambda f: _train(f, None, "optimizer.lr=-1"),
        "train.py: optimizer.lr: must be positive, got -1.0",
    ),
    Row(
        "train-cuda-without-gpu",
        lambda f: _train(f, None, "device=cuda"),
        "train.py: device: 'cuda' requested but CUDA is not available",
    ),
    Row(
        "train-batch-not-split",
        lambda f: _train(f, None, "batch_size=3"),
        "train.py: batch_size: 3 does not split over the 2 processes (WORLD_SIZE)",
        env={"WORLD_SIZE": "2"},
    ),
    # train.py: resume
    Row(
        "train-resume-without-last",
        lambda f: _train(f, None, "resume=true"),
        "/run/checkpoints/last holds no checkpoint, so there is nothing to resume",
    ),
    Row(
        "train-resume-changed-config",
        lambda f: _resumable(f, "optimizer.lr=0.01"),
        "was trained with other settings: optimizer.lr=0.01 (was 0.001)",
    ),
    Row(
        "train-resume-corrupt-state",
        lambda f: _resumable(f),
        "run/checkpoints/last/training_state.pt: cannot be read as a training state (not a file torch.save "
        "wrote",
    ),
    # infer_rgbd.py
    Row(
        "map-sequence-missing",
        lambda f: _infer(f, f / "no_such_sequence: sequence not found"),
        "no_such_sequence: sequence not found",
    ),
    Row(
        "map-no-intrinsics",
        lambda f: _infer(f, _sequence(f, lambda s: (s / "intrinsics.json").unlink())),
        "seq/intrinsics.json: a TUM sequence needs intrinsics.json",
    ),
    Row(
        "map-no-rgbd-pairs",
        lambda f: _infer(f, _sequence(f, lambda s: _write(s / "depth.txt", "# none\n"))),
        "seq: no rgb/depth pairs within 0.02 s",
    ),
    Row(
        "map-nan-poses",
        lambda f: _infer(f, _sequence(f, _nan_pose)),
        "seq/groundtruth.txt:4: not a finite pose: '0.200000 nan",
    ),
    Row(
        "map-every-frame-empty",
        lambda f: _infer(f, _sequence(f, empty=range(4))),
        "seq: no keyframe produced any point (skipped: {'no_pose': 0, 'empty_depth': 4",
    ),
    Row(
        "map-online-without-score-sums",
        lambda f: _infer(f, _sequence(f), "online.enabled=true", "raster.method=features"),
        "online.enabled: needs raster.method=scores",
    ),
    Row(
        "map-viewer-recording-unwritable",
        lambda f: _infer(f, _sequence(f), "viewer=rerun", _unwritable_recording(f)),
        "rerun.recording: cannot write {f}/notes.txt/live.rrd (Not a directory)",
    ),
    # python -m planning
    Row("plan-map-missing", lambda f: _plan(f, map_name="none.yaml"), "none.yaml: grid map header not found"),
    Row(
        "plan-all-unknown-map",
        lambda f: _plan(f, SemanticGridMap(np.full((20, 30), UNKNOWN, np.int8), 0.1)),
        "map.yaml has no observed cell (600 cells, every one unknown): nothing to plan on",
    ),
    Row(
        "plan-viewer-recording-unwritable",
        lambda f: _plan(f, SemanticGridMap(np.zeros((20, 30), np.int8), 0.1), None, "map.yaml",
                        "viewer=rerun", _unwritable_recording(f)),
        "rerun.recording: cannot write {f}/notes.txt/live.rrd (Not a directory)",
    ),
    Row(
        "plan-class-ids-out-of-range",
        lambda f: (_npy(f, np.full((20, 30), 9, np.int8)), _plan(f))[1],
        "map.yaml: grid map holds class ids outside 0..3 and -1",
    ),
    Row(
        "plan-header-no-resolution",
        lambda f: (_npy(f, np.zeros((20, 30), np.int8), "array: map.npy\n"), _plan(f))[1],
        "map.yaml: not a grid map header ('resolution')",
    ),
    Row(
        "plan-header-not-yaml",
        lambda f: (_write(f / "map.yaml", "resolution: [0.1\n"), _plan(f))[1],
        "map.yaml: not a grid map header (while parsing a flow sequence",
    ),
    Row(
        "plan-csv-colour-off-palette",
        lambda f: (
            _write(f / "map.csv", "x,y,R,G,B\n0.015,0.015,0,127,0\n0.045,0.015,1,2,3\n"),
            _plan(f, map_name="map.csv"),
        )[1],
        "map.csv:3: colour (1, 2, 3) is not in the palette",
    ),
    Row(
        "plan-task-missing",
        lambda f: [*_plan(f, greenhouse_map()), f"task={f / 'none.yaml'}"],
        "none.yaml: task file not found",
    ),
    Row(
        "plan-task-not-yaml",
        lambda f: _plan(f, greenhouse_map(), "goals: [{bed: 2\n"),
        "task.yaml: not valid YAML (while parsing a flow mapping",
    ),
    Row(
        "cleanup-map-missing",
        lambda f: [
            PY,
            "-m",
            "planning.cleanup",
            f"map={f / 'none.yaml'}",
            f"output_dir={f / 'out'}",
            _hydra(f),
        ],
        "none.yaml: grid map header not found",
    ),
    # evaluate.py, export.py
    Row(
        "evaluate-no-checkpoint",
        lambda f: [PY, "evaluate.py", f"run_dir={f / 'none'}", f"output_dir={f / 'out'}", _hydra(f)],
        "none/checkpoints: no checkpoint (best/ or last/)",
    ),
    Row(
        "export-no-checkpoint",
        lambda f: [PY, "export.py", f"run_dir={f / 'none'}", f"output_dir={f / 'out'}", _hydra(f)],
        "none/checkpoints: no checkpoint (best/ or last/)",
    ),
    Row(
        "export-int8-other-classes",
        lambda f: _export_int8(f, {"train": 1, "test": 1}, OTHER_CLASSES),
        "int8.data.root: {f}/data/classes.yaml has the classes ['soil', 'weed'] but the checkpoint",
    ),
    Row(
        "export-int8-no-train-split",
        lambda f: _export_int8(f, {"test": 1}),
        "int8.data.root: {f}/data: no train images found (folder layout): the INT8 calibration needs",
    ),
    Row(
        "export-int8-no-test-split",
        lambda f: _export_int8(f, {"train": 1}),
        "int8.data.root: {f}/data: no test images found (folder layout): the parity figure needs the test",
    ),
    # the smaller commands
    Row(
        "synthetic-bad-growth-stage",
        lambda f: [
            PY,
            "-m",
            "datasets.synthetic",
            "mode=truth",
            "truth.growth_stage=8",
            f"out_dir={f / 'out'}",
            _hydra(f),
        ],
        "truth.growth_stage: must be one of (7, 10, 14, 21, 28) (days)",
    ),
    Row(
        "synthetic-unknown-mode",
        lambda f: [PY, "-m", "datasets.synthetic", "mode=video", f"out_dir={f / 'out'}", _hydra(f)],
        "mode: must be one of ('segmentation', 'sequence', 'truth', 'preview')",
    ),
    Row(
        "demo-unknown-key",
        lambda f: [PY, "-m", "demo", "skip_existing=maybe", _hydra(f)],
        "python -m demo: Error merging override skip_existing=maybe (Value 'maybe' is not a valid bool",
    ),
    # a multirun (-m, or a sweep config): the first job that meets a bad input stops the sweep
    Row(
        "train-multirun-wrong-type",
        lambda f: _multirun(_train(f), f / "sweeps" / "new", "batch_size=eight,2"),
        "train.py: batch_size: Value 'eight' of type 'str' could not be converted to Integer",
    ),
    Row(
        "train-multirun-old-sweep",
        lambda f: _multirun(_train(f), _old_sweep(f / "sweep"), "optimizer.lr=-1,1e-3"),
        "train.py: optimizer.lr: must be positive, got -1.0",
    ),
    Row(
        "train-multirun-unknown-key",
        lambda f: _multirun(_train(f), f / "sweep", "optimiser.lr=0.1,0.2"),
        "train.py: Could not override 'optimiser.lr'. To append to your config use +optimiser.lr=0.1 "
        "(Key 'optimiser' is not in struct)",
    ),
    Row(
        "train-sweep-config-bad-value",
        lambda f: [*_train(f, None, "sweep=loss", "optimizer.lr=-1"), f"hydra.sweep.dir={f / 'sweeps'}"],
        "train.py: optimizer.lr: must be positive, got -1.0",
    ),
    Row(
        "plan-multirun-parallel",
        lambda f: _multirun(
            _plan(f, map_name="none.yaml"),
            f / "multirun" / "x",
            "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2",
            "robot.width_m=0.9,0.8",
        ),
        "none.yaml: grid map header not found",
    ),
    Row(
        "evaluate-multirun-job-log",
        lambda f: _multirun(
            [PY, "evaluate.py", f"output_dir={f / 'out'}"],
            f / "sweep",
            f"run_dir={f / 'none'},{f / 'none2'}",
            flag="--multirun",
        ),
        "none/checkpoints: no checkpoint (best/ or last/)",
    ),
    Row(
        "export-old-hydra-log",
        lambda f: [
            PY,
            "export.py",
            f"run_dir={f / 'none'}",
            f"output_dir={f / 'out'}",
            f"hydra.run.dir={_write(f / 'runs' / 'export.log', 'an earlier run').parent}",
        ],
        "none/checkpoints: no checkpoint (best/ or last/)",
    ),
    Row(
        "synthetic-multirun-bad-growth-stage",
        lambda f: _multirun(
            [PY, "-m", "datasets.synthetic", "mode=truth", f"out_dir={f / 'out'}"],
            f / "multirun",
            "truth.growth_stage=8,7",
        ),
        "truth.growth_stage: must be one of (7, 10, 14, 21, 28) (days)",
    ),
    Row(
        "labelme-source-missing",
        lambda f: [PY, "-m", "datasets.labelme", str(f / "none"), str(f / "out")],
        "none: no LabelMe *.json files",
    ),
    Row(
        "labelme-corrupt-json",
        lambda f: [
            PY,
            "-m",
            "datasets.labelme",
            str(_labelme_source(f / "src", bad="{not json")),
            str(_write(f / "out" / "splits.csv", "name,split,greenhouse,growth_stage\n").parent),
        ],
        "src/b.json: not valid JSON (Expecting property name",
    ),
    Row(
        "colour-masks-folder-missing",
        lambda f: [PY, "-m", "datasets.colour_masks", str(f / "images"), str(f / "masks"), str(f / "out")],
        "images: image folder not found",
    ),
    Row("sweep-no-summaries", lambda f: [PY, "-m", "engine.sweep", str(f)], "no summary.json found"),
    Row(
        "benchmarks-unknown-name",
        lambda f: [PY, "-m", "benchmarks", "nonesuch"],
        "error: unknown benchmarks ['nonesuch']",
    ),
    Row(
        "vocabulary-input-missing",
        lambda f: [PY, "-m", "mapping.vocabulary", str(f / "none"), str(f / "v.txt")],
        "none: not found",
    ),
    Row(
        "odometry-sequence-missing",
        lambda f: [PY, "-m", "mapping.odometry", str(f / "none")],
        "python -m mapping.odometry: {f}/none: sequence not found",
    ),
    Row(
        "survey-unknown-case",
        lambda f: [PY, "-m", "datasets.synthetic.survey", "cases", str(f / "cases"), "nosuch"],
        "python -m datasets.synthetic.survey: cases: unknown case 'nosuch'",
    ),
]


def _labelme_source(src: Path, bad: str) -> Path:
    """A good LabelMe file ``a.json`` (converted first) and ``b.json`` holding ``bad``."""
    shapes = [{"label": "ridge", "shape_type": "rectangle", "points": [[0, 0], [9, 9]]}]
    src.mkdir(parents=True)
    _labelme(src / "a.json", np.full((12, 16, 3), 90, np.uint8), shapes, embed=True)
    _write(src / "b.json", bad)
    return src


def _nan_pose(seq: Path) -> None:
    lines = (seq / "groundtruth.txt").read_text().splitlines()
    fields = lines[-2].split()
    fields[1] = "nan"
    lines[-2] = " ".join(fields)
    (seq / "groundtruth.txt").write_text("\n".join(lines) + "\n")


def _snapshot(folder: Path) -> dict[str, bytes | None]:
    """The tree under ``folder``: each file's bytes, each folder (``None``), empty ones included."""
    paths = sorted(folder.rglob("*"))
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None for p in paths}


def _run_command(rows: list[tuple[str, list[str], dict[str, str]]], work: Path) -> dict[str, dict]:
    """The rows of one command, one after the other in one process (tests/cli_rows.py)."""
    jobs, results = work / "jobs.json", work / "results.json"
    jobs.write_text(json.dumps([{"argv": argv[1:], "env": env} for _, argv, env in rows]))
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    subprocess.run(
        [PY, str(REPO / "tests" / "cli_rows.py"), str(jobs), str(results)],
        cwd=REPO,
        check=True,
        timeout=600,
        env=env,
    )
    return {key: result for (key, _, _), result in zip(rows, json.loads(results.read_text()))}


@pytest.fixture(scope="module")
def table(request, tmp_path_factory) -> dict[str, dict]:
    """Every selected row: the inputs written one row after the other, then each command's rows
    in one process of their own (tests/cli_rows.py: the start-up, most of a bad-input run, paid
    once per command), two commands at a time; the folders are compared after all have run
    (no row touches another's folder)."""
    wanted = {
        item.callspec.params["row"].id
        for item in request.session.items
        if getattr(item, "callspec", None) and isinstance(item.callspec.params.get("row"), Row)
    }
    base = tmp_path_factory.mktemp("bad_inputs")
    commands: dict[str, list] = {}
    argvs, before = {}, {}
    for row in ROWS:
        if row.id in wanted:
            (base / row.id).mkdir()
            argvs[row.id] = row.setup(base / row.id)
            before[row.id] = _snapshot(base / row.id)
            command = " ".join(argvs[row.id][1:3] if argvs[row.id][1] == "-m" else argvs[row.id][1:2])
            commands.setdefault(command, []).append((row.id, argvs[row.id], row.env))
    work = tmp_path_factory.mktemp("bad_input_jobs")
    folders = [work / str(i) for i in range(len(commands))]
    for folder in folders:
        folder.mkdir()
    done: dict[str, dict] = {}
    with ThreadPoolExecutor(max_workers=2) as pool:
        for part in pool.map(_run_command, commands.values(), folders):
            done.update(part)
    return {
        key: {
            "done": done[key],
            "argv": argvs[key],
            "before": before[key],
            "after": _snapshot(base / key),
            "folder": base / key,
        }
        for key in argvs
    }


@pytest.mark.parametrize("row", ROWS, ids=[r.id for r in ROWS])
def test_bad_input_ends_in_one_line_and_leaves_the_folder_as_it_was(table, row: Row) -> None:
    if row.id == "train-cuda-without-gpu" and torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    result = table[row.id]
    done, argv, folder = result["done"], result["argv"], result["folder"]
    prog = "python -m " + argv[2] if argv[1] == "-m" else Path(argv[1]).name
    stderr = done["stderr"]
    lines = [line for line in stderr.splitlines() if line.strip() and not PROGRESS.search(line)]
    assert "Traceback" not in stderr + done["stdout"], stderr
    assert done["returncode"] == row.status, stderr
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: "), stderr
    assert row.expected.replace("{f}", str(folder)) in lines[0], lines[0]
    assert "full_key" not in lines[0]  # OmegaConf's indented details are not part of the line
    appeared = sorted(result["after"].keys() - result["before"].keys())
    went = sorted(result["before"].keys() - result["after"].keys())
    assert not appeared and not went, f"appeared: {appeared}, went: {went}"
    assert all(result["after"][k] == v for k, v in result["before"].items()), "a file was changed"


def test_the_docs_list_every_row() -> None:
    """docs/errors.md holds each row with its line (paths relative to the row's folder) and status.

    Rows ending with the same line share one table line, their ids listed in its first cell.
    """
    page = (REPO / "docs" / "errors.md").read_text()
    documented = {
        row_id: line
        for line in page.splitlines()
        if line.startswith("| `")
        for row_id in re.findall(r"`([^`]+)`", line.split("|")[1])
    }
    assert set(documented) == {row.id for row in ROWS}
    for row in ROWS:
        line = documented[row.id]
        assert f"`{row.expected.replace('{f}/', '')}`" in line and line.endswith(f"| {row.status} |"), row.id


def test_a_partial_shared_data_folder_skips_what_it_lacks(tmp_path) -> None:
    from conftest import SharedData

    (tmp_path / "cwfid").mkdir()
    data = SharedData(tmp_path)
    assert data / "cwfid" == tmp_path / "cwfid"
    with pytest.raises(pytest.skip.Exception, match="sevenscenes_redkitchen is absent"):
        _ = data / "sevenscenes_redkitchen"
    with pytest.raises(pytest.skip.Exception, match="frame-000000.png is absent"):
        _ = data / "cwfid" / "frame-000000.png"
