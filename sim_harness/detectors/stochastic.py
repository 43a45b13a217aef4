"""A stand-in for the paper's detector, calibrated to its recall and timeline.

It reads the simulator's ground truth (how far the predecessor's beacon was falsified),
which reaches it through this scorer object, never through the core's inputs: the world
sets it before each cycle (:meth:`StochasticDetector.set_truth`). So it cannot run live.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.core.detector import NO_REPORT, DetectorOutput
from onboard.core.features import Features
from onboard.core.rng import STREAM_DETECTOR, uniform


@dataclass(frozen=True, slots=True)
class StochasticDetectorModel:
    """It never reports an honest beacon, and reports a falsified one with a probability
    logistic in the current offset: ``1 / (1 + exp(-(|offset| - centre) / width))``. With
    the defaults, over the 10 s boiling-frog ramp to Vmax = 10 km/h (1,000 samples) it
    reports 34% of attacked samples (the paper's recall) and first reports ~5 s after onset,
    as the paper's timeline implies (the rule-based switch came 5.7 s after onset).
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


class StochasticDetector:
    """The :class:`onboard.core.detector.Scorer` of one simulated vehicle."""

    def __init__(self, model: StochasticDetectorModel) -> None:
        self.model = model
        self._offset_mps: float | None = None

    def set_truth(self, offset_mps: float) -> None:
        """The falsification of the predecessor's beacon this cycle (0: genuine)."""
        self._offset_mps = offset_mps

    def score(self, features: Features, cycle: int) -> DetectorOutput:
        offset = self._offset_mps
        if offset is None:
            raise ValueError("the stochastic detector needs the simulator's ground truth "
                             "(set_truth); it cannot score live beacons")
        probability = self.model.report_probability(offset)
        if probability == 0.0:
            return NO_REPORT
        report = uniform(self.model.seed, cycle, STREAM_DETECTOR) < probability
        return DetectorOutput(probability, report)
