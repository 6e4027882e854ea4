"""Optimizers (AdamW, SGD) and the iteration schedule: linear warm-up, then poly decay.

As in the paper (section 3.1, mmseg's SegFormer recipe): the learning rate rises linearly from
``warmup_ratio * lr`` to ``lr`` over ``warmup_iters`` iterations, then decays as
``(1 - t)^power`` to ``min_lr`` at ``max_iters``, where ``t`` is the fraction of the decay
phase done.

With ``time_budget_min`` the run's length is set after its first ``BUDGET_PROBE_ITERS``
iterations, and again after each validation, from what steps and a validation cost
(``iterations_within``, called by ``engine.trainer``), so that a slow machine trains fewer
iterations instead of for longer; the decay then ends at that iteration.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch

from core.config import require


@dataclass
class OptimizerConfig:
    """AdamW (the paper's) or SGD; lr and weight decay are the grid-search axes."""

    name: str = "adamw"
    lr: float = 6e-5
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.999)
    momentum: float = 0.9

    def __post_init__(self) -> None:
        require(self.name in ("adamw", "sgd"), "optimizer.name", f"{self.name!r} is not adamw or sgd")
        require(self.lr > 0, "optimizer.lr", f"must be positive, got {self.lr}")
        require(self.weight_decay >= 0, "optimizer.weight_decay", f"must be >= 0, got {self.weight_decay}")
        require(
            all(0 <= b < 1 for b in self.betas), "optimizer.betas", f"must lie in [0, 1), got {self.betas}"
        )
        require(0 <= self.momentum < 1, "optimizer.momentum", f"must lie in [0, 1), got {self.momentum}")


@dataclass
class ScheduleConfig:
    """Iteration budget and the warm-up / poly shape (paper: 10k iterations, 1500 warm-up)."""

    max_iters: int = 10_000
    warmup_iters: int = 1500
    warmup_ratio: float = 1e-6
    power: float = 1.0
    min_lr: float = 0.0
    # Wall-clock minutes of the training loop; None: no limit. It only ever shortens the run
    # (max_iters stays the ceiling) and never its warm-up.
    time_budget_min: float | None = None

    def __post_init__(self) -> None:
        require(self.max_iters > 0, "schedule.max_iters", f"must be positive, got {self.max_iters}")
        require(
            self.time_budget_min is None or self.time_budget_min > 0,
            "schedule.time_budget_min",
            f"must be positive or null, got {self.time_budget_min}",
        )
        require(
            0 <= self.warmup_iters < self.max_iters,
            "schedule.warmup_iters",
            f"must lie in [0, max_iters = {self.max_iters}), got {self.warmup_iters}",
        )
        require(
            0 < self.warmup_ratio <= 1,
            "schedule.warmup_ratio",
            f"must lie in (0, 1], got {self.warmup_ratio}",
        )
        require(self.power > 0, "schedule.power", f"must be positive, got {self.power}")
        require(self.min_lr >= 0, "schedule.min_lr", f"must be >= 0, got {self.min_lr}")


def build_optimizer(params: Iterable[torch.nn.Parameter], cfg: OptimizerConfig) -> torch.optim.Optimizer:
    if cfg.name == "adamw":
        return torch.optim.AdamW(params, lr=cfg.lr, betas=tuple(cfg.betas), weight_decay=cfg.weight_decay)
    return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)


def lr_factor(step: int, cfg: ScheduleConfig, base_lr: float) -> float:
    """Multiplier of the base lr at iteration ``step`` (0-based)."""
    if step < cfg.warmup_iters:
        return cfg.warmup_ratio + (1 - cfg.warmup_ratio) * step / cfg.warmup_iters
    done = (step - cfg.warmup_iters) / (cfg.max_iters - cfg.warmup_iters)
    floor = cfg.min_lr / base_lr
    return floor + (1 - floor) * max(0.0, 1 - done) ** cfg.power


def build_scheduler(
    optimizer: torch.optim.Optimizer, cfg: ScheduleConfig, step: int = 0
) -> torch.optim.lr_scheduler.LambdaLR:
    """The lr schedule, starting at iteration ``step`` (> 0: a run whose length was just fixed)."""
    base_lr = optimizer.param_groups[0].get("initial_lr", optimizer.param_groups[0]["lr"])
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda i: lr_factor(i, cfg, base_lr), last_epoch=step - 1
    )


#: Iterations timed before ``time_budget_min`` fixes the run's length (the first is not timed:
#: it pays for the data workers' start).
BUDGET_PROBE_ITERS = 20


def iterations_within(
    budget_s: float, step: int, step_s: float, validation_s: float, val_every: int, lowest: int, highest: int
) -> int:
    """The most iterations ``N`` in ``[lowest, highest]`` whose rest, from iteration ``step``,
    fits in ``budget_s`` seconds: ``N - step`` steps of ``step_s`` and a validation of
    ``validation_s`` at every multiple of ``val_every`` after ``step`` and at ``N``.
    ``lowest`` when not even that fits (the caller says so)."""

    def cost(n: int) -> float:
        if n <= step:
            return 0.0
        validations = n // val_every - step // val_every + (n % val_every != 0)
        return (n - step) * step_s + validations * validation_s

    if cost(lowest) > budget_s:
        return lowest
    lo, hi = lowest, highest  # invariant: cost(lo) fits
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if cost(mid) <= budget_s else (lo, mid - 1)
    return lo
