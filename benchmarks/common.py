"""Where benchmark results are written, with the machine (``core.machine``) attached."""

from __future__ import annotations

import os
from pathlib import Path

from core.io import read_json, write_json
from core.machine import machine_info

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
