"""The typed schema of ``train.py``'s config (conf/train.yaml and its groups).

Each dataclass checks its values in ``__post_init__`` with ``core.config.require``, so a bad
value (unknown model, negative lr, alpha outside [0, 1], ...) stops the run at start-up with a
message naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from core.classes import GREENHOUSE, ClassTable
from core.config import ConfigError, require
from datasets.augment import AugmentConfig
from engine.schedule import OptimizerConfig, ScheduleConfig
from models.registry import model_class


@dataclass
class ModelConfig:
    """conf/model/<name>.yaml: registry name, pretrained source (null = random init), options."""

    name: str = "segformer_b0"
    pretrained: str | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            model_class(self.name)
        except KeyError as err:
            raise ConfigError(err.args[0]) from None


@dataclass
class ClassesConfig:
    """A dataset's class table; the greenhouse table by default."""

    names: list[str] = field(default_factory=lambda: list(GREENHOUSE.names))
    palette: list[list[int]] = field(default_factory=lambda: [list(c) for c in GREENHOUSE.palette])

    def __post_init__(self) -> None:
        require(len(self.names) >= 2, "dataset.classes.names", "need at least two classes")
        require(len(self.names) == len(self.palette), "dataset.classes.palette", "needs one colour per name")

    def table(self) -> ClassTable:
        return ClassTable(tuple(self.names), tuple(tuple(c) for c in self.palette))


#: Where the twin's data set is rendered on first use (``dataset.generate_synthetic`` null).
SYNTHETIC_ROOT = "data/synthetic/segmentation"


@dataclass
class DatasetConfig:
    """Where the labelled images are, how they are read, resized and augmented."""

    root: str = SYNTHETIC_ROOT
    layout: str = "auto"  # auto | folder | mmseg
    # When root is missing: generate the digital twin's dataset there (datasets.synthetic),
    # with these overrides of datasets.synthetic.SegmentationDatasetConfig. null (auto): only
    # when root is SYNTHETIC_ROOT, so that a mistyped root is an error, not a new data set;
    # true: into any missing root (the demo's); false: never.
    generate_synthetic: bool | None = None
    synthetic: dict[str, Any] = field(default_factory=dict)
    classes: ClassesConfig = field(default_factory=ClassesConfig)
    input_size: list[int] = field(default_factory=lambda: [480, 640])  # [H, W]
    # train on random crops of this [H, W] of the input_size image (null = the whole image);
    # validation, evaluation and the exported bundle see the whole image at input_size
    crop_size: list[int] | None = None
    train_split: str = "train"
    val_split: str = "val"
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    expansion: int = 1
    offline: bool = False
    num_workers: int = 2

    def __post_init__(self) -> None:
        require(
            self.layout in ("auto", "folder", "mmseg"),
            "dataset.layout",
            f"{self.layout!r} is not auto/folder/mmseg",
        )
        require(
            len(self.input_size) == 2 and all(v > 0 and v % 32 == 0 for v in self.input_size),
            "dataset.input_size",
            f"must be [H, W] with positive multiples of 32, got {self.input_size}",
        )
        require(
            self.crop_size is None
            or (len(self.crop_size) == 2 and all(0 < c <= v and c % 32 == 0
                                                   for c, v in zip(self.crop_size, self.input_size))),
            "dataset.crop_size",
            f"must be null or [H, W] multiples of 32 no larger than input_size, got {self.crop_size}",
        )
        require(self.expansion >= 1, "dataset.expansion", f"must be >= 1, got {self.expansion}")
        require(self.num_workers >= 0, "dataset.num_workers", f"must be >= 0, got {self.num_workers}")
        a = self.augment
        require(0 <= a.hflip_p <= 1, "dataset.augment.hflip_p", f"must lie in [0, 1], got {a.hflip_p}")
        require(
            0 <= a.rotate <= 180, "dataset.augment.rotate", f"must lie in [0, 180] degrees, got {a.rotate}"
        )
        for key in ("scale", "brightness", "contrast", "saturation"):
            lo, hi = getattr(a, key)
            require(
                0 < lo <= hi,
                f"dataset.augment.{key}",
                f"must be [low, high] with 0 < low <= high, got {[lo, hi]}",
            )


# loss.class_weights choices -> power applied to the eq.-(4) weights (losses.inverse_frequency_weights)
CLASS_WEIGHT_POWERS = {"inverse_frequency": 1.0, "sqrt_inverse_frequency": 0.5}


@dataclass
class LossConfig:
    """Equation (2): alpha * weighted CE + (1 - alpha) * Dice."""

    alpha: float = 0.7
    class_weights: str = "inverse_frequency"  # inverse_frequency (eq. 4) | sqrt_inverse_frequency | none
    epsilon: float = 1.0

    def __post_init__(self) -> None:
        require(0.0 <= self.alpha <= 1.0, "loss.alpha", f"must lie in [0, 1], got {self.alpha}")
        require(
            self.class_weights in CLASS_WEIGHT_POWERS or self.class_weights == "none",
            "loss.class_weights",
            f"{self.class_weights!r} is not {', '.join(CLASS_WEIGHT_POWERS)} or none",
        )
        require(self.epsilon > 0, "loss.epsilon", f"must be positive, got {self.epsilon}")


@dataclass
class TrainConfig:
    """Everything one training run needs; conf/train.yaml holds the measured CPU defaults."""

    model: ModelConfig = field(default_factory=ModelConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    batch_size: int = 8  # global: split evenly over the torchrun processes
    val_every: int = 500
    checkpoint_every: int = 500  # last/ (with the training state) is also written at each validation
    log_every: int = 10
    overlays: int = 4  # validation images drawn into TensorBoard
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    amp: bool = True  # mixed precision, used on CUDA only
    resume: bool = False
    run_dir: str = "outputs/train/segformer_b0"
    progress: bool = True

    def __post_init__(self) -> None:
        require(self.batch_size > 0, "batch_size", f"must be positive, got {self.batch_size}")
        require(self.val_every > 0, "val_every", f"must be positive, got {self.val_every}")
        require(
            self.checkpoint_every > 0, "checkpoint_every", f"must be positive, got {self.checkpoint_every}"
        )
        require(self.log_every > 0, "log_every", f"must be positive, got {self.log_every}")
        require(self.overlays >= 0, "overlays", f"must be >= 0, got {self.overlays}")
        require(
            self.device == "auto" or self.device == "cpu" or self.device.startswith("cuda"),
            "device",
            f"{self.device!r} is not auto, cpu or cuda[:N]",
        )
