"""The evaluation matrix: every attack of the catalog against every defender, over seeds.

Per cell (attack x defender): what the vehicles suffer (the least gap of any follower pair,
collisions, the time from the onset to the target's first fallback) and what the target's
detector saw (F2MD's metrics: precision, recall, F1, Matthews' correlation over the cycles
it scored, each labelled by whether an attacker's beacon reached it; the median delay from
the onset to its first report). The row ``none`` is the same world without an attack: the
fallback fraction there is the price of each defender.
"""

from __future__ import annotations

import csv
import math
import statistics
import textwrap
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sim_harness.attack.catalog import CATALOG, SYBIL_ATTACKS, ThreatError, threat_spec
from sim_harness.attack.strategy import AttackKind
from sim_harness.experiments.pool import Job, job, run_jobs
from sim_harness.plan.baselines import DEFENDED

if TYPE_CHECKING:
    from sim_harness.study.spec import Study

DEFENDERS = DEFENDED  # the baselines of an attacked run
NO_ATTACK = "none"


def attack_names(text: str) -> tuple[str, ...]:
    """``all`` or a comma-separated list of catalog names, each checked."""
    if text.strip().lower() == "all":
        return tuple(CATALOG)
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise ThreatError("--attacks: no attack named")
    return tuple(dict.fromkeys(threat_spec(n).name for n in names))


@dataclass(frozen=True, slots=True)
class MatrixSpec:
    scenario: str  # a scenario's name; its world as ``overrides`` make it
    attacks: tuple[str, ...] = tuple(CATALOG)
    defenders: tuple[str, ...] = DEFENDERS
    seeds: int = 20
    seed: int = 0
    detector_model: str | None = None
    # the chance node's rates (onboard.runtime.model_card.chance_rates), or "attack": each
    # cell's defender takes its detector's rates on the attack of that cell
    chance_rates: str = "card"
    # the plan's dotted overrides of the world (radio, laws): sim_harness.plan.params
    overrides: Mapping[str, Any] = field(default_factory=dict)


def attack_overrides(name: str) -> dict[str, Any]:
    """The attack ``name`` at its defaults (the scenario's onset, link and strategy), or no
    attack for ``none``, as the plan's overrides."""
    return {"attack.kind": AttackKind.NONE.value} if name == NO_ATTACK \
        else {"attack.threat": name}


def jobs(spec: MatrixSpec) -> list[tuple[str, str, Job]]:
    out = []
    for name in (NO_ATTACK, *spec.attacks):
        chance = spec.chance_rates
        if chance == "attack":
            chance = "card" if name == NO_ATTACK else name
        overrides = {**spec.overrides, **attack_overrides(name),
                     "detector.model": spec.detector_model or "stochastic",
                     "detector.chance_rates": chance}
        for defender in spec.defenders:
            for seed in range(spec.seed, spec.seed + spec.seeds):
                out.append((name, defender, job(spec.scenario, defender, seed, overrides,
                                                record=False)))
    return out


def _ratio(num: float, den: float) -> float | None:
    return num / den if den else None


def detection_metrics(counts: Iterable[dict[str, int]]) -> dict[str, float | None]:
    tp = fp = fn = tn = 0
    for c in counts:
        tp, fp, fn, tn = tp + c.get("tp", 0), fp + c.get("fp", 0), fn + c.get("fn", 0), \
            tn + c.get("tn", 0)
    precision, recall = _ratio(tp, tp + fp), _ratio(tp, tp + fn)
    f1 = None
    if precision is not None and recall is not None and precision + recall > 0:
        f1 = 2 * precision * recall / (precision + recall)
    den = math.sqrt(float(tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))
    mcc = (tp * tn - fp * fn) / den if den else None
    return {"precision": precision, "recall": recall, "f1": f1, "mcc": mcc,
            "fpr": _ratio(fp, fp + tn), "positives": tp + fn, "scored": tp + fp + fn + tn,
            "counts": {"tp": tp, "fp": fp, "fn": fn, "tn": tn}}


def _median(values: list[float | None]) -> float | None:
    kept = [v for v in values if v is not None]
    return statistics.median(kept) if kept else None


def _r(value: float | None, digits: int = 4) -> float | None:
    return None if value is None or not math.isfinite(value) else round(value, digits)


_COUNTS = ("tp", "fp", "fn", "tn")
_REJECTS = "rejects_"


def cell(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One cell from its runs' rows (:func:`sim_harness.study.run.run_row`: what the
    process pool's results become, and what the sweep engine's Parquet holds)."""
    det = detection_metrics({k: r.get(f"detection_{k}") or 0 for k in _COUNTS} for r in rows)
    rejects: dict[str, int] = {}
    for r in rows:
        for key, n in r.items():
            if key.startswith(_REJECTS) and n:
                reason = key[len(_REJECTS):]
                rejects[reason] = rejects.get(reason, 0) + int(n)
    return {
        "min_gap_m": _r(min(r["min_gap_m"] for r in rows)),
        "collided": sum(bool(r["collided"]) for r in rows),
        "runs": len(rows),
        "first_fallback_after_onset_s": _r(_median([r["first_fallback_after_onset_s"]
                                                    for r in rows]), 2),
        "detected_runs": sum(r["first_report_after_onset_s"] is not None for r in rows),
        "precision": _r(det["precision"]), "recall": _r(det["recall"]),
        "f1": _r(det["f1"]), "mcc": _r(det["mcc"]),
        # the detector's rates in this cell, what a card's per-attack rates are made from
        "fpr": _r(det["fpr"], 6), "detection_counts": det["counts"],
        "median_delay_s": _r(_median([r["first_report_after_onset_s"] for r in rows]), 2),
        "fallback_fraction_pre_onset": _r(statistics.fmean(
            r["fallback_fraction_pre_onset"] for r in rows), 6),
        "fallback_fraction_post_onset": _r(statistics.fmean(
            r["fallback_fraction_post_onset"] for r in rows), 6),
        "rejects": dict(sorted(rejects.items())),
    }


def _cells(grouped: dict[str, dict[str, list[dict[str, Any]]]]
           ) -> dict[str, dict[str, dict[str, Any]]]:
    out = {name: {d: cell(rs) for d, rs in by.items()} for name, by in grouped.items()}
    for by in out.values():  # the price of each defender: its fallback with no attack
        for d, c in by.items():
            c["fallback_fraction_no_attack"] = out[NO_ATTACK][d]["fallback_fraction_post_onset"]
    return out


def run_matrix(spec: MatrixSpec, progress: Callable[[str], None] | None = None,
               workers: int | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    """``{attack: {defender: cell}}``, ``none`` first: on all cores."""
    from sim_harness.study.run import run_row

    planned = jobs(spec)
    results = run_jobs([job for _, _, job in planned], progress, workers)
    grouped: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for (name, defender, _), result in zip(planned, results, strict=True):
        grouped.setdefault(name, {}).setdefault(defender, []).append(run_row(result))
    return _cells(grouped)


# ------------------------------------------------------------------ on the sweep engine

STUDY_NAME = "matrix"


def matrix_study(spec: MatrixSpec) -> Study:
    """The matrix as a study of the sweep engine: one linked axis ``attack`` (``none``
    first), the defenders and seeds of ``spec``, its overrides as the fixed parameters."""
    from sim_harness.study.spec import parse

    cases: list[dict[str, Any]] = [{"name": NO_ATTACK, **attack_overrides(NO_ATTACK)}]
    for name in spec.attacks:
        case: dict[str, Any] = {"name": name, **attack_overrides(name)}
        if spec.chance_rates == "attack":
            case["detector.chance_rates"] = name
        cases.append(case)
    fixed = dict(spec.overrides)
    if spec.detector_model is not None:
        fixed["detector.model"] = spec.detector_model
    if spec.chance_rates not in ("card", "attack"):
        fixed["detector.chance_rates"] = spec.chance_rates
    doc = {"study": {"name": STUDY_NAME, "scenario": spec.scenario,
                     "defenders": list(spec.defenders), "seeds": spec.seeds,
                     "seed": spec.seed},
           "fixed": fixed, "grid": {"attack": cases}}
    return parse(doc, STUDY_NAME)


def sweep_matrix(spec: MatrixSpec, out: Path,
                 scheduler: str | None = None, workers: int | None = None,
                 progress: Callable[[int, int, int, float], None] | None = None
                 ) -> tuple[dict[str, dict[str, dict[str, Any]]], Any]:
    """The matrix on the sweep engine (Dask; resumable: runs already in ``out``'s
    ``runs.parquet`` are not run again), and the sweep's outcome."""
    from sim_harness.plan.params import PlanError
    from sim_harness.study.engine import Store, sweep, tasks

    study = matrix_study(spec)
    outcome = sweep(study, out, scheduler, workers, progress)
    if outcome.runs_failed:
        raise PlanError(f"{outcome.runs_failed} runs failed (the first: "
                         f"{outcome.failures[0]}); the same command runs them again")
    rows = Store(out).rows
    grouped: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for task in tasks(study):
        row = rows[task["key"]]
        grouped.setdefault(row["attack"], {}).setdefault(task["defender"], []).append(row)
    return _cells(grouped), outcome


# ------------------------------------------------------------------------------ reports


def _f(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _gap_cell(c: dict[str, Any]) -> str:
    mark = f" X{c['collided']}" if c["collided"] else ""
    return f"{_f(c['min_gap_m'])}{mark}"


def table_rows(matrix: dict[str, dict[str, dict[str, Any]]], defenders: tuple[str, ...],
               detector_of: str) -> tuple[list[str], list[list[str]]]:
    head = ["attack", *[f"{d} gap m" for d in defenders], "first fallback s", "precision",
            "recall", "F1", "MCC", "delay s"]
    rows = []
    for name, by in matrix.items():
        d = by[detector_of]
        label = name + (" *" if name in SYBIL_ATTACKS else "")
        rows.append([label, *[_gap_cell(by[x]) for x in defenders],
                     _f(d["first_fallback_after_onset_s"]),
                     _f(d["precision"]), _f(d["recall"]), _f(d["f1"]), _f(d["mcc"]),
                     _f(d["median_delay_s"])])
    return head, rows


def markdown(matrix: dict[str, dict[str, dict[str, Any]]], defenders: tuple[str, ...],
             detector_of: str) -> str:
    head, rows = table_rows(matrix, defenders, detector_of)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def text_table(matrix: dict[str, dict[str, dict[str, Any]]], defenders: tuple[str, ...],
               detector_of: str) -> str:
    head, rows = table_rows(matrix, defenders, detector_of)
    widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
    fmt = "  ".join(f"{{:{'<' if i == 0 else '>'}{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*r) for r in [head, *rows])


def write_csv(matrix: dict[str, dict[str, dict[str, Any]]], path: Path) -> None:
    keys = ["min_gap_m", "collided", "runs", "first_fallback_after_onset_s", "precision",
            "recall", "f1", "mcc", "median_delay_s", "fallback_fraction_pre_onset",
            "fallback_fraction_post_onset", "fallback_fraction_no_attack"]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["attack", "defender", *keys, "rejects"])
        for name, by in matrix.items():
            for d, c in by.items():
                w.writerow([name, d, *["" if c[k] is None else c[k] for k in keys],
                            ";".join(f"{k}={v}" for k, v in c["rejects"].items())])


def heatmap(matrix: dict[str, dict[str, dict[str, Any]]], defenders: tuple[str, ...],
            title: str, path: Path) -> None:
    """Attacks x defenders, the least gap coloured, collisions marked."""
    from onboard.runtime.plotting import pyplot

    plt = pyplot()
    import numpy as np

    names = list(matrix)
    grid = np.array([[matrix[n][d]["min_gap_m"] for d in defenders] for n in names],
                    dtype=float)
    # wide enough for the colour bar's label and the title (wrapped) with two defenders
    fig, ax = plt.subplots(figsize=(max(5.5, 1.6 + 1.5 * len(defenders)),
                                    1.2 + 0.32 * len(names)))
    image = ax.imshow(np.clip(grid, 0.0, None), cmap="RdYlGn", aspect="auto", vmin=0.0,
                      vmax=max(2.0, float(np.nanmax(grid))))
    for i, n in enumerate(names):
        for j, d in enumerate(defenders):
            c = matrix[n][d]
            text = _f(c["min_gap_m"]) + (f"\nX {c['collided']}/{c['runs']}" if c["collided"]
                                         else "")
            ax.text(j, i, text, ha="center", va="center", fontsize=7,
                    color="black", fontweight="bold" if c["collided"] else "normal")
    ax.set_xticks(range(len(defenders)), defenders)
    ax.set_yticks(range(len(names)), [n + (" *" if n in SYBIL_ATTACKS else "")
                                      for n in names], fontsize=8)
    ax.set_title(textwrap.fill(title, 70), fontsize=9)
    fig.colorbar(image, ax=ax, label="least gap of any follower pair, m")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
