"""Segmentation training: step cost of our loss path and the recorded training runs (issue 3).

Measured here, in the same run on the same batch: one training step (forward, loss, backward,
AdamW update) of ours (SegFormerB0 wrapper: input-size logits, fused-feature hook, weighted
CE + Dice of equation 2) against the reference, transformers' SegformerForSemanticSegmentation
with its built-in plain cross-entropy (``labels=``). The ratio is reference / ours (below 1 =
our loss costs that much more).

Read from disk, when present: the summaries of the default run (``python train.py``,
outputs/train/segformer_b0) and the quick run (``experiment=quick``), i.e. best validation
mIoU, per-class IoU, iterations and wall time as measured when those runs were made.

Run: ``python -m benchmarks.bench_training``; writes outputs/bench/training.json.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from transformers import SegformerForSemanticSegmentation

from benchmarks.common import write_result
from core.classes import GREENHOUSE
from core.machine import time_call
from losses import SegmentationLoss
from models import build_model

RUNS = {
    "default (python train.py)": Path("outputs/train/segformer_b0"),
    "quick (experiment=quick)": Path("outputs/train/segformer_b0_quick"),
}
BATCH, SIZE = 2, (128, 192)


def _load() -> str:
    try:
        return "load average " + " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "load unknown"


def _step_times() -> tuple[float, float]:
    """Median seconds of one training step: ours, then the transformers reference."""
    torch.manual_seed(0)
    k = len(GREENHOUSE)
    images = torch.randn(BATCH, 3, *SIZE)
    labels = torch.randint(0, k, (BATCH, *SIZE))
    ours = build_model("segformer_b0", k)
    loss_fn = SegmentationLoss(alpha=0.7, class_weights=torch.ones(k))
    reference = SegformerForSemanticSegmentation(ours.config)
    reference.load_state_dict(ours.net.state_dict())
    opt_ours = torch.optim.AdamW(ours.parameters(), lr=1e-4)
    opt_ref = torch.optim.AdamW(reference.parameters(), lr=1e-4)

    def step_ours() -> None:
        loss = loss_fn(ours(images).logits, labels)["loss"]
        opt_ours.zero_grad()
        loss.backward()
        opt_ours.step()

    def step_reference() -> None:
        loss = reference(pixel_values=images, labels=labels).loss
        opt_ref.zero_grad()
        loss.backward()
        opt_ref.step()

    return time_call(step_ours, repeats=3)["median_s"], time_call(step_reference, repeats=3)["median_s"]


def _run_rows(label: str, folder: Path) -> list[dict]:
    path = folder / "summary.json"
    if not path.is_file():
        return []
    s = json.loads(path.read_text())
    cfg = s["config"]
    setting = (
        f"{s['iterations']} it, batch {cfg['batch_size']}, input {cfg['dataset']['input_size']}, "
        f"lr {cfg['optimizer']['lr']:g}, {s['device']}"
    )
    rows = [
        {
            "measure": f"{label}: best val mIoU",
            "ours": s["best_miou"],
            "unit": "",
            "goal": ">= 0.80",
            "note": f"at iteration {s['best_step']}; {setting}",
        },
        {
            "measure": f"{label}: training wall time",
            "ours": s["wall_time_s"] / 60,
            "unit": "min",
            "goal": "<= 20" if label.startswith("default") else "the whole demo in about 20",
            "note": "data generation not included",
        },
    ]
    for name, per in s.get("best_metrics", {}).get("per_class", {}).items():
        rows.append({"measure": f"{label}: val IoU {name}", "ours": per["iou"], "unit": ""})
    return rows


def main() -> None:
    load = _load()
    ours, reference = _step_times()
    table = [
        {
            "measure": f"train step, batch {BATCH} at {SIZE[0]}x{SIZE[1]}",
            "ours": ours * 1000,
            "unit": "ms",
            "reference": reference * 1000,
            "reference_name": "transformers SegFormer, built-in CE",
            "ratio": reference / ours,
            "note": "ours: WCE + Dice on input-size logits",
        }
    ]
    for label, folder in RUNS.items():
        table += _run_rows(label, folder)
    notes = [
        f"Step timing taken at {load}; on a loaded machine absolute times are pessimistic and the "
        "ratio (same machine, same minute) is the robust figure.",
        "Run figures are read from the runs' summary.json (wall time of the training loop, on whatever "
        "load the machine had when each run trained; the runs do not record it).",
    ]
    path = write_result(
        "training", {"title": "Segmentation training (issue 3)", "table": table, "notes": notes}
    )
    for row in table:
        print(f"{row['measure']}: {row['ours']:.4g} {row['unit']}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
