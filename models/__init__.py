"""Segmentation networks, built from config by name (see ``models.registry``)."""

from models.registry import MODELS, SegmentationModel, SegmentationOutput, build_model, register_model

__all__ = ["MODELS", "SegmentationModel", "SegmentationOutput", "build_model", "register_model"]
