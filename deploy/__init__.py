"""Shipping a trained network to the robot: ONNX and TorchScript export and the robot bundle.

``deploy.runtime`` (``BundleSegmenter``) runs a bundle with ONNX Runtime, NumPy and OpenCV
only; it must stay importable without torch, so this package imports nothing eagerly.
"""
