"""The Table 4 baselines: PSPNet, DeepLabV3+ (smp) and Swin-T + UperNet (transformers)."""

from __future__ import annotations

from pathlib import Path

import pytest
import segmentation_models_pytorch as smp
import torch
import torch.nn.functional as F
import yaml
from hydra import compose, initialize_config_dir
from transformers import UperNetForSemanticSegmentation

from core.classes import GREENHOUSE
from core.config import to_typed
from engine.checkpoint import load_checkpoint, save_checkpoint
from engine.config import TrainConfig
from engine.trainer import run_training
from models.registry import build_model
from tests.seg_data import write_folder_dataset

REPO = Path(__file__).resolve().parents[1]
K = len(GREENHOUSE)
# The lightest options of each network, so that the tests stay fast.
LIGHT = {
    "pspnet": {"encoder": "resnet18"},
    "deeplabv3plus": {"encoder": "resnet18"},
    "swin_upernet": {"embed_dim": 24, "depths": [1, 1, 1, 1], "num_heads": [1, 1, 1, 1], "window_size": 4,
                     "hidden_size": 32},
}
SEPARABLE = ("deeplabv3plus", "swin_upernet")
# transformers' SwinBackbone keeps the final layer norm of the classification model, unused by
# the per-stage outputs (768 x 2 parameters in Swin-T).
UNUSED = ("net.backbone.swin.layernorm.",)


@pytest.fixture(scope="module", params=sorted(LIGHT))
def light(request: pytest.FixtureRequest) -> tuple[str, torch.nn.Module]:
    torch.manual_seed(0)
    return request.param, build_model(request.param, K, **LIGHT[request.param])


def test_forward_gives_input_size_logits_and_backward_reaches_every_layer(light) -> None:
    name, model = light
    model.train()
    x = torch.randn(2, 3, 50, 70)  # not a multiple of any encoder stride
    out = model(x)
    assert out.logits.shape == (2, K, 50, 70)
    out.logits.square().mean().backward()
    missing = [n for n, p in model.named_parameters()
               if p.requires_grad and p.grad is None and not n.startswith(UNUSED)]
    assert not missing, f"{name}: no gradient for {missing[:5]}"
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    model.zero_grad()


def test_features_and_classifier_reproduce_the_logits(light) -> None:
    name, model = light
    model.eval()
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        out = model(x)
    if name not in SEPARABLE:
        assert out.features is None
        with pytest.raises(NotImplementedError):
            model.classifier_parameters()
        return
    weight, bias = model.classifier_parameters()
    assert out.features.shape[-2:] == (16, 24)  # 1/4 of the input
    assert weight.shape == (K, out.features.shape[1]) and bias.shape == (K,)
    low = torch.einsum("kc,bchw->bkhw", weight, out.features) + bias[None, :, None, None]
    # smp's head upsamples with align_corners=True, transformers' UperNet with False.
    rebuilt = F.interpolate(low, size=x.shape[-2:], mode="bilinear", align_corners=name == "deeplabv3plus")
    torch.testing.assert_close(rebuilt, out.logits, atol=1e-5, rtol=1e-5)


def test_checkpoint_folder_is_the_library_own(light, tmp_path: Path) -> None:
    name, model = light
    model.eval()
    save_checkpoint(tmp_path / "best", model, {"classes": GREENHOUSE.to_dict(), "input_size": [64, 96]})
    files = {p.name for p in (tmp_path / "best").iterdir()}
    assert {"config.json", "model.safetensors", "greenhouse.json"} <= files
    loaded, metadata = load_checkpoint(tmp_path / "best")
    assert metadata["model"] == name and type(loaded) is type(model)
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x).logits, model(x).logits)
    swin = name == "swin_upernet"
    net = (UperNetForSemanticSegmentation if swin else smp).from_pretrained(str(tmp_path / "best")).eval()
    with torch.no_grad():
        torch.testing.assert_close(net(x).logits if swin else net(x), model(x).logits)


@pytest.mark.parametrize("name", ["pspnet", "deeplabv3plus"])
def test_smp_pretrained_folder_gives_new_head_for_other_classes(name: str, tmp_path: Path) -> None:
    source = build_model(name, 6, **LIGHT[name])
    source.save_pretrained(tmp_path)
    model = build_model(name, K, pretrained=str(tmp_path), **LIGHT[name])
    assert torch.equal(model.net.encoder.conv1.weight, source.net.encoder.conv1.weight)
    assert model(torch.randn(2, 3, 64, 64)).logits.shape[1] == K


def test_swin_pretrained_folder_keeps_backbone_and_remakes_classifier(tmp_path: Path) -> None:
    source = build_model("swin_upernet", 6, **LIGHT["swin_upernet"])
    source.save_pretrained(tmp_path)
    model = build_model("swin_upernet", K, pretrained=str(tmp_path))
    a = dict(model.net.backbone.named_parameters())
    b = dict(source.net.backbone.named_parameters())
    assert all(torch.equal(a[n], b[n]) for n in b)
    assert model.classifier_parameters()[0].shape[0] == K


def test_model_configs_build_the_paper_networks() -> None:
    """conf/model/*.yaml defaults: ResNet-50 PSPNet / DeepLabV3+ and Swin-T UperNet, random weights."""
    expected_params_m = {"pspnet": (29.5, 30.0), "deeplabv3plus": (26.5, 27.0), "swin_upernet": (58.5, 59.5)}
    for name, (low, high) in expected_params_m.items():
        cfg = yaml.safe_load((REPO / "conf" / "model" / f"{name}.yaml").read_text())
        assert cfg["name"] == name and cfg["pretrained"] is None
        model = build_model(cfg["name"], K, pretrained=cfg["pretrained"], **cfg["options"])
        params_m = sum(p.numel() for p in model.parameters()) / 1e6
        assert low < params_m < high, f"{name}: {params_m:.2f} M parameters"


def test_each_baseline_trains_one_step_through_the_train_config(tmp_path: Path) -> None:
    """The config train.py composes (conf/train.yaml + model group) and its engine, one iteration each."""
    data = write_folder_dataset(tmp_path / "data", {"train": 2, "val": 1, "test": 1}, size=(64, 64))
    for name, options in LIGHT.items():
        overrides = [f"model={name}", f"dataset.root={data}", "dataset.input_size=[64,64]",
                     "dataset.num_workers=0", "schedule.max_iters=1", "schedule.warmup_iters=0",
                     "val_every=1", "checkpoint_every=1", "batch_size=2", "progress=false",
                     f"run_dir={tmp_path / name}", "device=cpu"]
        overrides += [f"model.options.{k}={v}".replace(" ", "") for k, v in options.items()]
        with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
            cfg = compose("train", overrides=overrides)
        summary = run_training(to_typed(cfg, TrainConfig))
        model, metadata = load_checkpoint(tmp_path / name / "checkpoints" / "last")
        assert metadata["model"] == name and metadata["step"] == 1, summary
        assert model(torch.randn(1, 3, 64, 64)).logits.shape == (1, K, 64, 64)
