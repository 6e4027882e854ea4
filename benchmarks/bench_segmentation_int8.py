"""SegFormer-B0 in ONNX Runtime: the static INT8 model (deploy.quantize) against the float model.

In one run, on one 640x480 input at batch 1: frames/s and CPU-seconds per frame of the float
ONNX model as export.py ships it (decoder folded) and of its INT8 forms (export.py's default
settings, then the alternatives ``conf/export.yaml`` offers), timed in turns so that a change
of load hits all of them alike; then the test-split mIoU of the float and INT8 models at
640x480 and, through export.py itself, at the checkpoint's own input size (the bundle's parity
figure). The trained checkpoint of ``make demo`` is used when it is there; without it the
network has random weights, is calibrated on random images and only its speed is measured.

    python -m benchmarks.bench_segmentation_int8 [--checkpoint DIR] [--repeats N] [--size H W]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from benchmarks.common import time_in_turns, write_result
from core.classes import GREENHOUSE
from core.preprocess import IMAGENET_MEAN, IMAGENET_STD
from deploy.fold import fold_for_export
from deploy.formats import INPUT_NAME, example_inputs, export_onnx, verify_onnx
from deploy.pipeline import ExportConfig, TorchScriptConfig, run_export
from deploy.quantize import ImageCalibrationReader, Int8Config, parity, plan_int8, quantize_model
from deploy.runtime import INT8_FILE, ONNX_FILE, preprocess, session_options
from engine.checkpoint import load_checkpoint
from evaluation.profiling import PAPER_INPUT_SIZE
from models.registry import build_model

DEMO_CHECKPOINT = Path("outputs/demo/train/checkpoints/best")
GOAL_RATIO, GOAL_FPS, GOAL_POINTS = 1.7, 15.0, 0.5
SHIPPED = "INT8, export.py defaults (QDQ, no_attention, per-tensor)"
#: (label, change from export.py's INT8 defaults); calibrated on fewer images (speed only)
ALTERNATIVES = (
    ("INT8, every operator (nodes=all, float_op_types=[])", {"nodes": "all", "float_op_types": []}),
    ("INT8, QOperator format", {"format": "qoperator"}),
    ("INT8, per-channel weights", {"per_channel": True}),
)
ALTERNATIVE_CALIBRATION_IMAGES = 4


def cpu_flags() -> list[str]:
    """The CPU's INT8-relevant instruction sets, as /proc/cpuinfo names them."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = next(
        (line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), []
    )
    wanted = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8", "amx_tile")
    return [flag for flag in wanted if flag in flags]


class _RandomImages(ImageCalibrationReader):
    """Seeded random images for a network without training data (speed only)."""

    def __init__(self, count: int, size: tuple[int, int]) -> None:
        super().__init__([], size, IMAGENET_MEAN, IMAGENET_STD)
        rng = np.random.default_rng(0)
        self.batches = [rng.integers(0, 256, (*size, 3), dtype=np.uint8) for _ in range(count)]
        self._at = 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self._at == len(self.batches):
            return None
        self._at += 1
        return {INPUT_NAME: preprocess(self.batches[self._at - 1], self.input_size, self.mean, self.std)}

    def rewind(self) -> None:
        self._at = 0

    def __len__(self) -> int:
        return len(self.batches)


def operator_times(events: list[dict], skip: int = 1) -> dict[str, float]:
    """Milliseconds per run by operator type, largest first, from ONNX Runtime's profile events
    (``SessionOptions.enable_profiling``), leaving out the first ``skip`` runs (warm-up)."""
    runs = sorted((e for e in events if e.get("name") == "model_run"), key=lambda e: e["ts"])[skip:]
    if not runs:
        return {}
    spans = [(r["ts"], r["ts"] + r["dur"]) for r in runs]
    totals: dict[str, float] = {}
    for event in events:
        if event.get("cat") != "Node" or not event.get("name", "").endswith("_kernel_time"):
            continue
        if any(lo <= event["ts"] <= hi for lo, hi in spans):
            op = event["args"]["op_name"]
            totals[op] = totals.get(op, 0.0) + event["dur"] / 1000.0 / len(runs)
    return dict(sorted(totals.items(), key=lambda item: -item[1]))


def profile_by_operator(path: Path, size: tuple[int, int], runs: int = 5) -> dict[str, float]:
    """``operator_times`` of ``runs`` frames of the model at ``path`` after one warm-up frame, with
    the benchmark's session options and ONNX Runtime's profiler on (which slows many small
    operators: read the shares, not the sum, as the model's speed)."""
    options = session_options(len(os.sched_getaffinity(0)))
    options.enable_profiling = True
    with tempfile.TemporaryDirectory() as tmp:
        options.profile_file_prefix = str(Path(tmp) / "profile")
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        x = example_inputs(1, size).numpy()
        for _ in range(runs + 1):
            session.run(None, {INPUT_NAME: x})
        events = json.loads(Path(session.end_profiling()).read_text())
    return operator_times(events)


def _row(
    measure: str,
    ours: float,
    unit: str,
    reference: float,
    reference_name: str,
    ratio: float | None,
    goal: str,
    note: str | None = None,
) -> dict:
    return {
        "measure": measure,
        "ours": ours,
        "unit": unit,
        "reference": reference,
        "reference_name": reference_name,
        "ratio": ratio,
        "goal": goal,
        "note": note,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=DEMO_CHECKPOINT,
        help=f"a trained checkpoint (default {DEMO_CHECKPOINT}; random weights when absent)",
    )
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--size", type=int, nargs=2, default=list(PAPER_INPUT_SIZE), metavar=("H", "W"))
    parser.add_argument("--no-alternatives", action="store_true", help="time the shipped INT8 settings only")
    args = parser.parse_args(argv)
    size = (args.size[0], args.size[1])
    torch.set_num_threads(len(os.sched_getaffinity(0)))
    trained = args.checkpoint.is_dir()
    if trained:
        model, metadata = load_checkpoint(args.checkpoint)
        plan = plan_int8(Int8Config(), metadata, args.checkpoint)
        mean, std = metadata["mean"], metadata["std"]
    else:
        print(f"{args.checkpoint} not found (make demo trains it): random weights, speed only", flush=True)
        torch.manual_seed(0)
        model, metadata, plan = build_model("segformer_b0", len(GREENHOUSE)).eval(), None, None
        mean, std = IMAGENET_MEAN, IMAGENET_STD
    defaults = Int8Config()
    results: dict = {"checkpoint": str(args.checkpoint) if trained else None, "input_size": list(size)}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        float_path = folder / "float.onnx"
        export_onnx(fold_for_export(model), float_path, size)
        verify_onnx(model, float_path, size, batch_sizes=(1,))
        paths = {"float32 (export.py's model.onnx)": float_path}
        settings = [(SHIPPED, defaults, None)]
        if not args.no_alternatives:
            settings += [
                (label, replace(defaults, **change), ALTERNATIVE_CALIBRATION_IMAGES)
                for label, change in ALTERNATIVES
            ]
        quantize_s: dict[str, float] = {}
        failed: dict[str, str] = {}
        for i, (label, cfg, count) in enumerate(settings):
            if plan is not None:
                images = [s.image for s in plan.calibration[: count or len(plan.calibration)]]
                reader = ImageCalibrationReader(images, size, mean, std)
            else:
                reader = _RandomImages(count or defaults.calibration_images, size)
            path = folder / f"int8_{i}.onnx"
            start = time.perf_counter()
            try:
                quantize_model(float_path, path, reader, cfg)
            except ValueError as err:  # an alternative ONNX Runtime cannot make of this graph
                failed[label] = str(err)
                print(f"not quantized ({label}): {err}", flush=True)
                continue
            paths[label] = path
            quantize_s[label] = time.perf_counter() - start
            print(
                f"quantized ({label}) with {len(reader)} calibration images in {quantize_s[label]:.0f} s",
                flush=True,
            )
        load_before = os.getloadavg()
        speed = time_in_turns(paths, size, args.warmup, args.repeats)
        load_after = os.getloadavg()
        for label, figures in speed.items():
            print(f"{label}: {figures['fps']:.2f} FPS, {figures['cpu_s']:.3f} CPU-s per frame", flush=True)
        profile = {label: profile_by_operator(paths[label], size) for label in (next(iter(paths)), SHIPPED)}
        results.update(
            speed=speed,
            profile_ms=profile,
            quantize_s=quantize_s,
            failed=failed,
            load_average=[list(load_before), list(load_after)],
        )
        if plan is not None:
            results["parity"] = parity(float_path, paths[SHIPPED], plan.parity, plan.classes, size, mean, std)
            bundle = run_export(
                ExportConfig(
                    checkpoint=str(args.checkpoint),
                    output_dir=str(folder / "export"),
                    torchscript=TorchScriptConfig(enabled=False),
                )
            )
            results["bundle_parity"] = bundle["int8_parity"]
            files = Path(bundle["bundle"])
            bundle_size = tuple(bundle["int8_parity"]["input_size"])
            results["bundle_speed"] = time_in_turns(
                {"float32": files / ONNX_FILE, "int8": files / INT8_FILE},
                bundle_size,
                args.warmup,
                args.repeats,
            )
            results["bundle_speed_load_average"] = list(os.getloadavg())
    write(results, args, size, trained)


def write(results: dict, args: argparse.Namespace, size: tuple[int, int], trained: bool) -> None:
    speed = results["speed"]
    float_label = next(iter(speed))
    reference = speed[float_label]
    table = []
    for label, figures in speed.items():
        if label == float_label:
            continue
        ratio = figures["fps"] / reference["fps"]
        goal = (
            f">= {GOAL_RATIO:g}x the float model and >= {GOAL_FPS:g} FPS"
            if label == SHIPPED
            else "alternative (conf/export.yaml int8.*)"
        )
        table.append(
            _row(
                f"SegFormer-B0 FPS at {size[1]}x{size[0]}, {label} vs float32 ONNX",
                figures["fps"],
                "FPS",
                reference["fps"],
                "float32 ONNX, same run",
                ratio,
                goal,
                f"{figures['cpu_s']:.3f} vs {reference['cpu_s']:.3f} CPU-s per frame",
            )
        )
    notes = [
        f"input {size[1]}x{size[0]}, batch 1, {reference['threads']} ONNX Runtime threads (no spinning), "
        f"median of {args.repeats} runs per model after {args.warmup} warm-up runs, the models in turns; "
        f"load average {results['load_average'][0][0]:.1f} before and {results['load_average'][1][0]:.1f} "
        f"after the timing; CPU flags {', '.join(cpu_flags()) or 'none found'}; onnxruntime "
        f"{ort.__version__}"
    ]
    if "bundle_speed" in results:
        b = results["bundle_speed"]
        h, w = results["bundle_parity"]["input_size"]
        table.append(
            _row(
                f"SegFormer-B0 FPS at the checkpoint's input size {w}x{h} (the bundle), INT8 vs float32",
                b["int8"]["fps"],
                "FPS",
                b["float32"]["fps"],
                "float32 ONNX, same run",
                b["int8"]["fps"] / b["float32"]["fps"],
                "faster than float",
                f"{b['int8']['cpu_s']:.4f} vs {b['float32']['cpu_s']:.4f} CPU-s per frame; load average "
                f"{results['bundle_speed_load_average'][0]:.1f}",
            )
        )
    for key, where in (
        ("parity", f"at {size[1]}x{size[0]}"),
        ("bundle_parity", "at the checkpoint's input size (export.py's bundle)"),
    ):
        if key not in results:
            continue
        p = results[key]
        met = "met" if p["miou_drop_points"] <= GOAL_POINTS else "NOT met"
        table.append(
            _row(
                f"test mIoU {where}, INT8 vs float32 ONNX",
                100 * p["int8_miou"],
                "%",
                100 * p["float32_miou"],
                "float32 ONNX",
                None,
                f"within {GOAL_POINTS:g} points",
                f"{-p['miou_drop_points']:+.2f} points ({met}); labels agree on "
                f"{100 * p['pixel_agreement']:.2f} % of {p['images']} test images' pixels",
            )
        )
    for label, ops in results.get("profile_ms", {}).items():
        top = ", ".join(f"{op} {ms:.1f}" for op, ms in list(ops.items())[:8])
        notes.append(
            f"where {label} spends a frame (ONNX Runtime's profiler, ms per frame by operator type, "
            f"the 8 largest of {sum(ops.values()):.0f} ms; the profiler itself slows small operators): {top}"
        )
    notes += [
        f"{label}: not measured, ONNX Runtime's quantizer failed ({error})"
        for label, error in results["failed"].items()
    ]
    shipped = speed[SHIPPED]
    ratio = shipped["fps"] / reference["fps"]
    verdict = "met" if ratio >= GOAL_RATIO else "NOT met"
    notes.append(
        f"goal >= {GOAL_RATIO:g}x the float model's frame rate: {verdict} ({ratio:.2f}x); >= "
        f"{GOAL_FPS:g} FPS: {'met' if shipped['fps'] >= GOAL_FPS else 'NOT met'} "
        f"({shipped['fps']:.2f} FPS)"
    )
    notes.append(
        f"network: {results['checkpoint']} (make demo's trained SegFormer-B0), calibrated on its "
        "training split's images (32 for the shipped settings, "
        f"{ALTERNATIVE_CALIBRATION_IMAGES} for the alternatives)"
        if trained
        else "network: random weights calibrated on random images (no trained checkpoint): speed only"
    )
    path = write_result(
        "segmentation_int8",
        {
            "title": "Segmentation: SegFormer-B0 INT8 vs float32 in ONNX Runtime (issue 17)",
            "table": table,
            "notes": notes,
            "results": results,
            "settings": {"repeats": args.repeats, "warmup": args.warmup, "size": list(size)},
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
