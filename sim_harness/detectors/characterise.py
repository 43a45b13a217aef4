"""A detector's rates on each attack of the catalog: the ``rates_by_attack`` of its card.

The catalog's matrix with one defender, ``none``: the target's detector scores every cycle
and nobody acts on it, so what is measured is the detector, not the fallback it would cause
(a fallback ends the attack's effect, and with it the cycles a detector is judged on). Per
attack, over the seeds: the per-cycle recall (``tpr``: of the cycles in which an attacker's
beacon reached the target, those it reported), the false-positive rate of the same runs,
precision, the median delay from the onset to the first report and the runs detected; and
the benign runs' false-positive rate, the one a chance node takes with any attack's recall
(:func:`onboard.runtime.model_card.chance_rates`). The Sybils' beacons never reach a
detector (the core refuses their pseudonyms as senders of no member, counted): their recall
of 0 is listed, and left out of the minimum over the catalog, which is of the attacks a
detector is shown.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim_harness.attack.catalog import SYBIL_ATTACKS
from sim_harness.experiments.matrix import NO_ATTACK, MatrixSpec, run_matrix
from sim_harness.plan.scenarios import Scenario, scenario

DEFENDER = "none"


def characterise(spec: MatrixSpec, channel: str = "ideal",
                 progress: Callable[[str], None] | None = None,
                 workers: int | None = None) -> dict[str, Any]:
    """The ``rates_by_attack`` section for ``spec.detector_model`` (its defenders ignored:
    the detector is characterised undefended)."""
    from sim_harness.study.version import code_version

    spec = MatrixSpec(spec.scenario, spec.attacks, (DEFENDER,), spec.seeds, spec.seed,
                      spec.detector_model, overrides=spec.overrides)
    matrix = run_matrix(spec, progress, workers)
    attacks: dict[str, dict[str, Any]] = {}
    for name in spec.attacks:
        c = matrix[name][DEFENDER]
        counts = c["detection_counts"]
        attacks[name] = {"tpr": c["recall"], "fpr": c["fpr"], "precision": c["precision"],
                         "median_delay_s": c["median_delay_s"],
                         "detected_runs": c["detected_runs"], "runs": c["runs"],
                         "attacked_cycles": counts["tp"] + counts["fn"]}
    benign = matrix[NO_ATTACK][DEFENDER]
    return {
        "source": "platoon-sim detector characterise: the catalog's matrix with the defender "
                  "none (the target's detector scores, nobody acts), per cycle scored",
        "scenario": scenario(spec.scenario).name, "channel": channel,
        "sensors": str(spec.overrides.get("sensors.profile", "paper")), "defender": DEFENDER,
        "seeds": spec.seeds, "first_seed": spec.seed, "code_version": code_version(),
        "benign": {"fpr": benign["fpr"], "cycles": benign["detection_counts"]["tn"]
                   + benign["detection_counts"]["fp"], "runs": benign["runs"]},
        "attacks": attacks, **minimum(attacks),
    }


def minimum(attacks: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The least recall over the attacks a detector is shown (``minimum``: the chance
    rates ``min``), and those it is not (``not_scored``: the Sybils, and any attack that
    put no beacon before it)."""
    unseen = [n for n, r in attacks.items() if n in SYBIL_ATTACKS or r["tpr"] is None]
    scored = {n: r["tpr"] for n, r in attacks.items() if n not in unseen}
    least = min(scored, key=lambda n: scored[n]) if scored else None
    return {"minimum": None if least is None else {"attack": least, "tpr": scored[least]},
            "not_scored": unseen}


def card_file(model: str) -> Path:
    """Where ``model``'s characterisation is written: beside the .onnx, its card; for the
    checks (``legacy``, ``catch``), ``checks.json`` among the shipped models."""
    from onboard.core.checks import CHECK_DETECTORS

    if model in CHECK_DETECTORS:
        from onboard.runtime.model_card import checks_card_path

        return checks_card_path()
    from onboard.runtime.model_card import card_path

    return card_path(Path(model))


def write_rates(model: str, section: dict[str, Any]) -> Path:
    """Put ``section`` into ``model``'s card as its ``rates_by_attack``; the card's other
    keys (and the model file) untouched."""
    from onboard.core.checks import CHECK_DETECTORS, CHECK_RATES

    path = card_file(model)
    if model in CHECK_DETECTORS:
        raw: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {
            "format": 1, "name": "checks",
            "meaning": "the core's plausibility checks by rule (onboard.core.checks): "
                       "their chance node's rates and their rates on each attack"}
        rule = raw.setdefault("rules", {}).setdefault(model, {})
        if model in CHECK_RATES:  # the road rules' rates are their test runs' (road.py)
            tpr, fpr = CHECK_RATES[model]
            rule["rates"] = {"tpr": tpr, "fpr": fpr, "source": "onboard.core.checks."
                             "CHECK_RATES: the rates on the paper's attack, the chance node "
                             "by default"}
        rule["rates_by_attack"] = section
    else:
        raw = json.loads(path.read_text())
        raw["rates_by_attack"] = section
    path.write_text(json.dumps(raw, indent=2) + "\n")
    return path


def describe(scenario: Scenario, seeds: int, channel: str) -> str:
    return (f"{scenario.name}, {channel} radio, {seeds} seeds an attack, defender none "
            "(the detector scores, nobody acts)")
