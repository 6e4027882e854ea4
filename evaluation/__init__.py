"""Evaluation of trained checkpoints: test-split metrics, cost (params, GFLOPs, FPS), tables, pictures."""
