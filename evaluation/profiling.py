"""What a network costs: parameters, GFLOPs and frames per second at a fixed input size.

GFLOPs come from torch's own counter (``torch.utils.flop_counter``), which counts one
multiply-add as two floating-point operations (halve them to compare with papers that report
multiply-accumulates as "FLOPs"). Frames per second time the network's forward pass alone on
one pre-normalised image (no decoding, resizing or normalisation), after a warm-up, as the
median of repeated timings.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch.utils.flop_counter import FlopCounterMode

from core.machine import machine_info, time_calls_in_turns
from models.registry import SegmentationModel

#: The paper's image size (section 3.1), as [H, W].
PAPER_INPUT_SIZE = (480, 640)


def resolve_device(device: str) -> torch.device:
    """``auto`` = the first GPU when CUDA is present, else the CPU; an unusable device is an error."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    resolved = torch.device(device)
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device: {device} was asked for but CUDA is not available on this machine")
    return resolved


def device_name(device: torch.device) -> str:
    """Human-readable name: the GPU model, or the CPU model with the threads torch uses."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"{machine_info()['cpu']} ({torch.get_num_threads()} threads)"


def parameter_count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def _input(input_size: Sequence[int], device: torch.device, batch: int = 1) -> torch.Tensor:
    generator = torch.Generator().manual_seed(0)
    return torch.randn(batch, 3, int(input_size[0]), int(input_size[1]), generator=generator).to(device)


@torch.no_grad()
def gflops(model: SegmentationModel, input_size: Sequence[int] = PAPER_INPUT_SIZE,
           device: torch.device | str = "cpu") -> float:
    """Forward-pass GFLOPs for one image of ``input_size`` [H, W]."""
    model.eval()
    x = _input(input_size, torch.device(device))
    with FlopCounterMode(display=False) as counter:
        model(x)
    return counter.get_total_flops() / 1e9


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure_fps(model: SegmentationModel, input_size: Sequence[int] = PAPER_INPUT_SIZE,
                device: torch.device | str = "cpu", *, warmup: int = 3, repeats: int = 10) -> dict:
    """Frames per second at batch 1: ``{fps, median_s, min_s, max_s, repeats, warmup, device}``."""
    return measure_fps_in_turns({"": model}, input_size, device, warmup=warmup, repeats=repeats)[""]


@torch.inference_mode()
def measure_fps_in_turns(models: Mapping[str, SegmentationModel],
                         input_size: Sequence[int] = PAPER_INPUT_SIZE, device: torch.device | str = "cpu",
                         *, warmup: int = 3, repeats: int = 10) -> dict[str, dict]:
    """``measure_fps`` of each model, one forward pass of each in turn
    (``core.machine.time_calls_in_turns``)."""
    device = torch.device(device)
    x = _input(input_size, device)

    def forward(model: SegmentationModel) -> None:
        model(x)
        _synchronize(device)  # CUDA runs asynchronously: time until the result exists

    for model in models.values():
        model.eval().to(device)
    _synchronize(device)
    timings = time_calls_in_turns({label: (lambda m=m: forward(m)) for label, m in models.items()},
                                  repeats=repeats, warmup=warmup)
    return {label: {"fps": 1.0 / t["median_s"], **t, "warmup": warmup,
                    "input_size": [int(v) for v in input_size], "device": device_name(device)}
            for label, t in timings.items()}
