"""An exact, cheaper form of SegFormer's all-MLP decoder for export.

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
"""

from __future__ import annotations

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
        self.encoder = net.segformer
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


def foldable(model: SegmentationModel) -> bool:
    """Whether ``model`` has SegFormer's all-MLP decode head (any MiT size)."""
    head = getattr(getattr(model, "net", None), "decode_head", None)
    parts = ("linear_projections", "linear_fuse", "batch_norm", "classifier")
    return head is not None and all(hasattr(head, part) for part in parts)


def fold_for_export(model: SegmentationModel) -> SegmentationModel:
    """The folded equivalent of a SegFormer, or ``model`` itself for other networks."""
    return FoldedSegformer(model).eval() if foldable(model) else model
