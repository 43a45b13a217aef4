"""The daemon's detector by name: a shipped ONNX model or a path to one (with its card), or
the plausibility checks of the core (``legacy``, ``catch``), which need no model file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.core.checks import CHECK_DETECTORS, CHECK_RATES, ROAD_CHECKS, ChecksScorer
from onboard.core.detector import Scorer
from onboard.core.features import CHECK_FEATURES, WindowConfig


@dataclass(frozen=True, slots=True)
class ScorerInfo:
    """What the daemon says and records of its detector."""

    name: str
    threshold: float
    tpr: float  # the game's chance node
    fpr: float
    model_sha256: str  # "" for the checks: no file
    chance: str = "card"  # which of the card's rates the chance node takes
    world: str = ""  # the world whose rates it takes (model_card.world_key), "" none named


def is_checks(model: str) -> bool:
    return model in CHECK_DETECTORS


def _check_rule(rule: str) -> dict[str, Any]:
    from onboard.runtime.model_card import checks_card

    return checks_card().get("rules", {}).get(rule, {})  # type: ignore[no-any-return]


def checks_chance_rates(rule: str, choice: str = "card", world: str = ""
                        ) -> tuple[float, float]:
    """The chance node of the plausibility checks ``rule``: the core's CHECK_RATES for
    ``card`` (the road rules': their rates in ``models/checks.json``, by ``world`` where it
    has them), else from their characterisation there."""
    from onboard.runtime.model_card import ModelCardError, chance_rates

    if choice == "card" and rule not in ROAD_CHECKS and not world:
        return CHECK_RATES[rule]
    entry = _check_rule(rule)
    if rule in ROAD_CHECKS:
        try:
            own = (float(entry["rates"]["tpr"]), float(entry["rates"]["fpr"]))
        except (KeyError, TypeError, ValueError):
            raise ModelCardError(f"checks-{rule}: models/checks.json gives it no rates "
                                 "(platoon-sim detector build-road makes them)") from None
    else:
        own = CHECK_RATES[rule]
    return chance_rates(f"checks-{rule}", own, entry.get("rates_by_attack"), choice,
                        entry.get("rates_by_world"), world)


def check_gates(rule: str) -> tuple[float, ...] | None:
    """A road rule's gates, one per check, from ``models/checks.json``; None for the
    paper's rules."""
    if rule not in ROAD_CHECKS:
        return None
    from onboard.runtime.model_card import ModelCardError

    gates = _check_rule(rule).get("gates")
    try:
        return tuple(float(gates[name]) for name in CHECK_FEATURES)
    except (KeyError, TypeError, ValueError):
        raise ModelCardError(f"checks-{rule}: models/checks.json gives no gate for every "
                             f"check ({', '.join(CHECK_FEATURES)}); platoon-sim detector "
                             "build-road makes them") from None


def chance_rates_of(model: str | Path, choice: str = "card", world: str = ""
                    ) -> tuple[float, float]:
    """The chance node's (tpr, fpr) of a detector by name or path, from its card alone."""
    if isinstance(model, str) and is_checks(model):
        return checks_chance_rates(model, choice, world)
    from onboard.runtime.model_card import load_card

    return load_card(Path(model))[0].chance_rates(choice, world)


def open_scorer(model: str | Path, window: WindowConfig | None = None, chance: str = "card",
                world: str = "") -> tuple[Scorer, ScorerInfo]:
    """The detector and what to say of it; ``chance``: which characterised rates the game's
    chance node takes (onboard.runtime.model_card.CHANCE_CHOICES or an attack's name), in
    ``world`` (onboard.runtime.model_card.world_key) where its card gives that world's."""
    if isinstance(model, str) and is_checks(model):
        tpr, fpr = checks_chance_rates(model, chance, world)
        scorer = ChecksScorer(model, gates=check_gates(model))
        return scorer, ScorerInfo(f"checks-{model}", scorer.threshold, tpr, fpr, "", chance,
                                  world)
    from onboard.runtime.onnx_scorer import OnnxScorer

    onnx = OnnxScorer(model, window)
    card = onnx.card
    tpr, fpr = card.chance_rates(chance, world)
    return onnx, ScorerInfo(card.name, card.threshold, tpr, fpr, card.model_sha256, chance,
                            world)


def worlds_of_detector(model: str | Path) -> list[str]:
    """The worlds a detector's card (the checks': their rule's entry) gives rates for."""
    from onboard.runtime.model_card import load_card, worlds_of

    if isinstance(model, str) and is_checks(model):
        return worlds_of(_check_rule(model))
    return worlds_of(load_card(Path(model))[0].raw)
