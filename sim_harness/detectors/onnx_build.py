"""ONNX graphs for the detectors, written from numpy weights with onnx's helpers.

Normalisation sits inside the graph, so the daemon feeds raw features in the card's order.
Input "features" (N, F) float32, output "score" (N, 1) float32 in [0, 1].
"""

from __future__ import annotations

import numpy as np

INPUT_NAME = "features"
OUTPUT_NAME = "score"
OPSET = 17


def _tensor(name: str, array: np.ndarray):
    from onnx import numpy_helper

    return numpy_helper.from_array(np.asarray(array, dtype=np.float32), name)


def _finish(nodes: list, initializers: list, n_features: int, name: str) -> bytes:
    from onnx import TensorProto, checker, helper

    graph = helper.make_graph(
        nodes, name,
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, [None, n_features])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, [None, 1])],
        initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="platoon-guard")
    model.ir_version = 8  # readable by onnxruntime 1.14 and later
    checker.check_model(model)
    return model.SerializeToString()


def mlp_model(layers: list[tuple[np.ndarray, np.ndarray]], mean: np.ndarray, std: np.ndarray,
              name: str) -> bytes:
    """(x - mean) / std -> [Gemm -> Relu] * hidden -> Gemm -> Sigmoid. ``W`` is (in, out)."""
    from onnx import helper

    nodes = [helper.make_node("Sub", [INPUT_NAME, "mean"], ["centred"]),
             helper.make_node("Div", ["centred", "std"], ["h0"])]
    inits = [_tensor("mean", mean.reshape(1, -1)), _tensor("std", std.reshape(1, -1))]
    current = "h0"
    for i, (w, b) in enumerate(layers):
        inits += [_tensor(f"W{i}", w), _tensor(f"b{i}", b)]
        out = f"z{i}"
        nodes.append(helper.make_node("Gemm", [current, f"W{i}", f"b{i}"], [out]))
        if i < len(layers) - 1:
            nodes.append(helper.make_node("Relu", [out], [f"a{i}"]))
            current = f"a{i}"
        else:
            current = out
    nodes.append(helper.make_node("Sigmoid", [current], [OUTPUT_NAME]))
    return _finish(nodes, inits, len(mean), name)


# onnxruntime's binary operators take a slow path broadcasting a constant over an (N, 1)
# tensor (a loop per row: 65 us for 1024 rows here) and over the columns of an (N, F) one,
# and a fast one over a flat (N,) tensor: so the CUSUM graphs reduce to (N,) first
# (ReduceMax without keepdims), scale the columns by a diagonal MatMul, and put the axis
# back at the end (Unsqueeze, a view). Same values as the (N, 1) forms, bit for bit, and
# 3-4x the rows a second (bench/bench_detector.py).


def _unsqueezed(flat: str) -> tuple[list, list]:
    from onnx import helper

    return ([helper.make_node("Unsqueeze", [flat, "axis1"], [OUTPUT_NAME])],
            [_int64("axis1", np.array([1]))])


def _int64(name: str, array: np.ndarray):
    from onnx import numpy_helper

    return numpy_helper.from_array(np.asarray(array, dtype=np.int64), name)


def cusum_test_model(threshold_mps: float, scale_mps: float, name: str) -> bytes:
    """A two-sided CUSUM test on (cusum_up, cusum_down): sigmoid((max - h) / s)."""
    from onnx import helper

    nodes = [helper.make_node("ReduceMax", [INPUT_NAME], ["largest"], axes=[1], keepdims=0),
             helper.make_node("Sub", ["largest", "h"], ["excess"]),
             helper.make_node("Div", ["excess", "s"], ["z"]),
             helper.make_node("Sigmoid", ["z"], ["flat_score"])]
    inits = [_tensor("h", np.array([threshold_mps])), _tensor("s", np.array([scale_mps]))]
    tail, tail_inits = _unsqueezed("flat_score")
    return _finish(nodes + tail, inits + tail_inits, 2, name)


def cusum_ratio_model(thresholds: list[float], name: str) -> bytes:
    """CUSUM statistics each against its own threshold: sigmoid(8 (max_i x_i / h_i - 1)),
    0.5 where the largest reaches its threshold (``cusum_test_model``'s form, per column),
    computed as sigmoid(max_i (x_i 8 / h_i) - 8): one multiply a column (a diagonal
    MatMul: each product plus exact zeros), no division."""
    from onnx import helper

    gain = 8.0 / np.asarray(thresholds, dtype=np.float64)
    nodes = [helper.make_node("MatMul", [INPUT_NAME, "gain"], ["scaled"]),
             helper.make_node("ReduceMax", ["scaled"], ["largest"], axes=[1], keepdims=0),
             helper.make_node("Sub", ["largest", "eight"], ["z"]),
             helper.make_node("Sigmoid", ["z"], ["flat_score"])]
    inits = [_tensor("gain", np.diag(gain)), _tensor("eight", np.array([8.0]))]
    tail, tail_inits = _unsqueezed("flat_score")
    return _finish(nodes + tail, inits + tail_inits, len(thresholds), name)
