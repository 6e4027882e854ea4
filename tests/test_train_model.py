"""SegFormer-B0 wrapper, preprocessing and checkpoint folders (issue 3)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from transformers import SegformerForSemanticSegmentation

from core.classes import GREENHOUSE
from core.preprocess import IMAGENET_MEAN, IMAGENET_STD, normalize, prepare
from engine.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from models import build_model


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("segformer_b0", len(GREENHOUSE)).eval()


def test_segformer_b0_shapes_and_config(model):
    cfg = model.config
    assert cfg.hidden_sizes == [32, 64, 160, 256] and cfg.decoder_hidden_size == 256
    assert cfg.num_labels == 4 and cfg.id2label[GREENHOUSE.id("furrow")] == "furrow"
    x = torch.randn(2, 3, 64, 96)
    out = model(x)
    assert out.logits.shape == (2, 4, 64, 96)
    assert out.features.shape == (2, 256, 16, 24)


def test_classifier_on_features_gives_the_library_logits(model):
    """The exposed classifier applied to the exposed features reproduces transformers' logits."""
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        out = model(x)
        weight, bias = model.classifier_parameters()
        ours = torch.einsum("bchw,kc->bkhw", out.features, weight) + bias[None, :, None, None]
        library = model.net(pixel_values=x).logits
    assert weight.shape == (4, 256) and bias.shape == (4,)
    torch.testing.assert_close(ours, library, atol=1e-5, rtol=1e-5)


def test_checkpoint_round_trip_and_library_loading(model, tmp_path):
    run = tmp_path / "run"
    meta = {"classes": GREENHOUSE.to_dict(), "mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD),
            "input_size": [64, 64], "step": 7}
    save_checkpoint(run / "checkpoints" / "last", model, meta)
    folder = latest_checkpoint(run)
    assert folder.name == "last"
    loaded, got = load_checkpoint(folder)
    assert got["model"] == "segformer_b0" and got["step"] == 7
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x).logits, model(x).logits)
        library = SegformerForSemanticSegmentation.from_pretrained(folder).eval()
        torch.testing.assert_close(library(pixel_values=x).logits, model.net(pixel_values=x).logits)
    save_checkpoint(run / "checkpoints" / "best", model, meta)
    assert latest_checkpoint(run).name == "best"


def test_latest_checkpoint_without_any_names_the_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        latest_checkpoint(tmp_path)


def test_normalize_matches_hand_computation():
    rgb = np.array([[[0, 128, 255]]], np.uint8)
    x = normalize(rgb, mean=(0.5, 0.5, 0.5), std=(0.5, 0.25, 0.5))
    assert x.shape == (1, 3, 1, 1)
    torch.testing.assert_close(x.flatten(), torch.tensor([-1.0, (128 / 255 - 0.5) / 0.25, 1.0]))
    assert prepare(np.zeros((20, 30, 3), np.uint8), [8, 12]).shape == (1, 3, 8, 12)
    with pytest.raises(TypeError):
        normalize(np.zeros((2, 2, 3), np.float32))
