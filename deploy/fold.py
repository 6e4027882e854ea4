"""An exact, cheaper form of SegFormer for export: its all-MLP decoder folded, and its
convolutions fed channels-last tokens.

SegFormer's decode head projects each encoder stage to 256 channels (a linear layer), upsamples
the four maps to 1/4 resolution, concatenates them (1024 channels) and fuses them with a 1x1
convolution, batch norm and ReLU. Projection, fusion slice and batch norm (in eval mode) are
all affine, and bilinear upsampling is linear with weights that sum to one, so they commute:

    ReLU(BN(F [up(P_4 x_4 + b_4), ..., up(P_1 x_1 + b_1)]))
        = ReLU(sum_i up(A_i x_i + c_i))   with A_i = s * F_i P_i,  c_i = s * F_i b_i (+ t once)

where F_i is the slice of the fusion weight that reads stage i and s, t are batch norm's scale
and shift. Each stage is now mapped straight to 256 channels at its own resolution: the
1024 -> 256 fusion at 1/4 resolution, about two thirds of SegFormer-B0's FLOPs at 640x480,
disappears. Outputs equal the original's up to float rounding; every export checks that
against the unchanged PyTorch model (deploy.formats.verify_onnx).

The encoder keeps its tokens as (B, H*W, C) and turns them into an image for each convolution
(patch embedding, sequence reduction, Mix-FFN's depthwise convolution) by a transpose to
(B, C, H*W) and a reshape. ONNX Runtime runs 8-bit convolutions channels-last and adds a transpose
on each side, which a reshape between transposes keeps from cancelling. Reading the tokens as
(B, H, W, C) and permuting is the same tensor, and there the two transposes meet and cancel:
99 -> 35 transposes in the INT8 graph ONNX Runtime runs, 67 -> 35 in the float one
(docs/experiments/2026-12-25-int8-shapes.md).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from models.registry import SegmentationModel, SegmentationOutput


class FoldedSegformer(SegmentationModel):
    """The SegFormer of a ``models.segformer.SegFormerB0`` with its decode head folded (eval only)."""

    def __init__(self, segformer: SegmentationModel) -> None:
        super().__init__()
        net = segformer.net
        head = net.decode_head
        self.name = segformer.name
        self.encoder = _channels_last_tokens(copy.deepcopy(net.segformer))
        self.stages = nn.ModuleList(_folded_stages(head))
        self.classifier = head.classifier

    def forward(self, pixel_values: torch.Tensor) -> SegmentationOutput:
        hidden = self.encoder(pixel_values, output_hidden_states=True).hidden_states
        size = hidden[0].shape[-2:]
        fused = self.stages[0](hidden[0])
        for stage, x in zip(self.stages[1:], hidden[1:]):
            fused = fused + F.interpolate(stage(x), size=size, mode="bilinear", align_corners=False)
        features = torch.relu(fused)
        low_res = self.classifier(features)
        logits = F.interpolate(low_res, size=pixel_values.shape[-2:], mode="bilinear", align_corners=False)
        return SegmentationOutput(logits=logits, features=features)

    def classifier_parameters(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.classifier.weight.detach()[:, :, 0, 0], self.classifier.bias.detach()


@torch.no_grad()
def _folded_stages(head: nn.Module) -> list[nn.Conv2d]:
    """One 1x1 convolution per encoder stage: projection, fusion slice and batch norm in one."""
    bn = head.batch_norm
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    shift = bn.bias - bn.running_mean * scale
    fuse = head.linear_fuse.weight[:, :, 0, 0]  # (256, 4 * 256)
    width = fuse.shape[0]
    count = len(head.linear_projections)
    stages = []
    for i, projection in enumerate(head.linear_projections):
        # The head concatenates the stages last-first, so stage i is slice count - 1 - i.
        piece = fuse[:, (count - 1 - i) * width:(count - i) * width]
        weight = scale[:, None] * (piece @ projection.proj.weight)
        bias = scale * (piece @ projection.proj.bias) + (shift if i == 0 else 0)
        conv = nn.Conv2d(weight.shape[1], weight.shape[0], kernel_size=1)
        conv.weight.copy_(weight[:, :, None, None])
        conv.bias.copy_(bias)
        stages.append(conv)
    return stages


class _TokenPatchEmbedding(nn.Module):
    """SegFormer's overlapping patch embedding, its output tokens read channels-last."""

    def __init__(self, embedding: nn.Module) -> None:
        super().__init__()
        self.proj, self.layer_norm = embedding.proj, embedding.layer_norm

    def forward(self, pixel_values: torch.Tensor) -> tuple[torch.Tensor, int, int]:
        image = self.proj(pixel_values)
        batch, channels, height, width = image.shape
        tokens = image.permute(0, 2, 3, 1).reshape(batch, height * width, channels)
        return self.layer_norm(tokens), height, width


def _tokens_to_image(tokens: torch.Tensor, height: int, width: int) -> torch.Tensor:
    batch, _, channels = tokens.shape
    return tokens.reshape(batch, height, width, channels).permute(0, 3, 1, 2)


def _image_to_tokens(image: torch.Tensor) -> torch.Tensor:
    batch, channels = image.shape[:2]
    return image.permute(0, 2, 3, 1).reshape(batch, -1, channels)


class _TokenSequenceReduction(nn.Module):
    """The attention's strided key/value reduction on channels-last tokens."""

    def __init__(self, reduction: nn.Module) -> None:
        super().__init__()
        self.sequence_reduction, self.layer_norm = reduction.sequence_reduction, reduction.layer_norm

    def forward(self, tokens: torch.Tensor, height: int, width: int) -> torch.Tensor:
        image = self.sequence_reduction(_tokens_to_image(tokens, height, width))
        return self.layer_norm(_image_to_tokens(image))


class _TokenDepthWiseConv(nn.Module):
    """Mix-FFN's depthwise convolution on channels-last tokens."""

    def __init__(self, conv: nn.Module) -> None:
        super().__init__()
        self.dwconv = conv.dwconv

    def forward(self, tokens: torch.Tensor, height: int, width: int) -> torch.Tensor:
        return _image_to_tokens(self.dwconv(_tokens_to_image(tokens, height, width)))


def _channels_last_tokens(encoder: nn.Module) -> nn.Module:
    """``encoder`` (a copy: it is changed in place) with every token-to-image step channels-last."""
    for stage in encoder.stages:
        stage.patch_embeddings = _TokenPatchEmbedding(stage.patch_embeddings)
        for block in stage.blocks:
            attention = block.attention
            if hasattr(attention, "sequence_reduction"):
                attention.sequence_reduction = _TokenSequenceReduction(attention.sequence_reduction)
            block.mlp.dwconv = _TokenDepthWiseConv(block.mlp.dwconv)
    return encoder


def foldable(model: SegmentationModel) -> bool:
    """Whether ``model`` has SegFormer's all-MLP decode head (any MiT size)."""
    head = getattr(getattr(model, "net", None), "decode_head", None)
    parts = ("linear_projections", "linear_fuse", "batch_norm", "classifier")
    return head is not None and all(hasattr(head, part) for part in parts)


def fold_for_export(model: SegmentationModel) -> SegmentationModel:
    """The folded equivalent of a SegFormer, or ``model`` itself for other networks."""
    return FoldedSegformer(model).eval() if foldable(model) else model
