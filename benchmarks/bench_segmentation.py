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

import torch
import yaml

from benchmarks.common import time_in_turns, write_result
from core.classes import GREENHOUSE
from deploy.fold import fold_for_export
from deploy.formats import export_onnx, verify_onnx
from evaluation.profiling import PAPER_INPUT_SIZE, gflops, measure_fps, measure_fps_in_turns, parameter_count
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


def measure_networks(size: tuple[int, int], warmup: int, repeats: int) -> dict[str, dict]:
    """Parameters, GFLOPs and PyTorch speed of each network, the speeds timed in turns."""
    models = {name: _build(name) for name in NETWORKS}
    speeds = measure_fps_in_turns(models, size, "cpu", warmup=warmup, repeats=repeats)
    figures = {}
    for name, label in NETWORKS.items():
        model, speed = models[name], speeds[name]
        figures[name] = {"label": label, "params_m": parameter_count(model) / 1e6,
                         "gflops": gflops(model, size), "fps": speed["fps"], "median_s": speed["median_s"],
                         "cpu_s": speed["cpu_median_s"], "device": speed["device"]}
        print(f"{label}: {figures[name]['params_m']:.2f} M params, {figures[name]['gflops']:.1f} GFLOPs, "
              f"{speed['fps']:.2f} FPS (PyTorch)", flush=True)
    return figures


# (label, ONNX exporter, fold the decoder, ONNX Runtime spin-waits); the first is what export.py
# and deploy.runtime.BundleSegmenter ship by default.
ONNX_VARIANTS = (("TorchScript-based export, folded decoder", False, True, False),
                 ("TorchScript-based export, unfolded", False, False, False),
                 ("dynamo export, folded decoder", True, True, False),
                 ("TorchScript-based export, folded decoder, spinning threads", False, True, True))


def measure_onnx(size: tuple[int, int], warmup: int, repeats: int) -> dict:
    """SegFormer-B0 in ONNX Runtime (each export variant, timed in turns) against the same network
    in PyTorch."""
    model = _build("segformer_b0")
    reference = measure_fps(model, size, "cpu", warmup=warmup, repeats=repeats)
    variants, paths = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, dynamo, fold, _) in enumerate(ONNX_VARIANTS):
            exported = fold_for_export(model) if fold else model
            paths[label] = Path(tmp) / f"{i}.onnx"
            export_onnx(exported, paths[label], size, exporter="dynamo" if dynamo else "torchscript")
            check = verify_onnx(model, paths[label], size, batch_sizes=(1,))
            variants[label] = {"max_abs_diff": max(check["max_abs_diff"].values())}
        # a spinning session's threads keep spinning after its run and slow the next model's: it is
        # timed on its own, after the others
        spinning = {label for label, _, _, spins in ONNX_VARIANTS if spins}
        speeds = time_in_turns({k: p for k, p in paths.items() if k not in spinning}, size, warmup, repeats)
        for label in spinning:
            speeds |= time_in_turns({label: paths[label]}, size, warmup, repeats, spinning=[label])
        for label, speed in speeds.items():
            variants[label].update(fps=speed["fps"], cpu_s=speed["cpu_s"])
            r = variants[label]
            print(f"SegFormer-B0 ONNX ({label}): {r['fps']:.2f} FPS, {r['cpu_s']:.3f} CPU-s per frame with "
                  f"ONNX Runtime; max |diff| {r['max_abs_diff']:.1e}", flush=True)
    print(f"SegFormer-B0 PyTorch: {reference['fps']:.2f} FPS, {reference['cpu_median_s']:.3f} CPU-s "
          "per frame", flush=True)
    return {"torch_fps": reference["fps"], "torch_cpu_s": reference["cpu_median_s"], "variants": variants}


def _row(measure: str, ours: float, unit: str, reference: float, reference_name: str, ratio: float, goal: str,
         note: str | None = None) -> dict:
    return {"measure": measure, "ours": ours, "unit": unit, "reference": reference,
            "reference_name": reference_name, "ratio": ratio, "goal": goal, "note": note}


def _table(networks: dict[str, dict], onnx: dict[str, dict], size: tuple[int, int]) -> list[dict]:
    ours = networks["segformer_b0"]
    cores = len(os.sched_getaffinity(0))
    rows = [_row(f"SegFormer-B0 FPS, ONNX Runtime ({label}) vs PyTorch", r["fps"], "FPS", onnx["torch_fps"],
                 "PyTorch eager, same network", r["fps"] / onnx["torch_fps"],
                 f">= {GOAL_FPS:g} FPS at {size[1]}x{size[0]}", f"max abs diff {r['max_abs_diff']:.1e}")
            for label, r in onnx["variants"].items()]
    shipped = onnx["variants"][ONNX_VARIANTS[0][0]]
    goal = f"<= {cores / GOAL_FPS:g} CPU s ({GOAL_FPS:g} FPS on {cores} cores)"
    rows.append(_row("SegFormer-B0 CPU time per frame, ONNX Runtime (shipped export) vs PyTorch",
                     shipped["cpu_s"], "CPU s", onnx["torch_cpu_s"], "PyTorch eager, same network",
                     onnx["torch_cpu_s"] / shipped["cpu_s"], goal,
                     "CPU time moves far less than wall time under load"))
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
             "(multiply-add = 2); the ONNX export variants timed in turns (one run of each, then "
             "the next), so that they see the same state of a shared machine, but the spinning one "
             "on its own after them (its threads spin on after each run); the PyTorch networks in "
             "turns too"]
    notes += [f"{f['label']}: {f['params_m']:.2f} M params, {f['gflops']:.1f} GFLOPs, {f['fps']:.2f} FPS "
              "(PyTorch CPU)" for f in networks.values()]
    scaling = [{"work": f"{f['label']} at {size[1]}x{size[0]}", "measure": "PyTorch CPU time per image",
                "value": f["median_s"], "unit": "s"} for f in networks.values()]
    shipped = onnx["variants"][ONNX_VARIANTS[0][0]]
    verdict = "met" if shipped["fps"] >= GOAL_FPS else "NOT met"
    notes.append(f"goal >= {GOAL_FPS:g} FPS for SegFormer-B0 with ONNX Runtime (export.py's default export): "
                 f"{verdict} in wall time ({shipped['fps']:.2f} FPS with load average "
                 f"{os.getloadavg()[0]:.1f} on {len(os.sched_getaffinity(0))} cores at the end of the run); "
                 f"{shipped['cpu_s']:.3f} CPU-s per frame")
    path = write_result("segmentation", {
        "title": "Segmentation: SegFormer-B0 vs the Table 4 baselines, ONNX Runtime vs PyTorch",
        "table": _table(networks, onnx, size), "notes": notes, "scaling": scaling,
        "networks": networks, "onnx": onnx, "input_size": list(size),
        "settings": {"repeats": args.repeats, "warmup": args.warmup, "load_average": list(os.getloadavg())},
    })
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
