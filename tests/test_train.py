"""Training engine: overfitting, resume equivalence, DDP gradients, NaN stop, config errors."""

from __future__ import annotations

import contextlib
import json
import random
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from hydra import compose, initialize_config_dir
from safetensors.torch import load_file
from seg_data import tiny_train_config, write_folder_dataset

from core.classes import GREENHOUSE
from core.config import ConfigError, to_typed
from core.preprocess import normalize
from datasets.augment import AugmentConfig
from datasets.folder import read_samples
from datasets.segmentation import SegmentationDataset
from engine import trainer as trainer_module
from engine.checkpoint import read_metadata
from engine.config import DatasetConfig, ModelConfig, TrainConfig
from engine.distributed import init_world
from engine.sampler import StepSampler
from engine.schedule import ScheduleConfig, iterations_within
from engine.sweep import sweep_rows, to_markdown
from losses import SegmentationLoss
from models import build_model

REPO = Path(__file__).resolve().parents[1]
K = len(GREENHOUSE)
SIZE = [32, 32]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_folder_dataset(
        tmp_path_factory.mktemp("seg") / "data", {"train": 6, "val": 2, "test": 1}, size=(40, 40)
    )


def test_loss_decreases_when_overfitting_one_batch(data):
    torch.manual_seed(0)
    batch = [SegmentationDataset(read_samples(data, "train"), K, SIZE)[i] for i in range(2)]
    images = normalize(torch.stack([b["image"] for b in batch]))
    labels = torch.stack([b["label"] for b in batch])
    model = build_model("segformer_b0", K)
    loss_fn = SegmentationLoss(alpha=0.7, class_weights=torch.ones(K))
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(25):
        loss = loss_fn(model(images).logits, labels)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_training_writes_checkpoints_logs_and_summary(data, tmp_path):
    summary = trainer_module.run_training(tiny_train_config(data, tmp_path / "run"))
    run = tmp_path / "run"
    assert summary["iterations"] == 6 and 0 <= summary["best_miou"] <= 1
    meta = read_metadata(run / "checkpoints" / "best")
    assert meta["model"] == "segformer_b0" and meta["input_size"] == SIZE
    assert meta["classes"]["names"] == list(GREENHOUSE.names) and len(meta["class_weights"]) == K
    assert meta["step"] == summary["best_step"] and meta["metrics"]["miou"] == summary["best_miou"]
    assert (run / "checkpoints" / "last" / "training_state.pt").is_file()
    assert not (run / "checkpoints" / "best" / "training_state.pt").exists()
    assert (run / "curves.png").stat().st_size > 0 and list((run / "tensorboard").iterdir())
    logged = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert {"train/loss", "train/wce", "train/dice", "train/lr"} <= set().union(*logged)
    assert any("val/iou/furrow" in row for row in logged)


def test_resume_gives_the_same_weights_as_an_uninterrupted_run(data, tmp_path, monkeypatch):
    # Augmentation, dropout and drop-path all on: the sampler, the RNG state and the optimizer
    # state must all be restored for the weights to match bit for bit.
    straight = tiny_train_config(data, tmp_path / "straight")
    trainer_module.run_training(straight)

    real_step = trainer_module.Trainer._train_step
    calls = {"n": 0}

    def killed_at_step_5(self, batch):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt("killed")
        return real_step(self, batch)

    monkeypatch.setattr(trainer_module.Trainer, "_train_step", killed_at_step_5)
    interrupted = tiny_train_config(data, tmp_path / "interrupted")
    with pytest.raises(KeyboardInterrupt):
        trainer_module.run_training(interrupted)
    assert read_metadata(tmp_path / "interrupted" / "checkpoints" / "last")["step"] == 4
    monkeypatch.setattr(trainer_module.Trainer, "_train_step", real_step)
    interrupted.resume = True
    summary = trainer_module.run_training(interrupted)
    assert summary["iterations"] == 6

    a = load_file(tmp_path / "straight" / "checkpoints" / "last" / "model.safetensors")
    b = load_file(tmp_path / "interrupted" / "checkpoints" / "last" / "model.safetensors")
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)


# A network small enough for many runs (about 0.1 s a step on one thread); the same dropout and
# drop-path as segformer_b0, augmentation on.
TINY_NET = {"hidden_sizes": [8, 16, 16, 16], "depths": [1, 1, 1, 1], "num_attention_heads": [1, 1, 1, 1],
            "decoder_hidden_size": 16}
KILL_ITERS = 10  # checkpoints/last at steps 2, 3, 4, 6, 8, 9 and 10 (checkpoint_every 2, val_every 3)


@contextlib.contextmanager
def _one_thread():
    """One intra-op thread: bit-for-bit equality needs the same count in both runs, and on a
    loaded 2-core machine one thread is ten times faster than two for this network."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _kill_config(data: Path, run_dir: Path) -> TrainConfig:
    return tiny_train_config(
        data,
        run_dir,
        model=ModelConfig(options=dict(TINY_NET)),
        schedule=ScheduleConfig(max_iters=KILL_ITERS, warmup_iters=1),
    )


@pytest.fixture(scope="module")
def uninterrupted(data, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("uninterrupted") / "run"
    with _one_thread(), pytest.MonkeyPatch.context() as patch:
        patch.setattr(trainer_module, "plot_curves", lambda *args, **kwargs: None)
        trainer_module.run_training(_kill_config(data, run))
    return run


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_resume_after_kills_at_random_steps_gives_the_same_weights(data, uninterrupted, tmp_path, monkeypatch,
                                                                   seed):
    """One to three kills at random steps (seeded: 0 -> steps 5, 6, 9; 1 -> 6, 9; 2 -> 3, 4, 5), each
    followed by ``resume=true``, end with the uninterrupted run's weights bit for bit, best and last,
    and its log. A kill lands anywhere in a step's cycle: after a checkpoint, after a validation,
    on the first step after a resume (2: 3, 4, 5), on a step that repeats one done before the
    previous kill. Between a kill and its resume every global generator (torch, numpy, Python) is
    scrambled, as in a new process, so only what checkpoints/last restores can make the weights
    match."""
    rng = np.random.default_rng(seed)
    kills = sorted(rng.choice(np.arange(3, KILL_ITERS + 1), int(rng.integers(1, 4)), replace=False).tolist())
    monkeypatch.setattr(trainer_module, "plot_curves", lambda *args, **kwargs: None)
    real_step = trainer_module.Trainer._train_step
    pending = list(kills)

    def killed_before_pending_steps(self, batch):
        if pending and self.step + 1 == pending[0]:  # self.step steps are done; this is the next
            pending.pop(0)
            raise KeyboardInterrupt("killed")
        return real_step(self, batch)

    monkeypatch.setattr(trainer_module.Trainer, "_train_step", killed_before_pending_steps)
    cfg = _kill_config(data, tmp_path / "run")
    resumed_at = []
    with _one_thread():
        while True:
            try:
                summary = trainer_module.run_training(cfg)
                break
            except KeyboardInterrupt:
                killed = kills[len(resumed_at)]
                saved = max(s for s in range(1, killed) if s % 2 == 0 or s % 3 == 0)
                assert read_metadata(tmp_path / "run" / "checkpoints" / "last")["step"] == saved
                resumed_at.append(saved)
                torch.manual_seed(int(rng.integers(2**31)))
                np.random.seed(int(rng.integers(2**31)))  # noqa: NPY002 - the legacy global one
                random.seed(int(rng.integers(2**31)))
                cfg.resume = True
    assert len(resumed_at) == len(kills) and not pending and summary["iterations"] == KILL_ITERS
    for which in ("last", "best"):
        a = load_file(uninterrupted / "checkpoints" / which / "model.safetensors")
        b = load_file(tmp_path / "run" / "checkpoints" / which / "model.safetensors")
        assert a.keys() == b.keys()
        assert [k for k in a if not torch.equal(a[k], b[k])] == []
    straight = _json_lines(uninterrupted / "metrics.jsonl")
    assert _json_lines(tmp_path / "run" / "metrics.jsonl") == straight and len(straight) > KILL_ITERS


def _json_lines(path: Path) -> list[dict]:
    """The log without its clock (``time/*``)."""
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    return [{k: v for k, v in row.items() if not k.startswith("time/")} for row in rows]


def _ddp_worker(rank: int, world_size: int, port: int, data: str, out: str) -> None:
    import os

    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE=str(world_size),
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)  # two processes share this machine's cores
    world = init_world("cpu")
    grads = _gradients(Path(data), world.rank, world.size)
    if rank == 0:
        torch.save(grads, out)
    torch.distributed.destroy_process_group()


def _gradients(data: Path, rank: int, world_size: int, global_batch: int = 4) -> dict[str, torch.Tensor]:
    """Gradients of one training step on this rank's share of step 1's global batch."""
    torch.manual_seed(0)
    model = build_model("segformer_b0", K)
    if world_size > 1:
        model = torch.nn.parallel.DistributedDataParallel(model)
    model.eval()  # batch-norm statistics are per process under gloo; compare the rest exactly
    dataset = SegmentationDataset(read_samples(data, "train"), K, SIZE, AugmentConfig())
    sampler = iter(StepSampler(len(dataset), global_batch, rank, world_size, seed=0, start_step=1))
    items = [dataset[next(sampler)] for _ in range(global_batch // world_size)]
    images = normalize(torch.stack([i["image"] for i in items]))
    labels = torch.stack([i["label"] for i in items])
    loss = SegmentationLoss(alpha=0.7, class_weights=torch.tensor([1.0, 2.0, 3.0, 0.5]))(
        model(images).logits, labels
    )
    loss["loss"].backward()
    return {n: p.grad.clone() for n, p in model.named_parameters()}


def test_two_process_gloo_ddp_equals_one_process_on_the_combined_batch(data, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "ddp_grads.pt"
    workers = mp.spawn(_ddp_worker, args=(2, port, str(data), str(out)), nprocs=2, join=False)
    deadline = time.monotonic() + 300  # a hung process group must fail the test, not the suite
    while not workers.join(timeout=5):
        if time.monotonic() > deadline:
            for process in workers.processes:
                process.kill()
            pytest.fail("the two gloo processes did not finish within 300 s")
    ddp = {k.removeprefix("module."): v for k, v in torch.load(out, weights_only=True).items()}
    single = _gradients(data, rank=0, world_size=1)
    assert ddp.keys() == single.keys()
    for name, grad in single.items():
        torch.testing.assert_close(ddp[name], grad, rtol=1e-4, atol=1e-6, msg=name)


def test_iterations_within_a_budget_by_hand():
    # from step 20: 1 s a step, a 10 s validation at 50, 100, ... and at the end
    fits = {n: iterations_within(n_budget, 20, 1.0, 10.0, 50, 21, 400) for n, n_budget in
            (("100 s", 100.0), ("99 s", 99.0), ("45 s", 45.0), ("1 s", 1.0))}
    assert fits["100 s"] == 100  # 80 steps + validations at 50 and 100
    assert fits["99 s"] == 99  # 79 steps + validations at 50 and 99 (the last)
    assert fits["45 s"] == 50  # 30 + 10; 51 would add a second validation: 31 + 20
    assert fits["1 s"] == 21  # not even one step and its validation: the lowest allowed
    assert iterations_within(100.0, 20, 1.0, 10.0, 50, 21, 60) == 60  # max_iters is the ceiling


class _VirtualClock:
    """``time`` for the trainer: a training step takes 1 s (``slow_from`` on: 2 s) and a
    validation 5 s of wall clock."""

    def __init__(self, slow_from: int | None = None) -> None:
        self.now, self.slow_from = 0.0, slow_from

    def step_s(self, step: int) -> float:
        return 2.0 if self.slow_from is not None and step >= self.slow_from else 1.0

    def perf_counter(self) -> float:
        return self.now

    @staticmethod
    def process_time() -> float:
        return time.process_time()


def _on_the_clock(monkeypatch, clock: _VirtualClock) -> None:
    step, validate = trainer_module.Trainer._train_step, trainer_module.Trainer.validate

    def timed_step(self, batch):
        clock.now += clock.step_s(self.step + 1)
        return step(self, batch)

    def timed_validation(self):
        clock.now += 5.0
        return validate(self)

    monkeypatch.setattr(trainer_module, "time", clock)
    monkeypatch.setattr(trainer_module, "plot_curves", lambda *args, **kwargs: None)
    monkeypatch.setattr(trainer_module.Trainer, "_train_step", timed_step)
    monkeypatch.setattr(trainer_module.Trainer, "validate", timed_validation)


def _budget_config(data: Path, run_dir: Path, max_iters: int = 40, minutes: float = 0.75) -> TrainConfig:
    return tiny_train_config(
        data, run_dir, model=ModelConfig(options=dict(TINY_NET)), val_every=10, checkpoint_every=5,
        schedule=ScheduleConfig(max_iters=max_iters, warmup_iters=1, time_budget_min=minutes),
    )


def test_a_time_budget_shortens_the_run_and_its_decay_and_survives_a_kill(data, tmp_path, monkeypatch):
    """At step 20 the run has spent 20 s on steps and 10 s on two validations of its 45 s; the
    other 15 s buy 10 steps and the validation at 30, so it ends there, with the lr decayed to
    its floor at 30 instead of 40. Killed after that and resumed, it keeps the length."""
    _on_the_clock(monkeypatch, _VirtualClock())
    with _one_thread():
        summary = trainer_module.run_training(_budget_config(data, tmp_path / "straight"))
    assert summary["iterations"] == 30 and summary["wall_time_s"] == 45.0
    assert summary["budget"] == {"minutes": 0.75, "iterations": 30, "max_iters": 40, "decided_at_step": 20,
                                 "seconds_per_step": 1.0, "seconds_per_validation": 5.0}
    lr = {row["step"]: row["train/lr"] for row in _json_lines(tmp_path / "straight" / "metrics.jsonl")
          if "train/lr" in row}
    assert max(lr) == 30 and lr[30] == pytest.approx(1e-3 * (1 - 28 / 29))  # step 30 is index 29

    real_step = trainer_module.Trainer._train_step
    monkeypatch.setattr(trainer_module.Trainer, "_train_step", lambda self, batch: (
        (_ for _ in ()).throw(KeyboardInterrupt("killed")) if self.step == 26 else real_step(self, batch)))
    cfg = _budget_config(data, tmp_path / "killed")
    with _one_thread(), pytest.raises(KeyboardInterrupt):
        trainer_module.run_training(cfg)
    monkeypatch.setattr(trainer_module.Trainer, "_train_step", real_step)
    cfg.resume = True
    with _one_thread():
        resumed = trainer_module.run_training(cfg)
    assert resumed["iterations"] == 30 and resumed["budget"] == summary["budget"]
    a = load_file(tmp_path / "straight" / "checkpoints" / "last" / "model.safetensors")
    b = load_file(tmp_path / "killed" / "checkpoints" / "last" / "model.safetensors")
    assert [k for k in a if not torch.equal(a[k], b[k])] == []


def test_a_time_budget_is_refitted_at_each_validation_when_steps_slow_down(data, tmp_path, monkeypatch):
    """90 s: at step 20 (30 s spent) 60 s buy steps to 60. Steps take 2 s from step 21, so at
    the validation at 30 (55 s spent) the 35 s left buy 12 steps and two validations: the end
    moves to 42, and the validation at 40 (80 s spent) keeps it."""
    _on_the_clock(monkeypatch, _VirtualClock(slow_from=21))
    with _one_thread():
        summary = trainer_module.run_training(_budget_config(data, tmp_path / "run", 100, minutes=1.5))
    assert summary["iterations"] == 42 and summary["wall_time_s"] == 89.0
    assert summary["budget"] == {"minutes": 1.5, "iterations": 42, "max_iters": 100, "decided_at_step": 30,
                                 "seconds_per_step": 2.0, "seconds_per_validation": 5.0}


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(data, tmp_path, monkeypatch):
    class NaNFromStep3(SegmentationLoss):
        calls = 0

        def forward(self, logits, target):
            terms = super().forward(logits, target)
            NaNFromStep3.calls += 1
            if NaNFromStep3.calls >= 3:
                terms["loss"] = terms["loss"] * float("nan")
            return terms

    monkeypatch.setattr(trainer_module, "SegmentationLoss", NaNFromStep3)
    run = tmp_path / "nan"
    with pytest.raises(
        trainer_module.TrainingDiverged, match=r"step 3: the loss is not finite.*last good checkpoint"
    ):
        trainer_module.run_training(tiny_train_config(data, run))
    assert read_metadata(run / "checkpoints" / "last")["step"] == 2


def _compose(*overrides: str):
    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        return compose("train", overrides=[*overrides, "run_dir=outputs/test_unused"])


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("model.name=segformer_b9", "model.name"),
        ("optimizer.lr=-0.001", "optimizer.lr"),
        ("loss.alpha=1.5", "loss.alpha"),
        ("loss.alpha=-0.1", "loss.alpha"),
        ("dataset.input_size=[100,128]", "dataset.input_size"),
        ("dataset.crop_size=[512,256]", "dataset.crop_size"),  # taller than the 480-row input
        ("schedule.warmup_iters=20000", "schedule.warmup_iters"),
        ("schedule.time_budget_min=0", "schedule.time_budget_min"),
        ("loss.class_weights=median", "loss.class_weights"),
    ],
)
def test_bad_config_values_name_the_key(override, key):
    with pytest.raises(ConfigError, match=rf"^{key}:"):
        to_typed(_compose(override), TrainConfig)


def test_every_experiment_config_composes():
    for overrides in (
        [],
        ["experiment=quick"],
        ["experiment=paper"],
        ["loss=ce"],
        ["loss=dice"],
        ["optimizer=sgd"],
        ["model=pspnet"],
    ):
        to_typed(_compose(*overrides), TrainConfig)
    paper = to_typed(_compose("experiment=paper"), TrainConfig)
    assert (paper.dataset.input_size, paper.optimizer.lr, paper.schedule.max_iters) == (
        [480, 640],
        6e-5,
        10_000,
    )
    assert (paper.schedule.warmup_iters, paper.batch_size, paper.optimizer.weight_decay) == (1500, 8, 0.01)
    assert paper.loss.class_weights == "inverse_frequency"
    # The CPU default tempers the eq.-(4) weights; naming the loss group (as sweep=loss does) wins.
    assert to_typed(_compose(), TrainConfig).loss.class_weights == "sqrt_inverse_frequency"
    assert to_typed(_compose("loss=wce_dice"), TrainConfig).loss.class_weights == "inverse_frequency"


@pytest.mark.parametrize(("sweep", "jobs"), [("grid", 72), ("loss", 3)])
def test_every_job_of_each_sweep_config_composes(sweep, jobs):
    """conf/sweep/*: a multirun into its own folder of ``jobs`` jobs (the sweeper's comma lists),
    every value of every axis in a valid TrainConfig (jobs covering each value once, to keep
    composing cheap)."""
    import math

    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"sweep={sweep}"], return_hydra_config=True)
    assert cfg.hydra.mode.name == "MULTIRUN" and cfg.hydra.sweep.dir == f"outputs/sweeps/{sweep}"
    params = {key: str(value).split(",") for key, value in cfg.hydra.sweeper.params.items()}
    assert math.prod(len(v) for v in params.values()) == jobs
    longest = max(len(v) for v in params.values())
    for job in ({k: v[i % len(v)] for k, v in params.items()} for i in range(longest)):
        typed = to_typed(_compose(f"sweep={sweep}", *(f"{k}={v}" for k, v in job.items())), TrainConfig)
        assert typed.progress is False
        if "optimizer" in job:
            assert typed.optimizer.name == job["optimizer"]
            assert typed.optimizer.lr == float(job["optimizer.lr"])
            assert typed.optimizer.weight_decay == float(job["optimizer.weight_decay"])
            assert typed.loss.alpha == float(job["loss.alpha"])
        else:
            assert (typed.loss.alpha, typed.loss.class_weights) == {
                "ce": (1.0, "none"), "dice": (0.0, "none"), "wce_dice": (0.7, "inverse_frequency")
            }[job["loss"]]


def test_sweep_table_is_sorted_by_best_miou(tmp_path):
    for job, (opt, lr, miou) in enumerate(
        [("adamw", 1e-4, 0.61), ("sgd", 5e-4, 0.83), ("adamw", 5e-5, 0.72)]
    ):
        cfg = {
            "model": {"name": "segformer_b0"},
            "optimizer": {"name": opt, "lr": lr, "weight_decay": 0.01},
            "loss": {"alpha": 0.7, "class_weights": "inverse_frequency"},
        }
        summary = {
            "config": cfg,
            "best_miou": miou,
            "best_step": 10 * job,
            "iterations": 30,
            "best_metrics": {"per_class": {"furrow": {"iou": miou - 0.1}}},
        }
        (tmp_path / str(job)).mkdir()
        (tmp_path / str(job) / "summary.json").write_text(json.dumps(summary))
    rows = sweep_rows(tmp_path)
    assert [r["best_miou"] for r in rows] == [0.83, 0.72, 0.61] and rows[0]["optimizer"] == "sgd"
    table = to_markdown(rows)
    assert table.splitlines()[2].startswith("| 1 | segformer_b0 | sgd | 5e-04 | 0.0100 | 0.7000")


def test_a_missing_dataset_root_is_rendered_only_by_the_renderer_passed_in(tmp_path: Path) -> None:
    """engine never imports the twin: train.py passes its renderer in (docs/design.md, "Layers")."""
    from engine.data import ensure_dataset
    from engine.distributed import World

    cfg = DatasetConfig(root=str(tmp_path / "missing"), synthetic={"greenhouses": 1}, generate_synthetic=True)
    with pytest.raises(FileNotFoundError, match="passes a renderer in"):
        ensure_dataset(cfg, World())
    calls = []
    root = ensure_dataset(cfg, World(), lambda options, folder: (calls.append(options), folder.mkdir()))
    assert root == tmp_path / "missing" and calls == [{"greenhouses": 1}]
    with pytest.raises(FileNotFoundError) as err:
        ensure_dataset(DatasetConfig(root=str(tmp_path / "other"), generate_synthetic=False), World())
    assert "renderer" not in str(err.value)
