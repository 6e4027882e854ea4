"""What ``export.py`` does: checkpoint -> verified ONNX + TorchScript + robot bundle."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from core.config import require, to_plain
from core.io import write_json
from deploy.bundle import write_bundle
from deploy.fold import fold_for_export
from deploy.formats import EXPORTERS, ONNX_OPSET, export_torchscript, verify_torchscript
from deploy.quantize import Int8Config, plan_int8
from deploy.runtime import INT8_FILE, ONNX_FILE
from engine.checkpoint import DEFAULT_RUN_DIR, load_checkpoint, read_metadata, resolve_checkpoint

TORCHSCRIPT_FILE = "model.torchscript.pt"
REPORT_FILE = "export.json"


@dataclass
class OnnxConfig:
    opset: int = ONNX_OPSET
    exporter: str = "auto"  # auto | torchscript | dynamo (see deploy.formats.export_onnx)
    tolerance: float = 1e-3  # max |ONNX Runtime - PyTorch| allowed on logits and features

    def __post_init__(self) -> None:
        require(self.opset >= 14, "onnx.opset", f"must be >= 14 (got {self.opset})")
        require(self.exporter in EXPORTERS, "onnx.exporter", f"{self.exporter!r} is not one of {EXPORTERS}")
        require(self.tolerance > 0, "onnx.tolerance", f"must be > 0 (got {self.tolerance})")


@dataclass
class TorchScriptConfig:
    enabled: bool = True
    tolerance: float = 1e-3

    def __post_init__(self) -> None:
        require(self.tolerance > 0, "torchscript.tolerance", f"must be > 0 (got {self.tolerance})")


@dataclass
class ExportConfig:
    """Schema of conf/export.yaml."""

    checkpoint: str | None = None  # a checkpoint folder; null = latest of run_dir
    run_dir: str = DEFAULT_RUN_DIR
    output_dir: str = "outputs/export"
    bundle_dir: str | None = None  # null = <output_dir>/bundle
    input_size: list[int] | None = None  # [H, W]; null = the checkpoint's
    fold_decoder: bool = True  # SegFormer exported with its decoder folded (deploy.fold): same outputs
    onnx: OnnxConfig = field(default_factory=OnnxConfig)
    torchscript: TorchScriptConfig = field(default_factory=TorchScriptConfig)
    int8: Int8Config = field(default_factory=Int8Config)  # model.int8.onnx beside model.onnx

    def __post_init__(self) -> None:
        if self.input_size is not None:
            require(len(self.input_size) == 2 and min(self.input_size) >= 32, "input_size",
                    f"must be [H, W] with both >= 32 (got {self.input_size})")


def run_export(cfg: ExportConfig) -> dict:
    """Export the checkpoint, verify every format and write the bundle; returns the report."""
    checkpoint = resolve_checkpoint(cfg.checkpoint, cfg.run_dir)
    # the INT8 model's data are checked first, before the network is even loaded
    int8 = plan_int8(cfg.int8, read_metadata(checkpoint), checkpoint) if cfg.int8.enabled else None
    model, metadata = load_checkpoint(checkpoint)
    output_dir = Path(cfg.output_dir)
    bundle_dir = Path(cfg.bundle_dir) if cfg.bundle_dir else output_dir / "bundle"
    size = list(cfg.input_size or metadata["input_size"])
    print(f"exporting {metadata.get('model', model.name)} from {checkpoint} at input size {size}")
    bundle = write_bundle(model, metadata, bundle_dir, checkpoint, size, opset=cfg.onnx.opset,
                          exporter=cfg.onnx.exporter, tolerance=cfg.onnx.tolerance,
                          fold_decoder=cfg.fold_decoder, int8=int8)
    diffs = bundle["onnx_max_abs_diff"]
    print(f"ONNX Runtime vs PyTorch: max |diff| logits {diffs['logits']:.2e}, "
          f"features {diffs['features']:.2e} (tolerance {cfg.onnx.tolerance:g}); "
          f"argmax agreement {bundle['onnx']['argmax_agreement']:.5f}")
    report = {"checkpoint": str(checkpoint), "bundle": str(bundle_dir), "onnx": str(bundle_dir / ONNX_FILE),
              "onnx_max_abs_diff": diffs, "config": to_plain(cfg)}
    if int8 is not None:
        figures = bundle["int8"]["parity"]
        print(f"INT8 vs float32 ONNX on {figures['images']} {figures['split']} images: mIoU "
              f"{100 * figures['int8_miou']:.2f} vs {100 * figures['float32_miou']:.2f} "
              f"({-figures['miou_drop_points']:+.2f} points), labels agree on "
              f"{100 * figures['pixel_agreement']:.2f} % of the pixels -> {bundle_dir / INT8_FILE}")
        report["int8"] = str(bundle_dir / INT8_FILE)
        report["int8_parity"] = figures
    if cfg.torchscript.enabled:
        exported = fold_for_export(model) if cfg.fold_decoder else model
        path = export_torchscript(exported, output_dir / TORCHSCRIPT_FILE, size)
        check = verify_torchscript(model, path, size, tolerance=cfg.torchscript.tolerance)
        print(f"TorchScript vs PyTorch: max |diff| logits {check['max_abs_diff']['logits']:.2e}, "
              f"features {check['max_abs_diff']['features']:.2e} -> {path}")
        report["torchscript"] = str(path)
        report["torchscript_max_abs_diff"] = check["max_abs_diff"]
    write_json(output_dir / REPORT_FILE, report)
    print(f"robot bundle -> {bundle_dir} (run it with deploy.runtime.BundleSegmenter)")
    return report
