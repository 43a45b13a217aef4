"""The detector at the edge: one onnxruntime session, created once, behind the Scorer seam.

The single-row path binds preallocated input and output buffers (IOBinding), so a cycle
copies ten floats in and one out; the batch path is for evaluation and data.
"""

from __future__ import annotations

import math
from operator import attrgetter
from pathlib import Path

import numpy as np

from onboard.core.detector import DetectorOutput
from onboard.core.features import Features, WindowConfig
from onboard.runtime.model_card import ModelCard, ModelCardError, load_card


class OnnxScorer:
    """Scores :class:`Features` with the model at ``model_path`` (its card beside it)."""

    def __init__(self, model_path: Path | str, window: WindowConfig | None = None) -> None:
        import onnxruntime as ort

        self.path = Path(model_path)
        self.card, model_bytes = load_card(self.path, window)
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1  # one thread is faster here, and leaves the core free
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self._session = ort.InferenceSession(model_bytes, sess_options=options,
                                                 providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own untyped errors
            raise ModelCardError(f"{self.path}: onnxruntime cannot load it: {err}") from err
        _check_session(self._session, self.card, self.path)
        n = len(self.card.features)
        self._pick = attrgetter(*self.card.features)
        self._x = np.zeros((1, n), dtype=np.float32)
        self._y = np.zeros((1, 1), dtype=np.float32)
        self._binding = self._session.io_binding()
        self._binding.bind_input(self.card.input_name, "cpu", 0, np.float32, self._x.shape,
                                 self._x.ctypes.data)
        self._binding.bind_output(self.card.output_name, "cpu", 0, np.float32, self._y.shape,
                                  self._y.ctypes.data)
        self.threshold = self.card.threshold
        self._one = n == 1

    def score_value(self, features: Features) -> float:
        values = self._pick(features)
        self._x[0] = (values,) if self._one else values
        self._session.run_with_iobinding(self._binding)
        return float(self._y[0, 0])

    def score(self, features: Features, cycle: int) -> DetectorOutput:
        value = self.score_value(features)
        if not math.isfinite(value):  # a broken model or input: fail towards ACC
            return DetectorOutput(1.0, True)
        return DetectorOutput(value, value >= self.threshold)

    def score_batch(self, rows: np.ndarray) -> np.ndarray:
        """Scores of an (N, features) array, in the card's feature order."""
        x = np.ascontiguousarray(rows, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != len(self.card.features):
            raise ValueError(f"{self.path}: expected (N, {len(self.card.features)}) rows, "
                             f"got {x.shape}")
        (y,) = self._session.run([self.card.output_name], {self.card.input_name: x})
        return y.reshape(-1)


def _check_session(session: object, card: ModelCard, path: Path) -> None:
    inputs = session.get_inputs()  # type: ignore[attr-defined]
    outputs = session.get_outputs()  # type: ignore[attr-defined]
    if [i.name for i in inputs] != [card.input_name]:
        raise ModelCardError(f"{path}: model inputs {[i.name for i in inputs]}, card says "
                             f"{card.input_name!r}")
    if [o.name for o in outputs] != [card.output_name]:
        raise ModelCardError(f"{path}: model outputs {[o.name for o in outputs]}, card says "
                             f"{card.output_name!r}")
    shape = inputs[0].shape
    if len(shape) != 2 or shape[1] != len(card.features):
        raise ModelCardError(f"{path}: model input shape {shape} does not take the card's "
                             f"{len(card.features)} features")
    if inputs[0].type != "tensor(float)":
        raise ModelCardError(f"{path}: model input type {inputs[0].type}, expected float32")
