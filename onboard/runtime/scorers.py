"""The daemon's detector by name: a shipped ONNX model or a path to one (with its card), or
the plausibility checks of the core (``legacy``, ``catch``), which need no model file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from onboard.core.checks import CHECK_DETECTORS, CHECK_RATES, ChecksScorer
from onboard.core.detector import Scorer
from onboard.core.features import WindowConfig


@dataclass(frozen=True, slots=True)
class ScorerInfo:
    """What the daemon says and records of its detector."""

    name: str
    threshold: float
    tpr: float  # the game's chance node
    fpr: float
    model_sha256: str  # "" for the checks: no file


def is_checks(model: str) -> bool:
    return model in CHECK_DETECTORS


def open_scorer(model: str | Path, window: WindowConfig | None = None
                ) -> tuple[Scorer, ScorerInfo]:
    if isinstance(model, str) and is_checks(model):
        tpr, fpr = CHECK_RATES[model]
        scorer = ChecksScorer(model)
        return scorer, ScorerInfo(f"checks-{model}", scorer.threshold, tpr, fpr, "")
    from onboard.runtime.onnx_scorer import OnnxScorer

    onnx = OnnxScorer(model, window)
    card = onnx.card
    return onnx, ScorerInfo(card.name, card.threshold, card.tpr, card.fpr, card.model_sha256)
