"""Where benchmark results are written, with the machine (``core.machine``) attached, and the
timing of ONNX models in turns."""

from __future__ import annotations

import os
from collections.abc import Collection
from pathlib import Path

import numpy as np
import onnxruntime as ort

from core.io import read_json, write_json
from core.machine import machine_info, time_calls_in_turns
from deploy.runtime import session_options

RESULTS_DIR = Path("outputs/bench")
#: The real data recorded by others (``../shared/data`` beside the repository, or
#: ``$GREENHOUSE_SHARED/data``); absent in a clone outside the project's workplace.
SHARED = Path(os.environ.get("GREENHOUSE_SHARED", Path(__file__).resolve().parents[2] / "shared")) / "data"
#: What ``make demo`` writes and several benchmarks reuse: its survey and its quick model.
DEMO_SURVEY = Path("data/demo/sequences/demo_survey")
QUICK_BUNDLE = Path("outputs/demo/export/bundle")


def write_result(part: str, data: dict) -> Path:
    """Write ``outputs/bench/<part>.json`` with the machine attached; returns the path."""
    path = RESULTS_DIR / f"{part}.json"
    write_json(path, {"part": part, "machine": machine_info(), **data})
    return path


def print_goal_rows(table: list[dict], path: Path) -> None:
    """A line per row of a table with goals (measure, ours, unit, reference, goal), then ``path``."""
    for row in table:
        print(
            f"{row['measure']}: {row['ours']} {row['unit']} (ref {row.get('reference')}) goal {row['goal']}"
        )
    print(f"wrote {path}")


def read_result(part: str) -> dict:
    return read_json(RESULTS_DIR / f"{part}.json")


def time_in_turns(
    paths: dict[str, Path], size: tuple[int, int], warmup: int, repeats: int,
    spinning: Collection[str] = (),
) -> dict[str, dict]:
    """Median wall and CPU seconds per frame of each ONNX model (``deploy.runtime``'s session
    options; the labels in ``spinning`` spin-wait), run one after the other ``repeats`` times, so
    that every model sees the same state of a shared machine."""
    cores = len(os.sched_getaffinity(0))
    sessions = {
        label: ort.InferenceSession(str(p), session_options(cores, label in spinning),
                                    providers=["CPUExecutionProvider"])
        for label, p in paths.items()
    }
    x = np.random.default_rng(0).standard_normal((1, 3, *size), dtype=np.float32)
    feeds = {label: {s.get_inputs()[0].name: x} for label, s in sessions.items()}
    runs = {label: (lambda s=s, f=feeds[label]: s.run(None, f)) for label, s in sessions.items()}
    timings = time_calls_in_turns(runs, repeats=repeats, warmup=warmup)
    return {label: {"fps": 1.0 / t["median_s"], "median_s": t["median_s"], "cpu_s": t["cpu_median_s"],
                    "threads": cores} for label, t in timings.items()}
