"""Tables and pictures of an evaluation: the Table 4 comparison, confusion matrices, overlays."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from core.classes import ClassTable
from core.io import atomic_path, write_json, write_text
from engine.plots import overlay_row
from evaluation.testset import FURROW


def comparison_columns(class_names: Sequence[str]) -> list[str]:
    """Table 4's columns: model, cost, then OA, mIoU, furrow IoU and the other classes' IoU.

    Without a furrow class (another class table) there is no furrow column: every class's IoU
    then follows mIoU in class order.
    """
    furrow = ["furrow_iou"] if FURROW in class_names else []
    others = [f"iou_{name}" for name in class_names if name != FURROW]
    return ["model", "params_m", "gflops", "fps", "overall_accuracy", "miou", *furrow, *others,
            "mean_accuracy", "mean_f1", "fps_device", "checkpoint"]


def comparison_row(entry: Mapping) -> dict:
    """One table row from an evaluation entry (see ``evaluation.pipeline.evaluate_checkpoint``)."""
    metrics = entry["metrics"]
    row = {"model": entry["label"], "params_m": entry["params"] / 1e6, "gflops": entry.get("gflops"),
           "fps": (entry.get("speed") or {}).get("fps"), "overall_accuracy": metrics["overall_accuracy"],
           "miou": metrics["miou"]}
    if "furrow_iou" in metrics:
        row["furrow_iou"] = metrics["furrow_iou"]
    for name, per in metrics["per_class"].items():
        if name != FURROW:
            row[f"iou_{name}"] = per["iou"]
    row.update({"mean_accuracy": metrics["mean_accuracy"], "mean_f1": metrics["mean_f1"],
                "fps_device": (entry.get("speed") or {}).get("device"), "checkpoint": entry["checkpoint"]})
    return row


def _cell(value: object) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.1f}" if abs(value) >= 10 else f"{value:.3f}" if abs(value) < 1 else f"{value:.2f}"
    return str(value)


_HEADINGS = {"model": "model", "params_m": "params (M)", "gflops": "GFLOPs", "fps": "FPS",
             "overall_accuracy": "OA", "miou": "mIoU", "furrow_iou": "furrow IoU", "mean_accuracy": "mAcc",
             "mean_f1": "mF1", "fps_device": "FPS device", "checkpoint": "checkpoint"}


def markdown_table(rows: Sequence[Mapping], columns: Sequence[str]) -> str:
    headings = [_HEADINGS.get(c, c.replace("iou_", "IoU ")) for c in columns]
    lines = ["| " + " | ".join(headings) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(row.get(c)) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def csv_table(rows: Sequence[Mapping], columns: Sequence[str]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def write_comparison(entries: Sequence[Mapping], class_names: Sequence[str], *, out_dir: str | os.PathLike,
                     context: Mapping) -> dict[str, Path]:
    """``comparison.md``, ``comparison.csv`` and ``comparison.json`` (rows + full entries + context)."""
    out_dir = Path(out_dir)
    columns = comparison_columns(class_names)
    rows = [comparison_row(e) for e in entries]
    paths = {"markdown": out_dir / "comparison.md", "csv": out_dir / "comparison.csv",
             "json": out_dir / "comparison.json"}
    note = (f"Test split: {context['split']} of {context['dataset']} ({context['images']} images). "
            f"Cost at {context['profile_size'][1]}x{context['profile_size'][0]}, batch 1; "
            "GFLOPs count a multiply-add as 2 FLOPs.\n\n")
    title = "# Segmentation comparison (Table 4)\n\n"
    write_text(paths["markdown"], title + note + markdown_table(rows, columns))
    write_text(paths["csv"], csv_table(rows, columns))
    write_json(paths["json"], {"columns": columns, "rows": rows, "context": dict(context),
                               "entries": [dict(e) for e in entries]})
    return paths


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_figure(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight")
    _pyplot().close(fig)
    return path


def plot_confusion(
    cm: np.ndarray, class_names: Sequence[str], *, path: str | os.PathLike, title: str
) -> Path:
    """Row-normalised confusion matrix (recall on the diagonal) with the pixel counts written in."""
    plt = _pyplot()
    cm = np.asarray(cm, np.int64)
    rows = cm.sum(axis=1, keepdims=True)
    share = np.divide(cm, rows, out=np.zeros(cm.shape, np.float64), where=rows > 0)
    fig, ax = plt.subplots(figsize=(1.6 * len(class_names) + 2, 1.4 * len(class_names) + 1.5))
    image = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax.text(j, i, f"{share[i, j]:.3f}\n{cm[i, j]:,}", ha="center", va="center", fontsize=8,
                    color="white" if share[i, j] > 0.5 else "black")
    ax.set_xticks(range(len(class_names)), class_names, rotation=30, ha="right")
    ax.set_yticks(range(len(class_names)), class_names)
    ax.set(xlabel="prediction", ylabel="ground truth", title=title)
    fig.colorbar(image, ax=ax, fraction=0.046, label="share of the true class")
    return _save_figure(fig, Path(path))


def plot_overlays(images: Sequence[np.ndarray], labels: Sequence[np.ndarray],
                  predictions: Mapping[str, Sequence[np.ndarray]], *, classes: ClassTable,
                  path: str | os.PathLike) -> Path:
    """Rows of image | ground truth | one prediction per network, classes blended in the palette."""
    plt = _pyplot()
    names = list(predictions)
    columns = 2 + len(names)
    height, width = images[0].shape[:2]
    scale = 3.2 / width
    legend_in = 0.35  # inches below the grid for the class legend
    grid_in = len(images) * height * scale
    fig, axes = plt.subplots(len(images), columns, squeeze=False,
                             figsize=(columns * width * scale, grid_in + legend_in))
    for r, (image, label) in enumerate(zip(images, labels)):
        strips = [overlay_row(image, label, predictions[n][r], classes) for n in names]  # image|truth|pred
        panels = [strips[0][:, :width], strips[0][:, width:2 * width], *(s[:, 2 * width:] for s in strips)]
        for c, (ax, panel) in enumerate(zip(axes[r], panels)):
            ax.imshow(panel)
            ax.set_axis_off()
            if r == 0:
                ax.set_title(["image", "ground truth", *names][c], fontsize=9)
    handles = [plt.Rectangle((0, 0), 1, 1, color=np.asarray(colour) / 255) for colour in classes.palette]
    fig.legend(handles, classes.names, loc="lower center", ncol=len(classes), fontsize=8, frameon=False)
    fig.subplots_adjust(wspace=0.02, hspace=0.04, bottom=legend_in / (grid_in + legend_in))
    return _save_figure(fig, Path(path))
