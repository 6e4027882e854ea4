"""The training loop: iteration-based, validated, checkpointed, resumable and data-parallel.

``run_training(cfg, render_dataset=...)`` trains ``cfg.model`` on ``cfg.dataset`` with the loss of
equation (2) (rendering a missing ``dataset.root`` with ``render_dataset`` when
``dataset.generate_synthetic`` is on: ``train.py`` passes the twin's renderer) and writes into
``cfg.run_dir`` (rank 0 alone writes):

- ``checkpoints/best/`` (highest validation mIoU) and ``checkpoints/last/`` (with
  ``training_state.pt``), see engine.checkpoint;
- ``tensorboard/``: losses (total and each term), lr, validation mIoU, per-class IoU and
  accuracy, prediction overlays;
- ``metrics.jsonl`` (one line per logged step / validation), ``curves.png`` and
  ``summary.json`` (best and final validation metrics, iterations, wall time, config, and with
  ``schedule.time_budget_min`` the ``budget`` that fixed the run's length).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from core.config import ConfigError, to_plain
from core.io import write_json
from core.metrics import confusion_matrix, segmentation_metrics
from core.preprocess import IMAGENET_MEAN, IMAGENET_STD, normalize
from datasets.folder import check_image_sizes
from datasets.statistics import class_pixel_counts
from engine.checkpoint import METADATA_FILE, load_training_state, read_metadata, save_checkpoint, unwrap
from engine.config import CLASS_WEIGHT_POWERS, TrainConfig
from engine.data import (
    DatasetRenderer,
    check_classes,
    ensure_dataset,
    split_samples,
    train_loader,
    val_loader,
)
from engine.distributed import World, all_reduce_sum, barrier, close_world, init_world, world_size
from engine.plots import overlay_row, plot_curves
from engine.schedule import BUDGET_PROBE_ITERS, build_optimizer, build_scheduler, iterations_within
from losses import SegmentationLoss, inverse_frequency_weights
from models.registry import build_model, model_class


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


def run_training(cfg: TrainConfig, *, render_dataset: DatasetRenderer | None = None) -> dict[str, Any]:
    """Train as configured (one process, or one rank of a torchrun job); returns the summary.

    ``render_dataset`` renders ``dataset.root`` when it is missing and ``dataset.generate_synthetic``
    is on (without it a missing root is an error)."""
    processes = world_size()
    if cfg.batch_size % processes:  # before the process group, the data or the run folder
        raise ConfigError(
            f"batch_size: {cfg.batch_size} does not split over the {processes} processes "
            f"(WORLD_SIZE); give a multiple of {processes}"
        )
    world = init_world(cfg.device)
    try:
        return Trainer(cfg, world, render_dataset).fit()
    finally:
        close_world(world)


#: Keys that may differ between a run and its resumption: how it is run, not what it trains.
RESUME_MAY_CHANGE = ("resume", "progress", "log_every", "overlays", "run_dir", "device", "dataset.root",
                     "dataset.num_workers")


def check_resumable(cfg: TrainConfig) -> None:
    """``ConfigError`` unless ``run_dir/checkpoints/last`` exists and was trained with ``cfg``
    (up to ``RESUME_MAY_CHANGE``): ``resume=true`` continues a killed run, it never starts afresh
    over it or goes on with other settings."""
    last = Path(cfg.run_dir) / "checkpoints" / "last"
    if not (last / METADATA_FILE).is_file():
        raise ConfigError(
            f"resume: {last} holds no checkpoint, so there is nothing to resume "
            "(check run_dir / hydra.run.dir, or drop resume=true to start a new run)"
        )
    stored = _flat(read_metadata(last).get("config") or {})
    current = _flat(to_plain(cfg))
    changed = [
        f"{key}={current.get(key)!r} (was {stored.get(key)!r})"
        for key in sorted(set(stored) | set(current))
        if stored.get(key) != current.get(key) and not key.startswith(RESUME_MAY_CHANGE)
    ]
    if changed:
        listed = ", ".join(changed[:6]) + (" ..." if len(changed) > 6 else "")
        raise ConfigError(
            f"resume: the run in {last.parent.parent} was trained with other settings: {listed}; "
            "resume with its own, or train anew in another run_dir"
        )


def _flat(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _rng_state() -> dict[str, Any]:
    """The random streams training draws from: torch's (dropout, drop-path) on CPU and CUDA.

    Augmentation is seeded per sample (engine.sampler), so numpy's and Python's global
    generators never influence a run and need no saving.
    """
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class Trainer:
    """One run; see the module docstring for what it writes."""

    def __init__(self, cfg: TrainConfig, world: World, render_dataset: DatasetRenderer | None = None) -> None:
        self.cfg, self.world, self.device = cfg, world, world.device
        self.run_dir = Path(cfg.run_dir)
        self.classes = cfg.dataset.classes.table()
        self.mean, self.std = IMAGENET_MEAN, IMAGENET_STD
        self.amp = cfg.amp and self.device.type == "cuda"
        if cfg.resume:
            check_resumable(cfg)
        root = ensure_dataset(cfg.dataset, world, render_dataset)
        check_classes(cfg.dataset, root)
        self.train_samples, self.val_samples = split_samples(cfg.dataset, root)
        # before an old run in run_dir is replaced: a bad image must not cost it
        check_image_sizes(self.train_samples + self.val_samples)
        self.pixel_counts = self._pixel_counts()
        weights = (
            inverse_frequency_weights(self.pixel_counts, CLASS_WEIGHT_POWERS[cfg.loss.class_weights])
            if cfg.loss.class_weights in CLASS_WEIGHT_POWERS
            else None
        )
        self.loss_fn = SegmentationLoss(cfg.loss.alpha, weights, cfg.loss.epsilon).to(self.device)
        torch.manual_seed(cfg.seed)
        model = build_model(
            cfg.model.name, len(self.classes), pretrained=cfg.model.pretrained, **self._model_options()
        )
        self.model = self._wrap(model.to(self.device))
        self.optimizer = build_optimizer(self.model.parameters(), cfg.optimizer)
        self.scheduler = build_scheduler(self.optimizer, cfg.schedule)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        self.step, self.best_miou, self.best_step = 0, -math.inf, 0
        # The run's length: schedule.max_iters, or what schedule.time_budget_min affords (budget).
        self.max_iters, self.budget = cfg.schedule.max_iters, None
        self.validation_s, self.validated_at = 0.0, -1
        # Wall and CPU seconds of the training loop over all sessions of the run; on a shared
        # machine the CPU seconds are the load-independent cost.
        self.elapsed_s, self.cpu_s = 0.0, 0.0
        self.last_metrics: dict[str, Any] = {}
        if cfg.resume:
            self._resume()
        else:
            self._clear_run_dir()
            # Per-rank dropout and drop-path masks; the weights were drawn identically above.
            torch.manual_seed(cfg.seed + 1 + world.rank)
        self.writer = self._tensorboard()

    # ----------------------------------------------------------------- set-up
    def _say(self, message: str) -> None:
        if self.world.is_main:
            tqdm.write(f"[train] {message}")

    def _pixel_counts(self) -> np.ndarray:
        """Rank 0 counts (and caches); the others then read the cache."""
        k = len(self.classes)
        if self.world.is_main:
            counts = class_pixel_counts(self.train_samples, k)
        barrier(self.world)
        return counts if self.world.is_main else class_pixel_counts(self.train_samples, k)

    def _model_options(self) -> dict[str, Any]:
        """``model.options``, plus the class names for networks that record them (SegFormer's id2label)."""
        options = dict(self.cfg.model.options)
        if "class_names" in inspect.signature(model_class(self.cfg.model.name)).parameters:
            options.setdefault("class_names", list(self.classes.names))
        return options

    def _wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        if not self.world.distributed:
            return model
        if self.device.type == "cuda":
            model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
            return DistributedDataParallel(model, device_ids=[self.device.index])
        # gloo on CPU: SyncBatchNorm needs CUDA, so batch-norm statistics stay per process.
        return DistributedDataParallel(model)

    def _clear_run_dir(self) -> None:
        """A fresh run replaces an old one in the same folder (fixed run folder, rank 0 writes)."""
        if self.world.is_main:
            for name in ("checkpoints", "tensorboard"):
                shutil.rmtree(self.run_dir / name, ignore_errors=True)
            (self.run_dir / "metrics.jsonl").unlink(missing_ok=True)
        barrier(self.world)

    def _resume(self) -> None:
        last = self.run_dir / "checkpoints" / "last"
        state = load_training_state(last)
        loaded = model_class(self.cfg.model.name).from_pretrained(last)
        unwrap(self.model).load_state_dict(loaded.state_dict())
        self.budget = state.get("budget")
        if self.budget is not None:  # first: the lr lambda holds the length, and building sets the lr
            self._set_length(self.budget["iterations"], step=0)
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.scaler.load_state_dict(state["scaler"])
        self.step, self.best_miou = int(state["step"]), float(state["best_miou"])
        self.best_step, self.elapsed_s = int(state["best_step"]), float(state["elapsed_s"])
        self.cpu_s = float(state.get("cpu_s", 0.0))
        rng = state["rng"]
        if len(rng) != self.world.size:
            self._say(
                f"resuming {len(rng)}-process state with {self.world.size} processes: RNG streams differ"
            )
        _set_rng_state(rng[self.world.rank % len(rng)])
        self._truncate_metrics()
        self._say(
            f"resumed {last} at step {self.step} (best mIoU {self.best_miou:.4f} at step {self.best_step})"
        )

    def _truncate_metrics(self) -> None:
        """Drop log lines past the resumed step (they came from the killed part of the run)."""
        path = self.run_dir / "metrics.jsonl"
        if self.world.is_main and path.is_file():
            lines = [ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["step"] <= self.step]
            path.write_text("".join(f"{ln}\n" for ln in lines))

    def _tensorboard(self):  # noqa: ANN202 - SummaryWriter is imported lazily
        if not self.world.is_main:
            return None
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(str(self.run_dir / "tensorboard"), purge_step=self.step or None)

    # ------------------------------------------------------------- training
    def fit(self) -> dict[str, Any]:
        cfg = self.cfg
        batches = iter(
            train_loader(cfg.dataset, self.train_samples, cfg.batch_size, self.world, cfg.seed, self.step)
        )
        self._say(
            f"{cfg.model.name}: {len(self.train_samples)} train / {len(self.val_samples)} val images at "
            f"{cfg.dataset.input_size}"
            + (f" (training crops {cfg.dataset.crop_size})" if cfg.dataset.crop_size else "")
            + f", {self.world.size} process(es) on {self.device}, "
            f"iterations {self.step}..{self.max_iters}"
            + (f" or fewer within {cfg.schedule.time_budget_min} min" if self._budget_pending() else "")
            + f", run folder {self.run_dir}"
        )
        bar = tqdm(
            total=self.max_iters,
            initial=self.step,
            desc="train",
            disable=not (cfg.progress and self.world.is_main),
        )
        self._clock = (time.perf_counter(), time.process_time())
        # Seconds and count of this session's steps but its first, which pays for the data
        # workers' start (for schedule.time_budget_min).
        first, timed_s, timed = self.step, 0.0, 0
        try:
            while self.step < self.max_iters:
                lr = self.optimizer.param_groups[0]["lr"]
                started = time.perf_counter()
                terms = self._train_step(next(batches))
                if self.step > first:
                    timed_s, timed = timed_s + time.perf_counter() - started, timed + 1
                self.step += 1
                bar.update(1)
                bar.set_postfix(loss=f"{terms['loss']:.4f}", lr=f"{lr:.2e}")
                if self.step % cfg.log_every == 0:
                    self._log({f"train/{k}": v for k, v in terms.items()} | {"train/lr": lr})
                if self.step % cfg.val_every == 0 or self.step == self.max_iters:
                    self._tick()
                    self._validate_and_save()
                elif self.step % cfg.checkpoint_every == 0:
                    self._tick()
                    self._save("last")
                if self._budget_fit_due(timed):
                    self._fit_to_budget(timed_s / timed)
                    timed_s, timed = 0.0, 0
                    bar.total = self.max_iters
                    bar.refresh()
        finally:
            self._tick()  # the last validation's time
            bar.close()
            if self.writer is not None:
                self.writer.close()
        return self._finish()

    def _budget_pending(self) -> bool:
        return self.cfg.schedule.time_budget_min is not None and self.budget is None and (
            self.cfg.schedule.max_iters > BUDGET_PROBE_ITERS
        )

    def _budget_fit_due(self, timed: int) -> bool:
        """With ``schedule.time_budget_min``: after the first ``BUDGET_PROBE_ITERS`` steps, then
        after every validation (the first steps run slower than the rest, and the machine's load
        changes), while the run goes on."""
        if self._budget_pending():
            return timed >= BUDGET_PROBE_ITERS - 1
        return self.budget is not None and self.validated_at == self.step < self.max_iters and timed > 0

    def _fit_to_budget(self, step_s: float) -> None:
        """Set the run's length to what is left of ``schedule.time_budget_min``, from the seconds
        per step measured since the last fit (``step_s``) and those of a validation at this step,
        averaged over the ranks so that all of them stop at the same iteration. A later fit moves
        the end of the lr decay by what the new measurement changes. Checkpoints between
        validations (well under a second each) are not counted."""
        if self.validated_at != self.step:
            self._tick()
            self._validate_and_save()
        self._tick()
        step_s, validation_s = (
            all_reduce_sum(torch.tensor([step_s, self.validation_s], dtype=torch.float64), self.world)
            / self.world.size
        ).tolist()
        schedule = self.cfg.schedule
        lowest = max(self.step, schedule.warmup_iters + 1)
        iterations = iterations_within(
            schedule.time_budget_min * 60 - self.elapsed_s, self.step, step_s, validation_s,
            self.cfg.val_every, lowest, schedule.max_iters,
        )
        if self.budget is not None and iterations == self.max_iters:
            return
        self.budget = {
            "minutes": schedule.time_budget_min,
            "iterations": iterations,
            "max_iters": schedule.max_iters,
            "decided_at_step": self.step,
            "seconds_per_step": round(step_s, 4),
            "seconds_per_validation": round(validation_s, 3),
        }
        self._set_length(iterations, self.step)
        self._save("last")  # a resumed run goes on to this length
        reason = (
            f"schedule.max_iters = {iterations}, which fits"
            if iterations == schedule.max_iters
            else f"{iterations} iterations (schedule.max_iters {schedule.max_iters})"
        )
        self._say(
            f"time budget {schedule.time_budget_min} min at {step_s:.3f} s per step and {validation_s:.1f} s "
            f"per validation: {reason}"
            + (" - the budget is too small even for the warm-up" if iterations == lowest > self.step else "")
        )

    def _set_length(self, iterations: int, step: int) -> None:
        """End the run, and the lr decay, at ``iterations``; the schedule goes on from ``step``."""
        self.max_iters = iterations
        schedule = dataclasses.replace(self.cfg.schedule, max_iters=iterations)
        self.scheduler = build_scheduler(self.optimizer, schedule, step)

    def _tick(self) -> None:
        """Add the wall and CPU time since the last tick to the run's totals."""
        wall, cpu = time.perf_counter(), time.process_time()
        self.elapsed_s += wall - self._clock[0]
        self.cpu_s += cpu - self._clock[1]
        self._clock = (wall, cpu)

    def _train_step(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        self.model.train()
        images = normalize(batch["image"].to(self.device, non_blocking=True), self.mean, self.std)
        labels = batch["label"].to(self.device, non_blocking=True)
        with torch.autocast(self.device.type, dtype=torch.float16, enabled=self.amp):
            logits = self.model(images).logits
        terms = self.loss_fn(logits, labels)
        self._check_finite(terms)
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(terms["loss"]).backward()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        return {k: float(v.detach()) for k, v in terms.items()}

    def _check_finite(self, terms: dict[str, torch.Tensor]) -> None:
        """Every rank stops together if any rank's loss is NaN or infinite."""
        bad = all_reduce_sum((~torch.isfinite(terms["loss"].detach())).float().reshape(1), self.world)
        if bad.item() > 0:
            last = self.run_dir / "checkpoints" / "last"
            kept = (
                f"the last good checkpoint is {last}"
                if last.is_dir()
                else "no checkpoint had been written yet"
            )
            values = {k: float(v.detach()) for k, v in terms.items()}
            raise TrainingDiverged(
                f"step {self.step + 1}: the loss is not finite ({values}); training stopped, {kept}. "
                "Lower optimizer.lr or check the data."
            )

    # ------------------------------------------------------------ validation
    @torch.no_grad()
    def validate(self) -> tuple[dict[str, Any], list[np.ndarray]]:
        """Validation metrics (core.metrics over all ranks' shards) and overlay pictures (rank 0)."""
        self.model.eval()
        k = len(self.classes)
        cm = np.zeros((k, k), np.int64)
        pictures: list[np.ndarray] = []
        for batch in val_loader(
            self.cfg.dataset, self.val_samples, max(1, self.cfg.batch_size // self.world.size), self.world
        ):
            images = normalize(batch["image"].to(self.device), self.mean, self.std)
            with torch.autocast(self.device.type, dtype=torch.float16, enabled=self.amp):
                prediction = unwrap(self.model)(images).logits.argmax(1).cpu()
            cm += confusion_matrix(batch["label"], prediction, k)
            for image, label, pred in zip(batch["image"], batch["label"], prediction):
                if self.world.is_main and len(pictures) < self.cfg.overlays:
                    pictures.append(overlay_row(image.numpy(), label.numpy(), pred.numpy(), self.classes))
        total = all_reduce_sum(torch.from_numpy(cm).to(self.device), self.world).cpu().numpy()
        return segmentation_metrics(total, self.classes.names), pictures

    def _validate_and_save(self) -> None:
        started = time.perf_counter()
        metrics, pictures = self.validate()
        self.last_metrics = metrics
        scalars = {
            "val/miou": metrics["miou"],
            "val/overall_accuracy": metrics["overall_accuracy"],
            "val/mean_accuracy": metrics["mean_accuracy"],
            "time/train_minutes": self.elapsed_s / 60,
        }
        for name, per in metrics["per_class"].items():
            scalars[f"val/iou/{name}"] = per["iou"]
            scalars[f"val/accuracy/{name}"] = per["accuracy"]
        self._log(scalars)
        if self.writer is not None:
            for i, picture in enumerate(pictures):
                self.writer.add_image(f"val/overlay_{i}", picture, self.step, dataformats="HWC")
        improved = metrics["miou"] > self.best_miou
        if improved:
            self.best_miou, self.best_step = metrics["miou"], self.step
            self._save("best")
        self._save("last")
        self.validation_s, self.validated_at = time.perf_counter() - started, self.step
        self._say(
            f"step {self.step}: val mIoU {metrics['miou']:.4f} "
            f"({'new best' if improved else f'best {self.best_miou:.4f} at {self.best_step}'})"
        )

    # --------------------------------------------------------------- writing
    def _log(self, scalars: dict[str, float]) -> None:
        if not self.world.is_main:
            return
        for key, value in scalars.items():
            self.writer.add_scalar(key, value, self.step)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with (self.run_dir / "metrics.jsonl").open("a") as f:
            f.write(json.dumps({"step": self.step, **scalars}) + "\n")

    def metadata(self) -> dict[str, Any]:
        """greenhouse.json content (docs/design.md, "Formats: checkpoint")."""
        return {
            "model": self.cfg.model.name,
            "classes": self.classes.to_dict(),
            "mean": list(self.mean),
            "std": list(self.std),
            "input_size": list(self.cfg.dataset.input_size),
            "step": self.step,
            "metrics": self.last_metrics,
            "class_pixel_counts": self.pixel_counts.tolist(),
            "class_weights": None
            if self.loss_fn.class_weights is None
            else self.loss_fn.class_weights.tolist(),
            "config": to_plain(self.cfg),
        }

    def _save(self, which: str) -> None:
        """Write ``checkpoints/<which>``; ``last`` carries the resumable state of every rank."""
        rng = _rng_state()
        if self.world.distributed:
            gathered: list[Any] = [None] * self.world.size
            dist.all_gather_object(gathered, rng)
        else:
            gathered = [rng]
        if self.world.is_main:
            state = None
            if which == "last":
                state = {
                    "step": self.step,
                    "best_miou": self.best_miou,
                    "best_step": self.best_step,
                    "elapsed_s": self.elapsed_s,
                    "cpu_s": self.cpu_s,
                    "budget": self.budget,
                    "optimizer": self.optimizer.state_dict(),
                    "scheduler": self.scheduler.state_dict(),
                    "scaler": self.scaler.state_dict(),
                    "rng": gathered,
                }
            save_checkpoint(self.run_dir / "checkpoints" / which, self.model, self.metadata(), state)
        barrier(self.world)

    def _finish(self) -> dict[str, Any]:
        best_meta = {}
        best = self.run_dir / "checkpoints" / "best" / "greenhouse.json"
        if best.is_file():
            best_meta = json.loads(best.read_text())["metrics"]
        summary = {
            "model": self.cfg.model.name,
            "best_miou": self.best_miou,
            "best_step": self.best_step,
            "iterations": self.step,
            "budget": self.budget,
            "wall_time_s": round(self.elapsed_s, 1),
            "cpu_time_s": round(self.cpu_s, 1),
            "processes": self.world.size,
            "device": str(self.device),
            "best_metrics": best_meta,
            "final_metrics": self.last_metrics,
            "config": to_plain(self.cfg),
        }
        if self.world.is_main:
            write_json(self.run_dir / "summary.json", summary)
            plot_curves(self.run_dir / "metrics.jsonl", self.run_dir / "curves.png")
            self._say(
                f"done: best val mIoU {self.best_miou:.4f} at step {self.best_step}; "
                f"{self.step} iterations in {self.elapsed_s / 60:.1f} min; see {self.run_dir}"
            )
        return summary
