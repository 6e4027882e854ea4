"""Aggregate a Hydra sweep into one table of best validation mIoU per configuration (Table 3).

    python -m engine.sweep outputs/sweeps/grid      # writes table.md and table.csv there

Every ``summary.json`` under the sweep folder (one per job, written by the trainer) becomes a
row: model, optimizer, lr, weight decay, alpha, class weights, best validation mIoU and its
iteration, and the per-class IoU at the best checkpoint. Rows are sorted by best mIoU.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from core.cli import ArgumentParser, one_line_errors
from core.io import write_text

AXES = ("model", "optimizer", "lr", "weight_decay", "alpha", "class_weights")


def sweep_rows(sweep_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """One row per finished job under ``sweep_dir``, best mIoU first."""
    sweep_dir = Path(sweep_dir)
    rows = []
    for path in sorted(sweep_dir.rglob("summary.json")):
        summary = json.loads(path.read_text())
        cfg = summary["config"]
        row: dict[str, Any] = {
            "job": path.parent.relative_to(sweep_dir).as_posix() or ".",
            "model": cfg["model"]["name"],
            "optimizer": cfg["optimizer"]["name"],
            "lr": cfg["optimizer"]["lr"],
            "weight_decay": cfg["optimizer"]["weight_decay"],
            "alpha": cfg["loss"]["alpha"],
            "class_weights": cfg["loss"]["class_weights"],
            "best_miou": summary["best_miou"],
            "best_step": summary["best_step"],
            "iterations": summary["iterations"],
        }
        for name, per in summary.get("best_metrics", {}).get("per_class", {}).items():
            row[f"iou_{name}"] = per["iou"]
        rows.append(row)
    if not rows:
        raise FileNotFoundError(f"{sweep_dir}: no summary.json found (has the sweep finished a job?)")
    return sorted(rows, key=lambda r: -r["best_miou"])


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    return columns


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4f}" if abs(value) >= 1e-3 or value == 0 else f"{value:.0e}"
    return str(value)


def to_markdown(rows: list[dict[str, Any]]) -> str:
    columns = _columns(rows)
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def to_csv(rows: list[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=_columns(rows), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def aggregate(sweep_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``table.md`` and ``table.csv`` into ``sweep_dir``; returns their paths."""
    rows = sweep_rows(sweep_dir)
    md, csv_path = Path(sweep_dir) / "table.md", Path(sweep_dir) / "table.csv"
    write_text(md, to_markdown(rows))
    write_text(csv_path, to_csv(rows))
    return md, csv_path


def main(argv: Sequence[str] | None = None) -> None:
    parser = ArgumentParser(
        prog="python -m engine.sweep", description="Best validation mIoU per configuration of a sweep."
    )
    parser.add_argument("sweep_dir", help="a Hydra sweep folder, e.g. outputs/sweeps/grid")
    args = parser.parse_args(argv)
    with one_line_errors(parser.prog):
        md, csv_path = aggregate(args.sweep_dir)
    print(md.read_text(), end="")
    print(f"wrote {md} and {csv_path}")


if __name__ == "__main__":
    main()
