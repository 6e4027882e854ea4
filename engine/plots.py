"""Pictures of a training run: prediction overlays and loss / mIoU curves."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from core.classes import ClassTable
from core.io import atomic_path


def overlay_row(
    image: np.ndarray, label: np.ndarray, prediction: np.ndarray, classes: ClassTable
) -> np.ndarray:
    """``[image | truth | prediction]`` side by side; classes blended 50/50 over the image."""
    image = image.astype(np.float32)

    def blend(ids: np.ndarray) -> np.ndarray:
        return (0.5 * image + 0.5 * classes.colorize(ids).astype(np.float32)).astype(np.uint8)

    return np.concatenate([image.astype(np.uint8), blend(label), blend(prediction)], axis=1)


def plot_curves(metrics_file: Path, out_png: Path) -> None:
    """Training loss terms and validation mIoU / per-class IoU against iteration."""
    if not metrics_file.is_file():
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in metrics_file.read_text().splitlines() if line]
    fig, (ax_loss, ax_val) = plt.subplots(1, 2, figsize=(11, 4))
    for key in ("train/loss", "train/wce", "train/dice"):
        points = [(r["step"], r[key]) for r in rows if key in r]
        if points:
            ax_loss.plot(*zip(*points), label=key.split("/")[1])
    ax_loss.set(xlabel="iteration", ylabel="loss", title="training loss")
    if ax_loss.get_legend_handles_labels()[0]:
        ax_loss.legend()
    val_keys = sorted({k for r in rows for k in r if k == "val/miou" or k.startswith("val/iou/")})
    for key in val_keys:
        points = [(r["step"], r[key]) for r in rows if key in r]
        ax_val.plot(
            *zip(*points), marker="o", label=key.removeprefix("val/"), lw=2 if key == "val/miou" else 1
        )
    ax_val.set(xlabel="iteration", ylabel="IoU", title="validation", ylim=(0, 1))
    if val_keys:
        ax_val.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
