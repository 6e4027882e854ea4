"""Segmentation training: step cost of our loss path and the recorded training runs (issue 3).

Measured here, in the same run on the same batch: one training step (forward, loss, backward,
AdamW update) of ours (SegFormerB0 wrapper: input-size logits, fused-feature hook, weighted
CE + Dice of equation 2) against the reference, transformers' SegformerForSemanticSegmentation
with its built-in plain cross-entropy (``labels=``). The ratio is reference / ours (below 1 =
our loss costs that much more).

Read from disk, when present: the summaries of the default run (``python train.py``,
outputs/train/segformer_b0), the same default on a second twin (other seeds, the check that a
default tuned on one data set holds on another) and the quick run (``experiment=quick``, as
``make demo`` trains it into outputs/demo/train), i.e. best validation mIoU, per-class IoU,
iterations and wall time as measured when those runs were made.

In its own section (``training_tables``), the cost of ``python -m benchmarks.paper_tables``
here: one training step of each network its rows train, at the experiment's input size and
batch (``conf/paper_tables.yaml``, ``experiment=table_cpu``), and from them the table's
training time (steps x iterations x seeds; validations, evaluation and start-up not included,
so a lower bound).

Run: ``python -m benchmarks.bench_training``; writes outputs/bench/training.json.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from omegaconf import OmegaConf
from transformers import SegformerForSemanticSegmentation

from benchmarks.common import write_result
from core.classes import GREENHOUSE
from core.config import CONF_DIR, to_typed
from core.machine import time_call
from engine.config import TrainConfig
from losses import SegmentationLoss
from models import build_model

RUNS = {
    "default (python train.py)": Path("outputs/train/segformer_b0"),
    # python -m datasets.synthetic dataset.seed=1 out_dir=data/twin_seed1, then python train.py
    # dataset.root=data/twin_seed1 hydra.run.dir=outputs/train/segformer_b0_twin_seed1
    "default, second twin (dataset.seed=1)": Path("outputs/train/segformer_b0_twin_seed1"),
    "quick (experiment=quick, make demo's training)": Path("outputs/demo/train"),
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


def _table_configs() -> tuple[dict, list[tuple[str, TrainConfig]]]:
    """conf/paper_tables.yaml and, per row, the training config its jobs run."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        table = OmegaConf.to_container(compose("paper_tables"))
        rows = [(row["name"], to_typed(compose("train", overrides=[f"experiment={table['experiment']}",
                                                                   *row["overrides"], "run_dir=unused"]),
                                       TrainConfig))
                for row in table["rows"]]
    return table, rows


def _train_step_s(cfg: TrainConfig) -> float:
    """Median seconds of one training step of ``cfg``'s network at its input size and batch."""
    torch.manual_seed(0)
    k = len(GREENHOUSE)
    model = build_model(cfg.model.name, k, **cfg.model.options)
    images = torch.randn(cfg.batch_size, 3, *cfg.dataset.input_size)
    labels = torch.randint(0, k, (cfg.batch_size, *cfg.dataset.input_size))
    loss_fn = SegmentationLoss(alpha=cfg.loss.alpha, class_weights=torch.ones(k))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step() -> None:
        loss = loss_fn(model(images).logits, labels)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    return time_call(step, repeats=3)["median_s"]


def _table_rows() -> list[dict]:
    """One training step per network of the paper tables, and the table's training time from them."""
    table, rows = _table_configs()
    steps: dict[str, float] = {}
    for _, cfg in rows:
        if cfg.model.name not in steps:
            steps[cfg.model.name] = _train_step_s(cfg)
    seeds, first = len(table["seeds"]), rows[0][1]
    tag = f"paper tables (experiment={table['experiment']})"
    where = f"batch {first.batch_size} at {first.dataset.input_size[0]}x{first.dataset.input_size[1]}"
    base = steps[first.model.name]
    out = [{"measure": f"{tag}: {name} train step, {where}", "ours": 1000 * t, "unit": "ms",
            "reference": 1000 * base, "reference_name": f"{first.model.name}, same run", "ratio": base / t}
           for name, t in steps.items()]
    minutes = sum(steps[cfg.model.name] * cfg.schedule.max_iters for _, cfg in rows) * seeds / 60
    out.append({"measure": f"{tag}: training time of the whole table", "ours": minutes, "unit": "min",
                "goal": "<= 120",
                "note": f"{len(rows)} rows x {seeds} seeds x {first.schedule.max_iters} iterations at these "
                        "step times; validations, evaluation and start-up not included (a lower bound)"})
    return out


def _budget_note(budget: dict | None) -> str:
    """What the run's ``schedule.time_budget_min`` did (summary.json's ``budget``), or nothing."""
    if not budget:
        return ""
    cut = budget["iterations"] < budget["max_iters"]
    what = f"ran {budget['iterations']} of {budget['max_iters']} iterations" if cut else "cut nothing"
    return (
        f"; time budget {budget['minutes']:g} min: {what} "
        f"({budget['seconds_per_step']:.2f} s per step when last fitted, at step {budget['decided_at_step']})"
    )


def _run_rows(label: str, folder: Path) -> list[dict]:
    path = folder / "summary.json"
    if not path.is_file():
        return []
    s = json.loads(path.read_text())
    cfg = s["config"]
    default = label.startswith("default")
    setting = (
        f"{s['iterations']} it, batch {cfg['batch_size']}, input {cfg['dataset']['input_size']}, "
        f"lr {cfg['optimizer']['lr']:g}, {s['device']}"
    )
    rows = [
        {
            "measure": f"{label}: best val mIoU",
            "ours": s["best_miou"],
            "unit": "",
            "goal": ">= 0.85" if default else ">= 0.80",
            "note": f"at iteration {s['best_step']}; {setting}",
        },
        {
            "measure": f"{label}: training wall time",
            "ours": s["wall_time_s"] / 60,
            "unit": "min",
            "goal": "<= 20" if default else "the whole demo in about 20",
            "note": "data generation not included" + _budget_note(s.get("budget")),
        },
    ]
    for name, per in s.get("best_metrics", {}).get("per_class", {}).items():
        goal = ">= 0.65" if default and name == "furrow" else None
        rows.append({"measure": f"{label}: val IoU {name}", "ours": per["iou"], "unit": "", "goal": goal})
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
    tables = _table_rows()
    tables_path = write_result("training_tables", {
        "title": "Paper tables: what their training costs here (issue 16)", "table": tables,
        "notes": [f"Step timing taken at {load}; each network's step at the experiment's input size and "
                  "batch, median of 3 after one warm-up, random weights and images; the rows and seeds are "
                  "conf/paper_tables.yaml's."]})
    for row in table + tables:
        print(f"{row['measure']}: {row['ours']:.4g} {row['unit']}")
    print(f"wrote {path} and {tables_path}")


if __name__ == "__main__":
    main()
