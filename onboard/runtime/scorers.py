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
    chance: str = "card"  # which of the card's rates the chance node takes


def is_checks(model: str) -> bool:
    return model in CHECK_DETECTORS


def checks_chance_rates(rule: str, choice: str = "card") -> tuple[float, float]:
    """The chance node of the plausibility checks ``rule``: the core's CHECK_RATES for
    ``card``, else from their characterisation in ``models/checks.json``."""
    if choice == "card":
        return CHECK_RATES[rule]
    from onboard.runtime.model_card import chance_rates, checks_card

    by_attack = checks_card().get("rules", {}).get(rule, {}).get("rates_by_attack")
    return chance_rates(f"checks-{rule}", CHECK_RATES[rule], by_attack, choice)


def chance_rates_of(model: str | Path, choice: str = "card") -> tuple[float, float]:
    """The chance node's (tpr, fpr) of a detector by name or path, from its card alone."""
    if isinstance(model, str) and is_checks(model):
        return checks_chance_rates(model, choice)
    from onboard.runtime.model_card import load_card

    return load_card(Path(model))[0].chance_rates(choice)


def open_scorer(model: str | Path, window: WindowConfig | None = None, chance: str = "card"
                ) -> tuple[Scorer, ScorerInfo]:
    """The detector and what to say of it; ``chance``: which characterised rates the game's
    chance node takes (onboard.runtime.model_card.CHANCE_CHOICES or an attack's name)."""
    if isinstance(model, str) and is_checks(model):
        tpr, fpr = checks_chance_rates(model, chance)
        scorer = ChecksScorer(model)
        return scorer, ScorerInfo(f"checks-{model}", scorer.threshold, tpr, fpr, "", chance)
    from onboard.runtime.onnx_scorer import OnnxScorer

    onnx = OnnxScorer(model, window)
    card = onnx.card
    tpr, fpr = card.chance_rates(chance)
    return onnx, ScorerInfo(card.name, card.threshold, tpr, fpr, card.model_sha256, chance)
