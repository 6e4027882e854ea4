"""Segmentation networks on this machine's CPU: SegFormer-B0 against the paper's Table 4 baselines.

Measures, in one run and on the same 640x480 input at batch 1: parameters, GFLOPs and PyTorch
FPS of SegFormer-B0, PSPNet-R50, DeepLabV3+-R50 and Swin-T + UperNet (conf/model defaults,
random weights: speed does not depend on the weights), then SegFormer-B0 exported to ONNX
(as export.py ships it, decoder folded, and two variants) in ONNX Runtime against the same
network in PyTorch.

    python -m benchmarks.bench_segmentation [--repeats N] [--warmup N] [--size H W]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import onnxruntime as ort
import torch
import yaml

from benchmarks.common import time_call, write_result
from core.classes import GREENHOUSE
from deploy.fold import fold_for_export
from deploy.formats import example_inputs, export_onnx, verify_onnx
from evaluation.profiling import PAPER_INPUT_SIZE, gflops, measure_fps, parameter_count
from models.registry import build_model

REPO = Path(__file__).resolve().parents[1]
NETWORKS = {"segformer_b0": "SegFormer-B0", "pspnet": "PSPNet-R50", "deeplabv3plus": "DeepLabV3+-R50",
            "swin_upernet": "Swin-T + UperNet"}
GOAL_FPS = 5.0


def _build(name: str) -> torch.nn.Module:
    """The network as conf/model/<name>.yaml configures it (random weights)."""
    cfg = yaml.safe_load((REPO / "conf" / "model" / f"{name}.yaml").read_text())
    torch.manual_seed(0)
    return build_model(cfg["name"], len(GREENHOUSE), pretrained=cfg["pretrained"], **cfg["options"]).eval()


def _ort_fps(path: Path, size: tuple[int, int], warmup: int, repeats: int) -> float:
    options = ort.SessionOptions()
    options.intra_op_num_threads = len(os.sched_getaffinity(0))
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    x = example_inputs(1, size).numpy()
    timing = time_call(lambda: session.run(None, {"pixel_values": x}), repeats=repeats, warmup=warmup)
    return 1.0 / timing["median_s"]


def measure_networks(size: tuple[int, int], warmup: int, repeats: int) -> dict[str, dict]:
    figures = {}
    for name, label in NETWORKS.items():
        model = _build(name)
        speed = measure_fps(model, size, "cpu", warmup=warmup, repeats=repeats)
        figures[name] = {"label": label, "params_m": parameter_count(model) / 1e6,
                         "gflops": gflops(model, size), "fps": speed["fps"], "median_s": speed["median_s"],
                         "device": speed["device"]}
        print(f"{label}: {figures[name]['params_m']:.2f} M params, {figures[name]['gflops']:.1f} GFLOPs, "
              f"{speed['fps']:.2f} FPS (PyTorch)", flush=True)
        del model
    return figures


# (label, ONNX exporter, fold the decoder); the first is what export.py ships by default.
ONNX_VARIANTS = (("dynamo export, folded decoder", True, True), ("dynamo export, unfolded", True, False),
                 ("TorchScript-based export, folded decoder", False, True))


def measure_onnx(size: tuple[int, int], warmup: int, repeats: int) -> dict:
    """SegFormer-B0 in ONNX Runtime (each export variant) against the same network in PyTorch."""
    model = _build("segformer_b0")
    torch_fps = measure_fps(model, size, "cpu", warmup=warmup, repeats=repeats)["fps"]
    variants = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, dynamo, fold) in enumerate(ONNX_VARIANTS):
            exported = fold_for_export(model) if fold else model
            path = export_onnx(exported, Path(tmp) / f"{i}.onnx", size, dynamo=dynamo)
            check = verify_onnx(model, path, size, batch_sizes=(1,))
            variants[label] = {"ort_fps": _ort_fps(path, size, warmup, repeats),
                               "max_abs_diff": max(check["max_abs_diff"].values())}
            print(f"SegFormer-B0 ONNX ({label}): {variants[label]['ort_fps']:.2f} FPS with ONNX Runtime; "
                  f"max |diff| {variants[label]['max_abs_diff']:.1e}", flush=True)
    print(f"SegFormer-B0 PyTorch: {torch_fps:.2f} FPS", flush=True)
    return {"torch_fps": torch_fps, "variants": variants}


def _row(measure: str, ours: float, unit: str, reference: float, reference_name: str, ratio: float, goal: str,
         note: str | None = None) -> dict:
    return {"measure": measure, "ours": ours, "unit": unit, "reference": reference,
            "reference_name": reference_name, "ratio": ratio, "goal": goal, "note": note}


def _table(networks: dict[str, dict], onnx: dict[str, dict], size: tuple[int, int]) -> list[dict]:
    ours = networks["segformer_b0"]
    rows = [_row(f"SegFormer-B0 FPS, ONNX Runtime ({label}) vs PyTorch", r["ort_fps"], "FPS",
                 onnx["torch_fps"], "PyTorch eager, same network", r["ort_fps"] / onnx["torch_fps"],
                 f">= {GOAL_FPS:g} FPS at {size[1]}x{size[0]}", f"max abs diff {r['max_abs_diff']:.1e}")
            for label, r in onnx["variants"].items()]
    for name, base in networks.items():
        if name == "segformer_b0":
            continue
        rows.append(_row(f"PyTorch FPS, SegFormer-B0 vs {base['label']}", ours["fps"], "FPS", base["fps"],
                         base["label"], ours["fps"] / base["fps"], "faster (Table 4)"))
        rows.append(_row(f"parameters, SegFormer-B0 vs {base['label']}", ours["params_m"], "M",
                         base["params_m"], base["label"], base["params_m"] / ours["params_m"],
                         "fewer (Table 4)"))
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--size", type=int, nargs=2, default=list(PAPER_INPUT_SIZE), metavar=("H", "W"))
    args = parser.parse_args(argv)
    size = (args.size[0], args.size[1])
    torch.set_num_threads(len(os.sched_getaffinity(0)))
    networks = measure_networks(size, args.warmup, args.repeats)
    onnx = measure_onnx(size, args.warmup, args.repeats)
    notes = [f"input {size[1]}x{size[0]}, batch 1, forward pass only, median of {args.repeats} timings after "
             f"{args.warmup} warm-up runs; {torch.get_num_threads()} threads for PyTorch and ONNX Runtime; "
             "random weights (speed does not depend on them); GFLOPs by torch.utils.flop_counter "
             "(multiply-add = 2)"]
    notes += [f"{f['label']}: {f['params_m']:.2f} M params, {f['gflops']:.1f} GFLOPs, {f['fps']:.2f} FPS "
              "(PyTorch CPU)" for f in networks.values()]
    scaling = [{"work": f"{f['label']} at {size[1]}x{size[0]}", "measure": "PyTorch CPU time per image",
                "value": f["median_s"], "unit": "s"} for f in networks.values()]
    shipped = onnx["variants"][ONNX_VARIANTS[0][0]]["ort_fps"]
    notes.append(f"goal >= {GOAL_FPS:g} FPS for SegFormer-B0 with ONNX Runtime (export.py's default export): "
                 f"{'met' if shipped >= GOAL_FPS else 'NOT met'} ({shipped:.2f} FPS, load average "
                 f"{os.getloadavg()[0]:.1f} at the end of the run)")
    path = write_result("segmentation", {
        "title": "Segmentation: SegFormer-B0 vs the Table 4 baselines, ONNX Runtime vs PyTorch",
        "table": _table(networks, onnx, size), "notes": notes, "scaling": scaling,
        "networks": networks, "onnx": onnx, "input_size": list(size),
        "settings": {"repeats": args.repeats, "warmup": args.warmup, "load_average": list(os.getloadavg())},
    })
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
