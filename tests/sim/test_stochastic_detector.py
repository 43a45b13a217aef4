"""The simulator's stand-in for the paper's detector: calibrated to its recall and timeline,
fed the ground truth by the world, refusing to score without it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.core.features import Features
from sim_harness.detectors.stochastic import StochasticDetector, StochasticDetectorModel

DT = 0.01
FEATURES = Features(0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def _ramp_reports(seed: int) -> tuple[float, float]:
    """(recall over the 10 s ramp to Vmax, first report after onset in s)."""
    model = StochasticDetector(StochasticDetectorModel(seed=seed))
    vmax = 10 / 3.6
    reports = []
    for k in range(1, 1001):
        offset = min(k * 0.001 * vmax, vmax)
        model.set_truth(offset)
        reports.append(model.score(FEATURES, k).report)
    return float(np.mean(reports)), reports.index(True) * DT


def test_detector_model_is_calibrated_to_the_paper() -> None:
    stats = [_ramp_reports(seed) for seed in range(20)]
    recall = np.mean([s[0] for s in stats])
    first = np.mean([s[1] for s in stats])
    assert recall == pytest.approx(0.34, abs=0.03)
    assert 4.0 < first < 6.0
    assert min(s[1] for s in stats) > 2.5  # never fires within ~2 s of onset


def test_detector_model_never_reports_honest_beacons_and_refuses_live_use() -> None:
    live = StochasticDetector(StochasticDetectorModel())
    with pytest.raises(ValueError, match="ground truth"):
        live.score(FEATURES, 0)
    model = StochasticDetector(StochasticDetectorModel())
    model.set_truth(0.0)
    assert not any(model.score(FEATURES, k).report for k in range(10_000))
    assert model.model.report_probability(0.0) == 0.0
    assert math.isclose(model.model.report_probability(1.8), 0.5)
