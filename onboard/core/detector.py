"""The detector seam: features in, a score and a report out.

The daemon plugs an ONNX session in here (:mod:`onboard.runtime.onnx_scorer`); the
simulator can also plug in its stochastic stand-in for the paper's detector
(:mod:`sim_harness.detectors.stochastic`).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from onboard.core.features import Features


class DetectorOutput(NamedTuple):
    score: float  # anomaly score in [0, 1]
    report: bool  # the detector's verdict: r (True) or nr (False)


NO_REPORT = DetectorOutput(0.0, False)


class Scorer(Protocol):
    def score(self, features: Features, cycle: int) -> DetectorOutput: ...
