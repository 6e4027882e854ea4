"""export.py: ONNX parity with PyTorch, TorchScript parity, the robot bundle and its torch-free runtime."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
import torch.nn.functional as F
import yaml
from safetensors.numpy import load_file
from seg_data import write_folder_dataset

from core.classes import GREENHOUSE
from core.config import ConfigError
from core.preprocess import IMAGENET_MEAN, IMAGENET_STD, prepare
from datasets.folder import read_samples
from deploy.bundle import write_bundle
from deploy.fold import fold_for_export
from deploy.formats import ExportVerificationError, example_inputs, export_onnx, verify_onnx
from deploy.pipeline import ExportConfig, TorchScriptConfig, run_export
from deploy.quantize import Int8Config, Int8DataConfig
from deploy.runtime import BUNDLE_FILES, INT8_FILE, BundleSegmenter
from engine.checkpoint import load_checkpoint, save_checkpoint
from evaluation.profiling import gflops
from evaluation.testset import evaluate_split
from models.registry import build_model

REPO = Path(__file__).resolve().parents[1]
INPUT_SIZE = [64, 96]


def _metadata(data: Path | None = None) -> dict:
    meta = {"classes": GREENHOUSE.to_dict(), "mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD),
            "input_size": INPUT_SIZE, "step": 0}
    if data is not None:  # what train.py records of its data set (the INT8 calibration's default)
        meta["config"] = {"dataset": {"root": str(data), "layout": "folder"}}
    return meta


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A random SegFormer-B0 checkpoint in a train.py-like run folder, trained (so it records) on a
    tiny data set, exported with defaults but for the calibration image count."""
    root = tmp_path_factory.mktemp("export")
    data = write_folder_dataset(root / "data", {"train": 6, "test": 3}, size=tuple(INPUT_SIZE), seed=3)
    torch.manual_seed(0)
    model = build_model("segformer_b0", len(GREENHOUSE))
    save_checkpoint(root / "run" / "checkpoints" / "best", model, _metadata(data))
    report = run_export(ExportConfig(run_dir=str(root / "run"), output_dir=str(root / "out"),
                                     int8=Int8Config(calibration_images=4)))
    return {"root": root, "report": report, "bundle": Path(report["bundle"]), "data": data,
            "checkpoint": root / "run" / "checkpoints" / "best"}


def _images(n: int, size: tuple[int, int], seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, *size, 3), dtype=np.uint8)


def test_export_uses_latest_checkpoint_and_reports_parity(exported: dict) -> None:
    report = exported["report"]
    assert Path(report["checkpoint"]) == exported["checkpoint"]
    assert set(report["onnx_max_abs_diff"]) == {"logits", "features"}
    assert max(report["onnx_max_abs_diff"].values()) < 1e-3
    assert max(report["torchscript_max_abs_diff"].values()) < 1e-3
    assert json.loads((exported["root"] / "out" / "export.json").read_text())["bundle"] == report["bundle"]


def test_onnx_matches_pytorch_at_another_batch_size(exported: dict) -> None:
    model, _ = load_checkpoint(exported["checkpoint"])
    session = ort.InferenceSession(str(exported["bundle"] / "model.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["pixel_values"]
    assert [o.name for o in session.get_outputs()] == ["logits", "features"]
    x = example_inputs(4, INPUT_SIZE, seed=7)
    logits, features = session.run(None, {"pixel_values": x.numpy()})
    with torch.no_grad():
        ref = model(x)
    assert logits.shape == (4, len(GREENHOUSE), *INPUT_SIZE)
    assert features.shape == (4, 256, INPUT_SIZE[0] // 4, INPUT_SIZE[1] // 4)
    np.testing.assert_allclose(logits, ref.logits.numpy(), atol=1e-4)
    np.testing.assert_allclose(features, ref.features.numpy(), atol=1e-4)


def test_verification_fails_loudly_when_the_onnx_model_differs(exported: dict) -> None:
    model, _ = load_checkpoint(exported["checkpoint"])
    weight, _ = model.classifier_parameters()
    with torch.no_grad():
        model.net.decode_head.classifier.weight.add_(0.5)  # the exported graph no longer matches
    assert weight.shape == (len(GREENHOUSE), 256)
    with pytest.raises(ExportVerificationError, match="disagrees with PyTorch"):
        verify_onnx(model, exported["bundle"] / "model.onnx", INPUT_SIZE, tolerance=1e-3)


def test_swin_baseline_bundle_falls_back_to_torch_export(tmp_path: Path) -> None:
    """Swin's adaptive pooling defeats the TorchScript-based exporter: auto uses torch.export."""
    options = {"embed_dim": 24, "depths": [1, 1, 1, 1], "num_heads": [1, 1, 1, 1], "window_size": 4,
               "hidden_size": 32}
    model = build_model("swin_upernet", len(GREENHOUSE), **options).eval()
    meta = write_bundle(model, _metadata(), tmp_path / "bundle", tmp_path)
    assert meta["onnx"]["exporter"] == "dynamo" and meta["onnx"]["folded_decoder"] is False
    assert (meta["feature_dim"], meta["feature_stride"]) == (32, 4)
    images = _images(2, tuple(INPUT_SIZE), seed=6)
    logits, _ = BundleSegmenter(tmp_path / "bundle").predict(images)
    with torch.no_grad():
        ref = model(prepare(list(images), INPUT_SIZE, IMAGENET_MEAN, IMAGENET_STD)).logits.numpy()
    np.testing.assert_allclose(logits, ref, atol=1e-4)


def test_torchscript_export_round_trips(exported: dict) -> None:
    model, _ = load_checkpoint(exported["checkpoint"])
    scripted = torch.jit.load(exported["report"]["torchscript"], map_location="cpu")
    x = example_inputs(2, INPUT_SIZE, seed=3)
    with torch.no_grad():
        logits, features = scripted(x)
        ref = model(x)
    torch.testing.assert_close(logits, ref.logits, atol=1e-5, rtol=0)
    torch.testing.assert_close(features, ref.features, atol=1e-5, rtol=0)


def test_folded_segformer_equals_the_original_with_fewer_flops() -> None:
    torch.manual_seed(1)
    model = build_model("segformer_b0", len(GREENHOUSE)).eval()
    bn = model.net.decode_head.batch_norm
    with torch.no_grad():  # trained-like batch-norm statistics, so that the fold has work to do
        bn.running_mean.normal_()
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.normal_()
        bn.bias.normal_()
    folded = fold_for_export(model)
    x = example_inputs(2, INPUT_SIZE, seed=2)
    with torch.no_grad():
        ref, out = model(x), folded(x)
    torch.testing.assert_close(out.logits, ref.logits, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out.features, ref.features, atol=1e-5, rtol=1e-5)
    for a, b in zip(folded.classifier_parameters(), model.classifier_parameters()):
        assert torch.equal(a, b)
    assert gflops(folded, INPUT_SIZE) < 0.5 * gflops(model, INPUT_SIZE)
    other = build_model("deeplabv3plus", len(GREENHOUSE), encoder="resnet18")
    assert fold_for_export(other) is other


def test_export_form_leaves_the_model_alone_and_its_convolutions_read_channels_last(
        exported: dict, tmp_path: Path) -> None:
    """The export form works on a copy of the encoder (the trained model keeps Hugging Face's
    modules), and in the INT8 graph ONNX Runtime runs (8-bit convolutions are channels-last there)
    no transpose is left beside an encoder convolution but the image's into the first."""
    from deploy import quantize

    torch.manual_seed(3)
    model = build_model("segformer_b0", len(GREENHOUSE)).eval()
    with torch.no_grad():  # distinct biases: the exporter shares equal (zero) ones, which stay float
        for conv in model.modules():
            if isinstance(conv, torch.nn.Conv2d) and conv.bias is not None:
                conv.bias.normal_(0, 0.1)
    folded = fold_for_export(model)
    assert folded.encoder is not model.net.segformer
    assert type(model.net.segformer.stages[0].blocks[0].mlp.dwconv).__name__ == "SegformerDepthWiseConv"
    export_onnx(folded, tmp_path / "float.onnx", INPUT_SIZE)
    images = sorted((exported["data"] / "images").glob("*.png"))[:2]
    reader = quantize.ImageCalibrationReader(images, INPUT_SIZE, list(IMAGENET_MEAN), list(IMAGENET_STD))
    quantize.quantize_model(tmp_path / "float.onnx", tmp_path / "int8.onnx", reader, Int8Config())
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.optimized_model_filepath = str(tmp_path / "optimized.onnx")
    ort.InferenceSession(str(tmp_path / "int8.onnx"), options, providers=["CPUExecutionProvider"])
    graph = onnx.load(options.optimized_model_filepath).graph
    producer = {o: n for n in graph.node for o in n.output}
    readers: dict[str, list] = {}
    for node in graph.node:
        for name in node.input:
            readers.setdefault(name, []).append(node)
    encoder = {n.name for n in graph.node if n.op_type == "QLinearConv" and "/encoder/" in n.name}
    beside = [n for n in graph.node if n.op_type == "Transpose" and (
        getattr(producer.get(n.input[0]), "name", None) in encoder
        or any(r.name in encoder for r in readers.get(n.output[0], [])))]
    assert len(encoder) == 18  # 4 patch embeddings, 6 key/value reductions, 8 depthwise convolutions
    assert [producer[n.input[0]].input[0] for n in beside] == ["pixel_values"]


def test_bundle_has_exactly_the_interface_files(exported: dict) -> None:
    bundle = exported["bundle"]
    assert sorted(p.name for p in bundle.iterdir()) == sorted([*BUNDLE_FILES, INT8_FILE])
    meta = json.loads((bundle / "metadata.json").read_text())
    for key in ("classes", "mean", "std", "input_size", "feature_dim", "feature_stride", "source_checkpoint",
                "versions", "onnx_max_abs_diff"):
        assert key in meta, key
    assert meta["classes"] == GREENHOUSE.to_dict()
    assert (meta["feature_dim"], meta["feature_stride"], meta["input_size"]) == (256, 4, INPUT_SIZE)
    assert Path(meta["source_checkpoint"]) == exported["checkpoint"].resolve()
    assert {"torch", "onnxruntime", "transformers"} <= set(meta["versions"])
    assert meta["onnx"]["folded_decoder"] is True


def test_bundle_weights_and_classifier_equal_the_checkpoint(exported: dict, tmp_path: Path) -> None:
    model, _ = load_checkpoint(exported["checkpoint"])
    bundle = exported["bundle"]
    classifier = load_file(str(bundle / "classifier.safetensors"))
    weight, bias = model.classifier_parameters()
    np.testing.assert_array_equal(classifier["weight"], weight.numpy())
    np.testing.assert_array_equal(classifier["bias"], bias.numpy())
    # weights.safetensors + metadata's model_config is the library's own checkpoint again.
    (tmp_path / "config.json").write_text(json.dumps(json.loads((bundle / "metadata.json").read_text())
                                                     ["model_config"]))
    (tmp_path / "model.safetensors").write_bytes((bundle / "weights.safetensors").read_bytes())
    rebuilt = type(model).from_pretrained(tmp_path)
    for (name, a), (_, b) in zip(model.state_dict().items(), rebuilt.state_dict().items()):
        assert torch.equal(a, b), name


def test_bundle_runtime_predicts_like_the_checkpoint(exported: dict) -> None:
    model, meta = load_checkpoint(exported["checkpoint"])
    segmenter = BundleSegmenter(exported["bundle"])
    images = _images(3, (120, 160))  # another size: both sides resize to input_size
    logits, features = segmenter.predict(images)
    with torch.no_grad():
        ref = model(prepare(list(images), meta["input_size"], meta["mean"], meta["std"]))
    np.testing.assert_allclose(logits, ref.logits.numpy(), atol=1e-4)
    np.testing.assert_allclose(features, ref.features.numpy(), atol=1e-4)
    np.testing.assert_array_equal(segmenter.labels(images), ref.logits.argmax(1).numpy())
    # One image without a batch axis gives a batch of one.
    assert segmenter.predict(images[0])[0].shape == (1, len(GREENHOUSE), *INPUT_SIZE)


def test_bundle_classifier_reproduces_the_logits_from_features(exported: dict) -> None:
    segmenter = BundleSegmenter(exported["bundle"])
    logits, features = segmenter.predict(_images(2, tuple(INPUT_SIZE), seed=4))
    scores = segmenter.classify_features(features.transpose(0, 2, 3, 1))  # (B, h, w, K)
    upsampled = F.interpolate(torch.from_numpy(scores).permute(0, 3, 1, 2), size=INPUT_SIZE, mode="bilinear",
                              align_corners=False)
    np.testing.assert_allclose(upsampled.numpy(), logits, atol=1e-4)
    with pytest.raises(ValueError, match="channels"):
        segmenter.classify_features(features)  # channels first is a mistake the error explains


@pytest.mark.parametrize("size", [(64, 96), (200, 300), (30, 50)])
def test_runtime_preprocessing_equals_training(exported: dict, size: tuple[int, int]) -> None:
    segmenter = BundleSegmenter(exported["bundle"])
    images = _images(2, size, seed=5)
    expected = prepare(list(images), INPUT_SIZE, IMAGENET_MEAN, IMAGENET_STD).numpy()
    np.testing.assert_allclose(segmenter.preprocess(images), expected, atol=1e-6)


def test_runtime_needs_no_torch(exported: dict) -> None:
    code = ("import sys; from deploy.runtime import BundleSegmenter; import numpy as np; "
            f"s = BundleSegmenter({str(exported['bundle'])!r}); s.labels(np.zeros((64, 96, 3), np.uint8)); "
            "assert 'torch' not in sys.modules, 'torch was imported'")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, timeout=300)


@pytest.mark.parametrize(
    "image",
    [np.zeros((64, 96, 3), np.float32), np.zeros((64, 96, 3), np.uint16), np.zeros((64, 96), np.uint8),
     np.zeros((64, 96, 4), np.uint8)],
    ids=["float32", "uint16", "grey", "rgba"],
)
def test_runtime_refuses_images_that_are_not_uint8_rgb(exported: dict, image: np.ndarray) -> None:
    segmenter = BundleSegmenter(exported["bundle"])
    with pytest.raises(ValueError, match=rf"expected uint8 RGB images \(H, W, 3\), got {image.dtype}"):
        segmenter.labels(image)


def test_runtime_names_a_folder_that_is_no_bundle(tmp_path: Path) -> None:
    (tmp_path / "model.onnx").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="missing weights.safetensors"):
        BundleSegmenter(tmp_path)


def test_a_model_the_runtime_cannot_load_is_named_with_its_opset(exported: dict, tmp_path: Path) -> None:
    """A bundle whose model needs an opset this onnxruntime lacks: one error naming the file, the
    bundle's opset and the re-export that an older runtime needs."""
    import shutil

    from onnx import helper

    bundle = Path(shutil.copytree(exported["bundle"], tmp_path / "bundle"))
    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "future",
                              [helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1])])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 99)]), bundle / "model.onnx")
    with pytest.raises(RuntimeError, match=r"model\.onnx: onnxruntime .* cannot load this model \(ONNX "
                                           r"opset 20, metadata.json\).*onnx\.opset=18"):
        BundleSegmenter(bundle)


def test_failed_export_keeps_the_previous_bundle(exported: dict, tmp_path: Path) -> None:
    bundle = tmp_path / "bundle"
    bundle.mkdir()
    (bundle / "metadata.json").write_text("{}")
    model, meta = load_checkpoint(exported["checkpoint"])
    with pytest.raises(ExportVerificationError):
        write_bundle(model, meta, bundle, exported["checkpoint"], tolerance=1e-15)
    assert sorted(p.name for p in bundle.iterdir()) == ["metadata.json"]


def test_network_without_features_is_refused(tmp_path: Path) -> None:
    model = build_model("pspnet", len(GREENHOUSE), encoder="resnet18")
    with pytest.raises(ValueError, match="returns no features"):
        write_bundle(model, _metadata(), tmp_path / "bundle", tmp_path)
    assert not (tmp_path / "bundle").exists()


# ------------------------------------------------------------------------------ INT8 model


def test_int8_model_agrees_with_the_float_model(exported: dict) -> None:
    """A random network has near-ties everywhere (its median top-2 logit margin is about a third
    of its logit scale), so a few pixels flip: 97-99 % agreed over three seeds, where broken
    scales would give chance (25 %). Where the float model is clear (margin above 10x the INT8
    error) they must agree; the features differ by a few % of their scale (8-bit steps are
    0.4 % of a tensor's range, compounded over some 20 quantized layers)."""
    images = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
              for p in sorted((exported["data"] / "images").glob("*.png"))]
    float_logits, float_features = BundleSegmenter(exported["bundle"]).predict(images)
    int8 = BundleSegmenter(exported["bundle"], precision="int8")
    assert int8.model_file == INT8_FILE and int8.precision == "int8"
    logits, features = int8.predict(images)
    assert logits.shape == float_logits.shape and features.shape == float_features.shape
    agree = float_logits.argmax(1) == logits.argmax(1)
    assert agree.mean() > 0.9
    top2 = np.sort(float_logits, axis=1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 10 * np.sqrt(np.mean((logits - float_logits) ** 2))
    assert clear.mean() > 0.2 and agree[clear].all()
    assert np.sqrt(np.mean((features - float_features) ** 2)) < 0.1 * np.sqrt(np.mean(float_features**2))


def test_int8_shapes_are_read_from_the_8bit_tensors(exported: dict, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """No Shape node of the INT8 model reads a dequantized tensor, LayerNorm stays float, and the
    model's outputs are bit for bit those of the same quantization without the rewrite."""
    import deploy.quantize as quantize

    model = onnx.load(str(exported["bundle"] / INT8_FILE))
    producer = {o: n for n in model.graph.node for o in n.output}
    shapes = [n for n in model.graph.node if n.op_type == "Shape"]
    assert shapes and all(producer[n.input[0]].op_type != "DequantizeLinear" for n in shapes
                          if n.input[0] in producer)
    norms = [n for n in model.graph.node if n.op_type == "LayerNormalization"]
    assert norms and all(producer[n.input[1]].op_type != "DequantizeLinear" for n in norms
                         if n.input[1] in producer)
    entry = json.loads((exported["bundle"] / "metadata.json").read_text())["int8"]["quantization"]
    assert entry["shapes_from_int8"] > 0 and entry["float_op_types"] == ["LayerNormalization"]

    images = sorted((exported["data"] / "images").glob("*.png"))[:2]
    reader = quantize.ImageCalibrationReader(images, INPUT_SIZE, list(IMAGENET_MEAN), list(IMAGENET_STD))
    float_path, cfg = exported["bundle"] / "model.onnx", Int8Config()
    quantize.quantize_model(float_path, tmp_path / "rewritten.onnx", reader, cfg)
    monkeypatch.setattr(quantize, "shapes_from_quantized", lambda model: 0)
    reader.rewind()
    quantize.quantize_model(float_path, tmp_path / "plain.onnx", reader, cfg)
    x = example_inputs(2, INPUT_SIZE, seed=5).numpy()
    outputs = [ort.InferenceSession(str(tmp_path / name), providers=["CPUExecutionProvider"])
               .run(None, {"pixel_values": x}) for name in ("rewritten.onnx", "plain.onnx")]
    for rewritten, plain in zip(*outputs):
        np.testing.assert_array_equal(rewritten, plain)
    # what ONNX Runtime runs: it gives each reader of a dequantized tensor a dequantize of its own
    count = {}
    for name in ("rewritten.onnx", "plain.onnx"):
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
        options.optimized_model_filepath = str(tmp_path / f"optimized_{name}")
        ort.InferenceSession(str(tmp_path / name), options, providers=["CPUExecutionProvider"])
        graph = onnx.load(options.optimized_model_filepath).graph
        count[name] = sum(n.op_type == "DequantizeLinear" for n in graph.node)
    assert count["rewritten.onnx"] < count["plain.onnx"]


def test_shapes_from_quantized_moves_only_shape_readers() -> None:
    """By hand: x -> Q -> DQ -> {Shape, Relu}; Shape moves to Q's output, the DQ stays for Relu;
    a DQ read by Shape alone is dropped."""
    from onnx import TensorProto, helper

    from deploy.quantize import shapes_from_quantized

    scale = helper.make_tensor("s", TensorProto.FLOAT, [], [0.1])
    zero = helper.make_tensor("z", TensorProto.UINT8, [], [128])
    nodes = [
        helper.make_node("QuantizeLinear", ["x", "s", "z"], ["q"]),
        helper.make_node("DequantizeLinear", ["q", "s", "z"], ["dq"]),
        helper.make_node("Shape", ["dq"], ["shape"]),
        helper.make_node("Relu", ["dq"], ["relu"]),
        helper.make_node("DequantizeLinear", ["q", "s", "z"], ["dq_shape_only"]),
        helper.make_node("Shape", ["dq_shape_only"], ["shape2"]),
    ]
    graph = helper.make_graph(
        nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 3])],
        [helper.make_tensor_value_info(name, TensorProto.INT64, [2]) for name in ("shape", "shape2")]
        + [helper.make_tensor_value_info("relu", TensorProto.FLOAT, ["n", 3])],
        initializer=[scale, zero],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    x = np.linspace(-3, 3, 12, dtype=np.float32).reshape(4, 3)

    def run() -> list[np.ndarray]:
        session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
        return session.run(None, {"x": x})

    before = run()
    assert shapes_from_quantized(model) == 2
    assert [n.input[0] for n in model.graph.node if n.op_type == "Shape"] == ["q", "q"]
    assert [n.output[0] for n in model.graph.node if n.op_type == "DequantizeLinear"] == ["dq"]
    for a, b in zip(before, run()):
        np.testing.assert_array_equal(a, b)


def test_an_unknown_float_op_type_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="int8.float_op_types: 'LayerNorm' is not an ONNX operator"):
        Int8Config(float_op_types=["LayerNorm"])


def test_manifest_records_both_models_and_the_parity(exported: dict) -> None:
    meta = json.loads((exported["bundle"] / "metadata.json").read_text())
    assert meta["files"] == {"float32": "model.onnx", "int8": INT8_FILE}
    entry = meta["int8"]
    assert entry["file"] == INT8_FILE
    assert entry["quantization"]["format"] == "qdq" and entry["quantization"]["nodes"] == "no_attention"
    assert any(name.endswith("/attention/Softmax") for name in entry["quantization"]["float_nodes"])
    assert entry["calibration"]["split"] == "train" and entry["calibration"]["images"] == 4
    parity = entry["parity"]
    assert (parity["split"], parity["images"], parity["input_size"]) == ("test", 3, INPUT_SIZE)
    assert 0 < parity["int8_miou"] <= 1 and 0.9 < parity["pixel_agreement"] <= 1
    assert parity["miou_drop_points"] == pytest.approx(100 * (parity["float32_miou"] - parity["int8_miou"]))
    assert exported["report"]["int8_parity"] == parity
    # the float figure is evaluate.py's scoring of the checkpoint itself on the same split
    model, checkpoint_meta = load_checkpoint(exported["checkpoint"])
    samples = read_samples(exported["data"], "test")
    reference = evaluate_split(model, samples, GREENHOUSE, input_size=INPUT_SIZE, progress=False,
                               mean=checkpoint_meta["mean"], std=checkpoint_meta["std"],
                               device=torch.device("cpu"))
    assert parity["float32_miou"] == pytest.approx(reference.metrics["miou"], abs=2e-3)


def test_calibration_reads_training_images_through_the_runtime_preprocessing(
    exported: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every image read while ONNX Runtime calibrates is a train-split image, never a test one,
    and what the calibration feeds the model is BundleSegmenter.preprocess of it."""
    import deploy.quantize as quantize

    reads: list[Path] = []
    calibrating = [False]
    read_rgb, quantize_static = quantize.read_rgb, quantize.quantize_static

    def spy_read(path):
        if calibrating[0]:
            reads.append(Path(path))
        return read_rgb(path)

    def spy_quantize(*args, **kwargs):
        reader = args[2]
        first = reader.get_next()["pixel_values"]
        reader.rewind()
        expected = BundleSegmenter(exported["bundle"]).preprocess(read_rgb(reader.images[0]))
        np.testing.assert_array_equal(first, expected)
        reads.clear()
        calibrating[0] = True
        try:
            return quantize_static(*args, **kwargs)
        finally:
            calibrating[0] = False

    monkeypatch.setattr(quantize, "read_rgb", spy_read)
    monkeypatch.setattr(quantize, "quantize_static", spy_quantize)
    report = run_export(ExportConfig(checkpoint=str(exported["checkpoint"]), output_dir=str(tmp_path / "out"),
                                     torchscript=TorchScriptConfig(enabled=False),
                                     int8=Int8Config(calibration_images=5)))
    train = {s.image for s in read_samples(exported["data"], "train")}
    test = {s.image for s in read_samples(exported["data"], "test")}
    assert len(reads) == 5 and set(reads) <= train and not set(reads) & test
    names = json.loads((Path(report["bundle"]) / "metadata.json").read_text())["int8"]["calibration"]["names"]
    assert sorted(names) == sorted(p.stem for p in reads)


def test_int8_is_optional_and_the_runtime_names_what_is_missing(exported: dict, tmp_path: Path) -> None:
    report = run_export(ExportConfig(checkpoint=str(exported["checkpoint"]), output_dir=str(tmp_path / "out"),
                                     torchscript=TorchScriptConfig(enabled=False),
                                     int8=Int8Config(enabled=False)))
    bundle = Path(report["bundle"])
    assert sorted(p.name for p in bundle.iterdir()) == sorted(BUNDLE_FILES) and "int8" not in report
    assert json.loads((bundle / "metadata.json").read_text())["files"] == {"float32": "model.onnx"}
    with pytest.raises(ValueError, match=r"precision: the bundle has no int8 model .* int8.enabled=true"):
        BundleSegmenter(bundle, precision="int8")
    with pytest.raises(ValueError, match=r"precision: 'fp16' is not one of \('float32', 'int8'\)"):
        BundleSegmenter(exported["bundle"], precision="fp16")


def _int8_data(root: Path, counts: dict[str, int], classes: dict | None = None,
               label_value: int | None = None) -> Path:
    data = write_folder_dataset(root, counts, size=tuple(INPUT_SIZE), seed=4)
    if classes is not None:
        (root / "classes.yaml").write_text(yaml.safe_dump(classes))
    if label_value is not None:
        cv2.imwrite(str(root / "labels" / "train_000.png"), np.full(INPUT_SIZE, label_value, np.uint8))
    return data


@pytest.mark.parametrize(
    ("counts", "change", "expected"),
    [
        ({"train": 2, "test": 1}, {"classes": {"names": ["soil", "weed"], "palette": [[0, 0, 0], [9, 9, 9]]}},
         r"int8.data.root: .*classes.yaml has the classes \['soil', 'weed'\] but the checkpoint"),
        ({"train": 2, "test": 1}, {"label_value": 9}, r"train_000.png: label values \[9\] are outside 0..3"),
        ({"test": 1}, {}, r"int8.data.root: .*: no train images found \(folder layout\): the INT8 calib"),
        ({"train": 2}, {}, r"int8.data.root: .*: no test images found \(folder layout\): the parity"),
    ],
    ids=["other-class-table", "label-ids-outside", "no-train-split", "no-test-split"],
)
def test_bad_int8_data_is_refused_before_anything_is_written(
    exported: dict, tmp_path: Path, counts: dict, change: dict, expected: str
) -> None:
    data = _int8_data(tmp_path / "data", counts, **change)
    cfg = ExportConfig(checkpoint=str(exported["checkpoint"]), output_dir=str(tmp_path / "out"),
                       int8=Int8Config(data=Int8DataConfig(root=str(data))))
    with pytest.raises(ValueError, match=expected):
        run_export(cfg)
    assert not (tmp_path / "out").exists()


def test_an_empty_calibration_set_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"int8.calibration_images: must be >= 1 \(got 0\)"):
        Int8Config(calibration_images=0)
    with pytest.raises(ConfigError, match=r"int8.parity_split: 'train' is not val or test"):
        Int8Config(parity_split="train")


# export.py without a checkpoint: tests/test_cli_errors.py, row export-no-checkpoint
