"""Model cards: what an ONNX detector expects, checked against what the code computes."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.core.features import FEATURE_NAMES, WindowConfig

CARD_FORMAT = 1


class ModelCardError(ValueError):
    """A model and its card disagree, or the card and the code do; the message says where."""


@dataclass(frozen=True, slots=True)
class ModelCard:
    name: str
    input_name: str
    output_name: str
    features: tuple[str, ...]
    threshold: float
    window: WindowConfig | None  # the feature window it was trained on (None: uses none)
    model_sha256: str
    tpr: float  # characterised per-sample rates on the training attack: the chance node
    fpr: float
    raw: dict[str, Any]  # everything else the card says (training, metrics, ...)

    def chance_rates(self, choice: str = "card", world: str = "") -> tuple[float, float]:
        """The game's chance node (tpr, fpr) by ``choice`` in ``world``
        (:func:`chance_rates`)."""
        return chance_rates(self.name, (self.tpr, self.fpr), self.raw.get("rates_by_attack"),
                            choice, self.raw.get("rates_by_world"), world)


def card_path(model_path: Path) -> Path:
    return model_path.with_suffix(".json")


def load_card(model_path: Path, window: WindowConfig | None = None) -> tuple[ModelCard, bytes]:
    """The card beside ``model_path`` and the model's bytes, after every check passes.

    ``window``: the cycle's feature window; a model trained on another window is refused.
    """
    path = card_path(model_path)
    try:
        model_bytes = model_path.read_bytes()
    except FileNotFoundError as err:
        raise ModelCardError(f"{model_path}: no such model file") from err
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError as err:
        raise ModelCardError(f"{model_path}: no model card at {path}") from err
    except json.JSONDecodeError as err:
        raise ModelCardError(f"{path}: not JSON ({err})") from err
    try:
        card = _parse(raw)
    except (KeyError, TypeError, ValueError) as err:
        raise ModelCardError(f"{path}: malformed card: {err}") from err
    digest = hashlib.sha256(model_bytes).hexdigest()
    if digest != card.model_sha256:
        raise ModelCardError(f"{model_path}: sha256 {digest[:12]}... is not the card's "
                             f"{card.model_sha256[:12]}...: model and card do not belong together")
    unknown = [f for f in card.features if f not in FEATURE_NAMES]
    if unknown:
        raise ModelCardError(f"{path}: features {unknown} are not computed by this code "
                             f"(it computes {list(FEATURE_NAMES)})")
    if window is not None and card.window is not None and window != card.window:
        raise ModelCardError(f"{path}: trained on feature window {card.window}, but the cycle "
                             f"computes {window}")
    return card, model_bytes


def _parse(raw: dict[str, Any]) -> ModelCard:
    if raw.get("format") != CARD_FORMAT:
        raise ValueError(f"card format {raw.get('format')!r}, expected {CARD_FORMAT}")
    inp = raw["input"]
    if inp["dtype"] != "float32":
        raise ValueError(f"input dtype {inp['dtype']!r}, expected float32")
    features = tuple(raw["features"])
    if list(inp["shape"]) != [None, len(features)]:
        raise ValueError(f"input shape {inp['shape']} does not fit {len(features)} features")
    threshold = float(raw["threshold"])
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold {threshold} outside [0, 1]")
    w = raw["window"]
    window = None if w is None else WindowConfig(
        int(w["samples"]), float(w["cusum_drift_mps"]), float(w["cusum_cap_mps"]),
        # cards from before the gap's and acceleration's CUSUMs name no drift for them
        float(w.get("gap_cusum_drift_m", WindowConfig().gap_cusum_drift_m)),
        float(w.get("accel_cusum_drift_mps2", WindowConfig().accel_cusum_drift_mps2)))
    rates = raw["rates"]
    return ModelCard(raw["name"], inp["name"], raw["output"]["name"], features, threshold,
                     window, raw["model_sha256"], float(rates["tpr"]), float(rates["fpr"]), raw)


# Which rates the game's chance node takes (``chance_rates`` in the daemon's TOML,
# ``--chance-rates`` on the simulator's CLIs): ``card``, the rates on the attack the card was
# trained on (the default: the game's payoffs describe that attack, a falsified speed that
# opens a spacing error); ``min``, the least recall over the catalog the card characterises
# (``platoon-sim detector characterise``), the defender that assumes the attack it sees
# least; or an attack's name, the rates on that attack. The false-positive rate is the
# card's own for ``card`` and the characterisation's benign runs' otherwise.
CHANCE_CHOICES = ("card", "min")

# The world a detector runs in, as its card's ``rates_by_world`` names it: the sensor
# profile and the radio (sim_harness.model.sensors / .channel profiles), "production/plexe".
# With ``card``, the chance node takes the rates the card gives for the world the detector
# runs in where it gives them (measured on held-out runs of that world: a detector's false
# alarms on the road are not its false alarms in the lab), else the card's own.


def world_key(sensors: str, channel: str) -> str:
    return f"{sensors}/{channel}"


def chance_rates(name: str, rates: tuple[float, float], by_attack: dict[str, Any] | None,
                 choice: str, by_world: dict[str, Any] | None = None, world: str = ""
                 ) -> tuple[float, float]:
    """(tpr, fpr) for the chance node of detector ``name`` (:data:`CHANCE_CHOICES` or an
    attack) in ``world`` (:func:`world_key`; "" for none named); ModelCardError naming what
    is missing where the card cannot say."""
    if choice == "card":
        if world and by_world and isinstance(by_world.get("worlds"), dict):
            row = by_world["worlds"].get(world)
            if row is not None:
                try:
                    return _rate(row["tpr"], "tpr"), _rate(row["fpr"], "fpr")
                except (KeyError, TypeError, ValueError) as err:
                    raise ModelCardError(f"{name}: rates_by_world[{world!r}] is malformed: "
                                         f"{err}") from None
        return rates
    if not by_attack or not by_attack.get("attacks"):
        raise ModelCardError(f"{name}: chance rates {choice!r} need the card's per-attack "
                             f"rates, and it has none (platoon-sim detector characterise "
                             f"--model {name} --write)")
    attacks: dict[str, Any] = by_attack["attacks"]
    fpr = float(by_attack["benign"]["fpr"])
    if choice == "min":
        return float(by_attack["minimum"]["tpr"]), fpr
    if choice not in attacks:
        raise ModelCardError(f"{name}: no characterised rates for {choice!r}; chance rates "
                             f"are {', '.join(CHANCE_CHOICES)} or one of {', '.join(attacks)}")
    tpr = attacks[choice]["tpr"]
    if tpr is None:
        raise ModelCardError(f"{name}: {choice} has no recall to take: none of its beacons "
                             f"reached the detector in the characterisation (refused before)")
    return float(tpr), fpr


def _rate(value: Any, what: str) -> float:
    rate = float(value)
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"{what} {rate} outside [0, 1]")
    return rate


def worlds_of(raw: dict[str, Any]) -> list[str]:
    """The worlds a card (or a check rule's entry) gives rates for."""
    by_world = raw.get("rates_by_world")
    return sorted(by_world.get("worlds", {})) if isinstance(by_world, dict) else []


CHECKS_CARD = "checks.json"


def checks_card_path() -> Path:
    """Where ``models/checks.json`` is (found or not): the shipped models' folder."""
    from importlib import resources

    return Path(str(resources.files("onboard.models").joinpath(CHECKS_CARD)))


def checks_card() -> dict[str, Any]:
    """``models/checks.json``: the plausibility checks' characterisation, by rule."""
    from onboard.runtime.resources import shipped_file

    path = shipped_file("onboard.models", CHECKS_CARD)
    try:
        raw: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ModelCardError(f"{path}: not JSON ({err})") from err
    return raw


def checked_model(name: str) -> Path:
    """A shipped model by name, or a path, whose card loads: what a CLI flag or a study
    naming a detector takes (the window it was trained on is checked against the cycle's
    when the scorer opens). ResourceError or ModelCardError, saying why, where it cannot."""
    from onboard.runtime.resources import resolve_model

    path = resolve_model(name)
    load_card(path)
    return path
