"""The paper's comparison networks (section 3.1, Table 4): PSPNet, DeepLabV3+ and Swin-Tiny + UperNet.

PSPNet and DeepLabV3+ come from segmentation-models-pytorch (ResNet-50 encoder by default, any
smp encoder by option); Swin-Tiny + UperNet comes from ``transformers``
(``UperNetForSemanticSegmentation`` over a ``SwinConfig`` backbone). Each wrapper keeps the
library's own model as ``self.net`` so that a checkpoint folder (``config.json`` +
``model.safetensors``) is exactly what the library's ``from_pretrained`` reads.

All of them return logits at the input resolution. DeepLabV3+ and UperNet end in a 1x1
classifier over a fused feature map (256 channels at 1/4 for DeepLabV3+, ``hidden_size``
channels at 1/4 for UperNet), so they return those features and expose the classifier like
SegFormer does; PSPNet's head is a 3x3 convolution, so it has no separable classifier and
returns ``features=None``.

Defaults never touch the network: weights are random unless ``pretrained`` names a local
checkpoint folder or a hub id, or ``encoder_weights`` names smp's ImageNet weights.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar

import segmentation_models_pytorch as smp
import torch
import torch.nn.functional as F
from torch import nn
from transformers import SwinConfig, UperNetConfig, UperNetForSemanticSegmentation

from models.registry import SegmentationModel, SegmentationOutput, register_model


def _pad_to_multiple(x: torch.Tensor, multiple: int) -> torch.Tensor:
    """Zero-pad the bottom and right of ``x`` so that H and W are multiples of ``multiple``.

    Zero is the mean colour after normalisation, the most neutral fill.
    """
    h, w = x.shape[-2:]
    pad_h, pad_w = (-h) % multiple, (-w) % multiple
    if pad_h == 0 and pad_w == 0:
        return x
    return F.pad(x, (0, pad_w, 0, pad_h))


class _SmpSegmenter(SegmentationModel):
    """A segmentation-models-pytorch network behind the project's model interface."""

    #: The smp class this wrapper builds.
    architecture: ClassVar[type[smp.base.SegmentationModel]]
    #: Whether the smp head is a 1x1 classifier over the decoder output.
    separable_head: ClassVar[bool]
    #: Architecture options that differ from smp's defaults (overridable by config).
    defaults: ClassVar[dict[str, Any]] = {}

    def __init__(
        self,
        num_classes: int,
        encoder: str = "resnet50",
        encoder_weights: str | None = None,
        pretrained: str | None = None,
        **architecture_options: Any,
    ) -> None:
        super().__init__()
        if pretrained:
            # A previous smp checkpoint (folder or hub id); a head of another class count is
            # replaced by a freshly initialised one (smp drops mismatched tensors when not strict).
            self.net = smp.from_pretrained(pretrained, classes=num_classes, strict=False)
            if not isinstance(self.net, self.architecture):
                raise ValueError(f"model.pretrained: {pretrained} holds a {type(self.net).__name__}, "
                                 f"not a {self.architecture.__name__}")
        else:
            options = {**self.defaults, **architecture_options}
            self.net = self.architecture(encoder_name=encoder, encoder_weights=encoder_weights,
                                         classes=num_classes, **options)

    def _decode(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """Decoder output for an input padded to the encoder's stride."""
        return self.net.decoder(self.net.encoder(pixel_values))

    def forward(self, pixel_values: torch.Tensor) -> SegmentationOutput:
        h, w = pixel_values.shape[-2:]
        padded = _pad_to_multiple(pixel_values, self.net.encoder.output_stride)
        decoded = self._decode(padded)
        logits = self.net.segmentation_head(decoded)[..., :h, :w]
        if not self.separable_head:
            return SegmentationOutput(logits=logits)
        stride = padded.shape[-1] // decoded.shape[-1]
        features = decoded[..., : -(-h // stride), : -(-w // stride)]
        return SegmentationOutput(logits=logits, features=features)

    def classifier_parameters(self) -> tuple[torch.Tensor, torch.Tensor]:
        if not self.separable_head:
            return super().classifier_parameters()
        conv = self.net.segmentation_head[0]
        return conv.weight.reshape(conv.out_channels, conv.in_channels), conv.bias

    def save_pretrained(self, folder: str | os.PathLike) -> None:
        """``config.json`` + ``model.safetensors`` (+ smp's model card), read by ``smp.from_pretrained``."""
        self.net.save_pretrained(folder)

    @classmethod
    def from_pretrained(cls, folder: str | os.PathLike) -> SegmentationModel:
        net = smp.from_pretrained(str(folder))
        if not isinstance(net, cls.architecture):
            raise ValueError(f"{folder}: holds a {type(net).__name__}, not a {cls.architecture.__name__}")
        model = cls.__new__(cls)
        SegmentationModel.__init__(model)
        model.net = net
        return model


@register_model("pspnet")
class PSPNet(_SmpSegmenter):
    """PSPNet (Zhao et al. 2017): dilated encoder at output stride 8, pyramid pooling, 3x3 head.

    smp's own default stops the encoder after its third stage (``encoder_depth=3``), which keeps
    the deeper stages' parameters unused; the defaults here are the paper architecture instead:
    all five stages, the last two dilated so the pyramid pools a 1/8 map.
    """

    architecture = smp.PSPNet
    separable_head = False
    defaults = {"encoder_depth": 5, "output_stride": 8, "upsampling": 8}


@register_model("deeplabv3plus")
class DeepLabV3Plus(_SmpSegmenter):
    """DeepLabV3+ (Chen et al. 2018): ASPP at 1/16, decoder at 1/4 with 256 channels, 1x1 head."""

    architecture = smp.DeepLabV3Plus
    separable_head = True


@contextlib.contextmanager
def _capture_input(module: nn.Module) -> Iterator[dict[str, torch.Tensor]]:
    """Record the tensor ``module`` receives during the block (the features before a classifier)."""
    seen: dict[str, torch.Tensor] = {}

    def hook(_module: nn.Module, args: tuple[torch.Tensor, ...]) -> None:
        seen["input"] = args[0]

    handle = module.register_forward_pre_hook(hook)
    try:
        yield seen
    finally:
        handle.remove()


@register_model("swin_upernet")
class SwinUperNet(SegmentationModel):
    """Swin Transformer backbone (Swin-Tiny by default) with an UperNet head, from ``transformers``.

    The defaults are Swin-T (embed 96, depths 2-2-6-2, heads 3-6-12-24, window 7) with the
    UperNet head of mmsegmentation's Swin-T config (512 channels, drop path 0.3); the auxiliary
    FCN head is off because our losses are computed outside the model on the main logits.
    """

    def __init__(
        self,
        num_classes: int,
        pretrained: str | None = None,
        embed_dim: int = 96,
        depths: Sequence[int] = (2, 2, 6, 2),
        num_heads: Sequence[int] = (3, 6, 12, 24),
        window_size: int = 7,
        drop_path_rate: float = 0.3,
        hidden_size: int = 512,
        auxiliary_head: bool = False,
    ) -> None:
        super().__init__()
        if pretrained:
            # e.g. "openmmlab/upernet-swin-tiny" or a local folder; the classifier is re-made for
            # our classes.
            self.net = UperNetForSemanticSegmentation.from_pretrained(
                pretrained, num_labels=num_classes, ignore_mismatched_sizes=True)
            return
        stages = [f"stage{i + 1}" for i in range(len(depths))]
        backbone = SwinConfig(embed_dim=embed_dim, depths=list(depths), num_heads=list(num_heads),
                              window_size=window_size, drop_path_rate=drop_path_rate, out_features=stages)
        config = UperNetConfig(backbone_config=backbone, num_labels=num_classes, hidden_size=hidden_size,
                               use_auxiliary_head=auxiliary_head)
        self.net = UperNetForSemanticSegmentation(config)

    def forward(self, pixel_values: torch.Tensor) -> SegmentationOutput:
        with _capture_input(self.net.decode_head.classifier) as seen:
            logits = self.net(pixel_values=pixel_values).logits
        return SegmentationOutput(logits=logits, features=seen["input"])

    def classifier_parameters(self) -> tuple[torch.Tensor, torch.Tensor]:
        conv = self.net.decode_head.classifier
        return conv.weight.reshape(conv.out_channels, conv.in_channels), conv.bias

    def save_pretrained(self, folder: str | os.PathLike) -> None:
        """``config.json`` + ``model.safetensors`` readable by ``UperNetForSemanticSegmentation``."""
        self.net.save_pretrained(folder)

    @classmethod
    def from_pretrained(cls, folder: str | os.PathLike) -> SegmentationModel:
        model = cls.__new__(cls)
        SegmentationModel.__init__(model)
        model.net = UperNetForSemanticSegmentation.from_pretrained(str(folder))
        return model
