"""The segmentation model interface and the registry that builds a network by name.

Every network is a ``SegmentationModel``: ``forward(pixel_values)`` takes normalised images
``(B, 3, H, W)`` and returns a ``SegmentationOutput`` whose ``logits`` are at the input
resolution ``(B, K, H, W)``. Networks whose logits come from a 1x1 classifier over a fused
feature map (SegFormer) also return ``features`` ``(B, C, h, w)`` at their native resolution
and expose the classifier through ``classifier_parameters()``; the mapping stage applies that
classifier to averaged features (docs/design.md, "Formats: segmentation model outputs": no
second classifier).

Each network lives in its own module and registers itself with ``@register_model("name")``;
``build_model(name, num_classes, **options)`` constructs it, and ``save_pretrained`` /
``from_pretrained`` give the checkpoint folder (docs/design.md, "Formats: checkpoint").
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

MODELS: dict[str, Callable[..., SegmentationModel]] = {}
# Modules that register networks; imported lazily so that building one model does not
# import every library.
_MODEL_MODULES = ("models.segformer", "models.baselines")


@dataclass
class SegmentationOutput:
    """Per-pixel class logits at the input size, and the fused features where they exist."""

    logits: torch.Tensor
    features: torch.Tensor | None = None


class SegmentationModel(nn.Module):
    """Base class: a network that maps normalised images to per-pixel class logits."""

    #: Registry name, set by ``register_model``.
    name: str = ""

    def forward(self, pixel_values: torch.Tensor) -> SegmentationOutput:  # pragma: no cover
        raise NotImplementedError

    def classifier_parameters(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Weight ``(K, C)`` and bias ``(K,)`` of the final 1x1 classifier over ``features``."""
        raise NotImplementedError(f"{type(self).__name__} has no separable feature classifier")

    def save_pretrained(self, folder: str | os.PathLike) -> None:  # pragma: no cover
        raise NotImplementedError

    @classmethod
    def from_pretrained(cls, folder: str | os.PathLike) -> SegmentationModel:  # pragma: no cover
        raise NotImplementedError


def register_model(name: str) -> Callable[[type[SegmentationModel]], type[SegmentationModel]]:
    """Class decorator adding a ``SegmentationModel`` subclass to ``MODELS`` under ``name``."""

    def decorate(cls: type[SegmentationModel]) -> type[SegmentationModel]:
        if name in MODELS:
            raise ValueError(f"model name {name!r} is registered twice")
        cls.name = name
        MODELS[name] = cls
        return cls

    return decorate


def _load_model_modules() -> None:
    for module in _MODEL_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise


def model_class(name: str) -> type[SegmentationModel]:
    """The registered class for ``name``; the error lists the known names."""
    _load_model_modules()
    if name not in MODELS:
        raise KeyError(f"model.name: unknown model {name!r}; choose one of {sorted(MODELS)}")
    return MODELS[name]  # type: ignore[return-value]


def build_model(name: str, num_classes: int, **options) -> SegmentationModel:
    """Construct the network registered as ``name`` with ``num_classes`` outputs."""
    return model_class(name)(num_classes=num_classes, **options)
