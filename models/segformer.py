"""SegFormer-B0 (MiT-b0 encoder, all-MLP decoder with a 256-channel fused map) from transformers.

``SegFormerB0`` wraps ``transformers.SegformerForSemanticSegmentation`` so that the checkpoint
folder stays the library's own (``config.json`` + ``model.safetensors``, loadable with
``SegformerForSemanticSegmentation.from_pretrained``). Two things differ from the library's
forward (docs/design.md, "Known pitfalls"): logits are upsampled to the input size, because transformers
returns them at 1/4 resolution, and the fused 256-d decoder map that enters the 1x1
classifier is returned as ``features`` so that the mapping stage can apply the same classifier
to averaged features.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F
from transformers import SegformerConfig, SegformerForSemanticSegmentation
from transformers.utils import logging as hf_logging

from core.classes import GREENHOUSE
from models.registry import SegmentationModel, SegmentationOutput, register_model

# MiT-b0 (Xie et al. 2021): four stages, widths 32-64-160-256, two blocks each, and
# spatial-reduction ratios 8-4-2-1 (the paper's R = [64, 16, 4, 1] are their squares).
MIT_B0 = dict(
    num_encoder_blocks=4,
    depths=[2, 2, 2, 2],
    hidden_sizes=[32, 64, 160, 256],
    num_attention_heads=[1, 2, 5, 8],
    sr_ratios=[8, 4, 2, 1],
    patch_sizes=[7, 3, 3, 3],
    strides=[4, 2, 2, 2],
    mlp_ratios=[4, 4, 4, 4],
    decoder_hidden_size=256,
)


def segformer_b0_config(
    num_classes: int, class_names: list[str] | None = None, **overrides
) -> SegformerConfig:
    """The MiT-b0 SegFormer config with ``num_classes`` outputs; ``overrides`` change any field."""
    names = list(class_names) if class_names else _default_names(num_classes)
    if len(names) != num_classes:
        raise ValueError(f"model.options.class_names: {len(names)} names for {num_classes} classes")
    fields = {**MIT_B0, **overrides}
    return SegformerConfig(
        num_labels=num_classes,
        id2label=dict(enumerate(names)),
        label2id={n: i for i, n in enumerate(names)},
        **fields,
    )


def _default_names(num_classes: int) -> list[str]:
    if num_classes == len(GREENHOUSE):
        return list(GREENHOUSE.names)
    return [f"class_{k}" for k in range(num_classes)]


@register_model("segformer_b0")
class SegFormerB0(SegmentationModel):
    """SegFormer-B0 returning input-size logits and the fused 256-d decoder features.

    ``pretrained`` is None (random init, never touches the network), a local folder or a hub
    id (for example ``nvidia/mit-b0``; the decode head and classifier are then initialised
    afresh when their shapes differ). ``options`` are SegformerConfig fields such as
    ``drop_path_rate`` or ``classifier_dropout_prob``.
    """

    def __init__(
        self,
        num_classes: int = len(GREENHOUSE),
        pretrained: str | os.PathLike | None = None,
        class_names: list[str] | None = None,
        **options,
    ) -> None:
        super().__init__()
        config = segformer_b0_config(num_classes, class_names, **options)
        if pretrained is None:
            self._attach(SegformerForSemanticSegmentation(config))
        else:
            self._attach(_load_pretrained(pretrained, config))

    def _attach(self, net: SegformerForSemanticSegmentation) -> None:
        self.net = net
        self._fused: list[torch.Tensor] = []
        # The classifier's input is the fused map; a pre-hook reads it without re-implementing
        # the decode head (and keeps the state-dict keys those of the library).
        net.decode_head.classifier.register_forward_pre_hook(self._keep_fused)

    def _keep_fused(self, _module: nn.Module, inputs: tuple[torch.Tensor, ...]) -> None:
        self._fused.append(inputs[0])

    @property
    def config(self) -> SegformerConfig:
        return self.net.config

    def forward(self, pixel_values: torch.Tensor) -> SegmentationOutput:
        """``pixel_values`` (B, 3, H, W) normalised -> logits (B, K, H, W), features (B, 256, H/4, W/4)."""
        self._fused.clear()
        low_res = self.net(pixel_values=pixel_values).logits
        features = self._fused.pop()
        logits = F.interpolate(low_res, size=pixel_values.shape[-2:], mode="bilinear", align_corners=False)
        return SegmentationOutput(logits=logits, features=features)

    def classifier_parameters(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Weight (K, 256) and bias (K,) of the decode head's 1x1 classifier."""
        conv = self.net.decode_head.classifier
        return conv.weight.detach()[:, :, 0, 0], conv.bias.detach()

    def save_pretrained(self, folder: str | os.PathLike) -> None:
        """Write ``config.json`` + ``model.safetensors`` (transformers' own format)."""
        with _quiet():
            self.net.save_pretrained(str(folder))

    @classmethod
    def from_pretrained(cls, folder: str | os.PathLike) -> SegFormerB0:
        """Load a folder written by ``save_pretrained`` (local files only)."""
        folder = Path(folder)
        if not (folder / "config.json").is_file():
            raise FileNotFoundError(f"{folder}: no config.json, not a SegFormer checkpoint folder")
        with _quiet():
            net = SegformerForSemanticSegmentation.from_pretrained(str(folder), local_files_only=True)
        model = cls.__new__(cls)
        SegmentationModel.__init__(model)
        model._attach(net)
        return model


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Hide transformers' per-shard progress bars: checkpoints are saved every few hundred steps."""
    was_enabled = hf_logging.is_progress_bar_enabled()
    hf_logging.disable_progress_bar()
    try:
        yield
    finally:
        if was_enabled:
            hf_logging.enable_progress_bar()


def _load_pretrained(source: str | os.PathLike, config: SegformerConfig) -> SegformerForSemanticSegmentation:
    """Weights from a local folder or a hub id; layers whose shape differs start afresh."""
    local = Path(source).is_dir()
    return SegformerForSemanticSegmentation.from_pretrained(
        str(source),
        config=config,
        ignore_mismatched_sizes=True,
        local_files_only=local,
    )
