"""The INT8 benchmark's per-operator profile (benchmarks/bench_segmentation_int8.py): known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper

from benchmarks.bench_segmentation_int8 import operator_times, profile_by_operator
from deploy.formats import INPUT_NAME


def _node(op: str, ts: int, dur: int) -> dict:
    return {"cat": "Node", "name": f"{op}_1_kernel_time", "ts": ts, "dur": dur, "args": {"op_name": op}}


def test_operator_times_leave_out_the_warm_up_and_average_the_runs() -> None:
    """By hand: three runs of 100 us; the first (warm-up) is left out. Conv takes 40 and 20 us in the
    two kept runs (30 us = 0.03 ms per run), Relu 10 us in each (0.01 ms); the warm-up's 90 us of
    Conv and the session's own events count nowhere."""
    events = [
        {"cat": "Session", "name": "session_initialization", "ts": 0, "dur": 50},
        {"cat": "Session", "name": "model_run", "ts": 100, "dur": 100},
        _node("Conv", 110, 90),
        {"cat": "Session", "name": "model_run", "ts": 300, "dur": 100},
        _node("Conv", 310, 40),
        _node("Relu", 360, 10),
        {"cat": "Session", "name": "model_run", "ts": 500, "dur": 100},
        _node("Conv", 510, 20),
        _node("Relu", 540, 10),
        {"cat": "Node", "name": "Conv_1_fence_before", "ts": 505, "dur": 0, "args": {"op_name": "Conv"}},
    ]
    times = operator_times(events)
    assert list(times) == ["Conv", "Relu"]  # largest first
    assert np.allclose([times["Conv"], times["Relu"]], [0.03, 0.01])
    assert operator_times(events, skip=3) == {}


def test_profile_by_operator_names_the_operators_of_a_model(tmp_path: Path) -> None:
    """A two-node model (Relu then Sigmoid on the benchmark's input) is profiled by operator type."""
    shape = ["batch", 3, 8, 8]
    graph = helper.make_graph(
        [helper.make_node("Relu", [INPUT_NAME], ["r"]), helper.make_node("Sigmoid", ["r"], ["y"])],
        "g",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, shape)],
    )
    path = tmp_path / "tiny.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), path)
    times = profile_by_operator(path, (8, 8), runs=3)
    assert set(times) == {"Relu", "Sigmoid"} and all(ms >= 0 for ms in times.values())
