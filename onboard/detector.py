"""The detector seam: features in, a score and a report out.

The daemon plugs an ONNX session in here (:mod:`onboard.onnx_scorer`); the simulator can
also use :class:`StochasticDetectorModel`, a stand-in calibrated to the paper's detector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from onboard.features import Features
from onboard.rng import STREAM_DETECTOR, uniform


class DetectorOutput(NamedTuple):
    score: float  # anomaly score in [0, 1]
    report: bool  # the detector's verdict: r (True) or nr (False)


NO_REPORT = DetectorOutput(0.0, False)


class Scorer(Protocol):
    def score(self, features: Features, cycle: int) -> DetectorOutput: ...


@dataclass(frozen=True, slots=True)
class StochasticDetectorModel:
    """A model of the paper's detector, for the simulator until a trained one exists.

    It never reports an honest beacon, and reports a falsified one with a probability
    logistic in the current offset: ``1 / (1 + exp(-(|offset| - centre) / width))``. With
    the defaults, over the 10 s boiling-frog ramp to Vmax = 10 km/h (1,000 samples) it
    reports 34% of attacked samples (the paper's recall) and first reports ~5 s after onset,
    as the paper's timeline implies (the rule-based switch came 5.7 s after onset).
    It reads the simulator's ground truth, so it can never run live: the daemon refuses it.
    """

    centre_mps: float = 1.8
    width_mps: float = 0.1
    seed: int = 0

    def report_probability(self, offset_mps: float) -> float:
        if offset_mps == 0.0:
            return 0.0
        z = (abs(offset_mps) - self.centre_mps) / self.width_mps
        if z < -40.0:
            return 0.0
        return 1.0 / (1.0 + math.exp(-z))

    def score(self, features: Features, cycle: int) -> DetectorOutput:
        offset = features.oracle_offset_mps
        if offset is None:
            raise ValueError("StochasticDetectorModel needs the simulator's oracle offset; "
                             "it cannot score live beacons")
        probability = self.report_probability(offset)
        if probability == 0.0:
            return NO_REPORT
        return DetectorOutput(probability, uniform(self.seed, cycle, STREAM_DETECTOR) < probability)
